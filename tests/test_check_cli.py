"""``vgrav check SURVEY``: the summary, --json, --lenient, and exit status 2 on bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from survey_edits import SMALL_SURVEY, copy_small, folder_hash, map_column, set_cell, set_toml

from vgrav.pipeline import cli


def run(capsys, *argv):
    code = cli.main(["check", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_summary_text(capsys):
    code, out, err = run(capsys, SMALL_SURVEY)
    assert code == 0 and err == ""
    for fragment in [
        "small-gulf-of-finland",
        "origin 2026-06-01T06:00:00Z",
        "duration 60 s (0:01:00)",
        "ellipsoid PZ-90.11",
        "imu.csv: increments, 601 rows, 10 Hz, t 0 .. 60 s, no gaps",
        "depth.csv: depth, 118 rows, 2 Hz, t 0 .. 60 s, 1 gap",
        "gap 2 s: t 40.000000 .. 42.000000 s (from 2026-06-01T06:00:40.000Z)",
        "dvl.csv: bottom lock 91.7%, 60 rows, 1 Hz",
        "gnss.csv: 18 fixes in 2 spans: t 0 .. 9 s (10); t 53 .. 60 s (8), with velocity",
        "1: t 0 .. 8 s, 981921.370 +- 0.05 mGal at lat 59.95, lon 29.5, h 18 m",
        "lines.csv: 5 lines (surface 2, tack 1, transit 2)",
        "calibration.toml: 3 accelerometers, 3 gyros",
    ]:
        assert fragment in out, fragment


def test_summary_json(capsys):
    code, out, _ = run(capsys, SMALL_SURVEY, "--json")
    assert code == 0
    data = json.loads(out)
    assert data["ok"] is True
    assert data["imu"]["rows"] == 601 and data["gnss"]["fixes"] == 18
    assert data["depth"]["gaps"][0]["t_start"] == 40.0


def test_max_gaps_option(tmp_path, capsys):
    folder = copy_small(tmp_path)
    rows = (folder / "imu.csv").read_text().splitlines()
    keep = [r for i, r in enumerate(rows) if i < 2 or i % 10 != 5]  # 60 one-sample gaps
    (folder / "imu.csv").write_text("\n".join(keep) + "\n")
    code, out, _ = run(capsys, folder, "--max-gaps", "3")
    assert code == 0
    assert "imu.csv: increments, 541 rows, 10 Hz, t 0 .. 60 s, 60 gaps" in out
    assert "... and 57 more gaps" in out


@pytest.mark.parametrize("edit, line", [
    (lambda f: set_toml(f / "survey.toml", "imu", "gyro_arww", "0.1"),
     "error: survey.toml: unknown key [imu].gyro_arww (did you mean gyro_arw?)"),
    (lambda f: set_cell(f / "imu.csv", 7, "dvel_z", "fast"),
     "error: imu.csv row 7 (line 8): dvel_z = 'fast' is not a number"),
    (lambda f: set_cell(f / "dvl.csv", 9, "valid", "2"),
     "error: dvl.csv row 9 (line 10): valid = 2 must be 0 or 1"),
    (lambda f: (f / "gnss.csv").unlink(),
     "error: gnss.csv: missing file (also looked for gnss.parquet)"),
    (lambda f: map_column(f / "depth.csv", "depth", lambda v: -v),
     "error: depth.csv: 69% of the depth values are below -1 m (min -15.026): depth is "
     "positive down"),
])
def test_errors_exit_2(tmp_path, capsys, edit, line):
    folder = copy_small(tmp_path)
    edit(folder)
    before = folder_hash(folder)
    code, out, err = run(capsys, folder)
    assert code == 2 and out == ""
    assert line in err.splitlines()
    assert all(ln.startswith("error: ") for ln in err.splitlines())
    assert folder_hash(folder) == before


def test_json_errors(tmp_path, capsys):
    folder = copy_small(tmp_path)
    set_cell(folder / "dvl.csv", 9, "valid", "2")
    code, out, err = run(capsys, folder, "--json")
    assert code == 2
    assert json.loads(out) == {"ok": False,
                               "errors": ["dvl.csv row 9 (line 10): valid = 2 must be 0 or 1"]}
    assert "error: dvl.csv row 9" in err


def test_lenient_turns_doubts_into_warnings(tmp_path, capsys):
    folder = copy_small(tmp_path)
    map_column(folder / "depth.csv", "depth", lambda v: -v)
    code, out, _ = run(capsys, folder, "--lenient")
    assert code == 0
    assert "warning: depth.csv: 69% of the depth values are below -1 m" in out


def test_missing_folder(tmp_path, capsys):
    code, _, err = run(capsys, tmp_path / "nope")
    assert code == 2 and err.strip() == f"error: {tmp_path / 'nope'}: no such survey folder"


@pytest.mark.parametrize("corrupt, first", [
    ({"imu.csv": bytes(range(256)) * 100, "survey.toml": b"\x00\x01garbage = = ="},
     "error: survey.toml"),
    # a row of the wrong length that is not UTF-8: pyarrow's row handler cannot decode it
    ({"depth.csv": (SMALL_SURVEY / "depth.csv").read_bytes() + b"1.0,\xc0\xc0,3\n"},
     "error: depth.csv line 120: not UTF-8 text (byte 0xc0 at position 5)"),
])
def test_no_traceback_from_the_console(tmp_path, corrupt, first):
    folder = copy_small(tmp_path)
    for name, data in corrupt.items():
        (folder / name).write_bytes(data)
    res = subprocess.run([sys.executable, "-m", "vgrav.pipeline.cli", "check", str(folder)],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr
    assert res.stderr.startswith(first)
    assert all(line.startswith("error: ") for line in res.stderr.splitlines())
