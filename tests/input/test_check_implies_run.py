"""``vgrav check`` accepts a folder exactly when ``vgrav run`` processes it.

A corpus of corruptions of the small survey, from every input class of the issue-13 campaign
(folder, survey.toml, table cells, time stamps, coverage), many of them just inside or just
outside a threshold. For each: ``check``, then ``run``. When ``check`` says 0, ``run`` must
write products (exit 0); when ``check`` says 2, ``run`` must say 2 with the same lines. Never a
traceback, and the folder is byte-identical afterwards. The verdicts are pinned too, so that a
case cannot drift from one side of its threshold to the other unnoticed.
"""

from __future__ import annotations

import os

import pytest
from input_cli import assert_input_error, check_and_run
from survey_edits import copy_small, map_column, read_rows, set_cell, set_toml, write_rows

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


def rows_where(name, keep):
    def edit(folder):
        rows = read_rows(folder / name)
        write_rows(folder / name, [rows[0]] + [r for r in rows[1:] if keep(r)])
    return edit


def cell(name, row, column, value):
    return lambda folder: set_cell(folder / name, row, column, value)


def toml(section, key, value):
    return lambda folder: set_toml(folder / "survey.toml", section, key, value)


def shift(name, column, offset, after=-float("inf")):
    return lambda folder: map_column(folder / name, column,
                                     lambda v: v + offset if v > after else v)


def both(*edits):
    return lambda folder: [e(folder) for e in edits]


def bottom_lock_only(t_lo, t_hi):
    def edit(folder):
        rows = read_rows(folder / "dvl.csv")
        for r in rows[1:]:
            if not t_lo <= float(r[0]) < t_hi:
                r[4] = "0"
        write_rows(folder / "dvl.csv", rows)
    return edit


def unlink(name):
    return lambda folder: (folder / name).unlink()


#: id -> (edit, exit status of check and run)
CASES = {
    # accepted: near a threshold, or something the format allows
    "depth every 20 s": (rows_where("depth.csv", lambda r: float(r[0]) % 20 == 0), 0),
    "DVL only in the first 30 s": (rows_where("dvl.csv", lambda r: float(r[0]) < 30), 0),
    "bottom lock in 2 of 6 windows": (bottom_lock_only(20.0, 40.0), 0),
    "GNSS header only": (rows_where("gnss.csv", lambda r: False), 0),
    "a single GNSS fix": (rows_where("gnss.csv", lambda r: float(r[0]) == 0.0), 0),
    "no lines.csv": (unlink("lines.csv"), 0),
    "no calibration.toml": (unlink("calibration.toml"), 0),
    "lines 30 s late": (both(shift("lines.csv", "t_start", 30.0),
                             shift("lines.csv", "t_end", 30.0)), 0),
    "tie after the IMU": (both(toml("gravity_tie", "t_start", "100.0"),
                               toml("gravity_tie", "t_end", "108.0")), 0),
    "first IMU row 10 s early": (cell("imu.csv", 1, "t", "-10"), 0),
    "last IMU row 30 s late": (cell("imu.csv", 601, "t", "90"), 0),
    "IMU of 10 rows": (rows_where("imu.csv", lambda r: float(r[0]) < 0.95), 0),
    "IMU gap of 10 s within the tack": (
        rows_where("imu.csv", lambda r: not 30.0 < float(r[0]) < 40.0), 0),
    "dvel spike 5 m/s": (cell("imu.csv", 300, "dvel_y", "5"), 0),
    "dtheta spike 0.2 rad": (cell("imu.csv", 300, "dtheta_z", "0.2"), 0),
    "DVL spike 30 m/s": (cell("dvl.csv", 30, "vx", "30"), 0),
    "depth spike 5000 m": (cell("depth.csv", 60, "depth", "5000"), 0),
    "GNSS h outlier 5 km": (cell("gnss.csv", 5, "h", "5000"), 0),
    "sigma_east 1 km": (cell("gnss.csv", 5, "sigma_east", "1000"), 0),
    "gyro_arw at its upper end": (toml("imu", "gyro_arw", "10.0"), 0),
    "accel_scale_sigma 1e4 ppm": (toml("imu", "accel_scale_sigma", "1e4"), 0),
    "grid spacing 50 m": (toml("products", "grid_spacing", "50.0"), 0),
    "depth as Parquet": (lambda f: __import__("survey_edits").csv_to_parquet(f / "depth.csv"),
                         0),
    # refused: the cases and their neighbours
    "depth one level up": (toml("depth", "file", '"../depth.csv"'), 2),
    "depth linked to /etc/passwd": (both(unlink("depth.csv"),
                                         lambda f: os.symlink("/etc/passwd", f / "depth.csv")),
                                    2),
    "calibration.toml a FIFO": (both(unlink("calibration.toml"),
                                     lambda f: os.mkfifo(f / "calibration.toml")), 2),
    "depth decades early": (shift("depth.csv", "t", -1e9), 2),
    "last IMU row +1e9 s": (cell("imu.csv", 601, "t", "1000000060"), 2),
    "a single IMU row": (rows_where("imu.csv", lambda r: float(r[0]) == 0.0), 2),
    "dvel 1e300": (cell("imu.csv", 300, "dvel_y", "1e300"), 2),
    "dvel spike 15 m/s": (cell("imu.csv", 300, "dvel_y", "15"), 2),
    "dtheta spike 0.5 rad": (cell("imu.csv", 300, "dtheta_z", "0.5"), 2),
    "DVL 1e6 m/s": (cell("dvl.csv", 30, "vx", "1e6"), 2),
    "one depth sample": (rows_where("depth.csv", lambda r: float(r[0]) == 30.0), 2),
    "no bottom lock": (bottom_lock_only(0.0, 0.0), 2),
    "bottom lock in 1 of 6 windows": (bottom_lock_only(20.0, 30.0), 2),
    "accel_scale_sigma 1e300": (toml("imu", "accel_scale_sigma", "1e300"), 2),
    "grid spacing 1 mm": (toml("products", "grid_spacing", "0.001"), 2),
    "IMU of 9 rows": (rows_where("imu.csv", lambda r: float(r[0]) < 0.85), 2),
    "tie a year later": (both(toml("gravity_tie", "t_start", "3.2e7"),
                              toml("gravity_tie", "t_end", "3.20001e7")), 2),
}


