"""The files survey.toml names besides the tables (SURVEY_FORMAT.md v1.1): the sea-level series
(``[survey].sea_surface_height = "ssh.csv"`` with ``t, ssh``) and the reference field
(``[survey].reference_field``), which the field model now processes. They pass the same
boundary as the tables: inside the folder, a regular file, within the table size limit, every
row checked, the time base of the series against the IMU's; ``check`` and ``run`` alike, exit 2
with one line naming the file and the row or the key.
"""

from __future__ import annotations

import os

import pytest
from input_cli import assert_input_error, check_and_run, vgrav
from survey_edits import copy_small, set_toml, write_rows

from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey

pytestmark = pytest.mark.timeout(120)  # a FIFO that is opened blocks: fail, do not hang

REF_HEADER = ["lon", "lat", "dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma"]
#: over the small survey's track (29.5 E, 59.95 N): the field model uses these rows
REF_ROWS = [["29.5002", "59.9502", "12.5", "1.2", "-0.4", "3.0", "1.0", "1.0"],
            ["29.5004", "59.9500", "12.0", "1.0", "-0.3", "3.0", "1.0", "1.0"]]
SERIES = [["t", "ssh"], ["-600", "18.40"], ["30", "18.45"], ["600", "18.50"]]


def with_reference(folder, rows=REF_ROWS, header=REF_HEADER, name="reference.csv"):
    if rows is not None:
        write_rows(folder / name, [header, *rows])
    set_toml(folder / "survey.toml", "survey", "reference_field", f'"{name}"')
    set_toml(folder / "survey.toml", "survey", "reference_field_length", "20000.0")
    return folder


def with_series(folder, rows=SERIES, name="ssh.csv"):
    if rows is not None:
        write_rows(folder / name, rows)
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", f'"{name}"')
    return folder


ADD = {"reference": with_reference, "series": with_series}
NAME = {"reference": "reference.csv", "series": "ssh.csv"}
KEY = {"reference": "reference_field", "series": "sea_surface_height"}


def test_both_files_are_processed(tmp_path):
    """The baseline: a series and a reference field over the track run to products."""
    folder = with_series(with_reference(copy_small(tmp_path)))
    assert vgrav("check", folder).code == 0
    result = vgrav("run", folder, "--out", tmp_path / "p", "--no-report")
    assert result.code == 0, result.err


@pytest.mark.parametrize("kind", ["reference", "series"])
def test_a_name_leading_out_is_an_error_naming_the_key(tmp_path, kind):
    folder = copy_small(tmp_path)
    (tmp_path / "outside").mkdir()
    ADD[kind](folder, name="../outside/x.csv", rows=None)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, f'survey.toml: [survey].{KEY[kind]} = "../outside/x.csv": '
                           'leads outside the survey folder ("..")', files=("survey.toml",))
    assert not (tmp_path / "products").exists()


@pytest.mark.parametrize("kind", ["reference", "series"])
def test_a_link_out_is_refused_unread(tmp_path, kind):
    folder = ADD[kind](copy_small(tmp_path))
    name = NAME[kind]
    outside = tmp_path / "outside.csv"
    (folder / name).rename(outside)
    (folder / name).symlink_to(outside)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, f"{name}: a link that leads outside the survey folder (to "
                           f"{outside})", files=(name,))
        assert "18.45" not in result.err and "12.5" not in result.err


@pytest.mark.parametrize("kind", ["reference", "series"])
@pytest.mark.parametrize("make, what", [
    (os.mkfifo, "a named pipe (FIFO), not a regular file"),
    (lambda p: p.mkdir(), "a directory, not a regular file"),
    (lambda p: p.symlink_to("/dev/zero"), "a link that leads outside"),
    (lambda p: None, "missing file"),
], ids=["fifo", "directory", "dev-zero", "absent"])
def test_special_files_are_named_never_opened(tmp_path, kind, make, what):
    folder = ADD[kind](copy_small(tmp_path), rows=None)
    make(folder / NAME[kind])
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, what)
        assert NAME[kind] in result.err


@pytest.mark.parametrize("kind", ["reference", "series"])
def test_above_the_table_limit_is_refused_unread(tmp_path, kind):
    """The file grown beyond every table of the folder, the limit just below it."""
    folder = copy_small(tmp_path)
    limit = max(p.stat().st_size for p in folder.iterdir())
    rows = ([REF_ROWS[0]] * 2000 if kind == "reference" else
            [["t", "ssh"]] + [[f"{0.01 * i:.2f}", "18.45"] for i in range(8000)])
    folder = ADD[kind](folder, rows=rows)
    size = (folder / NAME[kind]).stat().st_size
    assert size > limit
    with pytest.raises(InputError) as info:
        load_survey(folder, options=CheckOptions(max_table_bytes=size - 1))
    assert info.value.messages == [f"{NAME[kind]}: {size} bytes is larger than the limit of "
                                   f"{size - 1} bytes for a table: refused"]


