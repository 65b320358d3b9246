"""Time plausibility across the tables: what ``t`` must be for the processing to use a survey.

Issue 13's cases: depth stamped decades before the IMU (``check`` 0, ``run`` a traceback), only
the last IMU row stamped +1e9 s (a traceback; in fact a hang laying 1e9 keyframe targets), a
single IMU row (``check`` 0, ``run`` a traceback), one depth sample for the whole survey
(``run`` wrote products). Each rule has its threshold in CheckOptions; the test shows the
message and that the documented option turns the rule off (or loosens it).
"""

from __future__ import annotations

import pytest
from input_cli import assert_input_error, check_and_run
from survey_edits import copy_small, map_column, read_rows, set_cell, set_toml, write_rows

from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey


def keep_rows(name, keep):
    """Keep the data rows ``keep(i, row)`` (0-based) of a table."""
    def edit(folder):
        rows = read_rows(folder / name)
        write_rows(folder / name, [rows[0]] + [r for i, r in enumerate(rows[1:]) if keep(i, r)])
    return edit


def shift_rows(name, after, offset):
    """Move every row with t > ``after`` by ``offset`` s."""
    def edit(folder):
        map_column(folder / name, "t", lambda v: v + offset if v > after else v)
    return edit


def append_row(name, cells):
    def edit(folder):
        rows = read_rows(folder / name)
        write_rows(folder / name, [*rows, cells])
    return edit


def tie(t_start, t_end):
    def edit(folder):
        set_toml(folder / "survey.toml", "gravity_tie", "t_start", repr(t_start))
        set_toml(folder / "survey.toml", "gravity_tie", "t_end", repr(t_end))
    return edit


def invalid_dvl(folder):
    rows = read_rows(folder / "dvl.csv")
    write_rows(folder / "dvl.csv", [rows[0]] + [[*r[:4], "0", *r[5:]] for r in rows[1:]])


def lines_shift(offset):
    def edit(folder):
        for c in ("t_start", "t_end"):
            map_column(folder / "lines.csv", c, lambda v: v + offset)
    return edit


#: (id, edit, message fragments, CheckOptions that accept it or None)
CASES = [
    ("depth decades before the IMU", lambda f: map_column(f / "depth.csv", "t",
                                                          lambda v: v - 1e9),
     ["depth.csv: no row within the IMU time span (0 .. 60 s): its t runs -1000000000 .. "
      "-999999940 s; a different time base?"], None),
    ("last IMU row +1e9 s", lambda f: set_cell(f / "imu.csv", 601, "t", "1000000060"),
     ["imu.csv row 601 (line 602): t = 1000000060 is 31.69 years after row 600 (t = 59.9), "
      "more than the rest of the table spans (0 .. 59.9 s): a wrong time stamp?"], None),
    ("first IMU row 1e5 s early", lambda f: set_cell(f / "imu.csv", 1, "t", "-1e5"),
     ["imu.csv row 1 (line 2): t = -100000 is 27.78 h before row 2 (t = 0.1)"], None),
    ("last three IMU rows 100 s late", shift_rows("imu.csv", 59.75, 100.0),
     ["imu.csv rows 599 (line 600) .. 601 (line 602): t = 159.8 .. 160 is 100.1 s after row "
      "598 (t = 59.7)"], CheckOptions(outlier_gap_factor=2.0)),
    ("a single IMU row", keep_rows("imu.csv", lambda i, r: i == 0),
     ["imu.csv: 1 row; the processing needs at least 10"], None),
    ("five IMU rows", keep_rows("imu.csv", lambda i, r: i < 5),
     ["imu.csv: 5 rows; the processing needs at least 10"], CheckOptions(min_imu_rows=5)),
    ("one depth sample", keep_rows("depth.csv", lambda i, r: i == 60),
     ["depth.csv: depth samples in 1 of the 6 10-s windows of the IMU time span (0 .. 60 s), "
      "17 %; the processing needs them in at least 50 %"],
     CheckOptions(min_depth_coverage=0.1)),
    ("depth only in the first 20 s", keep_rows("depth.csv", lambda i, r: float(r[0]) < 20),
     ["depth.csv: depth samples in 2 of the 6"], CheckOptions(coverage_window=30.0)),
    ("no bottom lock", invalid_dvl,
     ["dvl.csv: rows with bottom lock (valid = 1) in 0 of the 6 10-s windows"], None),
    ("IMU in two blocks 40 days apart", shift_rows("imu.csv", 30.0, 40 * 86400.0),
     ["imu.csv: t spans 0 .. 3456060 s (40 days), longer than a survey can be (30 days); the "
      "longest step is 40 days, after row 301 (line 302) (t = 30)"], None),
    ("GNSS on another time base", lambda f: map_column(f / "gnss.csv", "t", lambda v: v + 3e5),
     ["gnss.csv: no row within the IMU time span"], None),
    ("a depth row days after the IMU", append_row("depth.csv", ["200000", "0.3"]),
     ["depth.csv row 119 (line 120): t = 200000 lies 55.54 h after the IMU time span (0 .. 60 "
      "s), more than 24 h: a wrong time stamp?"], CheckOptions(max_time_outside_imu=3e5)),
    ("lines on another time base", lines_shift(1000.0),
     ["lines.csv: no line overlaps the IMU time span (0 .. 60 s): the lines run 1000 .. 1060 s"],
     None),
    ("a tie a month later", tie(2.6e6, 2.6e6 + 8.0),
     ["survey.toml: [[gravity_tie]][1].t_start = 2600000.0: the tie (2600000 .. 2600008 s) lies "
      "more than 24 h outside the IMU time span"], CheckOptions(max_time_outside_imu=1e7)),
]


@pytest.mark.parametrize("edit, fragments, accepting", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_time_problems_are_input_errors_for_check_and_run(tmp_path, edit, fragments,
                                                          accepting):
    folder = copy_small(tmp_path)
    edit(folder)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, *fragments)
    assert check.errors == run.errors  # run checks exactly what check checks
    assert not (tmp_path / "products").exists()
    # time problems are not unit doubts: --lenient does not accept them
    with pytest.raises(InputError):
        load_survey(folder, strict=False)
    if accepting is not None:
        survey = load_survey(folder, options=accepting)
        assert len(survey.imu) >= 5


@pytest.mark.parametrize("seconds, loads", [((0.0, 30.0, 60.0), True),
                                             ((0.0, 30.0), False)])
def test_depth_coverage_threshold_is_sharp(tmp_path, seconds, loads):
    """Depth at 0, 30 and 60 s lies in 3 of the 6 windows (50 %, accepted); at 0 and 30 s in 2
    (33 %, refused)."""
    folder = copy_small(tmp_path)
    keep_rows("depth.csv", lambda i, r: float(r[0]) in seconds)(folder)
    if loads:
        assert len(load_survey(folder).depth) == 3
    else:
        with pytest.raises(InputError, match="in 2 of the 6 10-s windows"):
            load_survey(folder)


def test_outlier_rule_spares_a_gap_with_data_on_both_sides(tmp_path):
    """A 20 s IMU gap with 300 rows after it is a gap (a finding), not an outlier."""
    folder = copy_small(tmp_path)
    keep_rows("imu.csv", lambda i, r: not 20.0 < float(r[0]) < 40.0)(folder)
    survey = load_survey(folder)
    gaps = [f for f in survey.findings if f.code == "gap" and f.file == "imu.csv"]
    assert [(g.t_start, g.t_end) for g in gaps] == [(20.0, 40.0)]
