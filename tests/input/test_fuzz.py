"""Fuzz: table cells and survey.toml values of the small survey, through ``vgrav check``.

Every mutated folder either passes ``check`` cleanly (a summary, no error line) or fails with
exit status 2 and a few one-line messages, each naming a file of the folder; never a
traceback, never a changed folder. A few mutations that stay within the plausible ranges must
also ``run`` cleanly. Bounded: a fixed number of derandomized examples, each with a deadline
(about 25 s for both tests on the shared machine).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import tomllib
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from input_cli import ERROR_LINE, vgrav
from survey_edits import SMALL_SURVEY, folder_hash, read_rows, set_toml, write_rows

pytestmark = pytest.mark.timeout(600)

TABLES = {name: read_rows(SMALL_SURVEY / name)
          for name in ("imu.csv", "depth.csv", "dvl.csv", "gnss.csv", "lines.csv")}
_DOC = tomllib.loads((SMALL_SURVEY / "survey.toml").read_text())
TOML_KEYS = sorted((section, key) for section, body in _DOC.items()
                   for key in (body[0] if isinstance(body, list) else body))
NUMERIC_KEYS = [(s, k) for s, k in TOML_KEYS
                if isinstance((_DOC[s][0] if isinstance(_DOC[s], list) else _DOC[s])[k],
                              int | float)]
FILES = {p.name for p in SMALL_SURVEY.iterdir()}
#: One mutation is one problem, seen by at most a few checks: more lines than this is a flood.
MAX_LINES = 8

MAGNITUDES = [0.0, -0.0, 1e-320, 1e-9, 0.5, 1.0, -1.0, 30.0, -30.0, 1e3, -1e3, 1e6, -1e6,
              1e12, 1e300, -1e300]
JUNK = ["", "nan", "inf", "-inf", "abc", "1.5 m", "1,5", "0x10", "1_000", "1e999", "true",
        "\u0661", " ", "-", "."]


def _cell_value(original: str):
    """Values for one cell: the original scaled or shifted, extreme magnitudes, junk text."""
    try:
        x = float(original)
    except ValueError:
        x = 0.0
    scaled = st.sampled_from([-1.0, 0.0, 0.5, 2.0, 10.0, 100.0, 1e3, 1e6]).map(
        lambda f: repr(x * f))
    shifted = st.floats(-1e4, 1e4, allow_nan=False).map(lambda d: repr(x + d))
    return st.one_of(scaled, shifted, st.sampled_from(MAGNITUDES).map(repr),
                     st.sampled_from(JUNK))


@st.composite
def cell_edit(draw):
    name = draw(st.sampled_from(sorted(TABLES)))
    rows = TABLES[name]
    r = draw(st.integers(1, len(rows) - 1))
    c = draw(st.integers(0, len(rows[0]) - 1))
    return ("cell", name, r, c, draw(_cell_value(rows[r][c])))


def _toml_number(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(float(x))


@st.composite
def toml_edit(draw):
    section, key = draw(st.sampled_from(TOML_KEYS))
    body = _DOC[section][0] if isinstance(_DOC[section], list) else _DOC[section]
    original = body[key]
    if isinstance(original, int | float) and not isinstance(original, bool):
        value = draw(st.one_of(
            st.sampled_from([-1.0, 0.0, 1e-3, 0.1, 10.0, 1e3, 1e6, 1e300]).map(
                lambda f: _toml_number(original * f)),
            st.sampled_from([*MAGNITUDES, math.inf, math.nan]).map(_toml_number),
            st.sampled_from(['"text"', "true", "[1.0, 2.0]"])))
    elif isinstance(original, list):
        value = draw(st.one_of(
            st.lists(st.sampled_from(MAGNITUDES), min_size=3, max_size=3).map(
                lambda v: "[" + ", ".join(_toml_number(x) for x in v) + "]"),
            st.sampled_from(["[]", "[1.0, 2.0]", '["a", "b", "c"]', "1.0"])))
    else:
        value = draw(st.sampled_from(['"x"', '""', '"../x.csv"', '"/etc/passwd"', "1",
                                      '"imu.csv"', '"lines.csv"', '"2026-06-01T06:00:00"',
                                      '"mean"', '"auto"']))
    return ("toml", section, key, value)


def _apply(folder: Path, edit: tuple) -> None:
    if edit[0] == "cell":
        _, name, r, c, value = edit
        rows = read_rows(folder / name)
        rows[r][c] = value
        write_rows(folder / name, rows)
    else:
        _, section, key, value = edit
        set_toml(folder / "survey.toml", section, key, value)


def _assert_clean_or_input_error(result) -> None:
    assert "Traceback" not in result.err
    if result.code == 0:
        assert not result.errors and result.out.startswith("survey")
        return
    assert result.code == 2, (result.code, result.err)
    lines = [ln for ln in result.err.splitlines() if ln.strip()]
    assert 1 <= len(lines) <= MAX_LINES, lines
    for line in lines:
        m = ERROR_LINE.match(line)
        assert m, line
        assert Path(m.group("file")).name in FILES | {"x.csv", "passwd"}, line


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
@settings(max_examples=120, deadline=timedelta(seconds=5), derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(cell_edit(), toml_edit()), min_size=1, max_size=1))
def test_a_mutated_value_checks_cleanly_or_fails_with_one_line_per_problem(edits):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "survey"
        shutil.copytree(SMALL_SURVEY, folder)
        for edit in edits:
            _apply(folder, edit)
        before = folder_hash(folder)
        result = vgrav("check", folder)
        event(f"check exit {result.code}")  # --hypothesis-show-statistics: the mix
        _assert_clean_or_input_error(result)
        assert folder_hash(folder) == before


# ---------------------------------------------------------------------------------------------
# mutations within the plausible ranges: check passes and run processes the survey

@st.composite
def mild_edit(draw):
    """A numeric survey.toml key scaled by 0.5 .. 2, or a table value nudged by its noise."""
    if draw(st.booleans()):
        section, key = draw(st.sampled_from(NUMERIC_KEYS))
        if (section, key) in (("gravity_tie", "t_start"), ("gravity_tie", "t_end"),
                              ("gravity_tie", "lat"), ("gravity_tie", "lon"),
                              ("gravity_tie", "gravity")):
            return None  # moving the tie moves the survey's absolute level: not "mild"
        body = _DOC[section][0] if isinstance(_DOC[section], list) else _DOC[section]
        factor = draw(st.floats(0.5, 2.0))
        return ("toml", section, key, _toml_number(body[key] * factor))
    name = draw(st.sampled_from(["depth.csv", "dvl.csv", "gnss.csv"]))
    rows = TABLES[name]
    r = draw(st.integers(1, len(rows) - 1))
    column = {"depth.csv": "depth", "dvl.csv": "vx", "gnss.csv": "h"}[name]
    c = rows[0].index(column)
    if rows[r][c] == "":
        return None
    noise = {"depth.csv": 0.05, "dvl.csv": 0.01, "gnss.csv": 3.0}[name]
    return ("cell", name, r, c, repr(float(rows[r][c]) + draw(st.floats(-noise, noise))))


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """One run of the unchanged survey: the numba kernels compiled before the deadlines."""
    out = tmp_path_factory.mktemp("warm") / "products"
    assert vgrav("run", SMALL_SURVEY, "--out", out, "--no-report").code == 0


@pytest.mark.slow
@settings(max_examples=5, deadline=timedelta(seconds=30), derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(mild_edit().filter(lambda e: e is not None))
def test_mild_mutations_check_and_run_cleanly(warm, edit):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "survey"
        shutil.copytree(SMALL_SURVEY, folder)
        _apply(folder, edit)
        check = vgrav("check", folder)
        assert check.code == 0, (edit, check.err)
        run = vgrav("run", folder, "--out", Path(tmp) / "products", "--no-report")
        assert run.code == 0, (edit, run.err)
        assert (Path(tmp) / "products" / "map.tif").exists()
