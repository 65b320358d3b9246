"""Survey-folder tables: CSV/Parquet loading with column, dtype, NaN and time checks.

Each table of SURVEY_FORMAT.md loads into a frozen dataclass of read-only numpy arrays: ``t``
(float64 s since ``[survey].time_origin``) and named arrays with frame suffixes (``_b`` body FRD,
``_d`` DVL frame). Problems are added to an :class:`~vgrav.surveys.errors.ErrorCollector`, one
line each, naming the file, the row and the value.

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
import itertools
import math
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from vgrav.surveys import columns as C
from vgrav.surveys.errors import ErrorCollector

__all__ = [
    "ImuIncrements", "ImuRates", "ImuRedundant", "ImuTable", "DepthTable", "DvlTable",
    "GnssTable", "LinesTable", "SeaSurfaceTable",
]

#: At most this many rows are listed per file and problem; the rest are counted.
MAX_REPORTED = 5
#: The pure-Python fallback parser stops after this many bad cells in one file.
MAX_PARSE_ERRORS = 20

_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*(?:[eE][+-]?[0-9]+)?|\.[0-9]+(?:[eE][+-]?[0-9]+)?"
                     r"|nan|inf|infinity)", re.IGNORECASE)
#: The same grammar for pyarrow's RE2 (a cell may also be empty: a missing value).
_NUMBER_RE2 = (r"^\s*([+-]?([0-9]+\.?[0-9]*([eE][+-]?[0-9]+)?|\.[0-9]+([eE][+-]?[0-9]+)?"
               r"|(?i:nan|inf|infinity)))?\s*$")
_HAS_UNIT = re.compile(r"[+-]?[0-9.]+(?:[eE][+-]?[0-9]+)?\s*[A-Za-z/%°]+")


def _frozen(a: np.ndarray, dtype=np.float64) -> np.ndarray:
    """``a`` as a read-only array (no copy when it already has the dtype)."""
    a = np.array(a, dtype=dtype, copy=None)
    a.flags.writeable = False
    return a


# --------------------------------------------------------------------------------------------
# the tables


@dataclass(frozen=True, eq=False)
class ImuIncrements:
    """``[imu].kind = "increments"``.

    Attributes
    ----------
    t : (N,) s
    dtheta_b : (N, 3) rad, angle increment over (t[i-1], t[i]], body frame FRD.
    dvel_b : (N, 3) m/s, velocity increment (integrated specific force) over (t[i-1], t[i]].
    Index 0 (data row 1) only marks the start time; its increments are set to 0 when the file
    leaves them empty.
    """

    t: np.ndarray
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    file: str = "imu.csv"
    kind: ClassVar[str] = "increments"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuRates:
    """``[imu].kind = "rates"``: ``gyro_b`` (N, 3) rad/s and ``accel_b`` (N, 3) m/s^2 (specific
    force), averaged over (t[i-1], t[i]], body frame FRD. Row 0 as for increments."""

    t: np.ndarray
    gyro_b: np.ndarray
    accel_b: np.ndarray
    file: str = "imu.csv"
    kind: ClassVar[str] = "rates"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuRedundant:
    """``[imu].kind = "redundant"``: ``gyro`` (N, M) rad and ``accel`` (N, K) m/s, each sensor's
    own increment over (t[i-1], t[i]] along its own axis (axes in calibration.toml)."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    file: str = "imu.csv"
    kind: ClassVar[str] = "redundant"

    def __len__(self) -> int:
        return len(self.t)


ImuTable = ImuIncrements | ImuRates | ImuRedundant


