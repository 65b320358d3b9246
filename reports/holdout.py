"""Hold-out accuracy: every crossing predicted from data that never saw it.

Why: in the joint solution both passes of a crossing read the same map nodes and every line's
calibration is fitted to that map, so the *adjusted* crossover errors are small by construction
and measure nothing; levelled crossover errors are fit residuals of the same crossings. A
figure of accuracy must compare a value with a prediction made without it.

The hold-out, per component, for every line ``L`` and every crossing ``k`` of ``L`` with another
line ``M`` (``e`` are the raw along-track values, each line processed on its own):

1. level the network of the crossings that do *not* involve ``L`` (least squares, offset (+
   drift) per line, :func:`~vgrav.pipeline.crossovers.levelling.level_lines`): ``M``'s
   correction ``c_M`` never saw ``L``;
2. ``L``'s offset ``o_L`` from its *other* crossings against that network (mean of their
   misclosures ``e_L - (e_M' - c_M')``): it never saw ``k``;
3. the held-out misclosure ``d_k = (e_L(k) - o_L) - (e_M(k) - c_M(k))``.

Both terms of ``d_k`` are out-of-sample predictions with independent errors, so the hold-out
accuracy of one levelled along-track value is ``rms(d) / sqrt(2)`` (as the internal accuracy,
but without any fit to the crossing itself). A line with a single crossing cannot be held out
(step 2 has nothing left) and is counted in ``n_lines_skipped``. Errors common to every line
(the survey-wide level: an offset of all lines together) are invisible to any crossover
measure; the map's level sigma states them.

Checked against truth on simulated surveys in tests/test_holdout.py.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from vgrav.pipeline.crossovers.coe import COMPONENTS
from vgrav.pipeline.crossovers.levelling import level_lines

__all__ = ["HoldoutResult", "holdout"]


@dataclass
class HoldoutResult:
    """Hold-out misclosures of one component.

    Attributes
    ----------
    component : str
    d : DataFrame
        One row per held-out crossing: ``line`` (held out), ``other``, ``crossing_id``, ``d``
        (the held-out misclosure, in the component's unit).
    n : int
        Number of held-out crossings.
    rms : float
        rms of ``d``.
    accuracy : float
        ``rms / sqrt(2)``: hold-out accuracy of one levelled along-track value (NaN if n = 0).
    n_lines, n_lines_skipped : int
        Lines held out, and lines that could not be (a single crossing, or no network left).
    """

    component: str
    d: pd.DataFrame
    n: int
    rms: float
    accuracy: float
    n_lines: int
    n_lines_skipped: int
    notes: list[str] = field(default_factory=list)


def _held_out(raw: pd.DataFrame, comp: str, line: str, mode: str,
              line_refs: Mapping[str, float] | None) -> list[tuple[str, int, float]]:
    col = f"coe_{comp}"
    a, b = raw["line_a"].to_numpy(str), raw["line_b"].to_numpy(str)
    involved = ((a == line) | (b == line)) & (a != b)
    others = raw.loc[~((a == line) | (b == line))]
    mine = raw.loc[involved]
    if len(mine) < 2 or len(others) == 0:
        return []
    lev = level_lines(others, component=comp, mode=mode, datum="mean", line_refs=line_refs)
    det = lev.lines["determined"] if "determined" in lev.lines.columns else None
    # misclosure of L against the levelled other line, at each of L's crossings (one
    # vectorised correction call: the levelling result is a table lookup)
    own_is_a = (mine["line_a"] == line).to_numpy()
    other = np.where(own_is_a, mine["line_b"].to_numpy(str), mine["line_a"].to_numpy(str))
    coord_a, coord_b = ("dist_a", "dist_b") if mode == "d" else ("t_a", "t_b")
    coord = np.where(own_is_a, mine[coord_b].to_numpy(float) if coord_b in mine else 0.0,
                     mine[coord_a].to_numpy(float) if coord_a in mine else 0.0)
    known = np.isin(other, lev.lines.index.to_numpy(str))
    if det is not None:
        ok_lines = set(lev.lines.index[det.to_numpy(bool)].astype(str))
        known &= np.array([o in ok_lines for o in other], bool)
    corr = lev.correction(other, coord)
    coe = mine[col].to_numpy(float)
    # e_L - (e_M - c_M), with e_L - e_M oriented "this line minus the other"
    value = np.where(own_is_a, coe, -coe) + corr
    rows = [(idx, o, v) for idx, o, v, k in zip(mine.index, other, value, known, strict=True)
            if k]
    if len(rows) < 2:
        return []
    misc = np.array([v for _, _, v in rows])
    out = []
    for j, (idx, other, value) in enumerate(rows):
        rest = np.delete(misc, j)
        o_l = float(np.mean(rest))
        cid = int(raw.at[idx, "crossing_id"]) if "crossing_id" in raw.columns else int(idx)
        out.append((other, cid, value - o_l))
    return out


def holdout(raw: pd.DataFrame, *, components=COMPONENTS, mode: str = "c",
            line_refs: Mapping[str, float] | None = None) -> dict[str, HoldoutResult]:
    """Leave-one-line-out hold-out of the raw crossovers (see the module notes).

    Parameters
    ----------
    raw : DataFrame
        Crossovers of the raw stage (each line on its own): ``line_a, line_b, t_a, t_b`` and
        ``coe_<component>``; self-crossings are ignored.
    components : sequence of str
    mode : {"c", "t", "d"}
        Levelling model of the network without the held-out line (offset; + drift in time or
        distance). The held-out line itself gets an offset only.
    line_refs : mapping, optional
        Reference epochs of the lines (their mid-times) for the drift models.

    Returns
    -------
    dict of component to HoldoutResult
    """
    out = {}
    raw = raw[raw["line_a"].astype(str) != raw["line_b"].astype(str)]
    lines = sorted(set(raw["line_a"].astype(str)) | set(raw["line_b"].astype(str)))
    for comp in components:
        col = f"coe_{comp}"
        if col not in raw.columns:
            continue
        sub = raw[np.isfinite(raw[col].to_numpy(float))].copy()
        sub["line_a"] = sub["line_a"].astype(str)
        sub["line_b"] = sub["line_b"].astype(str)
        rows, skipped = [], 0
        for line in lines:
            got = _held_out(sub, comp, line, mode, line_refs)
            if not got:
                skipped += 1
            rows += [{"line": line, "other": o, "crossing_id": c, "d": v} for o, c, v in got]
        d = pd.DataFrame(rows, columns=["line", "other", "crossing_id", "d"])
        vals = d["d"].to_numpy(float)
        rms = float(np.sqrt(np.mean(vals ** 2))) if vals.size else np.nan
        out[comp] = HoldoutResult(component=comp, d=d, n=int(vals.size), rms=rms,
                                  accuracy=rms / np.sqrt(2.0) if vals.size else np.nan,
                                  n_lines=len(lines) - skipped, n_lines_skipped=skipped)
    return out
