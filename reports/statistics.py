"""Crossover statistics: the numbers a survey is judged by.

Definitions (``e`` are the finite crossover errors of one stage and component, ``n`` of them):

* ``mean = sum(e) / n``; ``std`` the sample standard deviation (``n - 1`` in the denominator,
  NaN for n < 2); ``rms = sqrt(sum(e**2) / n)``; ``min``, ``max``; ``median_abs``.
* ``internal_accuracy = rms / sqrt(2)``: a crossover error is the difference of two independent
  measurements of the same quantity with equal error, so one measurement's error is 1/sqrt(2) of
  the difference's. It is an *internal* measure: errors common to both passes (a map-wide offset,
  a smooth field error seen the same way twice) do not show.
* Per line: the COEs involving the line, each oriented "this line minus the other" (sign flipped
  where the line is ``line_b``); ``mean`` over the crossings with other lines (self-crossings have
  no bias meaning), ``rms`` over all its crossings including self-crossings (``n_self``).
  ``bias`` (offset-only levelling) and ``drift`` (offset + drift levelling) come from the
  least-squares levelling of that stage (:mod:`vgrav.pipeline.crossovers.levelling`): the line's
  error relative to the network (mean datum).
* Flags: a crossover is flagged where ``|coe| > threshold``; a component without an explicit
  threshold uses ``n_sigma`` times the robust standard deviation (1.4826 median absolute deviation)
  of that stage's errors.
* Repeat lines: two lines repeat when they follow the same path (within ``tolerance`` metres over
  at least ``min_overlap`` of the shorter line and ``min_length`` metres). Their difference
  ``value_a - value_b`` (a the earlier line) is taken at every state of b on the common stretch,
  with a's value interpolated at the foot of the perpendicular on a's track.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from vgrav.pipeline.crossovers.coe import COMPONENTS
from vgrav.pipeline.crossovers.levelling import LevellingResult, level_lines

__all__ = ["STAT_COLUMNS", "summarize", "coe_statistics", "line_statistics", "flag_crossovers",
           "find_repeat_lines", "repeat_line_statistics", "MAD_TO_SIGMA"]

STAT_COLUMNS = ("n", "mean", "std", "rms", "min", "max", "median_abs", "internal_accuracy")
MAD_TO_SIGMA = 1.4826


def summarize(values: Sequence[float]) -> dict[str, float]:
    """Statistics of one set of errors (finite values only), keys :data:`STAT_COLUMNS`."""
    e = np.asarray(values, dtype=float)
    e = e[np.isfinite(e)]
    n = e.size
    if n == 0:
        return {"n": 0, **{k: np.nan for k in STAT_COLUMNS[1:]}}
    rms = float(np.sqrt(np.mean(e * e)))
    return {
        "n": int(n),
        "mean": float(np.mean(e)),
        "std": float(np.std(e, ddof=1)) if n > 1 else np.nan,
        "rms": rms,
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "median_abs": float(np.median(np.abs(e))),
        "internal_accuracy": rms / np.sqrt(2.0),
    }


def coe_statistics(table: pd.DataFrame, *, components: Sequence[str] = COMPONENTS,
                   stages: Sequence[str] | None = None) -> pd.DataFrame:
    """Statistics per stage and component.

    Returns
    -------
    DataFrame
        MultiIndex (stage, component), columns :data:`STAT_COLUMNS`. Stages in order of first
        appearance unless ``stages`` is given.
    """
    if stages is None:
        stages = list(pd.unique(table["stage"])) if len(table) else []
    rows = []
    index = []
    for stage in stages:
        sub = table[table["stage"] == stage]
        for c in components:
            col = f"coe_{c}"
            vals = sub[col] if col in sub.columns else []
            rows.append(summarize(vals))
            index.append((stage, c))
    idx = pd.MultiIndex.from_tuples(index, names=["stage", "component"])
    return pd.DataFrame(rows, index=idx, columns=list(STAT_COLUMNS))


def line_statistics(table: pd.DataFrame, *, component: str = "dg",
                    levelling: LevellingResult | None = None, mode: str = "t",
                    offsets: LevellingResult | None = None,
                    line_refs: Mapping[str, float] | None = None) -> pd.DataFrame:
    """Per-line crossover statistics of one stage and component.

    Parameters
    ----------
    table : DataFrame
        Crossovers of one stage.
    levelling : LevellingResult, optional
        Offset + drift levelling of the same table and component (for the drift); computed
        (``mode``, mean datum) if not given.
    offsets : LevellingResult, optional
        Offset-only levelling (mode ``c``) for the bias; computed if not given. The bias comes
        from the offset-only model because offsets alone are determined in any connected network,
        while offsets *with* drifts share the planar-trend ambiguity
        (see :mod:`vgrav.pipeline.crossovers.levelling`).
    line_refs : mapping, optional
        Reference epochs of the lines for the levelling (their mid-times).

    Returns
    -------
    DataFrame
        Index ``line_id``; columns ``n``, ``n_self``, ``mean``, ``rms``, ``max_abs``, ``bias``,
        ``bias_sigma`` (offset model), ``drift``, ``drift_sigma`` (per hour in mode t, per km in
        mode d) and ``drift_determined``.
    """
    col = f"coe_{component}"
    sub = table[np.isfinite(table[col].to_numpy(dtype=float))] if len(table) else table
    la = sub["line_a"].astype("string").to_numpy()
    lb = sub["line_b"].astype("string").to_numpy()
    e = sub[col].to_numpy(dtype=float) if len(sub) else np.zeros(0)
    self_x = la == lb
    line = np.concatenate([la, lb[~self_x]])
    oriented = np.concatenate([e, -e[~self_x]])
    is_self = np.concatenate([self_x, np.zeros(int((~self_x).sum()), bool)])
    lines = sorted(set(line.tolist()))
    if len(sub):
        if levelling is None and mode != "c":
            levelling = level_lines(sub, component=component, mode=mode, line_refs=line_refs)
        if offsets is None:
            offsets = level_lines(sub, component=component, mode="c")
    out = []
    for name in lines:
        m = line == name
        other = m & ~is_self
        row = {
            "line_id": name,
            "n": int(m.sum()),
            "n_self": int((m & is_self).sum()),
            "mean": float(np.mean(oriented[other])) if other.any() else np.nan,
            "rms": float(np.sqrt(np.mean(oriented[m] ** 2))),
            "max_abs": float(np.max(np.abs(oriented[m]))),
            "bias": np.nan, "bias_sigma": np.nan, "drift": np.nan, "drift_sigma": np.nan,
            "drift_determined": False,
        }
        if offsets is not None and name in offsets.lines.index:
            row.update(bias=float(offsets.lines.at[name, "offset"]),
                       bias_sigma=float(offsets.lines.at[name, "offset_sigma"]))
        if levelling is not None and name in levelling.lines.index:
            lev = levelling.lines
            row.update(drift=float(lev.at[name, "drift"]),
                       drift_sigma=float(lev.at[name, "drift_sigma"]),
                       drift_determined=bool(lev.at[name, "determined"]
                                             and lev.at[name, "drift_estimated"]))
        out.append(row)
    cols = ["line_id", "n", "n_self", "mean", "rms", "max_abs", "bias", "bias_sigma", "drift",
            "drift_sigma", "drift_determined"]
    return pd.DataFrame(out, columns=cols).set_index("line_id")


def flag_crossovers(table: pd.DataFrame, *, thresholds: Mapping[str, float] | None = None,
                    n_sigma: float = 3.0, components: Sequence[str] = COMPONENTS,
                    min_count: int = 10) -> tuple[pd.DataFrame, dict]:
    """Crossovers whose error exceeds a threshold in any component.

    Parameters
    ----------
    table : DataFrame
        Crossovers of one stage.
    thresholds : mapping, optional
        Absolute thresholds by component (mGal for dg, arcsec for xi and eta).
    n_sigma : float
        Multiple of the robust standard deviation for components without a threshold.
    min_count : int
        Fewest finite errors from which that robust standard deviation is estimated (below,
        only explicit thresholds flag: the median absolute deviation of three values is no
        estimate of a spread).

    Returns
    -------
    flagged : DataFrame
        The flagged rows with a ``flags`` column naming the components over threshold.
    used : dict
        Threshold used per component.
    """
    thresholds = dict(thresholds or {})
    used: dict[str, float] = {}
    over = np.zeros(len(table), dtype=bool)
    names = [[] for _ in range(len(table))]
    for c in components:
        col = f"coe_{c}"
        if col not in table.columns:
            continue
        e = table[col].to_numpy(dtype=float)
        if c in thresholds and thresholds[c] is not None:
            thr = float(thresholds[c])
        else:
            fin = e[np.isfinite(e)]
            thr = (n_sigma * MAD_TO_SIGMA * float(np.median(np.abs(fin - np.median(fin))))
                   if fin.size >= min_count else np.inf)
        used[c] = thr
        hit = np.abs(e) > thr
        over |= hit
        for k in np.flatnonzero(hit):
            names[k].append(c)
    flagged = table.loc[over].copy()
    flagged["flags"] = [",".join(names[k]) for k in np.flatnonzero(over)]
    return flagged, used


def _resample(x: np.ndarray, y: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` metres along a polyline."""
    d = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    if d[-1] <= 0:
        return np.column_stack([x[:1], y[:1]])
    s = np.arange(0.0, d[-1] + 0.5 * spacing, spacing)
    return np.column_stack([np.interp(s, d, x), np.interp(s, d, y)])


