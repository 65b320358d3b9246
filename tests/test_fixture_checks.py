"""Fixture plausibility checks: no traceback and no silent acceptance on the inputs of issue 16.

Each wrong input is a simulated session with one mistake made the way a user makes it (the
header edited, the readings converted or reordered); ``vgrav calibrate`` must exit with status 2
and a message naming the file, the key or column and the likely mistake, or, where the input can
be right, print a warning that says what it does. Clean sessions of every kind must pass without
any (tested over many seeds).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re

import numpy as np
import pytest

from vgrav.pipeline import cli
from vgrav.pipeline.calibration.session import calibrate_session
from vgrav.surveys import fixture as fx
from vgrav.surveys import fixture_simulate as fsim
from vgrav.surveys.errors import InputError
from vgrav.surveys.fixture_checks import FixtureChecks
from vgrav.surveys.fixture_model import source_errors


def _calibrate(capsys, folder, *extra, out=None):
    out = out or folder.parent / f"{folder.name}.toml"
    rc = cli.main(["calibrate", str(folder), "--out", str(out), *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _sim(tmp_path, name, **kw):
    folder = tmp_path / name
    fsim.simulate_fixture(folder, **kw)
    return folder


def _header(folder, pattern, new):
    path = folder / fx.FIXTURE_FILE
    text = path.read_text()
    assert re.search(pattern, text), pattern
    path.write_text(re.sub(pattern, new, text, count=1))


def _rows(folder, fn):
    path = folder / fx.READINGS_FILE
    rows = list(csv.reader(path.open()))
    rows = [rows[0], *fn(rows[1:])]
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def _scale_columns(factor):
    def fn(rows):
        return [r[:3] + [repr(float(v) * factor) for v in r[3:]] for r in rows]
    return fn


def _assert_exit_2(capsys, folder, *needles, extra=()):
    rc, _, err = _calibrate(capsys, folder, *extra)
    assert rc == 2, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (folder.parent / f"{folder.name}.toml").exists()
    return err


# --------------------------------------------------------------------------------------------
# The header
# --------------------------------------------------------------------------------------------
def test_alpha_in_radians_is_an_error_naming_the_key(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=1)
    _header(folder, r"alpha_deg = .*", "alpha_deg = 0.698")
    _assert_exit_2(capsys, folder, "[fixture].alpha_deg = 0.698", "radians", "39.99 deg")
    # the gyro fixture, and turn angles in radians, too
    folder = _sim(tmp_path, "gyr", kind="gyro", seed=1)
    _header(folder, r"alpha_deg = .*", "alpha_deg = 0.68")
    _assert_exit_2(capsys, folder, "[fixture].alpha_deg = 0.68")
    folder = _sim(tmp_path, "rad", seed=1, n_turns=6)
    angles = [round(math.radians(a), 6) for a in range(0, 360, 60)]
    _header(folder, r"n_turns = 6", f"turn_angles_deg = {angles}")
    _assert_exit_2(capsys, folder, "turn_angles_deg", "radians")


def test_wrong_alpha_is_caught_by_the_scale_factors_and_the_right_one_named(tmp_path, capsys):
    # readings taken at 30 deg, the header says 40: the fit is perfect, the scale factors are not
    folder = _sim(tmp_path, "acc", seed=2, alpha_deg=30.0)
    _header(folder, r"alpha_deg = .*", "alpha_deg = 40.0")
    _assert_exit_2(capsys, folder, "scale factor(s)", "alpha_deg",
                   "the readings fit alpha_deg = 30.0")


@pytest.mark.parametrize(("gravity", "level"), [(9.81525 + 25e-5, "warning"),
                                                (9.81525 + 1500e-5, "error")])
def test_site_gravity_far_from_normal_gravity(tmp_path, capsys, gravity, level):
    folder = _sim(tmp_path, "acc", seed=3, site_gravity=gravity)
    if level == "error":
        _assert_exit_2(capsys, folder, "[site].gravity", "differs from normal gravity",
                       "1000 mGal")
        return
    rc, _, err = _calibrate(capsys, folder)
    assert rc == 0
    assert "warning:" in err and "differs from normal gravity" in err
    assert "+25" in err and "ppm" in err                 # what it does to the scale factors


def test_site_gravity_not_given_warns_and_the_sigma_counts_it(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=4)
    path = folder / fx.FIXTURE_FILE
    path.write_text(re.sub(r"gravity_mgal = .*\n", "", path.read_text()))
    rc, out, err = _calibrate(capsys, folder)
    assert rc == 0
    assert "[site].gravity not given" in err and "1 mGal = 1.019 ppm" in err
    assert "sigma 30 mGal (default)" in out
    data = fx.read_fixture(folder)
    assert data.errors.magnitude == pytest.approx(30e-5 / data.design.magnitude)
    assert data.site["gravity_sigma_from"] == "default"
    # the option sets the default
    rc, out, _ = _calibrate(capsys, folder, "--normal-gravity-sigma", "10")
    assert rc == 0 and "sigma 10 mGal (default)" in out


def test_a_gravity_error_is_in_the_scale_sigma(tmp_path):
    """30 mGal of anomaly not in [site].gravity: 30 ppm of scale error, and the sigma says so
    (z about 1 over seeds, where it was 7-17 before)."""
    g = 9.8152079
    errors = dataclasses.replace(source_errors("accel"), magnitude=30e-5 / g)
    z, z_without = [], []
    for seed in range(40):
        data, truth = fsim.simulate_fixture(None, seed=seed, errors=errors)
        est, _ = calibrate_session(data)
        err = est.params.scale - truth.scale
        z.append(err / np.sqrt(est.covariance[:, 0, 0]))
        est0, _ = calibrate_session(dataclasses.replace(data, errors=source_errors("accel")))
        z_without.append(err / np.sqrt(est0.covariance[:, 0, 0]))
    assert 0.6 < np.mean(np.concatenate(z) ** 2) < 1.6
    # the same errors against the sigma without the gravity term: far off (the test can fail)
    assert np.mean(np.concatenate(z_without) ** 2) > 25


# --------------------------------------------------------------------------------------------
# The readings
# --------------------------------------------------------------------------------------------
def test_readings_in_g_where_m_s2_are_declared(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=5)
    _rows(folder, _scale_columns(1 / 9.80665))
    _assert_exit_2(capsys, folder, "readings.csv", "accel_1", "output_unit = 'm/s^2'",
                   "the values fit 'g'")
    # declared correctly they calibrate (K in m/s^2 per g... output per input unit: 1/g)
    _header(folder, r'output_unit = "m/s\^2"', 'output_unit = "g"')
    rc, _, err = _calibrate(capsys, folder)
    assert rc == 0, err


def test_gyro_readings_in_deg_per_hour_where_rad_s_are_declared(tmp_path, capsys):
    folder = _sim(tmp_path, "gyr", kind="gyro", seed=6)
    _rows(folder, _scale_columns(180 / math.pi * 3600))
    _assert_exit_2(capsys, folder, "gyro_1", "'deg/h'")


def test_unknown_output_unit_warns_that_nothing_is_checked(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=7, output_scale=2.0, output_unit="counts/s")
    rc, _, err = _calibrate(capsys, folder)
    assert rc == 0
    assert "'counts/s' is not a unit vgrav knows" in err


def test_dead_sensor_is_named_not_a_linalg_traceback(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=8)
    _rows(folder, lambda rows: [[*r[:5], "0.0", *r[6:]] for r in rows])
    _assert_exit_2(capsys, folder, "column accel_3: dead sensor", "constant output 0.0")
    # also without a known unit, and through the library call
    folder = _sim(tmp_path, "cnt", seed=8, output_unit="counts/s")
    _rows(folder, lambda rows: [[*r[:4], "7.0", *r[5:]] for r in rows])
    with pytest.raises(InputError, match="accel_2: dead sensor"):
        fx.read_fixture(folder)


def test_saturated_sensor(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=9)
    _rows(folder, lambda rows: [[*r[:8], repr(min(float(r[8]), 4.0))] for r in rows])
    _assert_exit_2(capsys, folder, "column accel_6", "saturated")


def test_sensor_columns_of_the_other_block(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=10)
    for name in (fx.READINGS_FILE, fx.FIXTURE_FILE):
        path = folder / name
        path.write_text(path.read_text().replace("accel_6", "gyro_1"))
    _assert_exit_2(capsys, folder, "column 'gyro_1' in an accel fixture")


def test_three_and_six_sensor_blocks_are_not_merged(tmp_path, capsys):
    out = tmp_path / "calibration.toml"
    truth = fsim.default_truth("gyro", np.random.default_rng(1), n_sensors=3)
    gyro = _sim(tmp_path, "gyr3", kind="gyro", truth=truth, seed=1)
    assert _calibrate(capsys, gyro, out=out)[0] == 0
    acc = _sim(tmp_path, "acc6", seed=1)
    rc, _, err = _calibrate(capsys, acc, out=out)
    assert rc == 2 and "[gyro] block has 3 sensors and this [accel] block 6" in err
    assert len(fx.read_fixture(gyro).sensors) == 3


# --------------------------------------------------------------------------------------------
# Turn angles that disagree with the readings
# --------------------------------------------------------------------------------------------
def _swap_tests(rows):
    rows[2][3:], rows[3][3:] = rows[3][3:], rows[2][3:]        # tests 3 and 4, orientation 0
    return rows


def _shift_orientation_180(rows):
    n = len(rows) // 2
    vals = [r[3:] for r in rows[n:]]
    for j in range(n):
        rows[n + j][3:] = vals[(j + 1) % n]
    return rows


def _swap_orientations(rows):
    n = len(rows) // 2
    rows[4][3:], rows[n + 4][3:] = rows[n + 4][3:], rows[4][3:]
    return rows


@pytest.mark.parametrize("kind", ["accel", "gyro"])
@pytest.mark.parametrize(("mangle", "needles"), [
    (_swap_tests, ("test 3 (beta_deg 60)", "test 4 (beta_deg 90)")),
    (_shift_orientation_180, ("turned about the spindle by +30 deg",)),
    (_swap_orientations, ("test 5 (beta_deg 120)",)),
])
def test_mislabelled_turn_angles(tmp_path, capsys, kind, mangle, needles):
    folder = _sim(tmp_path, kind, kind=kind, seed=11)
    _rows(folder, mangle)
    _assert_exit_2(capsys, folder, *needles)


def test_one_bad_test_without_an_errors_table(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=12, write_errors=False)

    def nudge(rows):        # test 6 read 0.2 deg late
        rows[5][3:] = [repr(float(v) + 0.2 * math.pi / 180 * 9.8 * 0.5) for v in rows[5][3:]]
        return rows
    _rows(folder, nudge)
    _assert_exit_2(capsys, folder, "test 6 (beta_deg 150)", "robust scale")


def test_mirrored_turn_direction_is_caught_against_the_existing_calibration(tmp_path, capsys):
    """Turning the other way mirrors every axis and fits perfectly: only a comparison with an
    earlier calibration of the block can show it (a warning)."""
    out = tmp_path / "calibration.toml"
    truth = fsim.default_truth("accel", np.random.default_rng(2))
    good = _sim(tmp_path, "good", seed=13, truth=truth)
    assert _calibrate(capsys, good, out=out)[0] == 0
    bad = _sim(tmp_path, "bad", seed=14, truth=truth)

    def reverse(rows):
        n = len(rows) // 2
        for o in (0, n):
            vals = [r[3:] for r in rows[o:o + n]]
            for j in range(n):
                rows[o + j][3:] = vals[(-j) % n]
        return rows
    _rows(bad, reverse)
    rc, _, err = _calibrate(capsys, bad, out=out)
    assert rc == 0
    assert "the axis moved" in err and "mirrored" in err


# --------------------------------------------------------------------------------------------
# The non-linearity fixed at 0
# --------------------------------------------------------------------------------------------
def test_fixed_nonlinearity_on_a_nonlinear_sensor_is_an_error(tmp_path, capsys):
    truth = fsim.default_truth("accel", np.random.default_rng(5))
    truth = dataclasses.replace(truth, nonlinearity=np.full(6, 1e-5))
    folder = _sim(tmp_path, "acc", seed=5, truth=truth)
    err = _assert_exit_2(capsys, folder, "non-linearity is fixed at 0", "--nonlinearity estimate",
                         extra=("--nonlinearity", "fix"))
    assert "shifts its bias by" in err
    # estimated (the default for accelerometers) it calibrates, with no warning about it
    rc, _, err = _calibrate(capsys, folder)
    assert rc == 0 and "non-linearity" not in err


def test_fixed_nonlinearity_warns_what_an_unseen_a3_would_do(tmp_path, capsys):
    folder = _sim(tmp_path, "acc", seed=15)
    rc, _, err = _calibrate(capsys, folder, "--nonlinearity", "fix")
    assert rc == 0
    assert "a3 fixed at 0: the bias sigmas assume a3 = 0 exactly" in err and "ug/g^2" in err


# --------------------------------------------------------------------------------------------
# Clean sessions pass, and the folder boundary
# --------------------------------------------------------------------------------------------
def test_clean_sessions_give_no_error_and_no_warning():
    checks = FixtureChecks()
    n_warn = 0
    for kind in ("accel", "gyro"):
        for n_turns, weighting in ((12, "ls"), (24, "wls"), (8, "ls")):
            for seed in range(12):
                data, _ = fsim.simulate_fixture(None, kind=kind, n_turns=n_turns, seed=seed)
                data = dataclasses.replace(data, path=fx.Path(f"sim-{kind}-{seed}"))
                _, warnings = calibrate_session(data, weighting=weighting, checks=checks)
                n_warn += len(warnings)
    assert n_warn == 0


def test_fixture_files_must_be_regular_files_inside_the_folder(tmp_path):
    folder = _sim(tmp_path, "acc", seed=16)
    outside = tmp_path / "elsewhere.csv"
    (folder / fx.READINGS_FILE).rename(outside)
    os.symlink(outside, folder / fx.READINGS_FILE)
    with pytest.raises(InputError, match="a link pointing outside the fixture folder"):
        fx.read_fixture(folder)
    (folder / fx.READINGS_FILE).unlink()
    os.mkfifo(folder / fx.READINGS_FILE)
    with pytest.raises(InputError, match="not a regular file"):
        fx.read_fixture(folder)
    (folder / fx.READINGS_FILE).unlink()
    outside.rename(folder / fx.READINGS_FILE)
    with pytest.raises(InputError, match="more than the 100 bytes"):
        fx.read_fixture(folder, checks=FixtureChecks(max_readings_bytes=100))
    # a link inside the folder is fine
    (folder / fx.READINGS_FILE).rename(folder / "data.csv")
    os.symlink("data.csv", folder / fx.READINGS_FILE)
    assert fx.read_fixture(folder).design.n_turns == 12
