"""Crossover detection: where survey lines cross each other or themselves.

A track is a table of solved states ``t, line_id, x, y`` in a projected CRS (metres). Each line is a
polyline through its states in time order; consecutive states of the same line form a segment.
Segments are put into square buckets of a uniform grid (a spatial hash), only segments that share a
bucket are tested against each other, and each candidate pair is intersected exactly. This makes
detection linear in the number of states for survey-like tracks (8 h at 1 Hz: well under a second).

Geometry rules (each has a test in ``tests/test_crossovers.py``):

* **Pieces.** A piece is a run of consecutive rows (in time order) with the same ``line_id``; a
  segment longer in time than ``max_gap`` also ends a piece. Rows of other lines in between (a turn,
  a transit) break the line into pieces; the same ``line_id`` may have several pieces.
* **Vertices are counted once.** On every segment the intersection parameter ``s`` (0 at the
  segment's first state, 1 at its second) is accepted on the half-open interval ``[-tol, 1 - tol)``,
  and on the last segment of a piece on ``[-tol, 1 + tol]``. A crossing through a shared vertex of
  two consecutive segments therefore belongs to exactly one of them, also under rounding.
* **Perpendicular and oblique crossings** give one crossover each with the crossing angle
  ``angle`` (the acute angle between the two tracks, 0-90 degrees).
* **Near-parallel tracks** (``angle < min_angle``) are rejected: the crossing point then moves far
  along the tracks for a small lateral error, so the crossover error measures navigation rather
  than gravity. Exactly parallel or collinear overlapping segments have no single crossing point
  and are always rejected. Both are counted in ``attrs["rejected"]``.
* **Touching at an end.** A crossing that lies on the first or last state of a piece (within
  ``tol`` of the segment length) is a *touch*: one line ends on the other (a T junction) or two
  lines meet end to end. Both lines observed the field at that point, so touches are kept and
  flagged (``touch = True``) by default; ``ends="exclude"`` drops them.
* **Self-crossings** (a line crossing itself, ``line_a == line_b``) are found between non-adjacent
  segments of the same line.
* **Slow segments** (speed below ``min_speed``, a vehicle at rest or hovering) are ignored.
* **Same instant.** A pair whose crossing times differ by less than ``min_dt`` is not a crossover:
  both passes are the same observation (consecutive lines meeting at a corner, jitter of a slow
  vehicle). The default of 60 s is far shorter than any turn. ``attrs["rejected"]
  ["same_instant"]`` counts them (segments of one line that cannot be ``min_dt`` apart are
  skipped before any geometry and not counted).
* **One vehicle.** Pieces are built in global time order, as track.csv is sorted: lines must not
  overlap in time (two vehicles' tracks are analysed separately or with distinct time scales).
* **Order.** ``line_a`` is the line that passes the crossing first (``t_a < t_b``), so a crossover
  error ``coe = value_a - value_b`` is "earlier pass minus later pass"
  (see :mod:`vgrav.pipeline.crossovers.coe`).

Output columns of :func:`find_crossings` (one row per crossover, sorted by ``t_a``):

``line_a, line_b``
    line identifiers (text).
``t_a, t_b``
    time of the crossing on each line (s, survey time scale), linear in the segment parameter.
``x, y``
    the crossing point (m, in the CRS of the input coordinates).
``lat, lon``
    the crossing point in degrees, linearly interpolated along line_a's segment (NaN unless
    ``lat`` and ``lon`` are given; segments are metres long, so the error is negligible).
``heading_a, heading_b``
    course over ground of each line at the crossing, degrees clockwise from north in [0, 360):
    geodetic (true) north when ``lat``/``lon`` are given (geodesic azimuth of the segment on
    WGS84), grid north otherwise. This is the direction of travel, not the vehicle's attitude
    heading.
``angle``
    acute crossing angle between the two tracks, degrees in [0, 90].
``dist_a, dist_b``
    along-track distance from the first state of the line to the crossing (m).
``touch``
    True if the crossing lies on an end state of a piece of either line.
``row_a, s_a, row_b, s_b``
    position of the crossing in the input: the segment of line a that holds the crossing starts at
    input row ``row_a`` (0-based position in the arrays given) and the crossing lies at fraction
    ``s_a`` of it (same for b). Along-track values are interpolated at ``t_a``/``t_b``, which is the
    same linear interpolation (see :mod:`vgrav.pipeline.crossovers.coe`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["CROSSING_COLUMNS", "find_crossings", "along_track_distance"]

CROSSING_COLUMNS = ("line_a", "line_b", "t_a", "t_b", "x", "y", "lat", "lon",
                    "heading_a", "heading_b", "angle", "dist_a", "dist_b", "touch",
                    "row_a", "s_a", "row_b", "s_b")

_REJECT_KEYS = ("near_parallel", "parallel", "same_instant", "touch")


def along_track_distance(x: np.ndarray, y: np.ndarray, line_code: np.ndarray,
                         order: np.ndarray) -> np.ndarray:
    """Cumulative distance along each line (m), restarting at 0 at a line's first state.

    Parameters
    ----------
    x, y : ndarray
        Projected coordinates (m), any row order.
    line_code : ndarray of int
        Integer code of the line of each row.
    order : ndarray of int
        Row indices sorted by (line, time).

    Returns
    -------
    ndarray
        Distance of every row from the first state of its line, in input row order. Steps between
        pieces of one line (across a gap) count as straight hops.
    """
    xs, ys, cs = x[order], y[order], line_code[order]
    step = np.hypot(np.diff(xs), np.diff(ys))
    step = np.where(np.isfinite(step) & (cs[1:] == cs[:-1]), step, 0.0)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    first = np.concatenate([[True], cs[1:] != cs[:-1]])
    start = np.maximum.accumulate(np.where(first, np.arange(cs.size), 0))
    dist = np.empty_like(cum)
    dist[order] = cum - cum[start]
    return dist


def _cells(lo: np.ndarray, hi: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    return np.floor(lo / size).astype(np.int64), np.floor(hi / size).astype(np.int64)


def _candidate_pairs(x0, y0, x1, y1, cell_size: float, *, max_cells: int,
                     batch: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pairs of segment indices (i < j) whose buckets overlap, in batches of at most ``batch``."""
    xmin, xmax = np.minimum(x0, x1), np.maximum(x0, x1)
    ymin, ymax = np.minimum(y0, y1), np.maximum(y0, y1)
    ox, oy = xmin.min(), ymin.min()
    ix0, ix1 = _cells(xmin - ox, xmax - ox, cell_size)
    iy0, iy1 = _cells(ymin - oy, ymax - oy, cell_size)
    nx, ny = ix1 - ix0 + 1, iy1 - iy0 + 1
    ncell = nx * ny
    long_seg = ncell > max_cells
    out: list[tuple[np.ndarray, np.ndarray]] = []

    # Segments spanning many buckets (rare: gaps, very fast motion) are tested against all
    # segments by their bounding boxes instead of being spread over many buckets.
    for i in np.flatnonzero(long_seg):
        hit = ((xmin <= xmax[i]) & (xmax >= xmin[i]) & (ymin <= ymax[i]) & (ymax >= ymin[i]))
        hit[i] = False
        j = np.flatnonzero(hit)
        # a pair of two long segments would appear twice; keep it from the smaller index only
        j = j[~long_seg[j] | (j > i)]
        out.append((np.minimum(i, j), np.maximum(i, j)))

    short = np.flatnonzero(~long_seg)
    counts = ncell[short]
    seg = np.repeat(short, counts)
    k = np.arange(seg.size) - np.repeat(np.cumsum(counts) - counts, counts)
    cx = ix0[seg] + k % nx[seg]
    cy = iy0[seg] + k // nx[seg]
    key = cx * (int(iy1.max()) + 2) + cy
    srt = np.argsort(key, kind="stable")
    key, seg = key[srt], seg[srt]
    if key.size == 0:
        return out
    start = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    size = np.diff(np.concatenate([start, [key.size]]))
    group_end = np.repeat(start + size, size)
    pos = np.arange(key.size)
    partners = group_end - pos - 1
    # process entries in batches of bounded pair count so memory stays flat even when many
    # segments pile up in one bucket (a vehicle hovering on a line)
    cum = np.cumsum(partners)
    edges = np.searchsorted(cum, np.arange(batch, cum[-1] + batch, batch), side="right")
    lo = 0
    for hi in np.unique(np.concatenate([edges, [key.size]])):
        if hi <= lo:
            continue
        p = pos[lo:hi]
        m = partners[lo:hi]
        total = int(m.sum())
        if total:
            first = np.repeat(p, m)
            off = np.arange(total) - np.repeat(np.cumsum(m) - m, m) + 1
            a, b = seg[first], seg[first + off]
            out.append((np.minimum(a, b), np.maximum(a, b)))
        lo = hi
    return out


