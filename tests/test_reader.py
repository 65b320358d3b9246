"""The survey folder reader: typed objects, CSV/Parquet, structural errors, folder untouched."""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import numpy as np
import pytest
from survey_edits import (
    SMALL_SURVEY,
    copy_small,
    csv_to_parquet,
    drop_column,
    folder_hash,
    read_rows,
    rename_column,
    set_cell,
    set_toml,
    write_rows,
)

from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.tables import (
    DepthTable,
    DvlTable,
    GnssTable,
    ImuIncrements,
    ImuRates,
    ImuRedundant,
    LinesTable,
    SeaSurfaceTable,
)


def errors_of(path, **kw) -> list[str]:
    with pytest.raises(InputError) as info:
        load_survey(path, **kw)
    return info.value.messages


def one_error(path, *fragments: str) -> str:
    """The folder fails; exactly one message contains every fragment."""
    msgs = errors_of(path)
    hits = [m for m in msgs if all(f in m for f in fragments)]
    assert hits, f"no message with {fragments} in {msgs}"
    return hits[0]


# --------------------------------------------------------------------------------------------
# the valid small survey


def test_small_survey_loads_into_typed_objects():
    s = load_survey(SMALL_SURVEY)
    cfg = s.config
    assert cfg.survey.name == "small-gulf-of-finland"
    assert cfg.survey.time_origin == dt.datetime(2026, 6, 1, 6, tzinfo=dt.UTC)
    assert cfg.survey.ellipsoid == "PZ-90.11"
    assert cfg.survey.sea_surface_height == 18.5
    assert cfg.imu.kind == "increments" and cfg.imu.gyro_arw == 0.002
    assert cfg.dvl.rotation == (0.0, 0.0, 45.0)
    assert cfg.gnss.lever_arm == (-0.5, 0.0, -0.6)
    assert len(cfg.gravity_ties) == 1 and cfg.gravity_ties[0].gravity == 981921.37
    assert cfg.products.crs == "auto"

    assert isinstance(s.imu, ImuIncrements)
    assert s.imu.t.dtype == np.float64 and s.imu.t.shape == (601,)
    assert s.imu.dtheta_b.shape == (601, 3) and s.imu.dvel_b.shape == (601, 3)
    # the file's own numbers, row 2 (data row index 1)
    row = read_rows(SMALL_SURVEY / "imu.csv")[2]
    np.testing.assert_array_equal(s.imu.dvel_b[1], [float(v) for v in row[4:7]])
    assert isinstance(s.depth, DepthTable) and s.depth.quantity == "depth"
    assert s.depth.pressure is None and s.depth.sigma is None and len(s.depth) == 118
    assert isinstance(s.dvl, DvlTable)
    assert s.dvl.valid.dtype == bool and (~s.dvl.valid).sum() == 5
    assert np.isnan(s.dvl.vel_d[~s.dvl.valid]).all()
    assert np.isfinite(s.dvl.vel_d[s.dvl.valid]).all()
    assert isinstance(s.gnss, GnssTable) and len(s.gnss) == 18
    assert s.gnss.sigma_enu.shape == (18, 3) and s.gnss.vel_en.shape == (18, 2)
    assert np.isnan(s.gnss.vel_en[2]).all()  # velocity left empty in that row
    assert isinstance(s.lines, LinesTable)
    assert list(s.lines.line_id) == ["S1", "D1", "L1", "A1", "S2"]
    assert list(s.lines.kind) == ["surface", "transit", "tack", "transit", "surface"]
    assert s.calibration is not None and s.calibration.accel.axes.shape == (3, 3)
    gaps = [f for f in s.findings if f.code == "gap"]
    assert [(g.file, g.t_start, g.t_end) for g in gaps] == [("depth.csv", 40.0, 42.0)]
    assert s.warnings == ()


