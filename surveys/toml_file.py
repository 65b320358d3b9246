"""Reading a UTF-8 TOML file with every problem reported, not raised.

Shared by the readers of survey.toml (:mod:`vgrav.surveys.schema`), calibration.toml
(:mod:`vgrav.surveys.calibration_file`) and the fixture files (:mod:`vgrav.surveys.fixture`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vgrav.surveys.errors import ErrorCollector

__all__ = ["load_toml"]


def load_toml(path: Path, display: str, errors: ErrorCollector) -> dict[str, Any] | None:
    """Read a UTF-8 TOML file; problems (encoding, syntax, empty file) go to ``errors``."""
    import tomllib

    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):  # a BOM, as some Windows editors write
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        errors.add(f"{display} line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x})")
        return None
    if not text.strip():
        errors.add(f"{display}: empty file")
        return None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        errors.add(f"{display}: TOML syntax error: {exc}")
        return None
