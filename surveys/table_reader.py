"""Reading one survey-folder table: CSV/Parquet loading with column, dtype, NaN and time checks.

:func:`read_raw` reads a table by its column specification (:class:`Column`) into a
:class:`RawTable`; the typed tables built from it are :mod:`vgrav.surveys.tables`. Problems are
added to an :class:`~vgrav.surveys.errors.ErrorCollector`, one line each, naming the file, the row
and the value.

Row convention: ``row N`` is the N-th data row, counted from 1 (the header is not a row); for a
CSV file the physical line is given too (``row 5 (line 6)``; blank lines are skipped by the
reader and counted in the line number).

Fast path: pyarrow reads the CSV with explicit column types (multi-threaded C++). When that
fails, pyarrow re-reads the cells as bytes and an RE2 pattern locates every bad cell (rows of the
wrong length are caught by an invalid-row handler); only when even that cannot tell (e.g. broken
quoting) does a pure-Python parser re-read the file.
"""

from __future__ import annotations

import csv
import math
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vgrav.surveys import columns as C
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.folder_files import inspect, name_problem
from vgrav.surveys.table_header import check_header, read_header

__all__ = ["Column", "RawTable", "check_increasing", "check_positive", "check_range",
           "fmt_number", "read_raw", "report_rows", "resolve_file"]

#: At most this many rows are listed per file and problem; the rest are counted.
MAX_REPORTED = 5
#: Bytes: a larger table is refused before it is read (the default of
#: :attr:`~vgrav.surveys.check_options.CheckOptions.max_table_bytes`).
MAX_TABLE_BYTES = 16 * 2**30
#: The pure-Python fallback parser stops after this many bad cells in one file.
MAX_PARSE_ERRORS = 20

_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*(?:[eE][+-]?[0-9]+)?|\.[0-9]+(?:[eE][+-]?[0-9]+)?"
                     r"|nan|inf|infinity)", re.IGNORECASE)
#: The same grammar for pyarrow's RE2 (a cell may also be empty: a missing value).
_NUMBER_RE2 = (r"^\s*([+-]?([0-9]+\.?[0-9]*([eE][+-]?[0-9]+)?|\.[0-9]+([eE][+-]?[0-9]+)?"
               r"|(?i:nan|inf|infinity)))?\s*$")
_HAS_UNIT = re.compile(r"[+-]?[0-9.]+(?:[eE][+-]?[0-9]+)?\s*[A-Za-z/%°]+")


# --------------------------------------------------------------------------------------------
# raw reading


@dataclass(frozen=True)
class Column:
    """One column of a table specification.

    ``nan``: "never" (a missing value is an error), "first_row" (allowed only in data row 1,
    the IMU start marker) or "always" (missing values allowed, checked by the table builder).
    """

    name: str
    required: bool = True
    text: bool = False
    nan: Literal["never", "first_row", "always"] = "never"


@dataclass
class RawTable:
    """A table as read, before it becomes one of the typed tables."""

    file: str
    path: Path
    fmt: Literal["csv", "parquet"]
    n_rows: int
    columns: dict[str, np.ndarray]
    _line_of_row: np.ndarray | None = field(default=None, repr=False)
    _no_blank_lines: bool | None = field(default=None, repr=False)

    def where(self, i: int) -> str:
        """'row N (line L)' for 0-based data row index ``i`` (Parquet: 'row N')."""
        if self.fmt != "csv":
            return f"row {i + 1}"
        return f"row {i + 1} (line {self._line(i)})"

    def locator(self) -> Callable[[int], str]:
        """:meth:`where` of a copy without the columns: a typed table keeps it to name rows in
        later checks without keeping the raw arrays alive."""
        return RawTable(self.file, self.path, self.fmt, self.n_rows, {}).where

    def _line(self, i: int) -> int:
        if self._no_blank_lines is None:
            self._no_blank_lines = not _has_blank_lines(self.path, self.n_rows)
        if self._no_blank_lines:
            return i + 2
        if self._line_of_row is None:
            self._line_of_row = _nonblank_lines(self.path)
        return int(self._line_of_row[i + 1]) if i + 1 < len(self._line_of_row) else i + 2


def _has_blank_lines(path: Path, n_rows: int, chunk: int = 1 << 24) -> bool:
    """True unless the file has exactly one physical line per data row plus the header
    (counting newlines runs at memory speed)."""
    lines, last = 0, b"\n"
    with open(path, "rb") as f:
        while block := f.read(chunk):
            lines += block.count(b"\n")
            last = block[-1:]
    if last != b"\n":
        lines += 1  # a last line without its newline
    return lines != n_rows + 1