def test_arrays_are_read_only():
    s = load_survey(SMALL_SURVEY)
    with pytest.raises(ValueError):
        s.imu.t[0] = 1.0
    with pytest.raises(ValueError):
        s.dvl.vel_d[0, 0] = 1.0
    with pytest.raises(AttributeError):
        s.imu.t = s.imu.t  # frozen dataclass


def test_survey_toml_path_is_accepted():
    assert load_survey(SMALL_SURVEY / "survey.toml").path == SMALL_SURVEY


def test_parquet_tables_equal_csv(tmp_path):
    folder = copy_small(tmp_path)
    for name in ("imu", "depth", "dvl", "gnss", "lines"):
        csv_to_parquet(folder / f"{name}.csv")
    a, b = load_survey(SMALL_SURVEY), load_survey(folder)
    np.testing.assert_array_equal(a.imu.dvel_b, b.imu.dvel_b)
    np.testing.assert_array_equal(a.imu.t, b.imu.t)
    np.testing.assert_array_equal(a.dvl.vel_d, b.dvl.vel_d)
    np.testing.assert_array_equal(a.dvl.valid, b.dvl.valid)
    np.testing.assert_array_equal(a.gnss.vel_en, b.gnss.vel_en)
    assert list(a.lines.line_id) == list(b.lines.line_id)
    assert b.imu.file == "imu.parquet"


def test_toml_may_name_parquet_while_file_is_csv(tmp_path):
    folder = copy_small(tmp_path)
    set_toml(folder / "survey.toml", "imu", "file", '"imu.parquet"')
    assert load_survey(folder).imu.file == "imu.csv"


