"""Plausibility (units) checks, gaps, coverage and the check summary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from survey_edits import (
    SMALL_SURVEY,
    copy_small,
    map_column,
    read_rows,
    rename_column,
    set_toml,
    write_rows,
)

from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.summary import summarize


def _scale(name, columns, factor):
    def edit(folder):
        for c in columns:
            map_column(folder / name, c, lambda v: v * factor)
    return edit


def _shift(name, column, offset):
    return lambda folder: map_column(folder / name, column, lambda v: v + offset)


def _to_rates(factor):
    """Turn the increments table into a rates table, values multiplied by ``factor``."""
    def edit(folder):
        rows = read_rows(folder / "imu.csv")
        out = [["t", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"]]
        out += [[r[0], *(repr(float(v) * factor) for v in r[1:])] for r in rows[1:]]
        write_rows(folder / "imu.csv", out)
        set_toml(folder / "survey.toml", "imu", "kind", '"rates"')
    return edit


def _pressure(offset):
    def edit(folder):
        rename_column(folder / "depth.csv", "depth", "pressure")
        set_toml(folder / "survey.toml", "depth", "quantity", '"pressure"')
        map_column(folder / "depth.csv", "pressure", lambda v: v + offset)
    return edit


def _shift_times(offset):
    """Every time stamp of the survey moved by ``offset`` s: the tables, lines.csv and the tie."""
    def edit(folder):
        for name in ("imu.csv", "depth.csv", "dvl.csv", "gnss.csv"):
            map_column(folder / name, "t", lambda v: v + offset)
        for c in ("t_start", "t_end"):
            map_column(folder / "lines.csv", c, lambda v: v + offset)
        set_toml(folder / "survey.toml", "gravity_tie", "t_start", repr(0.0 + offset))
        set_toml(folder / "survey.toml", "gravity_tie", "t_end", repr(8.0 + offset))
    return edit


def _radians(folder):
    for c in ("lat", "lon"):
        map_column(folder / "gnss.csv", c, math.radians)


DVEL = ("dvel_x", "dvel_y", "dvel_z")
DTHETA = ("dtheta_x", "dtheta_y", "dtheta_z")

#: (id, edit, message fragments, CheckOptions that accept the folder: the unit check's threshold
#: and, where the wrong unit also takes rows beyond a physical limit, that limit)
CASES = [
    ("increments look like rates", _scale("imu.csv", DVEL, 10.0),
     ["imu.csv: median |dvel| = 9.819 m/s per row, expected about g*dt = 0.981 m/s",
      '(rates); [imu].kind = "rates"?'], CheckOptions(increment_ratio=20)),
    ("increments too small", _scale("imu.csv", DVEL, 1e-3),
     ["imu.csv: median |dvel| = 0.0009819 m/s per row", "wrong units?"],
     CheckOptions(increment_ratio=2000)),
    ("rates look like increments", _to_rates(1.0),
     ["imu.csv: median |accel| = 0.9819 m/s^2, expected about 9.80665 m/s^2",
      '[imu].kind = "increments"?'], CheckOptions(increment_ratio=20)),
    ("rates too large", _to_rates(100.0),
     ["imu.csv: median |accel| = 98.19 m/s^2", "wrong units (cm/s^2, mGal?)"],
     CheckOptions(increment_ratio=2000)),
    ("gyro in degrees", _scale("imu.csv", DTHETA, 3e4),
     ["imu.csv: median angular rate", "rad/s is implausible for an AUV", "degrees instead of "
      "radians?"], CheckOptions(max_median_turn_rate=100)),
    ("lat/lon in radians", _radians,
     ["gnss.csv: every lat is within +-pi/2 and every lon within +-pi (lat 1.04", "they look "
      "like radians; give decimal degrees"], CheckOptions(check_radians=False)),
    ("depth wrong sign", _scale("depth.csv", ["depth"], -1.0),
     ["depth.csv: ", "% of the depth values are below -1 m (min -15.", "depth is positive down"],
     CheckOptions(depth_negative_fraction=0.95, min_sea_pressure=-100)),
    ("depth in mm", _scale("depth.csv", ["depth"], 1000.0),
     ["depth.csv: |depth| up to 150", "m is beyond the deepest ocean (cm or mm?)"],
     CheckOptions(max_depth=1e6, surface_depth_max=1e3)),
    ("depth offset", _shift("depth.csv", "depth", 10.13),
     ["depth.csv: median depth at the GNSS fix times (vehicle at the surface) is 10.",
      "expected about 0 (an offset, or pressure given as depth?)"],
     CheckOptions(surface_depth_max=20)),
    ("absolute pressure", _pressure(10.13),
     ["depth.csv: median pressure at the GNSS fix times (vehicle at the surface) is 10.43 dbar",
      "looks like absolute pressure; give sea pressure"], CheckOptions(surface_depth_max=20)),
    ("pressure in Pa", _pressure(0.0) and (lambda f: (_pressure(0.0)(f), _scale(
        "depth.csv", ["pressure"], 1e4)(f))),
     ["depth.csv: |pressure| up to 15", "dbar is beyond the deepest ocean (Pa, hPa or mbar "
      "instead of dbar?)"], CheckOptions(max_depth=1e9, surface_depth_max=1e9)),
    ("dvl in cm/s", _scale("dvl.csv", ["vx", "vy", "vz"], 100.0),
     ["dvl.csv: median speed over ground 1", "m/s (valid rows) is implausible for an AUV",
      "cm/s or mm/s instead of m/s?"], CheckOptions(max_dvl_speed=1000, max_velocity=1e4)),
    ("gnss h in mm", _scale("gnss.csv", ["h"], 1000.0),
     ["gnss.csv: median |h| = 19", "wrong units, or depth given as h?"],
     CheckOptions(max_gnss_abs_h=1e5, max_gnss_height=1e6)),
    ("unix time", _shift_times(1.78e9),
     ["imu.csv: t starts at 1780000000 s after [survey].time_origin: looks like absolute time "
      "stamps"], CheckOptions(max_start_time=1e10)),
    ("ssh file in radians and metres", lambda f: [
        (f / "ssh.csv").write_text("lon,lat,ssh\n0.51,1.04,1840\n0.52,1.05,1860\n"),
        set_toml(f / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')],
     ["ssh.csv: every lat is within +-pi/2",
      "ssh.csv row 2 (line 3): |ssh| up to 1860 m is implausible"],
     CheckOptions(check_radians=False, max_abs_ssh=1e4)),
]


@pytest.mark.parametrize("edit, fragments, accepting", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_plausibility_strict_lenient_and_threshold(tmp_path, edit, fragments, accepting):
    folder = copy_small(tmp_path)
    edit(folder)
    with pytest.raises(InputError) as info:
        load_survey(folder)
    text = "\n".join(info.value.messages)
    for f in fragments:
        assert f in text, (f, info.value.messages)
    # lenient: the same problems become warnings and the survey loads
    survey = load_survey(folder, strict=False)
    warnings = "\n".join(str(w) for w in survey.warnings if w.code == "plausibility")
    for f in fragments:
        assert f in warnings
    # the documented threshold option turns the check off
    survey = load_survey(folder, options=accepting)
    assert not [w for w in survey.warnings if w.code == "plausibility"]


def test_valid_survey_has_no_plausibility_doubts():
    s = load_survey(SMALL_SURVEY)
    assert not [f for f in s.findings if f.level == "warning"]


def test_redundant_units_check_uses_calibration_axes(tmp_path):
    folder = copy_small(tmp_path)
    rows = read_rows(folder / "imu.csv")
    c = math.sqrt(1 / 3)
    axes = np.array([[c, c, c], [c, -c, c], [-c, c, c], [c, c, -c]])
    red = [["t", "gyro_1", "gyro_2", "gyro_3", "gyro_4",
            "accel_1", "accel_2", "accel_3", "accel_4"]]
    for r in rows[1:]:
        w, f = np.array(r[1:4], float), np.array(r[4:7], float) * 10.0  # rates, not increments
        red.append([r[0], *(repr(float(v)) for v in (*(axes @ w), *(axes @ f)))])
    write_rows(folder / "imu.csv", red)
    set_toml(folder / "survey.toml", "imu", "kind", '"redundant"')
    ax = repr(axes.tolist())
    (folder / "calibration.toml").write_text(f"[accel]\naxes = {ax}\n[gyro]\naxes = {ax}\n")
    with pytest.raises(InputError) as info:
        load_survey(folder)
    assert info.value.messages[0].startswith("imu.csv: median |dvel| = 9.819 m/s per row")


def test_gaps_listed_with_times_and_gap_factor(tmp_path):
    folder = copy_small(tmp_path)
    rows = read_rows(folder / "imu.csv")
    del rows[101:106]  # t = 10.0 .. 10.4 lost: a 0.6 s step from 9.9 to 10.5
    write_rows(folder / "imu.csv", rows)
    s = load_survey(folder)
    gaps = sorted((g.file, g.t_start, g.t_end) for g in s.findings if g.code == "gap")
    assert gaps == [("depth.csv", 40.0, 42.0), ("imu.csv", 9.9, 10.5)]
    msg = next(g.message for g in s.findings if g.file == "imu.csv")
    assert msg == "gap of 0.6 s from t = 9.900000 to 10.500000 s (nominal interval 0.1 s)"
    s = load_survey(folder, options=CheckOptions(gap_factor=5.0))
    assert [(g.file, g.t_start) for g in s.findings if g.code == "gap"] == [("imu.csv", 9.9)]


def test_coverage_warnings(tmp_path):
    folder = copy_small(tmp_path)
    with open(folder / "gnss.csv", "a") as f:
        f.write("70.0,59.95,29.5,19.0,1.5,1.5,3.0,,,\n")
    with open(folder / "lines.csv", "a") as f:
        f.write("Z9,61.0,70.0,surface\n")
    set_toml(folder / "survey.toml", "gravity_tie", "t_end", "65.0")
    s = load_survey(folder)
    text = [str(w) for w in s.warnings]
    assert "gnss.csv: 0 rows before and 1 rows after the IMU time span (0 .. 60 s)" in text
    assert "lines.csv: 1 lines lie outside the IMU time span (0 .. 60 s): Z9" in text
    assert ("survey.toml: [[gravity_tie]][1] (0 .. 65 s) is not within the IMU time span "
            "(0 .. 60 s)") in text


def test_summary_of_small_survey():
    s = summarize(load_survey(SMALL_SURVEY))
    assert s["name"] == "small-gulf-of-finland"
    assert s["time_origin"] == "2026-06-01T06:00:00Z"
    assert s["duration_s"] == 60.0 and s["utc_end"] == "2026-06-01T06:01:00.000Z"
    assert s["ellipsoid"] == "PZ-90.11"
    assert s["imu"]["rows"] == 601 and s["imu"]["rate_hz"] == pytest.approx(10.0)
    assert s["imu"]["gaps"] == []
    assert s["depth"]["rate_hz"] == 2.0
    assert s["depth"]["gaps"] == [{"t_start": 40.0, "t_end": 42.0, "duration_s": 2.0,
                                   "utc": "2026-06-01T06:00:40.000Z"}]
    assert s["dvl"]["valid_fraction"] == pytest.approx(55 / 60)
    assert s["gnss"]["fixes"] == 18
    assert [(sp["t_start"], sp["t_end"], sp["fixes"]) for sp in s["gnss"]["spans"]] == [
        (0.0, 9.0, 10), (53.0, 60.0, 8)]
    assert s["gravity_ties"][0]["gravity_mgal"] == 981921.37
    assert s["lines"] == {"file": "lines.csv", "count": 5,
                          "by_kind": {"surface": 2, "tack": 1, "transit": 2}}
    assert s["calibration"] == {"accel_sensors": 3, "gyro_sensors": 3}
    assert s["findings"] == []
