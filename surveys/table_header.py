"""The header row of a CSV table: read with a bound, decoded, and checked against the table's
columns, without echoing anything that is not a column name.

Used by :mod:`vgrav.surveys.table_reader`. A header cell is quoted in a message only when it
looks like a column name (:data:`COLUMN_NAME`); another file's line in its place (a link to a
system file, binary data) is reported by position and length. A header of which most columns
are unknown (the file of another table) is one message, not one per column.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from pathlib import Path

from vgrav.surveys.errors import ErrorCollector

__all__ = ["COLUMN_NAME", "check_header", "read_header"]

#: What a header cell must look like to be quoted in a message: a name that someone could
#: have meant as a column (letters, digits, and ``_ -.()[]/`` and spaces, at most 40
#: characters). Anything else (a line of another file, binary data) is reported by its position
#: and length only, so that no file's content is echoed.
COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_ .()\[\]/-]{0,39}")


def read_header(path: Path, display: str, expected: Sequence[str],
                errors: ErrorCollector) -> list[str] | None:
    """The header's column names (stripped), from at most the first MiB of the file; None
    (with the problem in ``errors``) for an empty, undecodable or binary header."""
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


def check_header(names: Sequence[str], allowed: Sequence[str], required: Sequence[str],
                 display: str, errors: ErrorCollector, hints: dict[str, str]) -> bool:
    """Check the column names of a header against the table's ``allowed`` columns (in spec
    order) and its ``required`` ones; every problem to ``errors``. Returns True when usable."""
    unknown = [(k, n) for k, n in enumerate(names, start=1) if n and n not in allowed]
    if len(unknown) >= 3 and 2 * len(unknown) > len(names):
        _other_table(names, allowed, required, unknown, display, errors, hints)
        return False
    ok = True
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
            if COLUMN_NAME.fullmatch(name):
                errors.add(f"{display}: unknown column {name!r} ({hint})")
            else:  # not a column name: the file's content is not echoed
                errors.add(f"{display}: header column {k} is not a column name ({len(name)} "
                           f"characters; expected columns: {', '.join(allowed)})")
            ok = False
        seen.add(name)
    for name in required:
        if name not in seen:
            errors.add(f"{display}: missing column {name!r}")
            ok = False
    return ok


def _other_table(names: Sequence[str], allowed: Sequence[str], required: Sequence[str],
                 unknown: list[tuple[int, str]], display: str, errors: ErrorCollector,
                 hints: dict[str, str]) -> None:
    """Most of the header is unknown: one line for the whole header (the file of another
    table, or of another kind), not one per column."""
    shown = [n if COLUMN_NAME.fullmatch(n) else f"<column {k}>" for k, n in unknown]
    listed = ", ".join(shown[:4]) + (f", ... ({len(shown)} in all)" if len(shown) > 4 else "")
    missing = [n for n in required if n not in names]
    told = {hints.get(n) for _, n in unknown}
    hint = told.pop() if len(told) == 1 and None not in told else "the file of another table?"
    errors.add(f"{display}: {len(unknown)} of the {len(names)} header columns are unknown "
               f"({listed})" + (f" and {', '.join(missing)} missing" if missing else "")
               + f": {hint} (expected columns: {', '.join(allowed)})")