def test_rates_and_redundant_kinds(tmp_path):
    folder = copy_small(tmp_path)
    imu = folder / "imu.csv"
    rows = read_rows(imu)
    rates = [["t", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"]]
    rates += [[r[0], *(repr(float(v) / 0.1) for v in r[1:])] for r in rows[1:]]
    write_rows(imu, rates)
    set_toml(folder / "survey.toml", "imu", "kind", '"rates"')
    s = load_survey(folder)
    assert isinstance(s.imu, ImuRates)
    assert abs(np.median(np.linalg.norm(s.imu.accel_b[1:], axis=1)) - 9.8195) < 1e-3

    # six sensors along axes +-x, +-y, +-z with a matching calibration
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    red = [["t", *(f"gyro_{k}" for k in range(1, 7)), *(f"accel_{k}" for k in range(1, 7))]]
    for r in rows[1:]:
        w, f = np.array(r[1:4], float), np.array(r[4:7], float)
        red.append([r[0], *(repr(float(v)) for v in (*(axes @ w), *(axes @ f)))])
    write_rows(imu, red)
    set_toml(folder / "survey.toml", "imu", "kind", '"redundant"')
    ax = "[" + ", ".join(f"[{a[0]}, {a[1]}, {a[2]}]" for a in axes) + "]"
    (folder / "calibration.toml").write_text(f"[accel]\naxes = {ax}\n[gyro]\naxes = {ax}\n")
    s = load_survey(folder)
    assert isinstance(s.imu, ImuRedundant)
    assert s.imu.gyro.shape == (601, 6) and s.imu.accel.shape == (601, 6)
    np.testing.assert_array_equal(s.calibration.gyro.scale, np.ones(6))


def test_pressure_quantity(tmp_path):
    folder = copy_small(tmp_path)
    rename_column(folder / "depth.csv", "depth", "pressure")
    set_toml(folder / "survey.toml", "depth", "quantity", '"pressure"')
    s = load_survey(folder)
    assert s.depth.depth is None and s.depth.pressure is not None
    assert s.depth.values is s.depth.pressure


def test_empty_first_imu_row_and_optional_lines_calibration(tmp_path):
    folder = copy_small(tmp_path)
    rows = read_rows(folder / "imu.csv")
    rows[1] = [rows[1][0]] + [""] * 6  # row 1 only marks the start time
    write_rows(folder / "imu.csv", rows)
    (folder / "lines.csv").unlink()
    (folder / "calibration.toml").unlink()
    s = load_survey(folder)
    assert s.lines is None and s.calibration is None
    np.testing.assert_array_equal(s.imu.dtheta_b[0], 0.0)


def test_header_only_gnss_and_lines_are_fine(tmp_path):
    folder = copy_small(tmp_path)
    for name in ("gnss.csv", "lines.csv"):
        _header_only(name)(folder)
    s = load_survey(folder)
    assert len(s.gnss) == 0 and len(s.lines) == 0


def test_sea_surface_height_file(tmp_path):
    folder = copy_small(tmp_path)
    (folder / "ssh.csv").write_text("lon,lat,ssh\n29.4,59.9,18.4\n29.6,60.0,18.6\n")
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')
    s = load_survey(folder)
    ssh = s.config.survey.sea_surface_height
    assert isinstance(ssh, SeaSurfaceTable)
    np.testing.assert_array_equal(ssh.ssh, [18.4, 18.6])


def test_blank_lines_csv_whitespace_bom_crlf(tmp_path):
    folder = copy_small(tmp_path)
    text = (folder / "depth.csv").read_text().replace("\n", "\r\n")
    text = text.replace("0.50,", "\r\n 0.50 , ", 1)
    (folder / "depth.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    rows = read_rows(folder / "gnss.csv")
    rows[0] = [" " + c for c in rows[0]]  # "t, lat, lon" style header
    write_rows(folder / "gnss.csv", rows)
    s = load_survey(folder)
    assert s.depth.t[1] == 0.5 and len(s.depth) == 118


def test_row_and_line_numbers_with_blank_lines(tmp_path):
    folder = copy_small(tmp_path)
    text = (folder / "depth.csv").read_text().splitlines()
    text.insert(3, "")  # a blank physical line 4: data row 3 moves to line 5
    text[5] = text[5].split(",")[0] + ","  # data row 4 (line 6) loses its depth
    (folder / "depth.csv").write_text("\n".join(text) + "\n")
    one_error(folder, "depth.csv row 4 (line 6)", "depth is empty or NaN")


# --------------------------------------------------------------------------------------------
# the input folder is never modified


def test_folder_unchanged_after_success(tmp_path):
    folder = copy_small(tmp_path)
    for name in ("imu", "dvl"):
        csv_to_parquet(folder / f"{name}.csv")
    before = folder_hash(folder)
    mtime = os.stat(folder).st_mtime_ns
    load_survey(folder)
    assert folder_hash(folder) == before
    assert os.stat(folder).st_mtime_ns == mtime  # no file created and removed either


def test_folder_unchanged_after_error(tmp_path):
    folder = copy_small(tmp_path)
    set_cell(folder / "imu.csv", 5, "dvel_x", "garbage")
    (folder / "gnss.csv").write_bytes(b"\x00\xff\xfe binary")
    before = folder_hash(folder)
    mtime = os.stat(folder).st_mtime_ns
    errors_of(folder)
    assert folder_hash(folder) == before
    assert os.stat(folder).st_mtime_ns == mtime


# --------------------------------------------------------------------------------------------
# folder-level errors


def test_missing_folder_and_file_instead_of_folder(tmp_path):
    assert errors_of(tmp_path / "nope") == [f"{tmp_path / 'nope'}: no such survey folder"]
    f = tmp_path / "x.txt"
    f.write_text("x")
    assert "not a folder" in errors_of(f)[0]


def test_all_problems_of_a_folder_in_one_error(tmp_path):
    folder = copy_small(tmp_path)
    set_toml(folder / "survey.toml", "imu", "gyro_arw", "-1")
    set_cell(folder / "imu.csv", 3, "dtheta_y", "x")
    set_cell(folder / "depth.csv", 2, "depth", "")
    set_cell(folder / "dvl.csv", 4, "valid", "3")
    set_cell(folder / "gnss.csv", 1, "lat", "95")
    set_cell(folder / "lines.csv", 2, "kind", "zigzag")
    msgs = errors_of(folder)
    for f in ("survey.toml", "imu.csv", "depth.csv", "dvl.csv", "gnss.csv", "lines.csv"):
        assert any(m.startswith(f) for m in msgs), (f, msgs)


def _delete(name):
    return lambda folder: (folder / name).unlink()


def _write(name, data: bytes):
    return lambda folder: (folder / name).write_bytes(data)


def _cell(name, row, col, value):
    return lambda folder: set_cell(folder / name, row, col, value)


def _header_only(name):
    return lambda folder: (folder / name).write_text(
        (folder / name).read_text().splitlines()[0] + "\n")


def _both_formats(name):
    def edit(folder):
        import shutil
        shutil.copy(folder / f"{name}.csv", folder / "tmp.csv")
        csv_to_parquet(folder / "tmp.csv").rename(folder / f"{name}.parquet")
    return edit


def _append(name, line):
    return lambda folder: (folder / name).write_text((folder / name).read_text() + line + "\n")


def _swap_rows(name, a, b):
    def edit(folder):
        rows = read_rows(folder / name)
        rows[a], rows[b] = rows[b], rows[a]
        write_rows(folder / name, rows)
    return edit


def _dup_t(name, row):
    def edit(folder):
        rows = read_rows(folder / name)
        rows[row + 1][0] = rows[row][0]
        write_rows(folder / name, rows)
    return edit


#: (id, edit, fragments that one message must contain): one case per message of the reader
CASES = [
    ("toml missing", _delete("survey.toml"), ["survey.toml: missing file"]),
    ("toml syntax", _write("survey.toml", b"[survey\nname = 1\n"), ["survey.toml: TOML syntax",
                                                                    "line 1"]),
    ("toml encoding", _write("survey.toml", b"[survey]\nname = \"\xff\"\n"),
     ["survey.toml line 2: not UTF-8", "0xff"]),
    ("toml empty", _write("survey.toml", b""), ["survey.toml: empty file"]),
    ("imu missing", _delete("imu.csv"), ["imu.csv: missing file", "imu.parquet"]),
    ("lines both", _both_formats("lines"), ["lines.csv: both lines.csv and lines.parquet"]),
    ("imu both", _both_formats("imu"), ["both imu.csv and imu.parquet"]),
    ("depth empty", _write("depth.csv", b""), ["depth.csv: empty file", "t, depth"]),
    ("dvl header only", _header_only("dvl.csv"), ["dvl.csv: no data rows"]),
    ("imu header only", _header_only("imu.csv"), ["imu.csv: no data rows"]),
    ("imu binary", _write("imu.csv", bytes(range(256)) * 4),
     ["imu.csv line 1: binary data, not a CSV header"]),
    ("imu not utf8", _write("imu.csv", bytes(range(255, 0, -1)) * 4),
     ["imu.csv line 1: not UTF-8 text (byte 0xff at position 1)"]),
    ("depth encoding", lambda f: (f / "depth.csv").write_bytes(
        (f / "depth.csv").read_bytes().replace(b"0.50,", b"0.5\xe9,", 1)),
     ["depth.csv row 2 (line 3): t is not UTF-8 text (byte 0xe9)"]),
    ("nul byte", lambda f: (f / "dvl.csv").write_bytes(
        (f / "dvl.csv").read_bytes().replace(b"1.25,", b"1.2\x005,", 1)), ["dvl.csv", "line 3"]),
    ("text in number", _cell("imu.csv", 7, "dvel_z", "fast"),
     ["imu.csv row 7 (line 8): dvel_z = 'fast' is not a number"]),
    ("unit in cell", _cell("depth.csv", 5, "depth", "2.5 m"),
     ["depth.csv row 5 (line 6): depth = '2.5 m' is not a number", "units are never written"]),
    ("too few fields", _append("depth.csv", "61.0"),
     ["depth.csv row 119 (line 120): expected 2 fields", "found 1"]),
    ("too many fields", _append("lines.csv", "X9,70,80,tack,extra"),
     ["lines.csv row 6 (line 7): expected 4 fields", "found 5"]),
    ("missing column", lambda f: drop_column(f / "gnss.csv", "sigma_up"),
     ["gnss.csv: missing column 'sigma_up'"]),
    ("unknown column", lambda f: rename_column(f / "dvl.csv", "sigma", "sigma_x"),
     ["dvl.csv: unknown column 'sigma_x'"]),
    ("duplicate column", lambda f: rename_column(f / "gnss.csv", "sigma_v", "v_east"),
     ["gnss.csv: column 'v_east' appears twice"]),
    ("empty header name", lambda f: rename_column(f / "lines.csv", "kind", ""),
     ["lines.csv: header column 4 has no name"]),
    ("rates columns for increments", lambda f: rename_column(f / "imu.csv", "dvel_x",
                                                             "accel_x"),
     ["imu.csv: unknown column 'accel_x'", '[imu].kind = "rates"?']),
    ("pressure column for depth", lambda f: rename_column(f / "depth.csv", "depth", "pressure"),
     ["depth.csv: unknown column 'pressure'", 'set quantity = "pressure"']),
    ("nan required", _cell("gnss.csv", 4, "h", "NaN"),
     ["gnss.csv row 4 (line 5): h is empty or NaN (required)"]),
    ("empty required", _cell("dvl.csv", 2, "t", ""), ["dvl.csv row 2 (line 3): t is empty"]),
    ("nan after first imu row", _cell("imu.csv", 3, "dtheta_x", ""),
     ["imu.csv row 3 (line 4): dtheta_x is empty or NaN (allowed only in row 1)"]),
    ("infinite", _cell("depth.csv", 8, "depth", "inf"),
     ["depth.csv row 8 (line 9): depth = inf is not finite"]),
    ("duplicated t", _dup_t("imu.csv", 10), ["imu.csv row 11 (line 12): t = 0.9 duplicates row"
                                             " 10"]),
    ("decreasing t", _swap_rows("dvl.csv", 5, 6), ["dvl.csv row 6 (line 7): t = 4.25 is before"
                                                   " row 5"]),
    ("valid not 0/1", _cell("dvl.csv", 9, "valid", "0.5"),
     ["dvl.csv row 9 (line 10): valid = 0.5 must be 0 or 1"]),
    ("valid missing", _cell("dvl.csv", 9, "valid", ""),
     ["dvl.csv row 9 (line 10): valid is empty or NaN"]),
    ("velocity empty where valid", _cell("dvl.csv", 12, "vy", ""),
     ["dvl.csv row 12 (line 13): vy is empty or NaN but valid = 1"]),
    ("dvl sigma not positive", _cell("dvl.csv", 3, "sigma", "-0.003"),
     ["dvl.csv row 3 (line 4): sigma = -0.003 must be positive"]),
    ("depth sigma not positive", lambda f: (f / "depth.csv").write_text(
        "t,depth,sigma\n0,1,0.01\n1,1,0\n2,1,\n3,1,0.02\n"),
     ["depth.csv row 2 (line 3): sigma = 0 must be positive"]),
    ("gnss sigma zero", _cell("gnss.csv", 3, "sigma_north", "0"),
     ["gnss.csv row 3 (line 4): sigma_north = 0 must be positive (m, 1 sigma)"]),
    ("gnss sigma negative", _cell("gnss.csv", 2, "sigma_up", "-3"),
     ["gnss.csv row 2 (line 3): sigma_up = -3 must be positive"]),
    ("gnss sigma_v", _cell("gnss.csv", 1, "sigma_v", "0"),
     ["gnss.csv row 1 (line 2): sigma_v = 0 must be positive"]),
    ("gnss lat range", _cell("gnss.csv", 1, "lat", "91.5"),
     ["gnss.csv row 1 (line 2): lat = 91.5 is outside [-90, 90] deg"]),
    ("gnss lon range", _cell("gnss.csv", 2, "lon", "-200"),
     ["gnss.csv row 2 (line 3): lon = -200 is outside [-180, 360] deg"]),
    ("gnss half velocity", _cell("gnss.csv", 1, "v_north", ""),
     ["gnss.csv row 1 (line 2): v_east and v_north must be both given"]),
    ("gnss velocity without sigma", _cell("gnss.csv", 1, "sigma_v", ""),
     ["gnss.csv row 1 (line 2): velocity given with empty sigma_v"]),
    ("gnss v_east alone", lambda f: drop_column(f / "gnss.csv", "v_north"),
     ["gnss.csv: columns v_east and v_north come together"]),
    ("gnss velocity without sigma column", lambda f: drop_column(f / "gnss.csv", "sigma_v"),
     ["gnss.csv: columns v_east, v_north need a sigma_v column"]),
    ("gnss sigma_v alone", lambda f: [drop_column(f / "gnss.csv", c)
                                      for c in ("v_east", "v_north")],
     ["gnss.csv: column sigma_v without v_east, v_north"]),
    ("line kind", _cell("lines.csv", 3, "kind", "zigzag"),
     ["lines.csv row 3 (line 4): kind = 'zigzag' is not one of tack, tie, turn"]),
    ("line overlap", _cell("lines.csv", 3, "t_start", "20.0"),
     ["lines.csv row 3 (line 4): line 'L1' (20 .. 45) overlaps line 'D1' of row 2 (line 3)"]),
    ("line order", _cell("lines.csv", 3, "t_end", "24.0"),
     ["lines.csv row 3 (line 4): t_end = 24 must be after t_start = 25"]),
    ("line id repeated", _cell("lines.csv", 4, "line_id", "L1"),
     ["lines.csv row 4 (line 5): line_id = 'L1' repeats row 3"]),
    ("line id empty", _cell("lines.csv", 4, "line_id", ""),
     ["lines.csv row 4 (line 5): line_id is empty (required)"]),
    ("redundant without calibration", lambda f: [
        set_toml(f / "survey.toml", "imu", "kind", '"redundant"'),
        write_rows(f / "imu.csv", [["t", "gyro_1", "accel_1"], ["0", "0", "0"], ["1", "0", "0"]]),
        (f / "calibration.toml").unlink()],
     ["calibration.toml: missing file (required with [imu].kind = \"redundant\""]),
    ("redundant numbering", lambda f: [
        set_toml(f / "survey.toml", "imu", "kind", '"redundant"'),
        write_rows(f / "imu.csv", [["t", "gyro_1", "gyro_3", "accel_1"], ["0", "0", "0", "0"]])],
     ["imu.csv: gyro columns must be numbered 1 .. N without gaps (missing gyro_2)"]),
    ("redundant count", lambda f: [
        set_toml(f / "survey.toml", "imu", "kind", '"redundant"'),
        write_rows(f / "imu.csv", [["t", "gyro_1", "gyro_2", "accel_1"], ["0", "0", "0", "0"],
                                   ["0.1", "0", "0", "0.98"]])],
     ["calibration.toml: [gyro] has 3 sensors, imu.csv has 2 gyro_k columns"]),
    ("triad calibration size", lambda f: (f / "calibration.toml").write_text(
        "[accel]\naxes = [[1.0, 0.0, 0.0]]\n[gyro]\naxes = [[1,0,0],[0,1,0],[0,0,1]]\n"),
     ["calibration.toml: [accel] has 1 sensors; a triad IMU"]),
    ("calibration error", lambda f: (f / "calibration.toml").write_text("[accel]\nx = 1\n"),
     ["calibration.toml: unknown key [accel].x"]),
    ("ssh file missing", lambda f: set_toml(f / "survey.toml", "survey", "sea_surface_height",
                                            '"ssh.csv"'),
     ["ssh.csv: missing file"]),
    ("ssh file lat", lambda f: [
        (f / "ssh.csv").write_text("lon,lat,ssh\n29.4,159.9,18.4\n"),
        set_toml(f / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')],
     ["ssh.csv row 1 (line 2): lat = 159.9 is outside [-90, 90] deg"]),
]


@pytest.mark.parametrize("edit, fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_each_error_message(tmp_path, edit, fragments):
    folder = copy_small(tmp_path)
    edit(folder)
    before = folder_hash(folder)
    one_error(folder, *fragments)
    assert folder_hash(folder) == before


def test_many_bad_rows_are_counted_not_listed(tmp_path):
    folder = copy_small(tmp_path)
    rows = read_rows(folder / "imu.csv")
    for r in rows[2:50]:
        r[1] = ""
    write_rows(folder / "imu.csv", rows)
    msgs = errors_of(folder)
    assert sum("dtheta_x is empty" in m for m in msgs) == 5
    assert "imu.csv: ... and 43 more rows with dtheta_x missing" in msgs


def test_parquet_errors(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = copy_small(tmp_path)
    (folder / "depth.csv").unlink()
    pq.write_table(pa.table({"t": [0.0, 1.0, 2.0], "depth": ["1.0", "deep", "3"]}),
                   folder / "depth.parquet")
    one_error(folder, "depth.parquet row 2: depth = 'deep' is not a number")
    pq.write_table(pa.table({"t": pa.array([0, 1], pa.timestamp("s")), "depth": [1.0, 2.0]}),
                   folder / "depth.parquet")
    one_error(folder, "depth.parquet: column 't' has type timestamp", "time_origin")
    pq.write_table(pa.table({"t": [0.0, 1.0, 1.0], "depth": [1.0, None, 3.0]}),
                   folder / "depth.parquet")
    msgs = errors_of(folder)
    assert "depth.parquet row 2: depth is empty or NaN (required)" in msgs
    assert any(m.startswith("depth.parquet row 3: t = 1 duplicates row 2") for m in msgs)
    (folder / "depth.parquet").write_bytes(b"PAR1 not really")
    one_error(folder, "depth.parquet: not a readable Parquet file")


def test_unreadable_file_is_an_input_error(tmp_path, monkeypatch):
    import os

    folder = copy_small(tmp_path)
    real = os.open

    def deny(path, *args, **kwargs):
        if Path(path).name == "survey.toml":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, *args, **kwargs)
    monkeypatch.setattr(os, "open", deny)
    msgs = errors_of(folder)
    assert msgs == [f"{folder / 'survey.toml'}: cannot read (Permission denied)"]


def test_broken_toml_still_checks_the_tables(tmp_path):
    folder = copy_small(tmp_path)
    (folder / "survey.toml").write_text("[survey\n")
    (folder / "dvl.csv").unlink()
    set_cell(folder / "gnss.csv", 1, "lat", "x")
    msgs = errors_of(folder)
    assert any("TOML syntax" in m for m in msgs)
    assert any(m.startswith("dvl.csv: missing file") for m in msgs)
    assert any(m.startswith("gnss.csv row 1 (line 2): lat = 'x'") for m in msgs)


def test_messages_never_show_numpy_reprs(tmp_path):
    folder = copy_small(tmp_path)
    set_cell(folder / "dvl.csv", 9, "valid", "2")
    set_cell(folder / "lines.csv", 3, "t_start", "20.5")
    msgs = errors_of(folder)
    assert len(msgs) == 2
    assert not any("np.float64" in m or "np." in m for m in msgs)
