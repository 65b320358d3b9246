"""The v1.1 survey.toml inputs: a ``t, ssh`` sea-level series and the reference field.

Both are read and validated into their own table types (SeaSurfaceSeries, ReferenceFieldTable);
every bad input is one error naming the file and the row or key.
"""

from __future__ import annotations

import numpy as np
import pytest
from survey_edits import SMALL_SURVEY, copy_small, set_toml, write_rows

from vgrav.pipeline.cli import main as cli_main
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.tables import ReferenceFieldTable, SeaSurfaceSeries, SeaSurfaceTable

REF_HEADER = ["lon", "lat", "dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma"]


def errors_of(path, **kw) -> list[str]:
    with pytest.raises(InputError) as info:
        load_survey(path, **kw)
    return info.value.messages


def one_error(path, *fragments: str) -> str:
    msgs = errors_of(path)
    hits = [m for m in msgs if all(f in m for f in fragments)]
    assert hits, f"no message with {fragments} in {msgs}"
    return hits[0]


def _imu_span() -> tuple[float, float]:
    s = load_survey(SMALL_SURVEY)
    return float(s.imu.t[0]), float(s.imu.t[-1])


def _with_series(tmp_path, t, ssh):
    folder = copy_small(tmp_path)
    write_rows(folder / "ssh.csv", [["t", "ssh"]] + [[repr(float(a)), repr(float(b))]
                                                      for a, b in zip(t, ssh, strict=True)])
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')
    return folder


def _with_reference(tmp_path, rows, length: str | None = "20000.0"):
    folder = copy_small(tmp_path)
    write_rows(folder / "reference.csv", [REF_HEADER, *rows])
    set_toml(folder / "survey.toml", "survey", "reference_field", '"reference.csv"')
    if length is not None:
        set_toml(folder / "survey.toml", "survey", "reference_field_length", length)
    return folder


GOOD_REF = [["29.95", "59.95", "12.5", "1.2", "-0.4", "3.0", "1.0", "1.0"],
            ["30.05", "59.95", "", "1.1", "-0.5", "", "1.0", "1.0"],
            ["29.95", "60.05", "13.0", "", "", "3.0", "", ""]]


# --------------------------------------------------------------------------------------------
# sea level in time


def test_series_loads_as_its_own_table_type(tmp_path):
    t0, t1 = _imu_span()
    t = np.arange(t0, t1 + 61.0, 60.0)
    folder = _with_series(tmp_path, t, 18.5 + 0.8 * np.cos(2 * np.pi * t / 44714.0))
    s = load_survey(folder)
    ssh = s.config.survey.sea_surface_height
    assert isinstance(ssh, SeaSurfaceSeries) and not isinstance(ssh, SeaSurfaceTable)
    assert ssh.file == "ssh.csv" and len(ssh) == len(t)
    np.testing.assert_array_equal(ssh.t, t)
    assert not ssh.t.flags.writeable
    assert not [f for f in s.findings if f.file == "ssh.csv"]


def test_series_not_covering_the_imu_span_says_which_part(tmp_path):
    t0, t1 = _imu_span()
    t = np.linspace(t0 + 10.0, t1 - 20.0, 5)
    s = load_survey(_with_series(tmp_path, t, np.full(5, 18.5)))
    (finding,) = [f for f in s.findings if f.file == "ssh.csv"]
    assert finding.level == "warning" and finding.code == "coverage"
    assert f"{t0:.6g} .. {t0 + 10.0:.6g} s" in finding.message
    assert f"{t1 - 20.0:.6g} .. {t1:.6g} s" in finding.message


@pytest.mark.parametrize(("t", "ssh", "fragments"), [
    ([0.0], [18.5], ("ssh.csv: 1 row", "at least two")),
    ([0.0, 60.0, 30.0], [18.5, 18.5, 18.5], ("ssh.csv row 3", "t = 30", "before row 2")),
    ([0.0, 60.0], [18500.0, 18500.0], ("ssh.csv row 1 (line 2): |ssh| up to 18500 m",
                                       "implausible")),
    ([0.0, 60.0, 120.0], [18.5, 19.5, 18.5], ("ssh.csv row 2", "60 m/h", "implausible")),
])
def test_bad_series_is_one_error_naming_file_and_row(tmp_path, t, ssh, fragments):
    one_error(_with_series(tmp_path, t, ssh), *fragments)


def test_sea_surface_file_with_neither_layout(tmp_path):
    folder = copy_small(tmp_path)
    write_rows(folder / "ssh.csv", [["time", "height"], ["0", "18.5"]])
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')
    one_error(folder, "ssh.csv", "lon, lat, ssh", "t, ssh")


