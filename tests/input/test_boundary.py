"""The survey folder is a boundary: nothing outside it is read, nothing's content is echoed.

SURVEY_FORMAT.md v1.1: every file named in survey.toml is a plain file inside the survey folder;
``..``, absolute paths and links that lead outside are errors. Issue 13's cases: a
``[depth].file`` one level up was read; a depth.csv linked to /etc/passwd was read and its
first line printed.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from input_cli import assert_input_error, check_and_run, vgrav
from survey_edits import SMALL_SURVEY, copy_small, folder_hash, set_toml

from vgrav.surveys.errors import InputError
from vgrav.surveys.folder_files import inspect, name_problem
from vgrav.surveys.reader import load_survey

SECRET = "root:x:0:0:root:/root:/bin/bash"


@pytest.fixture
def outside_table(tmp_path):
    """A valid depth table one level above the survey folder."""
    folder = copy_small(tmp_path)
    (tmp_path / "outside").mkdir()
    shutil.copy(folder / "depth.csv", tmp_path / "outside" / "depth.csv")
    return folder


@pytest.mark.parametrize("name, fragment", [
    ('"../outside/depth.csv"', 'leads outside the survey folder ("..")'),
    ('"sub/../../outside/depth.csv"', 'leads outside the survey folder ("..")'),
    (None, "an absolute path"),
])
def test_a_name_that_leads_out_is_an_error_naming_the_key(outside_table, tmp_path, name,
                                                          fragment):
    folder = outside_table
    value = name or f'"{tmp_path / "outside" / "depth.csv"}"'
    set_toml(folder / "survey.toml", "depth", "file", value)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, f"survey.toml: [depth].file = {value}: {fragment}",
                           files=("survey.toml",))
    assert not (tmp_path / "products").exists()


def test_a_sea_surface_file_outside_is_an_error(outside_table, tmp_path):
    folder = outside_table
    (tmp_path / "outside" / "ssh.csv").write_text("lon,lat,ssh\n29.5,59.95,18.5\n")
    set_toml(folder / "survey.toml", "survey", "sea_surface_height", '"../outside/ssh.csv"')
    assert_input_error(vgrav("check", folder),
                       'survey.toml: [survey].sea_surface_height = "../outside/ssh.csv": leads '
                       "outside the survey folder")


def test_a_link_to_a_file_outside_is_refused_unread(tmp_path):
    folder = copy_small(tmp_path)
    secret = tmp_path / "passwd"
    secret.write_text(f"{SECRET}\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\n")
    (folder / "depth.csv").unlink()
    (folder / "depth.csv").symlink_to(secret)
    check, run = check_and_run(folder, tmp_path / "products")
    for result in (check, run):
        assert_input_error(result, "depth.csv: a link that leads outside the survey folder (to "
                           f"{secret}): files named in survey.toml must be inside the survey "
                           "folder", files=("depth.csv",))
        assert SECRET not in result.err and "nologin" not in result.err


def test_a_link_to_a_valid_table_outside_is_refused(outside_table, tmp_path):
    """The table itself is fine: the link out is the problem."""
    folder = outside_table
    (folder / "depth.csv").unlink()
    (folder / "depth.csv").symlink_to(tmp_path / "outside" / "depth.csv")
    assert_input_error(vgrav("check", folder), "depth.csv: a link that leads outside")


def test_a_linked_folder_out_of_the_survey_is_refused(outside_table, tmp_path):
    folder = outside_table
    (folder / "data").symlink_to(tmp_path / "outside", target_is_directory=True)
    set_toml(folder / "survey.toml", "depth", "file", '"data/depth.csv"')
    (folder / "depth.csv").unlink()
    assert_input_error(vgrav("check", folder), "data/depth.csv: a link that leads outside")


def test_links_inside_the_folder_are_fine(tmp_path):
    """A link between files of the folder, a table in a sub-folder, and a survey folder that is
    itself reached through a link: all inside, all read."""
    folder = copy_small(tmp_path)
    (folder / "raw").mkdir()
    (folder / "imu.csv").rename(folder / "raw" / "imu_2026-06-01.csv")
    (folder / "imu.csv").symlink_to(Path("raw") / "imu_2026-06-01.csv")
    (folder / "dvl.csv").rename(folder / "raw" / "dvl.csv")
    set_toml(folder / "survey.toml", "dvl", "file", '"raw/dvl.csv"')
    link = tmp_path / "survey-link"
    link.symlink_to(folder, target_is_directory=True)
    survey = load_survey(link)
    assert len(survey.imu) == 601 and survey.dvl.file == "raw/dvl.csv"
    assert vgrav("check", link).code == 0


def test_an_unknown_header_cell_is_quoted_only_when_it_looks_like_a_column(tmp_path):
    folder = copy_small(tmp_path)
    lines = (folder / "depth.csv").read_text().splitlines()
    # the content of another file in place of the header: reported by position and length
    (folder / "depth.csv").write_text("\n".join([SECRET + ",depth", *lines[1:]]) + "\n")
    result = vgrav("check", folder)
    assert_input_error(result, f"depth.csv: header column 1 is not a column name ({len(SECRET)} "
                       "characters; expected columns: t, depth, sigma)")
    assert SECRET[:6] not in result.err
    # a typo of a column name is still quoted, with the hint
    (folder / "depth.csv").write_text("\n".join(["t,dept", *lines[1:]]) + "\n")
    assert_input_error(vgrav("check", folder), "depth.csv: unknown column 'dept' (expected "
                       "columns: t, depth, sigma)")


@pytest.mark.parametrize("name, problem", [
    ("imu.csv", None), ("raw/imu.csv", None), ("./imu.csv", None),
    ("../imu.csv", "leads outside"), ("raw/../../imu.csv", "leads outside"),
    ("/etc/passwd", "an absolute path"), ("", "not a file name"), ("a\x00b", "not a file name"),
])
def test_name_problem(name, problem):
    why = name_problem(name)
    assert (why is None) if problem is None else (problem in why)


def test_inspect_never_follows_a_link_out_even_through_the_folder_link(tmp_path):
    folder = copy_small(tmp_path)
    (folder / "x.csv").symlink_to("/etc/hostname")
    entry = inspect(folder, "x.csv")
    assert entry.state == "problem" and "leads outside" in entry.problem
    assert inspect(folder, "imu.csv").state == "file"
    assert inspect(folder, "nope.csv").state == "absent"


def test_the_survey_folder_is_never_modified(tmp_path):
    folder = copy_small(tmp_path)
    os.symlink("/etc/passwd", folder / "calibration.toml.bak")  # not a survey file: ignored
    before = folder_hash(folder)
    load_survey(folder)
    (folder / "depth.csv").unlink()
    (folder / "depth.csv").symlink_to("/etc/passwd")
    before = folder_hash(folder)
    with pytest.raises(InputError):
        load_survey(folder)
    assert folder_hash(folder) == before
    assert SMALL_SURVEY.exists()