def find_repeat_lines(track: pd.DataFrame, *, tolerance: float = 50.0, min_overlap: float = 0.5,
                      min_length: float = 500.0, spacing: float = 10.0) -> pd.DataFrame:
    """Pairs of lines that follow the same path.

    Parameters
    ----------
    track : DataFrame
        ``t, line_id, x, y`` (projected, m).
    tolerance : float
        Largest distance (m) between the two paths on the common stretch.
    min_overlap : float
        Fraction of the shorter line that must lie on the other line's path.
    min_length : float
        Shortest common stretch (m).
    spacing : float
        Resampling step (m) of the geometric test.

    Returns
    -------
    DataFrame
        ``line_a, line_b`` (a the earlier line), ``overlap_m``, ``overlap_fraction``,
        ``separation_rms`` (m), ``direction`` (``same`` or ``opposite``).
    """
    cols = ["line_a", "line_b", "overlap_m", "overlap_fraction", "separation_rms", "direction"]
    if len(track) == 0:
        return pd.DataFrame(columns=cols)
    lines = []
    for name, sub in track.groupby(track["line_id"].astype("string"), sort=False):
        sub = sub.sort_values("t")
        x, y = sub["x"].to_numpy(float), sub["y"].to_numpy(float)
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 2:
            continue
        pts = _resample(x[ok], y[ok], spacing)
        dirn = np.array([x[ok][-1] - x[ok][0], y[ok][-1] - y[ok][0]])
        lines.append((str(name), float(sub["t"].iloc[0]), pts, cKDTree(pts), dirn))
    lines.sort(key=lambda r: r[1])
    out = []
    for i in range(len(lines)):
        na, _, pa, ta, da = lines[i]
        for j in range(i + 1, len(lines)):
            nb, _, pb, tb, db = lines[j]
            # cheap reject: bounding boxes further apart than the tolerance
            if (pa[:, 0].min() > pb[:, 0].max() + tolerance
                    or pb[:, 0].min() > pa[:, 0].max() + tolerance
                    or pa[:, 1].min() > pb[:, 1].max() + tolerance
                    or pb[:, 1].min() > pa[:, 1].max() + tolerance):
                continue
            dab, _ = ta.query(pb, distance_upper_bound=tolerance)
            dba, _ = tb.query(pa, distance_upper_bound=tolerance)
            on_b = np.isfinite(dab)
            on_a = np.isfinite(dba)
            length = min(on_b.sum(), on_a.sum()) * spacing
            frac = length / (min(len(pa), len(pb)) * spacing)
            if length < min_length or frac < min_overlap:
                continue
            sep = float(np.sqrt(np.mean(dab[on_b] ** 2)))
            direction = "same" if float(np.dot(da, db)) >= 0 else "opposite"
            out.append((na, nb, float(length), float(min(frac, 1.0)), sep, direction))
    return pd.DataFrame(out, columns=cols)


