"""The ``crossovers.csv`` product: writing and reading the crossover table.

The table is :func:`vgrav.pipeline.crossovers.coe.crossover_errors`' output: the contract's
columns (:data:`vgrav.surveys.columns.CROSSOVERS`) first, then the compatible extensions
(:data:`vgrav.pipeline.crossovers.coe.EXTRA_COLUMNS`, described in that module); readers must
ignore columns they do not know.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import EXTRA_COLUMNS, ordered_columns
from vgrav.reports.products import make_readable
from vgrav.surveys.atomic import atomic_path
from vgrav.surveys.columns import CROSSOVER_STAGES, CROSSOVERS
from vgrav.surveys.errors import ErrorCollector, InputError

__all__ = ["read_crossovers", "write_crossovers"]


def write_crossovers(path: str | os.PathLike, table: pd.DataFrame) -> Path:
    """Write ``crossovers.csv`` atomically (contract columns first, then the extensions).

    Missing contract columns are written empty; ``touch`` is written as 0/1.
    """
    path = Path(path)
    out = table.copy()
    for c in CROSSOVERS:
        if c not in out.columns:
            out[c] = np.nan
    if "touch" in out.columns:
        out["touch"] = out["touch"].fillna(False).astype(bool).astype(int)
    out = out[ordered_columns(out.columns)]
    with atomic_path(path) as tmp:
        out.to_csv(tmp, index=False, float_format="%.12g", na_rep="")
        make_readable(tmp)
    return path


_NUMERIC = ("t_a", "t_b", "lat", "lon", "dg_a", "dg_b", "coe_dg", "coe_xi", "coe_eta")


def read_crossovers(path: str | os.PathLike, *,
                    stages: Sequence[str] = CROSSOVER_STAGES) -> pd.DataFrame:
    """Read and check ``crossovers.csv``.

    Raises
    ------
    InputError
        Missing columns, a stage other than ``stages``, a non-numeric value, an empty line id;
        every problem names the file, the row (1-based data row, header is row 0) and the value.
    """
    path = Path(path)
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read crossovers table: {exc}") from None
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: empty file, expected header {','.join(CROSSOVERS)}") from None
    errors = ErrorCollector()
    missing = [c for c in CROSSOVERS if c not in raw.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    table = pd.DataFrame(index=raw.index)
    for c in raw.columns:
        if c in ("line_a", "line_b", "stage"):
            table[c] = raw[c].str.strip().astype("string")
        else:
            table[c] = raw[c]
    for c in ("line_a", "line_b"):
        bad = table[c] == ""
        for r in np.flatnonzero(bad.to_numpy())[:5]:
            errors.add(f"{path}: row {r + 1}, column {c}: empty line id")
    bad_stage = ~table["stage"].isin(list(stages))
    for r in np.flatnonzero(bad_stage.to_numpy())[:5]:
        errors.add(f"{path}: row {r + 1}, column stage: {table['stage'].iloc[r]!r} is not one "
                   f"of {', '.join(stages)}")
    numeric = [c for c in raw.columns if c in _NUMERIC or c in EXTRA_COLUMNS
               or (c.endswith(("_a", "_b")) and c not in ("line_a", "line_b"))]
    for c in numeric:
        text = raw[c].str.strip()
        values = pd.to_numeric(text.where(text != "", None), errors="coerce")
        bad = values.isna() & (text != "")
        for r in np.flatnonzero(bad.to_numpy())[:5]:
            errors.add(f"{path}: row {r + 1}, column {c}: {raw[c].iloc[r]!r} is not a number")
        table[c] = values.astype(float)
    errors.raise_if_any()
    if "crossing_id" in table.columns:
        cid = table["crossing_id"]
        if cid.notna().all():
            table["crossing_id"] = cid.astype(np.int64)
    else:
        # older files: rows of one crossing share lines and times
        key = table[["line_a", "line_b", "t_a", "t_b"]].astype(str).agg("|".join, axis=1)
        table["crossing_id"] = pd.factorize(key)[0].astype(np.int64)
    if "touch" in table.columns:
        table["touch"] = table["touch"].fillna(0).astype(bool)
    return table[ordered_columns(table.columns)]