@pytest.mark.parametrize("case", list(CASES))
def test_check_accepts_exactly_what_run_processes(tmp_path, case):
    edit, expected = CASES[case]
    folder = copy_small(tmp_path)
    edit(folder)
    out = tmp_path / "products"
    check, run = check_and_run(folder, out)
    assert check.code == expected, (check.code, check.err)
    if expected == 0:
        assert run.code == 0, run.err
        assert (out / "map.tif").exists() and (out / "summary.json").exists()
    else:
        assert_input_error(check)
        assert_input_error(run)
        assert run.errors == check.errors
        assert not out.exists()


def test_dvl_rows_inside_an_imu_gap_are_not_used(tmp_path):
    """A DVL ping inside an IMU gap has no body rate for its lever-arm term: it was a NaN row
    that made the whole solve 'indeterminate' (13 variables without information)."""
    import numpy as np

    from vgrav.pipeline.config import RunConfig
    from vgrav.pipeline.preprocess.prepare import prepare
    from vgrav.surveys.reader import load_survey

    folder = copy_small(tmp_path)
    rows_where("imu.csv", lambda r: not 25.0 < float(r[0]) < 30.0)(folder)
    prep = prepare(load_survey(folder), RunConfig().preprocess)
    assert np.isfinite(prep.dvl.data["rate_eb_b"]).all()
    assert not ((prep.dvl.t > 25.0) & (prep.dvl.t < 30.0)).any()
    assert any("inside IMU gaps not used" in line for line in prep.log)


def test_an_imu_gap_across_a_line_boundary_is_processed(tmp_path):
    """A 5 s IMU gap from 25 to 30 s, where the transit D1 ends and the tack L1 begins: check
    accepts it (gaps are part of the format) and run processes it, as it does the same gap
    within the tack. It failed twice: a NaN DVL row inside the gap made the system
    'indeterminate' (before issue 13 a GTSAM traceback), then the solve, with the attitude
    across the turn held only by the loose gap links, needed about 30 iterations (the limit was
    20)."""
    folder = copy_small(tmp_path)
    rows_where("imu.csv", lambda r: not 25.0 < float(r[0]) < 30.0)(folder)
    check, run = check_and_run(folder, tmp_path / "products")
    assert check.code == 0, check.err
    assert "Traceback" not in run.err
    assert run.code == 0, run.err
