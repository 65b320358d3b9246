"""Least-squares crossover levelling of survey lines, in the manner of GMT ``x2sys_solve``.

Each line L gets a correction model, its estimated error along the line:

* mode ``"c"`` (GMT ``-Ec``): ``corr_L = c_L`` (a constant offset);
* mode ``"t"`` (GMT ``-Et``): ``corr_L(t) = c_L + d_L (t - t_ref_L)`` (offset and linear drift in
  time, ``d_L`` reported per hour);
* mode ``"d"`` (GMT ``-Ed``): ``corr_L(s) = c_L + d_L (s - s_ref_L)`` (offset and linear drift in
  along-track distance, ``d_L`` reported per km).

``t_ref_L`` (``s_ref_L``) is the line's reference epoch (distance): its mid-time when given, else
the mean crossing time on the line. The offset ``c_L`` is therefore the line's error at its
middle, and offsets and drifts are nearly uncorrelated.

The crossover error of the levelled values is ``coe - (corr_a(t_a) - corr_b(t_b))`` and the
parameters minimise the (weighted) sum of its squares. Self-crossings constrain only the drift.
A line whose crossings span less than ``min_drift_span`` keeps only an offset.

Crossover errors only see differences between lines, so one constant per connected group of lines
is free (the *datum*). ``datum="mean"`` fixes it by making the offsets of each group sum to zero
(GMT's choice); ``datum=<line_id>`` holds that reference line fixed (its corrections are zero) and
uses the mean condition for groups that do not contain it. A common drift of all lines is *not*
part of the datum: crossings at different times see it.

With drifts (modes t, d) there is a second, geometric ambiguity: along a straight line run at
constant speed a planar trend of the corrections over the survey area (``a x + b y``) is linear
in time, so it can be moved between the lines' offsets and drifts without changing any crossover
error. Straight lines in several directions therefore leave two more directions undetermined
(``rank_deficiency`` = 2), a grid of east-west tacks and north-south ties even three (``x y`` is
linear along both): the levelled crossover errors are unique, the individual offsets and drifts
are not. Undetermined directions get the minimum-norm solution in scaled parameters
(offsets, and drifts as the correction change from the reference epoch to the farthest crossing,
both in the component's unit) and the affected parameters are marked ``determined=False``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.linalg
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = ["LevellingResult", "level_lines", "apply_levelling", "MODES"]

MODES = ("c", "t", "d")
_PER = {"t": 3600.0, "d": 1000.0}   # drift reported per hour / per km
_DRIFT_UNIT = {"t": "h", "d": "km"}


@dataclass
class LevellingResult:
    """Offsets and drifts of each line (estimated errors; subtract to level).

    Attributes
    ----------
    mode : str
        ``c``, ``t`` or ``d``.
    component : str
        The quantity levelled (``coe_<component>`` of the crossover table).
    datum : str
        ``mean`` or the reference line id.
    lines : DataFrame
        Index ``line_id``; columns ``n`` (crossovers used), ``ref`` (t_ref in s or s_ref in m),
        ``offset``, ``offset_sigma`` (units of the component), ``drift``, ``drift_sigma``
        (units per hour for mode t, per km for mode d; NaN in mode c or when not estimated),
        ``drift_estimated``, ``determined``, ``group`` (connected group of lines).
    n_used : int
        Crossovers in the adjustment.
    rank_deficiency : int
        Undetermined directions beyond the datum.
    sigma0 : float
        Root mean square of the weighted residuals with the degrees of freedom (NaN if none).
    dof : int
        Degrees of freedom: crossovers used minus determined parameters. With ``dof`` small the
        levelled crossover errors are fit residuals that look better than the data are.
    """

    mode: str
    component: str
    datum: str
    lines: pd.DataFrame
    n_used: int
    rank_deficiency: int
    sigma0: float
    dof: int = 0
    drift_unit: str = ""
    notes: list[str] = field(default_factory=list)

    def correction(self, line_ids: Sequence, coordinate: Sequence[float]) -> np.ndarray:
        """Correction of each line at time (mode c, t) or along-track distance (mode d).

        Lines without parameters (no crossovers) get 0.
        """
        line_ids = pd.Series(np.asarray(line_ids, dtype=object)).astype("string")
        coordinate = np.asarray(coordinate, dtype=float)
        tab = self.lines.reindex(line_ids.to_numpy())
        offset = tab["offset"].fillna(0.0).to_numpy()
        if self.mode == "c":
            return offset
        drift = tab["drift"].fillna(0.0).to_numpy() / _PER[self.mode]
        ref = tab["ref"].fillna(0.0).to_numpy()
        return offset + drift * (coordinate - ref)


def level_lines(table: pd.DataFrame, *, component: str = "dg", mode: str = "t",
                datum: str = "mean", weights: Sequence[float] | None = None,
                line_refs: Mapping[str, float] | None = None,
                min_drift_span: float | None = None, rcond: float = 1e-6) -> LevellingResult:
    """Solve for per-line offsets (and drifts) that minimise the crossover errors.

    Parameters
    ----------
    table : DataFrame
        Crossovers of one stage: ``line_a, line_b, t_a, t_b, coe_<component>`` (and
        ``dist_a, dist_b`` for mode ``d``). Rows with a non-finite COE are ignored.
    component : str
        ``dg``, ``xi`` or ``eta`` (or any ``coe_*`` column suffix).
    mode : {"c", "t", "d"}
        Correction model (see the module notes).
    datum : str
        ``"mean"`` or the id of a reference line held fixed.
    weights : array_like, optional
        Weight of each row (1 / variance); default equal weights.
    line_refs : mapping, optional
        Reference epoch (s; mode d: distance in m) of each line, e.g. its mid-time; default the
        mean crossing coordinate of the line.
    min_drift_span : float, optional
        A line's crossings must span at least this (s, or m in mode d) to estimate a drift;
        default 60 s / 100 m.
    rcond : float
        Singular values of the (weighted, scaled) design below ``rcond`` times the largest are
        treated as zero: such directions are not determined by the crossovers (e.g. the planar
        trend on slightly curved lines, where a tiny singular value would turn noise into huge
        opposite offsets and drifts) and get the minimum-norm solution.

    Returns
    -------
    LevellingResult
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    col = f"coe_{component}"
    if col not in table.columns:
        raise ValueError(f"crossover table has no column {col!r}")
    if min_drift_span is None:
        min_drift_span = 100.0 if mode == "d" else 60.0
    ca, cb = ("dist_a", "dist_b") if mode == "d" else ("t_a", "t_b")
    y_all = table[col].to_numpy(dtype=float)
    ok = np.isfinite(y_all)
    if mode != "c":
        ok &= np.isfinite(table[ca].to_numpy(dtype=float))
        ok &= np.isfinite(table[cb].to_numpy(dtype=float))
    w_all = np.ones(len(table)) if weights is None else np.asarray(weights, dtype=float)
    ok &= np.isfinite(w_all) & (w_all > 0)
    sub = table.loc[ok]
    y = y_all[ok]
    w = w_all[ok]
    la = sub["line_a"].astype("string").to_numpy()
    lb = sub["line_b"].astype("string").to_numpy()
    xa = sub[ca].to_numpy(dtype=float) if mode != "c" else np.zeros(y.size)
    xb = sub[cb].to_numpy(dtype=float) if mode != "c" else np.zeros(y.size)
    lines = pd.Index(pd.unique(np.concatenate([la, lb])), dtype="string").sort_values()
    nl = lines.size
    ia = lines.get_indexer(la)
    ib = lines.get_indexer(lb)
    notes: list[str] = []

    # reference coordinate and count per line
    coord = np.concatenate([xa, xb])
    who = np.concatenate([ia, ib])
    count = np.bincount(who, minlength=nl)
    # each crossover involves two lines; a self-crossing counts once for its line
    n_used_line = np.bincount(ia, minlength=nl) + np.bincount(ib[ib != ia], minlength=nl)
    ref = np.bincount(who, weights=coord, minlength=nl) / np.maximum(count, 1)
    if line_refs is not None:
        given = np.array([line_refs.get(str(name), np.nan) for name in lines], dtype=float)
        ref = np.where(np.isfinite(given), given, ref)
    span = np.zeros(nl)
    if mode != "c" and y.size:
        lo = np.full(nl, np.inf)
        hi = np.full(nl, -np.inf)
        np.minimum.at(lo, who, coord)
        np.maximum.at(hi, who, coord)
        span = np.where(count > 0, hi - lo, 0.0)
    has_drift = (span >= min_drift_span) if mode != "c" else np.zeros(nl, dtype=bool)

    # parameters: offset of every line, then drift of lines that have one
    drift_col = np.full(nl, -1)
    drift_col[has_drift] = nl + np.arange(int(has_drift.sum()))
    npar = nl + int(has_drift.sum())
    A = np.zeros((y.size, npar))
    rows = np.arange(y.size)
    np.add.at(A, (rows, ia), 1.0)
    np.add.at(A, (rows, ib), -1.0)
    # drift parameters are scaled to "correction change from the reference to the farthest
    # crossing" (units of the component), so that the minimum-norm choice among undetermined
    # directions weighs offsets and drifts alike
    reach = np.ones(nl)
    if mode != "c" and y.size:
        far = np.zeros(nl)
        np.maximum.at(far, who, np.abs(coord - ref[who]))
        reach = np.where(far > 0, far, 1.0)
    for idx, x, sign in ((ia, xa, 1.0), (ib, xb, -1.0)):
        dc = drift_col[idx]
        m = dc >= 0
        np.add.at(A, (rows[m], dc[m]), sign * (x[m] - ref[idx[m]]) / reach[idx[m]])

    # connected groups of lines (self-crossings do not connect)
    cross = ia != ib
    graph = coo_matrix((np.ones(int(cross.sum())), (ia[cross], ib[cross])), shape=(nl, nl))
    n_groups, group = connected_components(graph, directed=False)

    # datum constraints C p = 0
    constraints = []
    fixed = np.zeros(npar, dtype=bool)
    datum_line = None if datum == "mean" else str(datum)
    if datum_line is not None and datum_line not in set(lines.astype(str)):
        notes.append(f"reference line {datum_line!r} has no crossovers; mean datum used")
        datum_line = None
    ref_group = -1
    if datum_line is not None:
        k = int(lines.get_loc(datum_line))
        ref_group = group[k]
        fixed[k] = True
        if drift_col[k] >= 0:
            fixed[drift_col[k]] = True
    for g in range(n_groups):
        if g == ref_group:
            continue
        row = np.zeros(npar)
        row[np.flatnonzero(group == g)] = 1.0
        constraints.append(row)
    for k in np.flatnonzero(fixed):
        row = np.zeros(npar)
        row[k] = 1.0
        constraints.append(row)
    C = np.array(constraints) if constraints else np.zeros((0, npar))
    basis = scipy.linalg.null_space(C) if C.shape[0] else np.eye(npar)

    sw = np.sqrt(w)
    M = (A @ basis) * sw[:, None]
    p = np.zeros(npar)
    cov = np.full((npar, npar), np.nan)
    rank_def = 0
    dof = 0
    sigma0 = np.nan
    determined = np.zeros(npar, dtype=bool)
    if y.size and basis.shape[1]:
        U, sv, Vt = np.linalg.svd(M, full_matrices=False)
        cutoff = sv.max() * max(rcond, max(M.shape) * np.finfo(float).eps) if sv.size else 0.0
        good = sv > cutoff
        rank = int(good.sum())
        rank_def = basis.shape[1] - rank
        z = Vt[good].T @ ((U[:, good].T @ (y * sw)) / sv[good])
        p = basis @ z
        resid = (y - A @ p) * sw
        dof = y.size - rank
        sigma0 = float(np.sqrt(resid @ resid / dof)) if dof > 0 else np.nan
        pinv = (Vt[good].T / sv[good] ** 2) @ Vt[good]
        cov = basis @ pinv @ basis.T * (sigma0 ** 2 if np.isfinite(sigma0) else np.nan)
        null = basis @ Vt[~good].T if rank_def else np.zeros((npar, 0))
        determined = np.all(np.abs(null) < 1e-8, axis=1) if null.size else np.ones(npar, bool)
        if rank_def:
            notes.append(f"{rank_def} parameter direction(s) not determined by the crossovers "
                         "(minimum-norm values)")
    sig = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if np.isfinite(cov).any() else np.full(npar,
                                                                                         np.nan)
    per = _PER.get(mode, 1.0)
    drift = np.full(nl, np.nan)
    drift_sigma = np.full(nl, np.nan)
    det = determined[:nl].copy()
    if has_drift.any():
        dcols = drift_col[has_drift]
        drift[has_drift] = p[dcols] / reach[has_drift] * per
        drift_sigma[has_drift] = sig[dcols] / reach[has_drift] * per
        det[has_drift] &= determined[dcols]
    lines_df = pd.DataFrame({
        "n": n_used_line, "ref": ref if mode != "c" else np.nan,
        "offset": p[:nl], "offset_sigma": sig[:nl],
        "drift": drift, "drift_sigma": drift_sigma,
        "drift_estimated": has_drift, "determined": det, "group": group,
    }, index=pd.Index(lines, name="line_id"))
    return LevellingResult(mode=mode, component=component,
                           datum="mean" if datum_line is None else datum_line,
                           lines=lines_df, n_used=int(y.size), rank_deficiency=int(rank_def),
                           sigma0=sigma0, dof=int(dof), drift_unit=_DRIFT_UNIT.get(mode, ""),
                           notes=notes)


