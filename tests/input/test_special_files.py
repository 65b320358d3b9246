"""Things in the survey folder that are not regular files, and files too large to be what they
claim: named as what they are, never opened, never read without a bound.

Issue 13's cases: calibration.toml as a FIFO hung ``check`` and ``run``; calibration.toml linked
to /dev/zero gave a traceback; survey.toml as a FIFO, a directory or a symlink loop, a table
that is a symlink loop and a survey folder that is a symlink loop were reported as "missing
file" / "no such folder".
"""

from __future__ import annotations

import os

import pytest
from input_cli import assert_input_error, check_and_run, vgrav
from survey_edits import copy_small

from vgrav.pipeline.config import load_run_config
from vgrav.surveys.calibration_file import read_calibration
from vgrav.surveys.check_options import CheckOptions
from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.toml_file import load_toml

pytestmark = pytest.mark.timeout(60)  # a FIFO that is opened blocks: fail, do not hang


def _replace(path, make):
    if path.is_dir():
        path.rmdir()
    elif os.path.lexists(path):
        path.unlink()
    make(path)


FIFO = os.mkfifo
LOOP = lambda p: p.symlink_to(p.name)  # noqa: E731
DIRECTORY = lambda p: p.mkdir()  # noqa: E731
BROKEN = lambda p: p.symlink_to("nowhere.csv")  # noqa: E731


@pytest.mark.parametrize("name, make, what", [
    ("calibration.toml", FIFO, "a named pipe (FIFO), not a regular file"),
    ("survey.toml", FIFO, "a named pipe (FIFO), not a regular file"),
    ("survey.toml", DIRECTORY, "a directory, not a regular file"),
    ("survey.toml", LOOP, "a symbolic link loop"),
    ("imu.csv", FIFO, "a named pipe (FIFO), not a regular file"),
    ("dvl.csv", LOOP, "a symbolic link loop"),
    ("depth.csv", DIRECTORY, "a directory, not a regular file"),
    ("gnss.csv", BROKEN, "a broken symbolic link (to nowhere.csv)"),
    ("lines.csv", FIFO, "a named pipe (FIFO), not a regular file"),
    ("calibration.toml", LOOP, "a symbolic link loop"),
], ids=lambda v: getattr(v, "__name__", v) if callable(v) else None)
def test_special_files_are_named_for_what_they_are(tmp_path, name, make, what):
    folder = copy_small(tmp_path)
    _replace(folder / name, make)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, f"{name}: {what}")
        assert "missing file" not in result.err
    assert not (tmp_path / "products").exists()


def test_a_link_to_dev_zero_is_refused(tmp_path):
    folder = copy_small(tmp_path)
    _replace(folder / "calibration.toml", lambda p: p.symlink_to("/dev/zero"))
    assert_input_error(vgrav("check", folder), "calibration.toml: a link that leads outside")


@pytest.mark.parametrize("path, what", [
    ("/dev/zero", "a character device, not a regular file"),
    ("/dev/null", "a character device, not a regular file"),
])
def test_toml_reader_never_reads_a_device(path, what):
    """Callers outside a survey folder (the fixture files, --config) get the same rule."""
    errors = ErrorCollector()
    assert load_toml(path, "x.toml", errors) is None
    assert errors.messages == [f"x.toml: {what}"]
    with pytest.raises(InputError, match="a character device"):
        read_calibration(path)


def test_a_toml_file_above_the_limit_is_refused_unread(tmp_path):
    folder = copy_small(tmp_path)
    with open(folder / "calibration.toml", "a") as f:
        f.write("# padding\n" * 120_000)  # 1.2 MB
    size = (folder / "calibration.toml").stat().st_size
    assert_input_error(vgrav("check", folder), f"calibration.toml: {size} bytes is larger than "
                       f"the limit of {2**20} bytes for this file: refused")
    # the limit is an option
    survey = load_survey(folder, options=CheckOptions(max_toml_bytes=2 * size))
    assert survey.calibration is not None


