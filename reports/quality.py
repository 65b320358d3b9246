"""The quality statement of the report: when crossover statistics can carry a claim.

:class:`QAThresholds` holds the rules (the fewest crossovers and degrees of freedom),
:func:`quality_statement` the headline, :func:`map_sigma_sentence` the map's own sigmas (with
the level and relative sigmas when the map carries them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from vgrav.reports.products import Products

__all__ = ["QAThresholds", "map_sigma_sentence", "quality_statement"]


@dataclass(frozen=True)
class QAThresholds:
    """When crossover statistics can carry a statement (``vgrav report`` options).

    Parameters
    ----------
    min_crossovers : int
        Fewest crossings (distinct crossover points, self-crossings excluded) from which an
        accuracy is stated or crossovers are flagged at n robust sigmas (default 10: with fewer,
        the rms of the errors is itself uncertain by more than 20 %, and the robust sigma by
        more than 30 %).
    min_dof : int
        Fewest degrees of freedom (crossovers minus estimated line parameters) for levelled
        statistics to be shown (default 5); below, the levelled errors are fit residuals near
        zero by construction.
    holdout_mode : {"c", "t", "d"}
        Levelling model of the hold-out network (default "c", offsets: checked against truth in
        tests/test_holdout.py; drifts fitted from a few crossings over-fit).
    """

    min_crossovers: int = 10
    min_dof: int = 5
    holdout_mode: str = "c"


def quality_statement(stats: pd.DataFrame, n_crossings: int, *, holdout=None,
                      thresholds: QAThresholds | None = None) -> tuple[str, bool]:
    """The plain sentence of quality.

    The headline is the hold-out accuracy (:mod:`vgrav.reports.holdout`) when it rests on at
    least ``min_crossovers`` crossings; never the adjusted crossover errors of a joint
    solution (small by construction) nor levelled ones (fit residuals). With fewer crossings
    it says so ("too few crossovers to judge").

    Returns the sentence and whether it is a positive statement (False: a warning).
    """
    thr = thresholds or QAThresholds()
    if n_crossings == 0:
        return "No crossovers: the accuracy cannot be judged from this survey.", False
    if n_crossings < thr.min_crossovers:
        return (f"Too few crossovers to judge: {n_crossings} crossing(s), at least "
                f"{thr.min_crossovers} are needed for a stated accuracy.", False)
    dg = (holdout or {}).get("dg")
    if dg is None or not np.isfinite(dg.accuracy):
        return ("No hold-out accuracy: no raw per-line values to hold out (the adjusted "
                "crossover errors of a joint solution are not an accuracy).", False)
    n_held = int(dg.d["crossing_id"].nunique()) if len(dg.d) else 0
    if n_held < thr.min_crossovers:
        return (f"Too few crossovers to judge: only {n_held} of {n_crossings} crossings can be "
                f"held out (at least {thr.min_crossovers} needed).", False)
    text = (f"Hold-out accuracy {dg.accuracy:.2f} mGal (each line predicted from the others "
            f"at {n_held} crossings)")
    extras = [f"{c} {holdout[c].accuracy:.2f} arcsec" for c in ("xi", "eta")
              if c in holdout and np.isfinite(holdout[c].accuracy)]
    if extras:
        text += f"; {', '.join(extras)}"
    return text + ".", True


def map_sigma_sentence(prod: Products) -> str:
    """The map's own uncertainty: median 1-sigma of dg, xi, eta over the mapped nodes and, when
    the map carries them, the level sigma (the survey-wide mean, one number per component) and
    the median relative sigma (level removed)."""
    if prod.map is None:
        return ""
    parts, level, rel = [], [], []
    for comp, unit in (("dg", "mGal"), ("xi", "arcsec"), ("eta", "arcsec")):
        sig = prod.map.bands.get(f"{comp}_sigma")
        val = prod.map.bands.get(comp)
        if sig is None or val is None:
            continue
        ok = np.isfinite(sig) & np.isfinite(val)
        if ok.any():
            parts.append(f"{comp} {np.median(sig[ok]):.2f} {unit}")
        lv = prod.map.scalars.get(f"{comp}_level_sigma")
        if lv is not None and np.isfinite(lv):
            level.append(f"{comp} {lv:.2f} {unit}")
        rs = prod.map.bands.get(f"{comp}_rel_sigma")
        if rs is not None and np.isfinite(rs[ok]).any():
            rel.append(f"{comp} {np.nanmedian(rs[ok]):.2f} {unit}")
    if not parts:
        return ""
    text = f"Map 1σ (median over the mapped nodes): {', '.join(parts)}."
    if level:
        text += f" Level of the whole map (survey-wide mean) 1σ: {', '.join(level)}."
    if rel:
        text += f" Relative 1σ (level removed, median): {', '.join(rel)}."
    return text