def _foot_values(xa, ya, va: dict, xq, yq, tree: cKDTree) -> tuple[dict, np.ndarray]:
    """Values of line a at the foot of the perpendicular from query points (nearest segment)."""
    _, k = tree.query(np.column_stack([xq, yq]))
    n = xa.size
    best_d = np.full(xq.size, np.inf)
    best = {c: np.full(xq.size, np.nan) for c in va}
    for k0 in (k - 1, k):
        k0 = np.clip(k0, 0, n - 2)
        k1 = k0 + 1
        dx, dy = xa[k1] - xa[k0], ya[k1] - ya[k0]
        l2 = dx * dx + dy * dy
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.clip(((xq - xa[k0]) * dx + (yq - ya[k0]) * dy) / l2, 0.0, 1.0)
        s = np.where(l2 > 0, s, 0.0)
        d = np.hypot(xa[k0] + s * dx - xq, ya[k0] + s * dy - yq)
        better = d < best_d
        best_d = np.where(better, d, best_d)
        for c, v in va.items():
            best[c] = np.where(better, v[k0] + s * (v[k1] - v[k0]), best[c])
    return best, best_d


def repeat_line_statistics(pairs: pd.DataFrame, stages: Mapping[str, pd.DataFrame], *,
                           tolerance: float = 50.0,
                           components: Sequence[str] = COMPONENTS) -> pd.DataFrame:
    """Differences between repeated lines, per pair, stage and component.

    Parameters
    ----------
    pairs : DataFrame
        Output of :func:`find_repeat_lines`.
    stages : mapping of stage name to DataFrame
        Along-track tables with ``t, line_id, x, y`` and the components.

    Returns
    -------
    DataFrame
        ``line_a, line_b, stage, component`` and the :func:`summarize` statistics of
        ``value_a - value_b`` at b's states on the common stretch.
    """
    out = []
    for stage, track in stages.items():
        groups = track.groupby(track["line_id"].astype("string"), sort=False)
        for pair in pairs.itertuples(index=False):
            try:
                a = groups.get_group(pair.line_a).sort_values("t")
                b = groups.get_group(pair.line_b).sort_values("t")
            except KeyError:
                continue
            xa, ya = a["x"].to_numpy(float), a["y"].to_numpy(float)
            if xa.size < 2:
                continue
            comps = [c for c in components if c in a.columns and c in b.columns]
            va = {c: a[c].to_numpy(float) for c in comps}
            xb, yb = b["x"].to_numpy(float), b["y"].to_numpy(float)
            vals, d = _foot_values(xa, ya, va, xb, yb, cKDTree(np.column_stack([xa, ya])))
            on = d <= tolerance
            for c in comps:
                diff = vals[c][on] - b[c].to_numpy(float)[on]
                out.append({"line_a": pair.line_a, "line_b": pair.line_b, "stage": stage,
                            "component": c, **summarize(diff)})
    cols = ["line_a", "line_b", "stage", "component", *STAT_COLUMNS]
    return pd.DataFrame(out, columns=cols)