def apply_levelling(table: pd.DataFrame, results: Mapping[str, LevellingResult], *,
                    stage: str = "levelled") -> pd.DataFrame:
    """Crossover errors after subtracting the levelling corrections.

    Parameters
    ----------
    table : DataFrame
        Crossovers of the stage that was levelled.
    results : mapping of component to LevellingResult
        One result per component (``dg``, ``xi``, ``eta``).
    stage : str
        Stage name of the returned rows.

    Returns
    -------
    DataFrame
        A copy of ``table`` with ``<c>_a``, ``<c>_b`` and ``coe_<c>`` levelled and ``stage`` set.
    """
    out = table.copy()
    for comp, res in results.items():
        ca, cb = ("dist_a", "dist_b") if res.mode == "d" else ("t_a", "t_b")
        corr_a = res.correction(out["line_a"], out[ca] if ca in out else np.zeros(len(out)))
        corr_b = res.correction(out["line_b"], out[cb] if cb in out else np.zeros(len(out)))
        for suffix, corr in (("a", corr_a), ("b", corr_b)):
            name = f"{comp}_{suffix}"
            if name in out.columns:
                out[name] = out[name].to_numpy(dtype=float) - corr
        out[f"coe_{comp}"] = out[f"coe_{comp}"].to_numpy(dtype=float) - (corr_a - corr_b)
    out["stage"] = stage
    return out