def _nonblank_lines(path: Path) -> np.ndarray:
    """Physical line numbers (1-based) of the non-empty lines, header included."""
    out = []
    with open(path, "rb") as f:
        for n, line in enumerate(f, start=1):
            if line.strip(b"\r\n"):
                out.append(n)
    return np.asarray(out, dtype=np.int64)


def resolve_file(folder: Path, name: str, errors: ErrorCollector, *,
                 required: bool = True,
                 max_bytes: int = MAX_TABLE_BYTES) -> tuple[Path, str] | None:
    """Find ``name`` in ``folder``, or the same table in the other format (.csv <-> .parquet).

    The boundary rules of :mod:`vgrav.surveys.folder_files` apply: the name must lead to a
    regular file inside the (resolved) folder, of at most ``max_bytes`` bytes; anything else
    that is there (a link out, a link loop, a directory, a named pipe, a device) is an error
    saying what it is, and is never opened.

    Returns (resolved path, display name relative to the folder) or None (an error is recorded
    unless the file is optional and absent).
    """
    why = name_problem(name)
    if why is not None:
        errors.add(f"{name}: {why}")
        return None
    given = Path(name)
    suffix = given.suffix.lower()
    other = given.with_suffix(".parquet" if suffix == ".csv" else ".csv")
    found = [(n.as_posix(), e) for n in (given, other)
             if (e := inspect(folder, n.as_posix())).state != "absent"]
    display, other_display = given.as_posix(), other.as_posix()
    if len(found) == 2:
        errors.add(f"{display}: both {display} and {other_display} exist "
                   "(the same table in two formats): keep one")
        return None
    if not found:
        if required:
            errors.add(f"{display}: missing file (also looked for {other_display})")
        return None
    shown, entry = found[0]
    if entry.state == "problem":
        errors.add(f"{shown}: {entry.problem}")
        return None
    assert entry.path is not None
    if entry.size > max_bytes:
        errors.add(f"{shown}: {entry.size} bytes is larger than the limit of {max_bytes} bytes "
                   "for a table: refused")
        return None
    return entry.path, shown


