"""`vgrav calibrate`: run on a fixture folder, merge into calibration.toml, plan, simulate."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.pipeline import cli
from vgrav.surveys.calibration_file import read_calibration
from vgrav.surveys.fixture import read_truth


def _run(capsys, *argv):
    rc = cli.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_simulate_calibrate_round_trip_and_merge(tmp_path, capsys):
    acc, gyr, out = tmp_path / "acc", tmp_path / "gyr", tmp_path / "calibration.toml"
    rc, text, _ = _run(capsys, "calibrate", "simulate", str(acc), "--kind", "accel", "--n", "12",
                       "--noise-free", "--seed", "3")
    assert rc == 0 and "wrote" in text
    rc, text, _ = _run(capsys, "calibrate", str(acc), "--out", str(out))
    assert rc == 0
    assert "NOMINAL placeholder" in text and "accel_6" in text
    cal = read_calibration(out)
    truth = read_truth(acc)
    np.testing.assert_allclose(cal.accel.axes, truth.axes, atol=1e-12)
    np.testing.assert_allclose(cal.accel.scale, truth.scale, rtol=1e-12)
    np.testing.assert_allclose(cal.accel.bias, truth.bias, atol=1e-12)
    np.testing.assert_allclose(cal.accel.nonlinearity, truth.nonlinearity, atol=1e-9)
    # The gyro block goes into the same file and keeps the accelerometers.
    rc, _, _ = _run(capsys, "calibrate", "simulate", str(gyr), "--kind", "gyro", "--n", "24",
                    "--seed", "5")
    assert rc == 0
    rc, text, _ = _run(capsys, "calibrate", str(gyr), "--out", str(out), "--weighting", "wls")
    assert rc == 0 and "kept the [accel] block" in text
    assert "predicted accuracy" in text and "vs truth.toml" in text
    both = read_calibration(out)
    np.testing.assert_array_equal(both.accel.axes, cal.accel.axes)
    gt = read_truth(gyr)
    ang = np.arccos(np.clip(np.sum(both.gyro.axes * gt.axes, axis=1), -1, 1))
    assert np.max(ang) < np.radians(0.1)             # noisy gyro session: arc-minutes at most
    assert np.all(both.gyro.nonlinearity == 0.0)        # auto: a3 fixed for gyros
    assert "a3 fixed at 0" in text


def test_bad_inputs_exit_2_with_messages(tmp_path, capsys):
    rc, _, err = _run(capsys, "calibrate", str(tmp_path / "missing"), "--out",
                      str(tmp_path / "c.toml"))
    assert rc == 2 and "not a fixture folder" in err
    few = tmp_path / "few"
    assert _run(capsys, "calibrate", "simulate", str(few), "--n", "3")[0] == 0
    rc, _, err = _run(capsys, "calibrate", str(few), "--out", str(tmp_path / "c.toml"))
    assert rc == 2 and "rank" in err and "N = 3 turn angles" in err
    assert not (tmp_path / "c.toml").exists()
    rc, _, err = _run(capsys, "calibrate", "plan", "--n", "4")
    assert rc == 2 and "at least 5" in err
    rc, _, err = _run(capsys, "calibrate", "simulate", str(tmp_path / "x"), "--alpha", "91")
    assert rc == 2 and "--alpha 91" in err


@pytest.mark.parametrize(("kind", "alpha"), [("accel", "40.2"), ("gyro", "39.")])
def test_plan_prints_optimal_tilt_and_accuracy(kind, alpha, capsys):
    rc, text, _ = _run(capsys, "calibrate", "plan", "--kind", kind, "--n", "12",
                       "--monte-carlo", "20")
    assert rc == 0
    assert f"optimal alpha (7) {alpha}" in text
    for label in ("full first-order covariance", "our closed form", "source's (26)-(28)",
                  "Monte Carlo, 20 trials"):
        assert label in text
