"""Reading a UTF-8 TOML file with every problem reported, not raised.

Shared by the readers of survey.toml (:mod:`vgrav.surveys.schema`), calibration.toml
(:mod:`vgrav.surveys.calibration_file`) and the fixture files (:mod:`vgrav.surveys.fixture`).
Only a regular file is read (a named pipe or a device is named as what it is and never read
from), and at most ``max_bytes`` of it: a larger file is refused
(:func:`vgrav.surveys.folder_files.read_bounded`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.folder_files import read_bounded_text

__all__ = ["MAX_TOML_BYTES", "load_toml"]

#: Bytes: the largest TOML file read. survey.toml is about 1 kB, a calibration.toml of 64
#: sensors about 10 kB; a megabyte is no configuration file (the default of
#: :attr:`~vgrav.surveys.check_options.CheckOptions.max_toml_bytes`).
MAX_TOML_BYTES = 2**20


def load_toml(path: Path, display: str, errors: ErrorCollector, *,
              max_bytes: int = MAX_TOML_BYTES) -> dict[str, Any] | None:
    """Read a UTF-8 TOML file; problems (not a regular file, too large, encoding, syntax, empty
    file) go to ``errors``, one line each starting with ``display``."""
    import tomllib

    text = read_bounded_text(path, max_bytes, display, errors)
    if text is None:
        return None
    if not text.strip():
        errors.add(f"{display}: empty file")
        return None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        errors.add(f"{display}: TOML syntax error: {exc}")
        return None
    except RecursionError:  # e.g. thousands of nested arrays
        errors.add(f"{display}: TOML nesting too deep to read")
        return None
    except ValueError:  # Python's limit on integer literals (4300 digits)
        errors.add(f"{display}: a TOML number with too many digits to read")
        return None