def fmt_number(x: float) -> str:
    """A number as the user would write it: shortest round-trip form, no trailing '.0'."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _cell(text: str) -> str:
    """A cell value for a message: quoted, shortened, non-printables escaped."""
    if len(text) > 40:
        text = text[:37] + "..."
    return repr(text)


def _not_a_number(display: str, where: str, col: str, text: str) -> str:
    hint = " (units are never written into cells)" if _HAS_UNIT.fullmatch(text.strip()) else ""
    return f"{display} {where}: {col} = {_cell(text)} is not a number{hint}"


def read_raw(folder: Path, name: str, spec: Sequence[Column] | Callable[..., Sequence[Column]],
             errors: ErrorCollector, *, required: bool = True, allow_empty: bool = False,
             hints: dict[str, str] | None = None, max_reported: int = MAX_REPORTED,
             max_bytes: int = MAX_TABLE_BYTES) -> RawTable | None:
    """Read one table (CSV or Parquet) and check its header and cell values.

    Parameters
    ----------
    folder, name : the survey folder and the file name given in survey.toml (or the default).
    spec : the columns, or a callable ``spec(names, display, errors)`` that derives them from
        the header (redundant IMU); it returns None when the header is unusable.
    required : a missing file is an error (otherwise None is returned silently).
    allow_empty : a header without data rows is accepted.
    hints : extra text for an unknown column (e.g. a depth/pressure mix-up).
    max_bytes : a larger file is refused unread.

    Returns
    -------
    RawTable or None
        None when the file could not be read; every problem is in ``errors``.
    """
    found = resolve_file(folder, name, errors, required=required, max_bytes=max_bytes)
    if found is None:
        return None
    path, display = found
    fmt: Literal["csv", "parquet"] = "parquet" if path.suffix.lower() == ".parquet" else "csv"
    n_before = len(errors.messages)
    if fmt == "csv":
        expected = [c.name for c in spec if c.required] if not callable(spec) else ["t", "..."]
        names = read_header(path, display, expected, errors)
    else:
        names = _parquet_names(path, display, errors)
    if names is None:
        return None
    cols = spec(names, display, errors) if callable(spec) else spec
    if cols is None or not check_header(names, [c.name for c in cols],
                                        [c.name for c in cols if c.required], display, errors,
                                        hints or {}):
        return None
    by_name = {c.name: c for c in cols}
    present = [by_name[n] for n in names]
    if fmt == "csv":
        data = _read_csv(path, display, names, present, errors)
    else:
        data = _read_parquet(path, display, present, errors, max_reported)
    if data is None or len(errors.messages) > n_before:
        return None
    n_rows = len(next(iter(data.values()))) if data else 0
    raw = RawTable(display, path, fmt, n_rows, data)
    if n_rows == 0 and not allow_empty:
        errors.add(f"{display}: no data rows (only a header)")
        return None
    _check_cells(raw, present, errors, max_reported)
    if C.T in raw.columns:  # every table with a time column: rows strictly increasing in t
        check_increasing(raw, errors, max_reported=max_reported)
    if len(errors.messages) > n_before:
        return None
    return raw


# CSV --------------------------------------------------------------------------------------


def _read_csv(path: Path, display: str, names: list[str], present: list[Column],
              errors: ErrorCollector) -> dict[str, np.ndarray] | None:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    types = {c.name: (pa.string() if c.text else pa.float64()) for c in present}
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=names, skip_rows=1,
                                           block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter=","),
            convert_options=pacsv.ConvertOptions(column_types=types, null_values=[""],
                                                 strings_can_be_null=True,
                                                 quoted_strings_can_be_null=True),
        )
    except (pa.ArrowException, OSError, ValueError):
        # the error path: find every bad cell with its row and line
        if not _diagnose_csv(path, display, names, present, errors):
            return _read_csv_python(path, display, names, present, errors)  # slow, exact
        return None
    out: dict[str, np.ndarray] = {}
    for c in present:
        col = table.column(c.name)
        if c.text:
            out[c.name] = np.array(col.to_pylist(), dtype=object)
        else:
            out[c.name] = col.to_numpy()
    return out


def _diagnose_csv(path: Path, display: str, names: list[str], present: list[Column],
                  errors: ErrorCollector, max_reported: int = MAX_REPORTED) -> bool:
    """Locate the cells pyarrow could not convert, still in C++ (rows of wrong length, text in
    number columns, undecodable bytes there). Returns False when it cannot tell (then the
    pure-Python parser takes over)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    bad_rows: list[tuple[int | None, int, str]] = []

    def invalid_row(row) -> str:
        bad_rows.append((row.number, row.actual_columns, row.text))
        return "skip"

    def read(threads: bool):
        return pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=names, skip_rows=1, use_threads=threads,
                                           block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter=",", invalid_row_handler=invalid_row),
            convert_options=pacsv.ConvertOptions(
                column_types={n: pa.binary() for n in names}, strings_can_be_null=False),
        )

    # pyarrow hands a bad row's text to the handler as str: for bytes that are not UTF-8 it
    # fails and reports that through sys.unraisablehook (a traceback on stderr), then raises.
    # Silence the hook; the raise sends us to the exact Python parser.
    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        table = read(True)
        if bad_rows:  # again single-threaded: the handler then knows the line numbers
            bad_rows.clear()
            table = read(False)
    except (pa.ArrowException, OSError, ValueError):
        return False
    finally:
        sys.unraisablehook = hook
    if bad_rows:
        plain = not _has_blank_lines(path, table.num_rows + len(bad_rows))
        for number, actual, text in bad_rows[:max_reported]:
            where = ("" if number is None else
                     f" row {number - 1} (line {number})" if plain else f" line {number}")
            errors.add(f"{display}{where}: expected {len(names)} fields ({', '.join(names)}), "
                       f"found {actual}: {_cell(text)}")
        if len(bad_rows) > max_reported:
            errors.add(f"{display}: ... and {len(bad_rows) - max_reported} more lines with a "
                       "wrong number of fields")
        return True
    raw = RawTable(display, path, "csv", table.num_rows, {})
    found = False
    for c in present:
        if c.text:
            continue
        col = table.column(c.name)
        ok = pc.match_substring_regex(col, _NUMBER_RE2).to_numpy(zero_copy_only=False)
        bad = np.flatnonzero(~ok)
        for i in bad[:max_reported]:
            cell = col[int(i)].as_py()
            try:
                errors.add(_not_a_number(display, raw.where(int(i)), c.name,
                                         cell.decode("utf-8")))
            except UnicodeDecodeError as exc:
                errors.add(f"{display} {raw.where(int(i))}: {c.name} is not UTF-8 text (byte "
                           f"0x{cell[exc.start]:02x})")
        if len(bad) > max_reported:
            errors.add(f"{display}: ... and {len(bad) - max_reported} more rows where {c.name} "
                       "is not a number")
        found = found or len(bad) > 0
    return found


