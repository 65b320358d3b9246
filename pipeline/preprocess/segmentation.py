"""Automatic line segmentation (when lines.csv is absent): tacks, ties, turns, transits, surface.

From the dead-reckoned heading and depth at the keyframes:

1. *surface*: depth shallower than ``surface_depth`` (runs shorter than ``min_surface`` are
   ignored);
2. *steady* keyframes: the smoothed heading turns slower than ``max_turn_rate`` and the smoothed
   depth changes slower than ``max_depth_rate``; every run of steady keyframes is trimmed to the
   keyframes within ``heading_tol`` of its circular-median heading and within ``depth_tol`` of its
   median depth; runs lasting ``min_duration`` or more are *lines*;
3. the lines' axial directions (heading modulo 180 deg) are grouped by the survey pattern's
   orientation, the duration-weighted circular mean of 4 x heading (which maps a direction,
   its reverse and both perpendiculars to one angle). Lines within ``family_tol`` of that
   orientation or of its perpendicular form two families: the one with more time is the
   *tacks*, the other the *ties*; lines in neither family are *transits*;
4. everything between is a *turn*, or a *transit* when the depth changes by more than
   ``depth_tol`` across it (dives and ascents).

Line ids follow the simulator's lines.csv: tacks ``T01, T02, ...``, ties ``X01, ...``, and
``turn-01``, ``transit-01``, ``surface-01`` (see :class:`SegmentationOptions`). Segments are
consecutive and touching (``t_end`` of one is ``t_start`` of the next), so their time ranges do
not overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from vgrav.surveys import columns as C

__all__ = ["SegmentationOptions", "detect_lines", "line_index"]


def _default_ids() -> dict[str, str]:
    return {"tack": "T{:02d}", "tie": "X{:02d}", "turn": "turn-{:02d}",
            "transit": "transit-{:02d}", "surface": "surface-{:02d}"}


@dataclass(frozen=True)
class SegmentationOptions:
    """Thresholds of :func:`detect_lines`.

    Attributes
    ----------
    surface_depth : float
        m; shallower is "surface" (default 2.0).
    min_surface : float
        s; shortest surface period (default 20).
    smooth : float
        s; width of the moving average of heading (as unit vectors) and depth (default 20).
    max_turn_rate : float
        deg/s; largest smoothed heading rate on a line (default 1.0; AUV turns run at 3-10).
    max_depth_rate : float
        m/s; largest smoothed depth rate on a line (default 0.1).
    heading_tol : float
        deg; largest heading deviation from the line's median heading (default 10).
    depth_tol : float
        m; largest depth deviation from the line's median depth (default 5).
    min_duration : float
        s; shortest line (default 180).
    family_tol : float
        deg; largest angle between a line's axis and its family's axis (default 20).
    ids : dict
        Format of the line id for each kind (``str.format`` with the 1-based number).
    """

    surface_depth: float = 2.0
    min_surface: float = 20.0
    smooth: float = 20.0
    max_turn_rate: float = 1.0
    max_depth_rate: float = 0.1
    heading_tol: float = 10.0
    depth_tol: float = 5.0
    min_duration: float = 180.0
    family_tol: float = 20.0
    ids: dict[str, str] = field(default_factory=_default_ids)


def _moving_mean(t, x, width):
    lo = np.searchsorted(t, t - 0.5 * width, side="left")
    hi = np.searchsorted(t, t + 0.5 * width, side="right")
    cum = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
    return (cum[hi] - cum[lo]) / (hi - lo).reshape(-1, *([1] * (x.ndim - 1)))


def _runs(mask):
    edges = np.diff(np.concatenate([[0], np.asarray(mask).view(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1


def _wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _circular_median(deg):
    """Heading minimising the sum of absolute angular deviations (among the samples)."""
    deg = np.asarray(deg, dtype=float)
    mean = np.degrees(np.arctan2(np.mean(np.sin(np.radians(deg))),
                                 np.mean(np.cos(np.radians(deg)))))
    return (mean + np.median(_wrap180(deg - mean))) % 360.0


def detect_lines(t, heading, depth, *, options: SegmentationOptions | None = None
                 ) -> pd.DataFrame:
    """Segment a track into tacks, ties, turns, transits and surface periods.

    Parameters
    ----------
    t : array_like, shape (n,)
        Keyframe times, s, increasing.
    heading : array_like, shape (n,)
        Heading (or course over ground), degrees clockwise from north.
    depth : array_like, shape (n,)
        Depth, m, positive down.
    options : SegmentationOptions, optional

    Returns
    -------
    pandas.DataFrame
        Columns ``line_id, t_start, t_end, kind`` (:data:`vgrav.surveys.columns.LINES`), one row
        per segment in time order; an ``heading`` column gives each line's median heading (NaN
        for turns, transits and surface periods).
    """
    opt = options or SegmentationOptions()
    t = np.asarray(t, dtype=float)
    hd = np.asarray(heading, dtype=float)
    z = np.asarray(depth, dtype=float)
    n = len(t)
    if n < 2 or hd.shape != (n,) or z.shape != (n,):
        raise ValueError(f"t, heading and depth must be 1-D of one length >= 2, got {t.shape}, "
                         f"{hd.shape}, {z.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    # NaN depth (no sensor) never counts as surface; NaN heading never as steady.
    zf = np.where(np.isfinite(z), z, np.inf)
    label = np.full(n, "", dtype=object)

    surface = zf < opt.surface_depth
    for a, b in zip(*_runs(surface), strict=True):
        if t[b] - t[a] >= opt.min_surface:
            label[a:b + 1] = "surface"

    rad = np.radians(hd)
    unit = np.column_stack([np.sin(rad), np.cos(rad)])
    unit[~np.isfinite(rad)] = 0.0
    su = _moving_mean(t, unit, opt.smooth)
    hs = np.degrees(np.arctan2(su[:, 0], su[:, 1])) % 360.0
    zs = _moving_mean(t, np.where(np.isfinite(z), z, 0.0), opt.smooth)
    dt = np.gradient(t)
    rate = np.degrees(np.abs(np.gradient(np.unwrap(np.radians(hs))) / dt))
    zrate = np.abs(np.gradient(zs) / dt)
    steady = ((label == "") & np.isfinite(hd) & np.isfinite(z) & (rate <= opt.max_turn_rate)
              & (zrate <= opt.max_depth_rate))

    lines = []  # (first, last, median heading)
    for a, b in zip(*_runs(steady), strict=True):
        if t[b] - t[a] < opt.min_duration:
            continue
        seg = slice(a, b + 1)
        med_h = _circular_median(hd[seg])
        med_z = np.median(z[seg])
        ok = (np.abs(_wrap180(hd[seg] - med_h)) <= opt.heading_tol) & (
            np.abs(z[seg] - med_z) <= opt.depth_tol)
        # The longest run of conforming keyframes is the line.
        fa, fb = _runs(ok)
        if not len(fa):
            continue
        k = int(np.argmax(t[a + fb] - t[a + fa]))
        a2, b2 = a + fa[k], a + fb[k]
        if t[b2] - t[a2] >= opt.min_duration:
            lines.append((a2, b2, _circular_median(hd[a2:b2 + 1])))

    kinds = []
    if lines:
        dur = np.array([t[b] - t[a] for a, b, _ in lines])
        h4 = np.radians(4.0 * np.array([h for _, _, h in lines]))
        axis = np.degrees(np.arctan2(np.sum(dur * np.sin(h4)), np.sum(dur * np.cos(h4)))) / 4.0
        rel = np.array([_wrap180(2.0 * (h - axis)) / 2.0 for _, _, h in lines])  # [-90, 90)
        fam = np.where(np.abs(rel) <= opt.family_tol, 0,
                       np.where(np.abs(np.abs(rel) - 90.0) <= opt.family_tol, 1, -1))
        t0 = dur[fam == 0].sum()
        t1 = dur[fam == 1].sum()
        tack_family = 0 if t0 >= t1 else 1
        kinds = ["transit" if f < 0 else ("tack" if f == tack_family else "tie") for f in fam]
        for (a, b, _), kind in zip(lines, kinds, strict=True):
            label[a:b + 1] = kind

    # Everything unlabelled: turns, or transits where the depth changes.
    for a, b in zip(*_runs(label == ""), strict=True):
        lo, hi = max(a - 1, 0), min(b + 1, n - 1)
        dz = np.nanmax(z[lo:hi + 1]) - np.nanmin(z[lo:hi + 1]) if np.isfinite(
            z[lo:hi + 1]).any() else 0.0
        label[a:b + 1] = "transit" if dz > opt.depth_tol else "turn"

    # Runs of equal labels -> segments; adjacent lines of one kind stay separate segments.
    line_heading = np.full(n, np.nan)
    line_no = np.full(n, -1)
    for i, (a, b, h) in enumerate(lines):
        line_heading[a:b + 1] = h
        line_no[a:b + 1] = i
    change = np.concatenate([[True], (label[1:] != label[:-1]) | (line_no[1:] != line_no[:-1])])
    starts = np.flatnonzero(change)
    ends = np.concatenate([starts[1:], [n - 1]])
    counters = dict.fromkeys(C.LINE_KINDS, 0)
    rows = []
    for s, e in zip(starts, ends, strict=True):
        kind = str(label[s])
        t_end = t[e]
        if t_end <= t[s]:  # a lone last keyframe: it ends the previous segment
            continue
        counters[kind] += 1
        rows.append((opt.ids[kind].format(counters[kind]), float(t[s]), float(t_end), kind,
                     float(line_heading[s])))
    return pd.DataFrame(rows, columns=[*C.LINES, "heading"])


def line_index(t, lines: pd.DataFrame) -> np.ndarray:
    """Row of ``lines`` containing each time (ranges ``[t_start, t_end)``; the last range is
    closed), -1 outside every range."""
    t = np.asarray(t, dtype=float)
    t0 = lines["t_start"].to_numpy(dtype=float)
    t1 = lines["t_end"].to_numpy(dtype=float)
    i = np.searchsorted(t0, t, side="right") - 1
    ok = i >= 0
    ic = np.clip(i, 0, max(len(t0) - 1, 0))
    inside = ok & (len(t0) > 0) & ((t < t1[ic]) | ((ic == len(t0) - 1) & (t <= t1[ic])))
    return np.where(inside, ic, -1)