def test_static_surface_still_loads(tmp_path):
    folder = copy_small(tmp_path)
    write_rows(folder / "ssh.csv", [["lon", "lat", "ssh"], ["29.9", "59.9", "18.4"],
                                    ["30.1", "59.9", "18.6"], ["30.0", "60.1", "18.5"]])
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", '"ssh.csv"')
    assert isinstance(load_survey(folder).config.survey.sea_surface_height, SeaSurfaceTable)


# --------------------------------------------------------------------------------------------
# reference field


def test_reference_field_loads_with_empty_components(tmp_path):
    s = load_survey(_with_reference(tmp_path, GOOD_REF))
    ref = s.config.survey.reference_field
    assert isinstance(ref, ReferenceFieldTable)
    assert ref.file == "reference.csv" and len(ref) == 3 and ref.length == 20000.0
    assert s.config.survey.reference_field_length == 20000.0
    assert np.isnan(ref.dg[1]) and np.isnan(ref.dg_sigma[1]) and ref.dg[0] == 12.5
    assert np.isnan(ref.xi[2]) and ref.eta_sigma[0] == 1.0


def test_no_reference_field_by_default():
    cfg = load_survey(SMALL_SURVEY).config.survey
    assert cfg.reference_field is None and cfg.reference_field_length is None


@pytest.mark.parametrize(("row", "fragments"), [
    (["29.95", "59.95", "12.5", "1.2", "-0.4", "", "1.0", "1.0"],
     ("reference.csv row 1 (line 2)", "dg = 12.5 without dg_sigma")),
    (["29.95", "59.95", "", "1.2", "-0.4", "3.0", "1.0", "1.0"],
     ("reference.csv row 1 (line 2)", "dg_sigma given without dg")),
    (["29.95", "59.95", "12.5", "1.2", "-0.4", "3.0", "0", "1.0"],
     ("reference.csv row 1 (line 2)", "xi_sigma = 0 must be positive (arcsec")),
    (["29.95", "95.0", "12.5", "1.2", "-0.4", "3.0", "1.0", "1.0"],
     ("reference.csv row 1 (line 2)", "lat = 95 is outside [-90, 90] deg")),
    (["29.95", "59.95", "x", "1.2", "-0.4", "3.0", "1.0", "1.0"],
     ("reference.csv row 1 (line 2)", "dg = 'x' is not a number")),
    (["29.95", "59.95", "", "", "", "", "", ""], ("reference.csv: no values",)),
    (["29.95", "59.95", "98000.0", "1.2", "-0.4", "3.0", "1.0", "1.0"],
     ("reference.csv row 1", "dg = 98000", "implausible")),
])
def test_bad_reference_row_is_named(tmp_path, row, fragments):
    one_error(_with_reference(tmp_path, [row]), *fragments)


def test_reference_field_and_length_come_together(tmp_path):
    one_error(_with_reference(tmp_path, GOOD_REF, length=None),
              "survey.toml: [survey].reference_field = \"reference.csv\"",
              "needs [survey].reference_field_length")
    folder = copy_small(tmp_path, "b")
    set_toml(folder / "survey.toml", "survey", "reference_field_length", "20000.0")
    one_error(folder, "[survey].reference_field_length = 20000.0", "needs [survey].reference_field")
    one_error(_with_reference(tmp_path / "c", GOOD_REF, length="-5.0"),
              "[survey].reference_field_length = -5.0: must be positive (m)")


def test_reference_field_file_missing_or_not_a_table(tmp_path):
    folder = copy_small(tmp_path)
    set_toml(folder / "survey.toml", "survey", "reference_field", '"egm.csv"')
    set_toml(folder / "survey.toml", "survey", "reference_field_length", "1e4")
    one_error(folder, "egm.csv: missing file")
    set_toml(folder / "survey.toml", "survey", "reference_field", '"egm.txt"')
    one_error(folder, "[survey].reference_field = \"egm.txt\"", "expected a .csv or .parquet")


def test_check_exits_2_with_one_line_per_problem(tmp_path, capsys):
    bad = [["29.95", "59.95", "12.5", "1.2", "-0.4", "", "1.0", "1.0"],
           ["30.05", "59.95", "12.5", "1.2", "-0.4", "3.0", "-1.0", "1.0"]]
    folder = _with_reference(tmp_path, bad)
    assert cli_main(["check", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "reference.csv" in ln]
    assert len(lines) == 2, err