def _decoded_lines(path: Path, display: str, problems: list[str],
                   line_numbers: list[int]) -> Iterator[str]:
    """Yield the file's lines as text; undecodable lines are reported and skipped."""
    with open(path, "rb") as f:
        for n, raw in enumerate(f, start=1):
            if n == 1 and raw.startswith(b"\xef\xbb\xbf"):
                raw = raw[3:]
            line_numbers[0] = n
            try:
                yield raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                problems.append(f"{display} line {n}: not UTF-8 text (byte "
                                f"0x{raw[exc.start]:02x} at position {exc.start + 1})")
                yield "\n"  # keep the reader's line count in step


def _read_csv_python(path: Path, display: str, names: list[str], present: list[Column],
                     errors: ErrorCollector) -> dict[str, np.ndarray] | None:
    problems: list[str] = []
    line_no = [0]
    values: list[list] = [[] for _ in present]
    reader = csv.reader(_decoded_lines(path, display, problems, line_no))
    row = 0
    try:
        next(reader, None)  # header, checked already
        for rec in reader:
            if len(problems) >= MAX_PARSE_ERRORS:
                break
            if not rec:
                continue
            row += 1
            where = f"row {row} (line {line_no[0]})"
            if len(rec) != len(names):
                problems.append(f"{display} {where}: expected {len(names)} fields "
                                f"({', '.join(names)}), found {len(rec)}")
                continue
            for k, (c, text) in enumerate(zip(present, rec, strict=True)):
                if c.text:
                    values[k].append(text if text != "" else None)
                    continue
                s = text.strip()
                if s == "":
                    values[k].append(math.nan)
                elif _NUMBER.fullmatch(s):
                    values[k].append(float(s))
                else:
                    problems.append(_not_a_number(display, where, c.name, text))
                    values[k].append(math.nan)
    except csv.Error as exc:
        problems.append(f"{display} line {line_no[0]}: cannot parse ({exc})")
    if problems:
        for p in problems[:MAX_PARSE_ERRORS]:
            errors.add(p)
        if len(problems) >= MAX_PARSE_ERRORS:
            errors.add(f"{display}: stopped after the first {MAX_PARSE_ERRORS} problems")
        return None
    return {c.name: (np.array(v, dtype=object) if c.text else np.asarray(v, dtype=np.float64))
            for c, v in zip(present, values, strict=True)}


# Parquet ----------------------------------------------------------------------------------


def _parquet_names(path: Path, display: str, errors: ErrorCollector) -> list[str] | None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return [n.strip() for n in pq.ParquetFile(path).schema_arrow.names]
    except (pa.ArrowException, OSError, ValueError) as exc:
        errors.add(f"{display}: not a readable Parquet file ({_short(exc)})")
        return None


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 120 else text[:117] + "..."


def _read_parquet(path: Path, display: str, present: list[Column], errors: ErrorCollector,
                  max_reported: int) -> dict[str, np.ndarray] | None:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
        raw_names = pf.schema_arrow.names
        table = pf.read(columns=raw_names)
    except (pa.ArrowException, OSError, ValueError) as exc:
        errors.add(f"{display}: not a readable Parquet file ({_short(exc)})")
        return None
    out: dict[str, np.ndarray] = {}
    ok = True
    for c, raw_name in zip(present, raw_names, strict=True):
        col = table.column(raw_name)
        typ = col.type
        if c.text:
            if pa.types.is_string(typ) or pa.types.is_large_string(typ) or \
                    pa.types.is_integer(typ):
                out[c.name] = np.array([None if v is None else str(v)
                                        for v in col.to_pylist()], dtype=object)
            else:
                errors.add(f"{display}: column {c.name!r} has type {typ}: expected text")
                ok = False
            continue
        if pa.types.is_floating(typ) or pa.types.is_integer(typ) or pa.types.is_boolean(typ) \
                or pa.types.is_decimal(typ):
            try:
                col = pc.cast(col, pa.float64())
            except (pa.ArrowException, ValueError) as exc:
                errors.add(f"{display}: column {c.name!r} ({typ}) cannot be read as float64 "
                           f"({_short(exc)})")
                ok = False
                continue
            out[c.name] = col.to_numpy()
        elif pa.types.is_string(typ) or pa.types.is_large_string(typ):
            parsed = _parse_text_numbers(col.to_pylist(), display, c.name, errors, max_reported)
            ok = ok and parsed is not None
            if parsed is not None:
                out[c.name] = parsed
        elif pa.types.is_temporal(typ):
            errors.add(f"{display}: column {c.name!r} has type {typ}: expected float64 seconds "
                       "since [survey].time_origin")
            ok = False
        else:
            errors.add(f"{display}: column {c.name!r} has type {typ}: expected numbers")
            ok = False
    return out if ok else None


