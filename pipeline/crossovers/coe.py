"""Crossover errors (COE): the along-track values of two lines differenced at their crossings.

Sign convention: at a crossover of ``line_a`` (the earlier pass) and ``line_b`` (the later pass)

    coe_dg = dg_a - dg_b,   coe_xi = xi_a - xi_b,   coe_eta = eta_a - eta_b

in mGal (dg) and arcseconds (xi, eta), with each value linearly interpolated in time on its own
line at ``t_a`` resp. ``t_b`` (:func:`values_at`). A line biased by +1 mGal therefore has COE
+1 mGal where it is line_a and -1 mGal where it is line_b.

Stages: ``raw`` is each line processed on its own (no crossover coupling), ``adjusted`` the joint
solution. Both stages are evaluated at the same crossings (found on the adjusted track), so a raw
and an adjusted row with the same ``crossing_id`` describe the same point.

The table of :func:`crossover_errors` (written as ``crossovers.csv`` by
:mod:`vgrav.reports.crossovers_csv`) holds the contract's columns
(:data:`vgrav.surveys.columns.CROSSOVERS`) first, then these compatible extensions
(:data:`EXTRA_COLUMNS`; readers must ignore columns they do not know):

``crossing_id``   integer, the same for the raw and adjusted rows of one crossing
``xi_a, xi_b, eta_a, eta_b``   the deflections on each line (arcsec)
``x, y``          crossing point in the product CRS (m)
``heading_a, heading_b``   course over ground of each line at the crossing (deg from true north)
``angle``         acute crossing angle (deg)
``dist_a, dist_b``   along-track distance of the crossing from the start of each line (m)
``touch``         1 if the crossing lies on an end state of either line, else 0
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from vgrav.surveys.columns import CROSSOVERS

__all__ = ["COMPONENTS", "UNITS", "EXTRA_COLUMNS", "values_at", "crossover_errors",
           "ordered_columns"]

COMPONENTS = ("dg", "xi", "eta")
UNITS = {"dg": "mGal", "xi": "arcsec", "eta": "arcsec"}
EXTRA_COLUMNS = ("crossing_id", "xi_a", "xi_b", "eta_a", "eta_b", "x", "y",
                 "heading_a", "heading_b", "angle", "dist_a", "dist_b", "touch")
_GEOMETRY = ("x", "y", "lat", "lon", "heading_a", "heading_b", "angle", "dist_a", "dist_b", "touch")


def values_at(track: pd.DataFrame, line_ids: Sequence, times: Sequence[float],
              columns: Sequence[str]) -> dict[str, np.ndarray]:
    """Along-track values of ``columns`` on the given lines at the given times.

    Parameters
    ----------
    track : DataFrame
        Columns ``t``, ``line_id`` and ``columns``.
    line_ids, times : array_like
        One query per element: the line and the time (s).

    Returns
    -------
    dict of str to ndarray
        Linear interpolation in time within each line; NaN where the line is absent from
        ``track``, the time lies outside the line's span, or the column is missing.
    """
    line_ids = pd.Series(np.asarray(line_ids, dtype=object)).astype("string").to_numpy()
    times = np.asarray(times, dtype=float)
    out = {c: np.full(times.size, np.nan) for c in columns}
    if times.size == 0:
        return out
    present = [c for c in columns if c in track.columns]
    ids = track["line_id"].astype("string")
    for line, rows in track.groupby(ids, sort=False).indices.items():
        query = np.flatnonzero(line_ids == line)
        if query.size == 0:
            continue
        sub = track.iloc[rows]
        t_line = sub["t"].to_numpy(dtype=float)
        srt = np.argsort(t_line, kind="stable")
        t_line = t_line[srt]
        for c in present:
            v = sub[c].to_numpy(dtype=float)[srt]
            ok = np.isfinite(v) & np.isfinite(t_line)
            if ok.sum() < 2:
                continue
            out[c][query] = np.interp(times[query], t_line[ok], v[ok], left=np.nan, right=np.nan)
    return out


def crossover_errors(crossings: pd.DataFrame, stages: Mapping[str, pd.DataFrame], *,
                     components: Sequence[str] = COMPONENTS) -> pd.DataFrame:
    """Crossover errors of every stage at the given crossings.

    Parameters
    ----------
    crossings : DataFrame
        Output of :func:`vgrav.pipeline.crossovers.crossings.find_crossings` (at least ``line_a,
        line_b, t_a, t_b``; other geometry columns are carried over when present).
    stages : mapping of str to DataFrame
        Along-track tables by stage name (``raw``, ``adjusted``), each with ``t``, ``line_id``
        and the component columns. A stage missing a component gives NaN for it.
    components : sequence of str
        Along-track quantities to difference.

    Returns
    -------
    DataFrame
        One row per crossing and stage: the contract columns, then :data:`EXTRA_COLUMNS`.
    """
    parts = []
    n = len(crossings)
    for stage, track in stages.items():
        va = values_at(track, crossings["line_a"], crossings["t_a"], components)
        vb = values_at(track, crossings["line_b"], crossings["t_b"], components)
        part = pd.DataFrame({
            "line_a": crossings["line_a"].astype("string").to_numpy(),
            "line_b": crossings["line_b"].astype("string").to_numpy(),
            "t_a": crossings["t_a"].to_numpy(dtype=float),
            "t_b": crossings["t_b"].to_numpy(dtype=float),
        })
        for c in components:
            part[f"{c}_a"] = va[c]
            part[f"{c}_b"] = vb[c]
            part[f"coe_{c}"] = va[c] - vb[c]
        part["stage"] = stage
        part["crossing_id"] = np.arange(n, dtype=np.int64)
        for g in _GEOMETRY:
            part[g] = crossings[g].to_numpy() if g in crossings.columns else np.nan
        parts.append(part)
    if not parts:
        return _empty_table()
    table = pd.concat(parts, ignore_index=True)
    table["line_a"] = table["line_a"].astype("string")
    table["line_b"] = table["line_b"].astype("string")
    if "touch" in table.columns:
        table["touch"] = table["touch"].fillna(False).astype(bool)
    return table[ordered_columns(table.columns)]


def ordered_columns(columns) -> list[str]:
    """The contract's columns first, then :data:`EXTRA_COLUMNS`, then the rest (given order)."""
    lead = [c for c in CROSSOVERS if c in columns]
    extra = [c for c in EXTRA_COLUMNS if c in columns and c not in lead]
    rest = [c for c in columns if c not in lead and c not in extra]
    return lead + extra + rest


def _empty_table() -> pd.DataFrame:
    cols = {c: pd.Series(dtype=float) for c in (*CROSSOVERS, *EXTRA_COLUMNS)}
    table = pd.DataFrame(cols)
    for c in ("line_a", "line_b", "stage"):
        table[c] = table[c].astype("string")
    table["crossing_id"] = table["crossing_id"].astype(np.int64)
    table["touch"] = table["touch"].astype(bool)
    return table


