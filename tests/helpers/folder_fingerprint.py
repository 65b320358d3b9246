"""A numeric fingerprint of a simulated survey folder, and its comparison.

Per table column the row count, NaN count, sum and sum of squares; survey.toml and
calibration.toml as parsed values. Two folders whose fingerprints agree to 1e-12 (relative)
hold the same numbers: this pins the simulator's output for a scenario without depending on the
last bit of a platform's math library, as a byte hash would.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np

RTOL = 1e-12


def fingerprint(folder: Path) -> dict:
    """{relative path: {column: [n, n_nan, sum, sum_sq]} or {"toml": document}}."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out: dict = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        if path.suffix == ".toml":
            out[rel] = {"toml": tomllib.loads(path.read_text(encoding="utf-8"))}
            continue
        table = pq.read_table(path) if path.suffix == ".parquet" else pacsv.read_csv(path)
        cols = {}
        for name in table.column_names:
            col = table.column(name)
            try:
                v = col.to_numpy().astype(float)
            except (TypeError, ValueError):
                cols[name] = [len(col), sorted({str(x) for x in col.to_pylist()})]
                continue
            ok = np.isfinite(v)
            cols[name] = [len(v), int((~ok).sum()), float(np.sum(v[ok])),
                          float(np.sum(v[ok] ** 2))]
        out[rel] = cols
    return json.loads(json.dumps(out, default=str))


def differences(a, b, where: str = "") -> list[str]:
    """Where two fingerprints (or parts of them) differ beyond :data:`RTOL`."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}/{k}: only in one" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += differences(a[k], b[k], f"{where}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        if len(a) == 4 and all(isinstance(x, (int, float)) for x in a + b):
            n, nan, s, sq = a
            scale = math.sqrt(max(sq, b[3], 1e-300) * max(n, 1))
            ok = (n == b[0] and nan == b[1] and abs(s - b[2]) <= RTOL * scale
                  and abs(sq - b[3]) <= RTOL * max(abs(sq), 1e-300))
            return [] if ok else [f"{where}: {a} != {b}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += differences(x, y, f"{where}[{i}]")
        return out
    if isinstance(a, float) and isinstance(b, float):
        return [] if abs(a - b) <= RTOL * max(abs(a), abs(b), 1e-300) else [f"{where}: {a} != {b}"]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]
