"""Hashes that decide whether a saved contribution still holds: the survey folder's files,
the processing configuration and the field layout."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

__all__ = ["config_hash", "contribution_key", "folder_hash"]

#: folders inside a survey folder that are not its data
_SKIP = {"products", "__pycache__"}


def folder_hash(folder: str | Path) -> str:
    """SHA-256 over the relative paths and contents of the survey folder's files (its
    ``products`` folder and hidden files left out)."""
    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder)
        if (not path.is_file() or rel.parts[0] in _SKIP
                or any(p.startswith(".") for p in rel.parts)):
            continue
        h.update(str(rel.as_posix()).encode() + b"\0")
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()[:16]


def _plain(obj):
    if dataclasses.is_dataclass(obj):
        return {k: _plain(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    return obj


def config_hash(config) -> str:
    """A hash of the processing configuration (every setting)."""
    text = json.dumps(_plain(config), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def contribution_key(survey: str, config: str, layout: str) -> str:
    return f"survey {survey} config {config} layout {layout}"