def find_crossings(t: Sequence[float], x: Sequence[float], y: Sequence[float],
                   line_id: Sequence, *, lat: Sequence[float] | None = None,
                   lon: Sequence[float] | None = None, min_angle: float = 10.0,
                   min_dt: float = 60.0, self_crossings: bool = True, ends: str = "include",
                   max_gap: float | None = None, min_speed: float = 0.2,
                   cell_size: float | None = None,
                   tol: float = 1e-9, max_cells_per_segment: int = 64,
                   batch_pairs: int = 2_000_000) -> pd.DataFrame:
    """Find every crossover between lines and of each line with itself.

    Parameters
    ----------
    t : array_like
        Time of each state (s). Rows need not be sorted.
    x, y : array_like
        Projected coordinates (m), e.g. UTM easting and northing. Rows with NaN are skipped.
    line_id : array_like
        Line of each state (compared as text). Rows with an empty or missing id are skipped.
    lat, lon : array_like, optional
        Geodetic coordinates (degrees) of the same rows: give them to get ``lat``/``lon`` of the
        crossing and headings relative to true north.
    min_angle : float
        Crossings at a smaller acute angle (degrees) are rejected as near-parallel.
    min_dt : float
        Crossings whose two passes are less than this many seconds apart are not crossovers.
    self_crossings : bool
        Include crossings of a line with itself.
    ends : {"include", "exclude"}
        Keep (flagged ``touch``) or drop crossings that lie on an end state of a piece.
    max_gap : float, optional
        Consecutive states of one line further apart in time than this (s) are not joined.
    min_speed : float
        Segments slower than this (m/s) are ignored: a vehicle hovering or at rest on a line
        (station keeping, a gravity tie) draws a tangle of position jitter whose "crossings" are
        not crossovers. Set 0 to keep every segment.
    cell_size : float, optional
        Bucket size (m); default twice the median segment length.
    tol : float
        Tolerance of the segment parameter at vertices (fraction of the segment length).
    max_cells_per_segment, batch_pairs : int
        Tuning of the spatial hash (see the module notes); results do not depend on them.

    Returns
    -------
    pandas.DataFrame
        One row per crossover with the columns described in the module docstring (CROSSING_COLUMNS),
        sorted by ``t_a``. ``attrs["rejected"]`` counts rejected candidates by reason
        (``near_parallel``, ``parallel``, ``same_instant``, ``touch``).
    """
    if ends not in ("include", "exclude"):
        raise ValueError(f"ends must be 'include' or 'exclude', got {ends!r}")
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    n_rows = t.size
    if not (x.size == y.size == n_rows == len(line_id)):
        raise ValueError("t, x, y and line_id must have the same length")
    ids = pd.Series(np.asarray(line_id, dtype=object)).astype("string")
    valid_id = ids.notna().to_numpy() & (ids.fillna("").str.strip() != "").to_numpy()
    codes, names = pd.factorize(ids.where(valid_id, None))
    names = np.asarray(names, dtype=object)
    has_geo = lat is not None and lon is not None
    lat_a = np.asarray(lat, dtype=float) if has_geo else None
    lon_a = np.asarray(lon, dtype=float) if has_geo else None

    empty = _empty_result()
    usable = valid_id & np.isfinite(t) & np.isfinite(x) & np.isfinite(y)
    rows = np.flatnonzero(usable)
    rows = rows[np.argsort(t[rows], kind="stable")]
    if rows.size < 2:
        return empty

    # Segments join consecutive usable rows of the same line (global time order).
    r0, r1 = rows[:-1], rows[1:]
    join = codes[r0] == codes[r1]
    if max_gap is not None:
        join &= (t[r1] - t[r0]) <= max_gap
    r0, r1 = r0[join], r1[join]
    if r0.size == 0:
        return empty
    # piece boundaries: a segment is "last" if the next segment does not start where it ends
    nxt_starts = np.concatenate([r0[1:] == r1[:-1], [False]])
    prv_ends = np.concatenate([[False], r1[:-1] == r0[1:]])
    is_last = ~nxt_starts
    is_first = ~prv_ends

    x0, y0, x1, y1 = x[r0], y[r0], x[r1], y[r1]
    dx, dy = x1 - x0, y1 - y0
    length = np.hypot(dx, dy)
    seg_dt = t[r1] - t[r0]
    with np.errstate(divide="ignore", invalid="ignore"):
        moving = length >= min_speed * seg_dt
    nonzero = (length > 0) & moving
    if not nonzero.any():
        return empty
    if cell_size is None:
        cell_size = 2.0 * float(np.median(length[nonzero]))
    keep = np.flatnonzero(nonzero)

    order = np.lexsort((t, codes))
    order = order[usable[order]]
    dist_rows = along_track_distance(x, y, codes, order)

    rejected = dict.fromkeys(_REJECT_KEYS, 0)
    hits: list[tuple[np.ndarray, ...]] = []
    batches = _candidate_pairs(x0[keep], y0[keep], x1[keep], y1[keep], cell_size,
                               max_cells=max_cells_per_segment, batch=batch_pairs)
    for ia, ib in batches:
        i, j = keep[ia], keep[ib]
        # adjacent segments share a vertex by construction; they never form a crossover
        same_line = codes[r0[i]] == codes[r0[j]]
        adjacent = same_line & ((r1[i] == r0[j]) | (r1[j] == r0[i]))
        ok = ~adjacent
        if not self_crossings:
            ok &= ~same_line
        # segments of one line that cannot be min_dt apart in time: skip before any geometry
        # (between different lines such pairs are intersected and counted as same_instant)
        max_sep = np.maximum(t[r1[j]] - t[r0[i]], t[r1[i]] - t[r0[j]])
        ok &= ~same_line | (max_sep >= min_dt)
        i, j = i[ok], j[ok]
        if i.size == 0:
            continue
        wx, wy = x0[j] - x0[i], y0[j] - y0[i]
        denom = dx[i] * dy[j] - dy[i] * dx[j]
        dot = dx[i] * dx[j] + dy[i] * dy[j]
        scale = length[i] * length[j]
        parallel = np.abs(denom) <= tol * scale
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (wx * dy[j] - wy * dx[j]) / denom
            u = (wx * dy[i] - wy * dx[i]) / denom
        # half-open at the far vertex, closed on the last segment of a piece
        s_ok = (s >= -tol) & np.where(is_last[i], s <= 1.0 + tol, s < 1.0 - tol)
        u_ok = (u >= -tol) & np.where(is_last[j], u <= 1.0 + tol, u < 1.0 - tol)
        inside = ~parallel & s_ok & u_ok
        rejected["parallel"] += int(np.count_nonzero(
            parallel & _collinear_overlap(x0, y0, x1, y1, dx, dy, length, i, j, tol)))
        i, j, s, u = i[inside], j[inside], s[inside], u[inside]
        angle = np.degrees(np.arctan2(np.abs(denom[inside]), np.abs(dot[inside])))
        hits.append((i, j, np.clip(s, 0.0, 1.0), np.clip(u, 0.0, 1.0), angle))

    if not hits:
        empty.attrs["rejected"] = rejected
        return empty
    i, j, s, u, angle = (np.concatenate(c) for c in zip(*hits, strict=True))
    # the same segment pair can be found in several buckets
    _, first = np.unique(i.astype(np.int64) * r0.size + j, return_index=True)
    i, j, s, u, angle = i[first], j[first], s[first], u[first], angle[first]

    ta = t[r0[i]] + s * (t[r1[i]] - t[r0[i]])
    tb = t[r0[j]] + u * (t[r1[j]] - t[r0[j]])
    same_instant = np.abs(tb - ta) < min_dt
    rejected["same_instant"] = int(np.count_nonzero(same_instant))
    near_par = ~same_instant & (angle < min_angle)
    rejected["near_parallel"] = int(np.count_nonzero(near_par))
    touch = (((s <= tol) & is_first[i]) | ((s >= 1.0 - tol) & is_last[i])
             | ((u <= tol) & is_first[j]) | ((u >= 1.0 - tol) & is_last[j]))
    keep_hit = ~same_instant & ~near_par
    if ends == "exclude":
        rejected["touch"] = int(np.count_nonzero(keep_hit & touch))
        keep_hit &= ~touch
    i, j, s, u, angle, ta, tb, touch = (a[keep_hit] for a in (i, j, s, u, angle, ta, tb, touch))

    # chronological order: a is the earlier pass
    swap = tb < ta
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    s, u = np.where(swap, u, s), np.where(swap, s, u)
    ta, tb = np.where(swap, tb, ta), np.where(swap, ta, tb)

    px = x0[i] + s * dx[i]
    py = y0[i] + s * dy[i]
    out = pd.DataFrame({
        "line_a": pd.array(names[codes[r0[i]]], dtype="string"),
        "line_b": pd.array(names[codes[r0[j]]], dtype="string"),
        "t_a": ta, "t_b": tb, "x": px, "y": py,
    })
    if has_geo:
        out["lat"] = lat_a[r0[i]] + s * (lat_a[r1[i]] - lat_a[r0[i]])
        out["lon"] = lon_a[r0[i]] + s * _dlon(lon_a[r0[i]], lon_a[r1[i]])
        out["lon"] = (out["lon"] + 180.0) % 360.0 - 180.0
        out["heading_a"] = _geodesic_azimuth(lat_a, lon_a, r0[i], r1[i])
        out["heading_b"] = _geodesic_azimuth(lat_a, lon_a, r0[j], r1[j])
    else:
        out["lat"] = np.nan
        out["lon"] = np.nan
        out["heading_a"] = np.degrees(np.arctan2(dx[i], dy[i])) % 360.0
        out["heading_b"] = np.degrees(np.arctan2(dx[j], dy[j])) % 360.0
    out["angle"] = angle
    out["dist_a"] = dist_rows[r0[i]] + s * length[i]
    out["dist_b"] = dist_rows[r0[j]] + u * length[j]
    out["touch"] = touch
    out["row_a"] = r0[i]
    out["s_a"] = s
    out["row_b"] = r0[j]
    out["s_b"] = u
    out = out.sort_values(["t_a", "t_b"], kind="stable").reset_index(drop=True)
    out = out[list(CROSSING_COLUMNS)]
    out.attrs["rejected"] = rejected
    return out


