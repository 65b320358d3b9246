"""Helpers for the survey-reader tests: copy the small survey, edit its files, hash a folder."""

from __future__ import annotations

import csv
import hashlib
import io
import re
import shutil
from pathlib import Path

SMALL_SURVEY = Path(__file__).parent / "data" / "small_survey"


def copy_small(tmp_path: Path, name: str = "survey") -> Path:
    dest = tmp_path / name
    shutil.copytree(SMALL_SURVEY, dest)
    return dest


def folder_hash(path: Path) -> str:
    """sha256 over every file's relative path, bytes and mode, and every directory name."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        h.update(p.relative_to(path).as_posix().encode())
        if p.is_file():
            h.update(p.read_bytes())
            h.update(str(p.stat().st_mode).encode())
    return h.hexdigest()


def read_rows(path: Path) -> list[list[str]]:
    return list(csv.reader(io.StringIO(path.read_text())))


def write_rows(path: Path, rows: list[list[str]]) -> None:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    path.write_text(buf.getvalue())


def set_cell(path: Path, row: int, column: str, value: str) -> None:
    """Set the cell of 1-based data ``row`` (row 1 = first line after the header)."""
    rows = read_rows(path)
    rows[row][rows[0].index(column)] = value
    write_rows(path, rows)


def drop_column(path: Path, column: str) -> None:
    rows = read_rows(path)
    k = rows[0].index(column)
    write_rows(path, [r[:k] + r[k + 1:] for r in rows])


def rename_column(path: Path, old: str, new: str) -> None:
    rows = read_rows(path)
    rows[0][rows[0].index(old)] = new
    write_rows(path, rows)


def map_column(path: Path, column: str, fn) -> None:
    """Apply ``fn(float) -> float`` to every non-empty cell of ``column``."""
    rows = read_rows(path)
    k = rows[0].index(column)
    for r in rows[1:]:
        if r[k] != "":
            r[k] = repr(fn(float(r[k])))
    write_rows(path, rows)


def set_toml(path: Path, section: str, key: str, value: str | None) -> None:
    """Set ``key = value`` (TOML text) in ``[section]`` (first ``[[section]]`` for arrays);
    ``value=None`` deletes the key."""
    lines = path.read_text().splitlines()
    head = re.compile(rf"^\[\[?{re.escape(section)}\]\]?\s*(#.*)?$")
    start = next(i for i, ln in enumerate(lines) if head.match(ln.strip()))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("[")),
               len(lines))
    for i in range(start + 1, end):
        if re.match(rf"^{re.escape(key)}\s*=", lines[i]):
            if value is None:
                del lines[i]
            else:
                lines[i] = f"{key} = {value}"
            break
    else:
        if value is not None:
            lines.insert(start + 1, f"{key} = {value}")
    path.write_text("\n".join(lines) + "\n")


def csv_to_parquet(path: Path) -> Path:
    """Replace ``x.csv`` by ``x.parquet`` holding the same table (read with pyarrow)."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    table = pacsv.read_csv(path)
    out = path.with_suffix(".parquet")
    pq.write_table(table, out)
    path.unlink()
    return out
