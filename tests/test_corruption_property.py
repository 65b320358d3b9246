"""Property: any corruption of a valid survey folder loads or raises InputError, never anything
else; the folder is never modified; a survey that loads can always be summarised."""

from __future__ import annotations

import shutil
import tempfile
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from survey_edits import (
    SMALL_SURVEY,
    csv_to_parquet,
    folder_hash,
    read_rows,
    set_toml,
    write_rows,
)

from vgrav.pipeline.check import format_summary
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.summary import summarize

FILES = sorted(p.name for p in SMALL_SURVEY.iterdir())
CSV_FILES = [f for f in FILES if f.endswith(".csv")]
_DOC = tomllib.loads((SMALL_SURVEY / "survey.toml").read_text())
TOML_KEYS = sorted((section, key) for section, body in _DOC.items()
                   for key in (body[0] if isinstance(body, list) else body))
SECTIONS = sorted(_DOC)
WRONG_VALUES = ['"text"', '""', "1", "-1", "0", "true", "[1, 2]", "[1, 2, 3]", "{a = 1}",
                "1979-05-27T07:32:00Z", "1979-05-27", "07:32:00", "nan", "inf", "-inf", "1e300",
                "99999999999999999999999999", '"imu.csv"', '"lines.csv"', '"../x.csv"',
                '"survey.toml"', '"mean"', '"auto"', '"EPSG:4326"', "[[1, 2], [3]]",
                '"2026-06-01T00:00:00"']
CELL_TEXT = ["abc", "1.5 m", "", "NaN", "inf", "-inf", "1,5", '"', "0x10", "\u0661", "1e999",
             "1_000", " ", "true", "\x00", "é", "-0", "1e-320"]


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _pick(n: int, frac: float) -> int:
    return min(int(frac * n), n - 1)


def apply(folder: Path, op: tuple) -> None:
    kind, name, *args = op
    path = folder / name
    if not path.exists():
        return
    if kind == "delete":
        path.unlink()
    elif kind == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[:int(args[0] * len(data))])
    elif kind == "flip":
        data = bytearray(path.read_bytes())
        for frac, mask in args[0]:
            if data:
                data[_pick(len(data), frac)] ^= mask
        path.write_bytes(bytes(data))
    elif kind == "garbage":
        path.write_bytes(args[0])
    elif kind == "insert_line":
        lines = _lines(path)
        lines.insert(_pick(len(lines) + 1, args[0]), args[1].encode("utf-8", "replace") + b"\n")
        path.write_bytes(b"".join(lines))
    elif kind == "duplicate_line":
        lines = _lines(path)
        if lines:
            k = _pick(len(lines), args[0])
            lines.insert(k, lines[k])
            path.write_bytes(b"".join(lines))
    elif kind == "swap_lines":
        lines = _lines(path)
        if lines:
            a, b = _pick(len(lines), args[0]), _pick(len(lines), args[1])
            lines[a], lines[b] = lines[b], lines[a]
            path.write_bytes(b"".join(lines))
    elif kind in ("delete_column", "set_cell"):
        try:
            rows = read_rows(path)
        except (UnicodeDecodeError, ValueError):
            return
        if not rows or not rows[0]:
            return
        k = args[0] % len(rows[0])
        if kind == "delete_column":
            write_rows(path, [r[:k] + r[k + 1:] for r in rows])
        elif len(rows) > 1:
            r = 1 + _pick(len(rows) - 1, args[1])
            if k < len(rows[r]):
                rows[r][k] = args[2]
            write_rows(path, rows)
    elif kind == "toml_value":
        section, key = args[0], args[1]
        try:
            set_toml(path, section, key, args[2])
        except (StopIteration, UnicodeDecodeError):
            return
    elif kind == "toml_unknown":
        try:
            set_toml(path, args[0], args[1], "1.0")
        except (StopIteration, UnicodeDecodeError):
            return
    elif kind == "toml_delete":
        try:
            set_toml(path, args[0], args[1], None)
        except (StopIteration, UnicodeDecodeError):
            return
    elif kind == "parquet":
        try:
            if args[0]:  # keep the CSV too: both formats present
                shutil.copy(path, folder / "tmp.csv")
                csv_to_parquet(folder / "tmp.csv").rename(path.with_suffix(".parquet"))
            else:
                csv_to_parquet(path)
        except Exception:  # the corruption itself failed: nothing to test
            return


frac = st.floats(0.0, 1.0)
csv_name = st.sampled_from(CSV_FILES)
any_name = st.sampled_from(FILES)
operation = st.one_of(
    st.tuples(st.just("delete"), any_name),
    st.tuples(st.just("truncate"), any_name, frac),
    st.tuples(st.just("flip"), any_name, st.lists(st.tuples(frac, st.integers(1, 255)),
                                                  min_size=1, max_size=6)),
    st.tuples(st.just("garbage"), any_name, st.binary(max_size=300)),
    st.tuples(st.just("insert_line"), any_name, frac, st.text(max_size=40)),
    st.tuples(st.just("duplicate_line"), any_name, frac),
    st.tuples(st.just("swap_lines"), any_name, frac, frac),
    st.tuples(st.just("delete_column"), csv_name, st.integers(0, 20)),
    st.tuples(st.just("set_cell"), csv_name, st.integers(0, 20), frac,
              st.sampled_from(CELL_TEXT) | st.text(max_size=12)),
    st.tuples(st.just("toml_value"), st.just("survey.toml"), st.sampled_from(TOML_KEYS),
              st.sampled_from(WRONG_VALUES)).map(lambda t: (t[0], t[1], *t[2], t[3])),
    st.tuples(st.just("toml_unknown"), st.just("survey.toml"), st.sampled_from(SECTIONS),
              st.sampled_from(["gyro_arww", "foo", "File", "sigma_x"])),
    st.tuples(st.just("toml_delete"), st.just("survey.toml"),
              st.sampled_from(TOML_KEYS)).map(lambda t: (t[0], t[1], *t[2])),
    st.tuples(st.just("parquet"), csv_name, st.booleans()),
)


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(operation, min_size=1, max_size=3))
def test_corruptions_load_or_raise_input_error(ops):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "survey"
        shutil.copytree(SMALL_SURVEY, folder)
        for op in ops:
            apply(folder, op)
        before = folder_hash(folder)
        for strict in (True, False):
            try:
                survey = load_survey(folder, strict=strict)
            except InputError as exc:
                assert exc.messages
                assert all(isinstance(m, str) and m and "\n" not in m for m in exc.messages)
            else:
                format_summary(summarize(survey))
        assert folder_hash(folder) == before
