"""`vgrav calibrate`: run on a fixture folder, merge into calibration.toml, plan, simulate."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from vgrav.pipeline import cli
from vgrav.pipeline.calibration.session import calibrate_session
from vgrav.surveys.calibration_file import read_calibration
from vgrav.surveys.fixture import read_truth
from vgrav.surveys.fixture_model import source_errors
from vgrav.surveys.fixture_simulate import simulate_fixture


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


def _plan_line(text, label):
    line = next(ln for ln in text.splitlines() if label in ln)
    m = re.search(r"bias\s+(\S+) .* scale\s+(\S+) %\s+alignment\s+(\S+) arcsec", line)
    return tuple(float(v) for v in m.groups())  # bias (shown unit), scale %, alignment arcsec


@pytest.mark.parametrize(("kind", "extra"), [("gyro", ()), ("accel", ("--gravity-sigma", "20"))])
def test_plan_predicts_the_calibration_it_plans(kind, extra, capsys):
    """The plan's predicted 95 % errors against a Monte Carlo of `vgrav calibrate` itself
    (simulated sessions of the planned design, calibrated with the command's defaults).

    Before issue 16 the gyro plan estimated a3 while the calibration fixed it: 0.021 deg/h
    predicted for a calibration that gives 0.0054."""
    alpha = "39" if kind == "gyro" else "40"
    rc, text, _ = _run(capsys, "calibrate", "plan", "--kind", kind, "--n", "12", "--alpha",
                       alpha, *extra)
    assert rc == 0
    bias95, scale95, align95 = _plan_line(text, "full first-order covariance, 95 %")
    errors = source_errors(kind)
    if kind == "accel":
        errors = dataclasses.replace(errors, magnitude=20e-5 / 9.8152079)
    f = 1e-5 * 9.80665 if kind == "accel" else math.radians(1.0) / 3600.0
    bias, scale, align = [], [], []
    for seed in range(150):
        data, truth = simulate_fixture(None, kind=kind, n_turns=12, alpha_deg=float(alpha),
                                       errors=errors, seed=seed)
        est, _ = calibrate_session(data)          # what `vgrav calibrate FIXTURE` runs
        p = est.params
        bias.append((p.bias - truth.bias) / f)
        scale.append((p.scale / truth.scale - 1.0) * 100)
        align.append(np.degrees(np.arccos(np.clip(np.sum(p.axes * truth.axes, axis=1), -1,
                                                  1))) * 3600)
    for name, planned, mc in (("bias", bias95, bias), ("scale", scale95, scale),
                              ("alignment", align95, align)):
        got = float(np.quantile(np.abs(np.concatenate(mc)), 0.95))
        assert got == pytest.approx(planned, rel=0.12), (name, planned, got)