def _parse_text_numbers(cells: list, display: str, name: str, errors: ErrorCollector,
                        max_reported: int) -> np.ndarray | None:
    out = np.empty(len(cells))
    bad = 0
    for i, v in enumerate(cells):
        s = "" if v is None else v.strip()
        if s == "":
            out[i] = math.nan
        elif _NUMBER.fullmatch(s):
            out[i] = float(s)
        else:
            bad += 1
            if bad <= max_reported:
                errors.add(_not_a_number(display, f"row {i + 1}", name, v))
    if bad > max_reported:
        errors.add(f"{display}: {name}: {bad - max_reported} more rows are not numbers")
    return None if bad else out


# cell checks ------------------------------------------------------------------------------


def report_rows(raw: RawTable, rows: np.ndarray, message: Callable[[int], str],
                errors: ErrorCollector, *, max_reported: int = MAX_REPORTED,
                what: str = "") -> None:
    """Add ``"{file} {where}: {message(i)}"`` for the first rows, then a count of the rest."""
    rows = np.asarray(rows)
    for i in rows[:max_reported]:
        errors.add(f"{raw.file} {raw.where(int(i))}: {message(int(i))}")
    if len(rows) > max_reported:
        errors.add(f"{raw.file}: ... and {len(rows) - max_reported} more rows{what}")


def _check_cells(raw: RawTable, present: list[Column], errors: ErrorCollector,
                 max_reported: int) -> None:
    for c in present:
        a = raw.columns[c.name]
        if c.text:
            missing = np.flatnonzero([v is None or not str(v).strip() for v in a])
            if c.nan == "never" and len(missing):
                report_rows(raw, missing, lambda i, n=c.name: f"{n} is empty (required)",
                            errors, max_reported=max_reported, what=f" with {c.name} empty")
            continue
        inf = np.flatnonzero(np.isinf(a))
        if len(inf):
            report_rows(raw, inf,
                        lambda i, n=c.name, a=a: f"{n} = {fmt_number(a[i])} is not finite",
                        errors, max_reported=max_reported, what=f" with {c.name} not finite")
        if c.nan == "always":
            continue
        nan = np.isnan(a)
        if c.nan == "first_row":
            nan[:1] = False
        missing = np.flatnonzero(nan)
        if len(missing):
            rule = " (allowed only in row 1)" if c.nan == "first_row" else " (required)"
            report_rows(raw, missing, lambda i, n=c.name, r=rule: f"{n} is empty or NaN{r}",
                        errors, max_reported=max_reported, what=f" with {c.name} missing")


def check_increasing(raw: RawTable, errors: ErrorCollector, *, column: str = C.T,
                     max_reported: int = MAX_REPORTED) -> None:
    """Rows must be strictly increasing in ``t``: duplicated and decreasing stamps are errors."""
    t = raw.columns[column]
    bad = np.flatnonzero(np.diff(t) <= 0.0) + 1
    if not len(bad):
        return

    def msg(i: int) -> str:
        if t[i] == t[i - 1]:
            return (f"{column} = {fmt_number(t[i])} duplicates row {i} (t must be strictly "
                    "increasing)")
        return (f"{column} = {fmt_number(t[i])} is before row {i} ({column} = "
                f"{fmt_number(t[i - 1])}); rows must be sorted by {column}, strictly increasing")
    report_rows(raw, bad, msg, errors, max_reported=max_reported,
                what=f" where {column} does not increase")


def check_positive(raw: RawTable, name: str, unit: str, errors: ErrorCollector,
                   max_reported: int) -> None:
    a = raw.columns.get(name)
    if a is None:
        return
    bad = np.flatnonzero(a <= 0.0)  # NaN compares False: missing optional values pass
    report_rows(raw, bad,
                lambda i: f"{name} = {fmt_number(a[i])} must be positive ({unit}, 1 sigma)",
                errors, max_reported=max_reported, what=f" with {name} <= 0")


def check_range(raw: RawTable, name: str, lo: float, hi: float, unit: str,
                errors: ErrorCollector, max_reported: int) -> None:
    a = raw.columns[name]
    bad = np.flatnonzero((a < lo) | (a > hi))
    report_rows(raw, bad,
                lambda i: f"{name} = {fmt_number(a[i])} is outside [{lo:g}, {hi:g}] {unit}",
                errors, max_reported=max_reported, what=f" with {name} out of range")