@dataclass(frozen=True, eq=False)
class DepthTable:
    """depth.csv: ``depth`` (m, positive down) or ``pressure`` (dbar, sea pressure) per
    ``quantity``; the other one is None. ``sigma`` (m or dbar) or None; NaN rows mean "use
    ``[depth].sigma``"."""

    t: np.ndarray
    quantity: str
    depth: np.ndarray | None
    pressure: np.ndarray | None
    sigma: np.ndarray | None
    file: str = "depth.csv"

    @property
    def values(self) -> np.ndarray:
        """The measured column, whichever quantity it is."""
        return self.depth if self.depth is not None else self.pressure

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class DvlTable:
    """dvl.csv: ``vel_d`` (N, 3) m/s in the DVL frame (NaN allowed where not ``valid``),
    ``valid`` bool (bottom lock), ``sigma`` m/s or None (NaN rows: use ``[dvl].sigma``)."""

    t: np.ndarray
    vel_d: np.ndarray
    valid: np.ndarray
    sigma: np.ndarray | None
    file: str = "dvl.csv"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class GnssTable:
    """gnss.csv: antenna fixes ``lat``, ``lon`` (deg), ``h`` (m, ellipsoidal), ``sigma_enu``
    (N, 3) m; optional ``vel_en`` (N, 2) m/s [east, north] and ``sigma_v`` m/s (NaN: no
    velocity in that row). May have zero rows."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    sigma_enu: np.ndarray
    vel_en: np.ndarray | None = None
    sigma_v: np.ndarray | None = None
    file: str = "gnss.csv"

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class LinesTable:
    """lines.csv, sorted by ``t_start``: ``line_id`` and ``kind`` (str arrays), ``t_start`` and
    ``t_end`` (s). Ranges do not overlap."""

    line_id: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    kind: np.ndarray
    file: str = "lines.csv"

    def __len__(self) -> int:
        return len(self.line_id)


@dataclass(frozen=True, eq=False)
class SeaSurfaceTable:
    """The sea-surface-height file named by ``[survey].sea_surface_height``: points ``lon``,
    ``lat`` (deg) with ``ssh`` (m above the ellipsoid)."""

    lon: np.ndarray
    lat: np.ndarray
    ssh: np.ndarray
    file: str = ""

    def __len__(self) -> int:
        return len(self.ssh)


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
                 required: bool = True) -> tuple[Path, str] | None:
    """Find ``name`` in ``folder``, or the same table in the other format (.csv <-> .parquet).

    Returns (path, display name relative to the folder) or None (an error is recorded unless the
    file is optional and absent).
    """
    given = folder / name
    suffix = given.suffix.lower()
    other = given.with_suffix(".parquet" if suffix == ".csv" else ".csv")
    present = [p for p in (given, other) if p.exists()]
    display = _display(folder, given)
    if len(present) == 2:
        errors.add(f"{display}: both {display} and {_display(folder, other)} exist "
                   "(the same table in two formats): keep one")
        return None
    if not present:
        if required:
            errors.add(f"{display}: missing file (also looked for {_display(folder, other)})")
        return None
    path = present[0]
    if not path.is_file():
        errors.add(f"{_display(folder, path)}: not a regular file")
        return None
    return path, _display(folder, path)


def _display(folder: Path, path: Path) -> str:
    try:
        return path.relative_to(folder).as_posix()
    except ValueError:
        return str(path)


def _fmt(x: float) -> str:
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


def _read_header(path: Path, display: str, expected: Sequence[str],
                 errors: ErrorCollector) -> list[str] | None:
    with open(path, "rb") as f:
        first = f.readline(1 << 20)
    if not first.strip(b"\r\n\t "):
        what = "empty file" if not first else "line 1 (the header) is empty"
        errors.add(f"{display}: {what}; expected a header row with columns "
                   f"{', '.join(expected)}")
        return None
    if first.startswith(b"\xef\xbb\xbf"):
        first = first[3:]
    try:
        text = first.decode("utf-8")
    except UnicodeDecodeError as exc:
        errors.add(f"{display} line 1: not UTF-8 text (byte 0x{first[exc.start]:02x} at "
                   f"position {exc.start + 1})")
        return None
    if any(ord(ch) < 32 and ch not in "\t\r\n" for ch in text):
        errors.add(f"{display} line 1: binary data, not a CSV header (expected "
                   f"{', '.join(expected)})")
        return None
    try:
        names = next(csv.reader([text.rstrip("\r\n")]), [])
    except csv.Error as exc:
        errors.add(f"{display} line 1: cannot parse the header ({exc})")
        return None
    return [n.strip() for n in names]


def _check_header(names: Sequence[str], spec: Sequence[Column], display: str,
                  errors: ErrorCollector, hints: dict[str, str]) -> bool:
    ok = True
    allowed = [c.name for c in spec]
    seen: set[str] = set()
    for k, name in enumerate(names, start=1):
        if not name:
            errors.add(f"{display}: header column {k} has no name")
            ok = False
        elif name in seen:
            errors.add(f"{display}: column {name!r} appears twice in the header")
            ok = False
        elif name not in allowed:
            hint = hints.get(name, f"expected columns: {', '.join(allowed)}")
            errors.add(f"{display}: unknown column {_cell(name)} ({hint})")
            ok = False
        seen.add(name)
    for c in spec:
        if c.required and c.name not in seen:
            errors.add(f"{display}: missing column {c.name!r}")
            ok = False
    return ok


def read_raw(folder: Path, name: str, spec: Sequence[Column] | Callable[..., Sequence[Column]],
             errors: ErrorCollector, *, required: bool = True, allow_empty: bool = False,
             hints: dict[str, str] | None = None,
             max_reported: int = MAX_REPORTED) -> RawTable | None:
    """Read one table (CSV or Parquet) and check its header and cell values.

    Parameters
    ----------
    folder, name : the survey folder and the file name given in survey.toml (or the default).
    spec : the columns, or a callable ``spec(names, display, errors)`` that derives them from
        the header (redundant IMU); it returns None when the header is unusable.
    required : a missing file is an error (otherwise None is returned silently).
    allow_empty : a header without data rows is accepted.
    hints : extra text for an unknown column (e.g. a depth/pressure mix-up).

    Returns
    -------
    RawTable or None
        None when the file could not be read; every problem is in ``errors``.
    """
    found = resolve_file(folder, name, errors, required=required)
    if found is None:
        return None
    path, display = found
    fmt: Literal["csv", "parquet"] = "parquet" if path.suffix.lower() == ".parquet" else "csv"
    n_before = len(errors.messages)
    if fmt == "csv":
        expected = [c.name for c in spec if c.required] if not callable(spec) else ["t", "..."]
        names = _read_header(path, display, expected, errors)
    else:
        names = _parquet_names(path, display, errors)
    if names is None:
        return None
    cols = spec(names, display, errors) if callable(spec) else spec
    if cols is None or not _check_header(names, cols, display, errors, hints or {}):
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
            report_rows(raw, inf, lambda i, n=c.name, a=a: f"{n} = {_fmt(a[i])} is not finite",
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
            return f"{column} = {_fmt(t[i])} duplicates row {i} (t must be strictly increasing)"
        return (f"{column} = {_fmt(t[i])} is before row {i} ({column} = {_fmt(t[i - 1])}); "
                f"rows must be sorted by {column}, strictly increasing")
    report_rows(raw, bad, msg, errors, max_reported=max_reported,
                what=f" where {column} does not increase")


def _check_positive(raw: RawTable, name: str, unit: str, errors: ErrorCollector,
                    max_reported: int) -> None:
    a = raw.columns.get(name)
    if a is None:
        return
    bad = np.flatnonzero(a <= 0.0)  # NaN compares False: missing optional values pass
    report_rows(raw, bad, lambda i: f"{name} = {_fmt(a[i])} must be positive ({unit}, 1 sigma)",
                errors, max_reported=max_reported, what=f" with {name} <= 0")


def _check_range(raw: RawTable, name: str, lo: float, hi: float, unit: str,
                 errors: ErrorCollector, max_reported: int) -> None:
    a = raw.columns[name]
    bad = np.flatnonzero((a < lo) | (a > hi))
    report_rows(raw, bad, lambda i: f"{name} = {_fmt(a[i])} is outside [{lo:g}, {hi:g}] {unit}",
                errors, max_reported=max_reported, what=f" with {name} out of range")


# --------------------------------------------------------------------------------------------
# the table builders


def _imu_columns(kind: str, names: Sequence[str], display: str,
                 errors: ErrorCollector) -> list[Column] | None:
    if kind == "increments":
        fixed = C.IMU_INCREMENTS
    elif kind == "rates":
        fixed = C.IMU_RATES
    else:
        ng = _numbered(names, "gyro", display, errors)
        na = _numbered(names, "accel", display, errors)
        if ng is None or na is None:
            return None
        fixed = C.imu_redundant(ng, na)
    return [Column(C.T)] + [Column(n, nan="first_row") for n in fixed[1:]]


def _numbered(names: Sequence[str], prefix: str, display: str,
              errors: ErrorCollector) -> int | None:
    pat = re.compile(rf"{prefix}_([0-9]+)")
    nums = sorted(int(m.group(1)) for n in names if (m := pat.fullmatch(n)))
    if not nums:
        errors.add(f"{display}: no {prefix}_1 .. {prefix}_N columns ([imu].kind = "
                   '"redundant")')
        return None
    if nums != list(range(1, len(nums) + 1)):
        missing = sorted(set(range(1, max(nums) + 1)) - set(nums))
        errors.add(f"{display}: {prefix} columns must be numbered 1 .. N without gaps "
                   f"(missing {', '.join(f'{prefix}_{k}' for k in missing) or 'none'})")
        return None
    return len(nums)


def load_imu(folder: Path, name: str, kind: str, errors: ErrorCollector, *,
             max_reported: int = MAX_REPORTED) -> ImuTable | None:
    """imu.csv / imu.parquet of the given ``[imu].kind``."""
    hints = {}
    if kind != "increments":
        hints.update(dict.fromkeys(C.IMU_INCREMENTS[1:], 'an increments column: [imu].kind = '
                                   '"increments"?'))
    if kind != "rates":
        hints.update(dict.fromkeys(C.IMU_RATES[1:], 'a rates column: [imu].kind = "rates"?'))
    raw = read_raw(folder, name, lambda n, d, e: _imu_columns(kind, n, d, e), errors,
                   hints=hints, max_reported=max_reported)
    if raw is None:
        return None
    cols = raw.columns
    names = [n for n in cols if n != C.T]
    for n in names:  # row 1 only marks the start time
        if np.isnan(cols[n][0]):
            cols[n] = cols[n].copy()
            cols[n][0] = 0.0
    t = _frozen(cols[C.T])

    def stack(keys: Sequence[str]) -> np.ndarray:
        return _frozen(np.column_stack([cols[k] for k in keys]))

    if kind == "increments":
        return ImuIncrements(t, stack(C.IMU_INCREMENTS[1:4]), stack(C.IMU_INCREMENTS[4:7]),
                             file=raw.file)
    if kind == "rates":
        return ImuRates(t, stack(C.IMU_RATES[1:4]), stack(C.IMU_RATES[4:7]), file=raw.file)
    gyro = sorted((n for n in names if n.startswith("gyro_")), key=lambda s: int(s[5:]))
    accel = sorted((n for n in names if n.startswith("accel_")), key=lambda s: int(s[6:]))
    return ImuRedundant(t, stack(gyro), stack(accel), file=raw.file)


def load_depth(folder: Path, name: str, quantity: str, errors: ErrorCollector, *,
               max_reported: int = MAX_REPORTED) -> DepthTable | None:
    """depth.csv: ``t`` plus ``depth`` (m) or ``pressure`` (dbar) per ``[depth].quantity``."""
    fixed = C.DEPTH_DEPTH if quantity == "depth" else C.DEPTH_PRESSURE
    other = "pressure" if quantity == "depth" else "depth"
    spec = [Column(n) for n in fixed] + [Column(n, required=False, nan="always")
                                         for n in C.DEPTH_OPTIONAL]
    hint = (f'[depth].quantity is "{quantity}"; set quantity = "{other}" if the file holds '
            f"{'sea pressure in dbar' if other == 'pressure' else 'depth in m'}")
    raw = read_raw(folder, name, spec, errors, hints={other: hint}, max_reported=max_reported)
    if raw is None:
        return None
    n_before = len(errors.messages)
    _check_positive(raw, "sigma", "m" if quantity == "depth" else "dbar", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    values = _frozen(raw.columns[quantity])
    sigma = raw.columns.get("sigma")
    return DepthTable(_frozen(raw.columns[C.T]), quantity,
                      values if quantity == "depth" else None,
                      values if quantity == "pressure" else None,
                      None if sigma is None else _frozen(sigma), file=raw.file)


def load_dvl(folder: Path, name: str, errors: ErrorCollector, *,
             max_reported: int = MAX_REPORTED) -> DvlTable | None:
    """dvl.csv: velocity fields may be empty where ``valid`` = 0, never where it is 1."""
    spec = [Column(C.T), *(Column(n, nan="always") for n in ("vx", "vy", "vz")),
            Column("valid"), Column("sigma", required=False, nan="always")]
    raw = read_raw(folder, name, spec, errors, max_reported=max_reported)
    if raw is None:
        return None
    n_before = len(errors.messages)
    valid = raw.columns["valid"]
    bad = np.flatnonzero((valid != 0.0) & (valid != 1.0))
    report_rows(raw, bad, lambda i: f"valid = {_fmt(valid[i])} must be 0 or 1", errors,
                max_reported=max_reported, what=" with valid not 0 or 1")
    ok = valid == 1.0
    for n in ("vx", "vy", "vz"):
        missing = np.flatnonzero(ok & np.isnan(raw.columns[n]))
        report_rows(raw, missing, lambda i, n=n: f"{n} is empty or NaN but valid = 1", errors,
                    max_reported=max_reported, what=f" with {n} missing where valid = 1")
    _check_positive(raw, "sigma", "m/s", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    sigma = raw.columns.get("sigma")
    vel = np.column_stack([raw.columns[n] for n in ("vx", "vy", "vz")])
    return DvlTable(_frozen(raw.columns[C.T]), _frozen(vel), _frozen(ok, dtype=bool),
                    None if sigma is None else _frozen(sigma), file=raw.file)


def load_gnss(folder: Path, name: str, errors: ErrorCollector, *,
              max_reported: int = MAX_REPORTED) -> GnssTable | None:
    """gnss.csv: fixes with sigmas (may be empty apart from its header)."""
    spec = [Column(n) for n in C.GNSS] + [Column(n, required=False, nan="always")
                                          for n in C.GNSS_OPTIONAL]
    raw = read_raw(folder, name, spec, errors, allow_empty=True, max_reported=max_reported)
    if raw is None:
        return None
    n_before = len(errors.messages)
    cols = raw.columns
    _check_range(raw, "lat", -90.0, 90.0, "deg", errors, max_reported)
    _check_range(raw, "lon", -180.0, 360.0, "deg", errors, max_reported)
    for n in ("sigma_east", "sigma_north", "sigma_up", "sigma_v"):
        _check_positive(raw, n, "m/s" if n == "sigma_v" else "m", errors, max_reported)
    has_v = [n in cols for n in ("v_east", "v_north")]
    vel = sig_v = None
    if any(has_v):
        if not all(has_v):
            errors.add(f"{raw.file}: columns v_east and v_north come together (found only "
                       f"{'v_east' if has_v[0] else 'v_north'})")
        elif "sigma_v" not in cols:
            errors.add(f"{raw.file}: columns v_east, v_north need a sigma_v column (m/s)")
        else:
            ve, vn, sv = cols["v_east"], cols["v_north"], cols["sigma_v"]
            half = np.flatnonzero(np.isnan(ve) != np.isnan(vn))
            report_rows(raw, half, lambda i: "v_east and v_north must be both given or both "
                        "empty", errors, max_reported=max_reported)
            nosig = np.flatnonzero(~np.isnan(ve) & np.isnan(sv))
            report_rows(raw, nosig, lambda i: "velocity given with empty sigma_v", errors,
                        max_reported=max_reported)
            vel, sig_v = _frozen(np.column_stack([ve, vn])), _frozen(sv)
    elif "sigma_v" in cols:
        errors.add(f"{raw.file}: column sigma_v without v_east, v_north")
    if len(errors.messages) > n_before:
        return None
    sig = np.column_stack([cols[n] for n in ("sigma_east", "sigma_north", "sigma_up")])
    return GnssTable(_frozen(cols[C.T]), _frozen(cols["lat"]), _frozen(cols["lon"]),
                     _frozen(cols["h"]), _frozen(sig), vel, sig_v, file=raw.file)


def load_lines(folder: Path, name: str, errors: ErrorCollector, *,
               max_reported: int = MAX_REPORTED) -> LinesTable | None:
    """lines.csv (optional): returns None when absent or bad (see ``errors``)."""
    spec = [Column("line_id", text=True), Column("t_start"), Column("t_end"),
            Column("kind", text=True)]
    raw = read_raw(folder, name, spec, errors, required=False, allow_empty=True,
                   max_reported=max_reported)
    if raw is None:
        return None
    n_before = len(errors.messages)
    cols = raw.columns
    ids = np.array([str(v).strip() for v in cols["line_id"]], dtype=object)
    kinds = np.array([str(v).strip() for v in cols["kind"]], dtype=object)
    t0, t1 = cols["t_start"], cols["t_end"]
    bad = np.flatnonzero([k not in C.LINE_KINDS for k in kinds])
    report_rows(raw, bad, lambda i: f"kind = {kinds[i]!r} is not one of "
                f"{', '.join(C.LINE_KINDS)}", errors, max_reported=max_reported)
    bad = np.flatnonzero(t1 <= t0)
    report_rows(raw, bad, lambda i: f"t_end = {_fmt(t1[i])} must be after t_start = {_fmt(t0[i])}",
                errors, max_reported=max_reported)
    first: dict[str, int] = {}
    for i, lid in enumerate(ids):
        if lid in first:
            errors.add(f"{raw.file} {raw.where(i)}: line_id = {lid!r} repeats row "
                       f"{first[lid] + 1}")
        first.setdefault(lid, i)
    order = np.argsort(t0, kind="stable")
    for a, b in itertools.pairwise(order):
        if t0[b] < t1[a]:
            errors.add(f"{raw.file} {raw.where(int(b))}: line {ids[b]!r} ({_fmt(t0[b])} .. "
                       f"{_fmt(t1[b])}) overlaps line {ids[a]!r} of {raw.where(int(a))} "
                       f"({_fmt(t0[a])} .. {_fmt(t1[a])})")
    if len(errors.messages) > n_before:
        return None
    return LinesTable(_frozen(ids[order], dtype=str), _frozen(t0[order]), _frozen(t1[order]),
                      _frozen(kinds[order], dtype=str), file=raw.file)


def load_sea_surface(folder: Path, name: str, errors: ErrorCollector, *,
                     max_reported: int = MAX_REPORTED) -> SeaSurfaceTable | None:
    """The ``[survey].sea_surface_height`` file: ``lon, lat, ssh`` (deg, deg, m)."""
    raw = read_raw(folder, name, [Column("lon"), Column("lat"), Column("ssh")], errors,
                   max_reported=max_reported)
    if raw is None:
        return None
    n_before = len(errors.messages)
    _check_range(raw, "lat", -90.0, 90.0, "deg", errors, max_reported)
    _check_range(raw, "lon", -180.0, 360.0, "deg", errors, max_reported)
    if len(errors.messages) > n_before:
        return None
    c = raw.columns
    return SeaSurfaceTable(_frozen(c["lon"]), _frozen(c["lat"]), _frozen(c["ssh"]),
                           file=raw.file)