#: (id, kind, rows, message, CheckOptions that accept it or None: a structural error)
CASES = [
    ("reference sigma negative", "reference",
     [REF_ROWS[0], ["29.5004", "59.95", "12", "1", "-0.3", "-3", "1", "1"]],
     "reference.csv row 2 (line 3): dg_sigma = -3 must be positive (mGal, 1 sigma)", None),
    ("reference lat beyond 90", "reference",
     [REF_ROWS[0], ["29.5004", "959.95", "12", "1", "-0.3", "3", "1", "1"]],
     "reference.csv row 2 (line 3): lat = 959.95 is outside [-90, 90] deg", None),
    ("reference dg without sigma", "reference",
     [REF_ROWS[0], ["29.5004", "59.95", "12", "1", "-0.3", "", "1", "1"]],
     "reference.csv row 2 (line 3): dg = 12 without dg_sigma", None),
    ("reference dg in um/s^2", "reference",
     [REF_ROWS[0], ["29.5004", "59.95", "5e6", "1", "-0.3", "3", "1", "1"]],
     "reference.csv row 2 (line 3): dg = 5e+06: |dg| above 1000 mGal is implausible (units? "
     "dg is in mGal)", CheckOptions(max_abs_reference_dg=1e7)),
    # a sigma of 1e-30 weighed the reference 1e30 times the data: the solve failed (exit 1)
    ("reference sigma 1e-30", "reference",
     [REF_ROWS[0], ["29.5004", "59.95", "12", "1", "-0.3", "1e-30", "1", "1"]],
     "reference.csv row 2 (line 3): dg_sigma = 1e-30 mGal is below 0.0001 mGal: no reference "
     "field is known that well", CheckOptions(min_reference_dg_sigma=0.0)),
    ("reference eta_sigma 1e-9", "reference",
     [REF_ROWS[0], ["29.5004", "59.95", "12", "1", "-0.3", "3", "1", "1e-9"]],
     "reference.csv row 2 (line 3): eta_sigma = 1e-09 arcsec is below 0.0001 arcsec",
     CheckOptions(min_reference_deflection_sigma=1e-10)),
    ("series t repeated", "series", [["t", "ssh"], ["0", "18.4"], ["0", "18.5"], ["60", "18.5"]],
     "ssh.csv row 2 (line 3): t = 0 duplicates row 1 (t must be strictly increasing)", None),
    ("series ssh empty", "series", [["t", "ssh"], ["0", "18.4"], ["60", ""]],
     "ssh.csv row 2 (line 3): ssh is empty or NaN (required)", None),
    ("series of one row", "series", [["t", "ssh"], ["0", "18.4"]],
     "ssh.csv: 1 row: a sea-level series needs at least two", None),
    ("series in mm", "series", [["t", "ssh"], ["0", "18440"], ["3600", "18450"]],
     "ssh.csv row 2 (line 3): |ssh| up to 18450 m is implausible (above 200 m above the "
     "ellipsoid)", CheckOptions(max_abs_ssh=2e4)),
    ("series rising 60 m/h", "series", [["t", "ssh"], ["0", "18.4"], ["60", "19.4"]],
     "ssh.csv row 2 (line 3): ssh changes by 60 m/h from row 1 (t 0 .. 60 s): above 10 m/h is "
     "implausible for a sea level", CheckOptions(max_ssh_rate=100.0)),
    ("series on another time base", "series",
     [["t", "ssh"], ["1e6", "18.4"], ["1.1e6", "18.5"]],
     "ssh.csv: no row within the IMU time span (0 .. 60 s): its t runs 1000000 .. 1100000 s; a "
     "different time base?", None),
]


@pytest.mark.parametrize("kind, rows, message, accepting", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_a_bad_row_is_one_error_naming_file_and_row(tmp_path, kind, rows, message, accepting):
    folder = ADD[kind](copy_small(tmp_path), rows=rows)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, message, files=(NAME[kind],))
        assert len(result.errors) == 1, result.errors
    assert not (tmp_path / "products").exists()
    if accepting is not None:  # a plausibility limit: its CheckOptions field turns it off
        survey = load_survey(folder, options=accepting)
        assert not [w for w in survey.warnings if w.code == "plausibility"]


def test_an_earlier_map_csv_is_a_reference_field(tmp_path):
    """main's rule: an earlier survey's map.csv as it is (x, y and the relative sigmas read and
    ignored); its other columns still pass the row checks."""
    header = ["x", "y", *REF_HEADER, "dg_rel_sigma", "xi_rel_sigma", "eta_rel_sigma"]
    rows = [["1.0", "2.0", *r, "0.1", "0.1", "0.1"] for r in REF_ROWS]
    folder = with_reference(copy_small(tmp_path), rows=rows, header=header, name="map.csv")
    survey = load_survey(folder)
    assert len(survey.config.survey.reference_field) == 2
    rows[1][2 + 5] = "-1"
    folder = with_reference(copy_small(tmp_path, "again"), rows=rows, header=header,
                            name="map.csv")
    assert_input_error(vgrav("check", folder), "map.csv row 2 (line 3): dg_sigma = -1 must be "
                       "positive", files=("map.csv",))