def test_a_table_above_the_limit_is_refused_unread(tmp_path):
    folder = copy_small(tmp_path)
    size = (folder / "imu.csv").stat().st_size
    with pytest.raises(InputError) as info:
        load_survey(folder, options=CheckOptions(max_table_bytes=size - 1))
    assert info.value.messages == [f"imu.csv: {size} bytes is larger than the limit of "
                                   f"{size - 1} bytes for a table: refused"]


@pytest.mark.parametrize("text, fragment", [
    ("a = " + "[" * 2000 + "]" * 2000 + "\n", "TOML nesting too deep to read"),
    ("[survey]\nname = " + "9" * 5000 + "\n", "a TOML number with too many digits to read"),
])
def test_pathological_toml_is_an_input_error(tmp_path, text, fragment):
    folder = copy_small(tmp_path)
    (folder / "survey.toml").write_text(text)
    assert_input_error(vgrav("check", folder), f"survey.toml: {fragment}")


def test_long_toml_values_are_shortened_in_messages(tmp_path):
    folder = copy_small(tmp_path)
    text = (folder / "survey.toml").read_text()
    (folder / "survey.toml").write_text(text.replace('ellipsoid = "PZ-90.11"',
                                                     f'ellipsoid = "{"x" * 5000}"')
                                        .replace("accel_vrw = 0.5", f"accel_vrw = {'9' * 400}"))
    result = vgrav("check", folder)
    assert_input_error(result, "(5000 characters)", "(400 digits)")
    assert max(len(line) for line in result.err.splitlines()) < 300


@pytest.mark.parametrize("name, make, what", [
    ("loop", LOOP, "a symbolic link loop, not a survey folder"),
    ("fifo", FIFO, "a named pipe (FIFO), not a folder"),
    ("file", lambda p: p.write_text("x"), "a regular file, not a folder"),
    ("broken", BROKEN, "a broken symbolic link (to nowhere.csv), not a survey folder"),
    ("absent", lambda p: None, "no such survey folder"),
])
def test_the_survey_folder_itself(tmp_path, name, make, what):
    path = tmp_path / name
    make(path)
    for command in ("check", "run"):
        assert_input_error(vgrav(command, path), f"{path}: {what}")
    # the products folder's writability probe comes after the survey folder's check: it
    # neither creates a missing survey folder nor names the products of a link loop
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if name == "absent" else [name])


def test_run_on_survey_toml_writes_the_folder_products(tmp_path):
    folder = copy_small(tmp_path)
    result = vgrav("run", folder / "survey.toml", "--no-report")
    assert result.code == 0, result.err
    assert (folder / "products" / "summary.json").is_file()


@pytest.mark.parametrize("make, what", [
    (FIFO, "a named pipe (FIFO), not a regular file"),
    (DIRECTORY, "a directory, not a regular file"),
    (LOOP, "a symbolic link loop"),
    (lambda p: p.symlink_to("/dev/zero"), "a character device, not a regular file"),
    (lambda p: p.write_text("# x\n" * 300_000), "is larger than the limit of 1048576 bytes"),
    (lambda p: None, "configuration file not found"),
])
@pytest.mark.parametrize("name", ["run.toml", "summary.json"])
def test_the_processing_configuration_file(tmp_path, make, what, name):
    """TOML and JSON (a run's summary.json) alike; the JSON limit is 16 MiB."""
    path = tmp_path / name
    if name.endswith(".json") and "larger" in what:
        make = lambda p: p.write_bytes(b" " * (16 * 2**20 + 1))  # noqa: E731
        what = "is larger than the limit of 16777216 bytes"
    make(path)
    with pytest.raises(InputError) as info:
        load_run_config(path)
    assert len(info.value.messages) == 1 and info.value.messages[0].startswith(f"{path}: ")
    assert what in info.value.messages[0]
    folder = copy_small(tmp_path)
    assert_input_error(vgrav("run", folder, "--config", path, "--out", tmp_path / "p"), what)