def _collinear_overlap(x0, y0, x1, y1, dx, dy, length, i, j, tol) -> np.ndarray:
    """True where parallel segments i, j lie on one line and overlap (no single crossing)."""
    # distance of j's start from the line through i, relative to i's length
    off = np.abs((x0[j] - x0[i]) * dy[i] - (y0[j] - y0[i]) * dx[i]) / np.maximum(length[i], 1e-300)
    on_line = off <= tol * np.maximum(length[i], length[j])
    ux, uy = dx[i] / np.maximum(length[i], 1e-300), dy[i] / np.maximum(length[i], 1e-300)
    a0 = np.zeros_like(off)
    a1 = length[i]
    b0 = (x0[j] - x0[i]) * ux + (y0[j] - y0[i]) * uy
    b1 = (x1[j] - x0[i]) * ux + (y1[j] - y0[i]) * uy
    overlap = (np.minimum(a1, np.maximum(b0, b1)) - np.maximum(a0, np.minimum(b0, b1))) >= 0
    return on_line & overlap


def _dlon(lon0: np.ndarray, lon1: np.ndarray) -> np.ndarray:
    """Longitude difference reduced to [-180, 180) degrees (segments across the antimeridian)."""
    return (lon1 - lon0 + 180.0) % 360.0 - 180.0


def _geodesic_azimuth(lat: np.ndarray, lon: np.ndarray, r0: np.ndarray,
                      r1: np.ndarray) -> np.ndarray:
    from pyproj import Geod

    az, _, _ = Geod(ellps="WGS84").inv(lon[r0], lat[r0], lon[r1], lat[r1])
    return np.asarray(az, dtype=float) % 360.0


def _empty_result() -> pd.DataFrame:
    out = pd.DataFrame({c: pd.Series(dtype=float) for c in CROSSING_COLUMNS})
    out["line_a"] = pd.Series(dtype="string")
    out["line_b"] = pd.Series(dtype="string")
    out["touch"] = pd.Series(dtype=bool)
    out["row_a"] = pd.Series(dtype=np.int64)
    out["row_b"] = pd.Series(dtype=np.int64)
    out.attrs["rejected"] = dict.fromkeys(_REJECT_KEYS, 0)
    return out
