"""Aiding measurements onto keyframes: robust binning, DVL dropouts, GNSS screening.

Depth and DVL come at several samples per keyframe interval; the graph takes one value per
keyframe. :func:`bin_measurements` assigns every sample to its nearest keyframe (within
``half_window``), rejects spikes inside each bin against a robust local model (median and MAD of
the residuals of a per-bin straight line in time, so that a diving or turning vehicle does not
look like a spike), and returns the mean of the rest with its standard error.

GNSS fixes are not averaged (the graph uses each fix with a robust loss); :func:`screen_gnss`
only flags gross outliers, within each surfacing against the other fixes of that surfacing and,
for surfacings with too few fixes, against a dead-reckoned track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.geodesy import enu_to_ecef_matrix

__all__ = [
    "Binned",
    "GnssScreen",
    "MAD_TO_SIGMA",
    "bin_measurements",
    "dropout_intervals",
    "screen_gnss",
]

#: MAD of a Gaussian sample times this is its standard deviation (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.482602218505602

#: Default spike threshold in robust standard deviations.
DEFAULT_THRESHOLD = 5.0


@dataclass(frozen=True, eq=False)
class Binned:
    """Measurements averaged onto keyframes (output of :func:`bin_measurements`).

    Attributes
    ----------
    index_key : ndarray of int, shape (m,)
        Keyframe index of each non-empty bin (increasing).
    t_mean : ndarray, shape (m,)
        Mean time of the samples used in each bin, s (the mean refers to this time).
    mean : ndarray, shape (m, k)
        Mean of the samples used (with ``detrend``: the straight-line fit at ``t_mean``, which
        is the same number).
    sigma_of_mean : ndarray, shape (m, k)
        Standard error of ``mean``; see :func:`bin_measurements`.
    n_used, n_rejected : ndarray of int, shape (m,)
        Samples used and rejected as spikes in each bin.
    rejected_mask : ndarray of bool, shape (n,)
        Per input sample: True where rejected as a spike.
    assigned : ndarray of bool, shape (n,)
        Per input sample: True where it fell into a bin (finite and within ``half_window``).
    """

    index_key: np.ndarray
    t_mean: np.ndarray
    mean: np.ndarray
    sigma_of_mean: np.ndarray
    n_used: np.ndarray
    n_rejected: np.ndarray
    rejected_mask: np.ndarray
    assigned: np.ndarray

    def __len__(self) -> int:
        return len(self.index_key)

    @property
    def total_rejected(self) -> int:
        return int(self.rejected_mask.sum())


def _nearest_key(t_meas: np.ndarray, t_key: np.ndarray, half_window: float):
    j = np.searchsorted(t_key, t_meas)
    lo = np.clip(j - 1, 0, len(t_key) - 1)
    hi = np.clip(j, 0, len(t_key) - 1)
    pick = np.where(np.abs(t_meas - t_key[lo]) <= np.abs(t_key[hi] - t_meas), lo, hi)
    inside = np.abs(t_meas - t_key[pick]) <= half_window
    return pick, inside


def _group_median(group: np.ndarray, x: np.ndarray, n_groups: int):
    """Median of x within each group (groups 0..n_groups-1; empty groups give NaN)."""
    order = np.lexsort((x, group))
    gs, xs = group[order], x[order]
    first = np.searchsorted(gs, np.arange(n_groups), side="left")
    count = np.searchsorted(gs, np.arange(n_groups), side="right") - first
    med = np.full(n_groups, np.nan)
    has = count > 0
    lo = first[has] + (count[has] - 1) // 2
    hi = first[has] + count[has] // 2
    med[has] = 0.5 * (xs[lo] + xs[hi])
    return med


def _line_fit(group, tt, x, use, n_groups):
    """Per-group least-squares line x = a + b (t - t_mean) over samples ``use``.

    Returns t_mean, a (n_groups,), b (n_groups, k), counts; b is 0 where fewer than 2 samples or
    no spread in time.
    """
    g = group[use]
    w = np.bincount(g, minlength=n_groups).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        t_mean = np.bincount(g, weights=tt[use], minlength=n_groups) / w
        dt = tt[use] - t_mean[g]
        stt = np.bincount(g, weights=dt * dt, minlength=n_groups)
        a = np.empty((n_groups, x.shape[1]))
        b = np.zeros((n_groups, x.shape[1]))
        for c in range(x.shape[1]):
            a[:, c] = np.bincount(g, weights=x[use, c], minlength=n_groups) / w
            stx = np.bincount(g, weights=dt * (x[use, c] - a[g, c]), minlength=n_groups)
            b[:, c] = np.where(stt > 0, stx / np.where(stt > 0, stt, 1.0), 0.0)
    return t_mean, a, b, w


def _spikes(group, tt, x, use, n_groups, *, threshold, floor, detrend):
    """Samples whose residual about the group's robust model exceeds ``threshold`` sigmas.

    The model is the group's least-squares line in time (``detrend``) or its median; the
    residuals' spread is ``MAD_TO_SIGMA * MAD`` per component, floored at ``floor`` (n, k).
    A sample is flagged if any component exceeds the threshold.
    """
    k = x.shape[1]
    if detrend:
        t_mean, a, b, _ = _line_fit(group, tt, x, use, n_groups)
        model = a[group] + b[group] * (tt - t_mean[group])[:, None]
    else:
        model = np.stack([_group_median(group[use], x[use, c], n_groups)[group]
                          for c in range(k)], axis=1)
    flagged = np.zeros(len(tt), dtype=bool)
    for c in range(k):
        resid = np.where(use, x[:, c] - model[:, c], 0.0)
        med = _group_median(group[use], resid[use], n_groups)
        dev = np.abs(resid - med[group])
        mad = _group_median(group[use], dev[use], n_groups)
        scale = np.maximum(MAD_TO_SIGMA * mad[group], floor[:, c])
        flagged |= use & (dev > threshold * scale)
    return flagged


def bin_measurements(t_meas, values, t_key, *, half_window: float, robust: bool = True,
                     threshold: float = DEFAULT_THRESHOLD, scale_floor=0.0,
                     detrend: bool = True, sigma=None, min_for_rejection: int = 4) -> Binned:
    """Average measurements onto keyframes with spike rejection inside each bin.

    Parameters
    ----------
    t_meas : array_like, shape (n,)
        Measurement times, s (any order; NaN times are ignored).
    values : array_like, shape (n,) or (n, k)
        Measurements; rows with a non-finite value are ignored (not counted as spikes).
    t_key : array_like, shape (p,)
        Keyframe times, s, increasing.
    half_window : float, keyword-only
        A sample belongs to its nearest keyframe if it lies within this many seconds of it.
    robust : bool, keyword-only
        Reject spikes (default True).
    threshold : float, keyword-only
        A sample is a spike when a component's residual exceeds ``threshold`` robust standard
        deviations (``MAD_TO_SIGMA * MAD`` of the bin's residuals, floored at ``scale_floor``).
    scale_floor : float or array_like (k,), keyword-only
        Smallest robust standard deviation, in the units of ``values`` (e.g. the sensor's noise
        sigma): without it a bin of quantised or identical values has MAD = 0 and rejects
        everything that differs by one count.
    detrend : bool, keyword-only
        Take residuals about a per-bin least-squares straight line in time (default) instead of
        about the median, so that a steady change within the window is not a spike.
    sigma : float or array_like (n,) or (n, k), optional, keyword-only
        Prior 1-sigma noise of each sample. The standard error is then the larger of the
        prior one, ``sqrt(sum sigma_i^2) / n``, and the empirical one; without it the empirical
        one, ``s / sqrt(n)`` (``s`` the residual standard deviation), NaN for a single sample.
    min_for_rejection : int, keyword-only
        Bins with fewer samples are not screened (a median of 2 or 3 samples says little).

    Returns
    -------
    Binned
    """
    t_meas = np.asarray(t_meas, dtype=float)
    t_key = np.asarray(t_key, dtype=float)
    x = np.asarray(values, dtype=float)
    one_d = x.ndim == 1
    if one_d:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != len(t_meas):
        raise ValueError(f"values must have shape ({len(t_meas)},) or ({len(t_meas)}, k), "
                         f"got {np.shape(values)}")
    if t_key.ndim != 1 or len(t_key) == 0 or np.any(np.diff(t_key) <= 0):
        raise ValueError("t_key must be a non-empty, strictly increasing 1-D array")
    if not half_window > 0:
        raise ValueError(f"half_window must be positive, got {half_window!r}")
    n, k = x.shape
    floor = np.broadcast_to(np.asarray(scale_floor, dtype=float), (k,))
    finite = np.isfinite(t_meas) & np.all(np.isfinite(x), axis=1)
    key = np.zeros(n, dtype=int)
    inside = np.zeros(n, dtype=bool)
    key[finite], inside[finite] = _nearest_key(t_meas[finite], t_key, half_window)
    assigned = finite & inside

    # Compact group numbers over the occupied keyframes.
    occupied, group_a = np.unique(key[assigned], return_inverse=True)
    n_groups = len(occupied)
    group = np.zeros(n, dtype=int)
    group[assigned] = group_a
    rejected = np.zeros(n, dtype=bool)
    use = assigned.copy()

    if robust and n_groups:
        counts = np.bincount(group[assigned], minlength=n_groups)
        screen = assigned & (counts[group] >= min_for_rejection)
        rejected = _spikes(group, t_meas, x, assigned, n_groups, threshold=threshold,
                           floor=np.broadcast_to(floor, (n, k)), detrend=detrend) & screen
        use = assigned & ~rejected

    t_mean, mean, b, n_used = _line_fit(group, t_meas, x, use, n_groups)
    if detrend:
        model = mean[group] + b[group] * (t_meas - t_mean[group])[:, None]
        dof = 2
    else:
        model = mean[group]
        dof = 1
    r = np.where(use[:, None], x - model, 0.0)
    ss = np.stack([np.bincount(group[use], weights=r[use, c] ** 2, minlength=n_groups)
                   for c in range(k)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # With a line fitted to 2 points the residuals vanish: fall back to dof = 1.
        d = np.where(n_used > dof, dof, 1)
        s2 = ss / np.maximum(n_used - d, 1)[:, None]
        sem = np.where((n_used > 1)[:, None], np.sqrt(s2 / n_used[:, None]), np.nan)
    if sigma is not None:
        sig = np.asarray(sigma, dtype=float)
        sig = np.broadcast_to(sig[:, None] if sig.ndim == 1 else sig, (n, k))
        var_sum = np.stack([np.bincount(group[use], weights=sig[use, c] ** 2,
                                        minlength=n_groups) for c in range(k)], axis=1)
        prior = np.sqrt(var_sum) / n_used[:, None]
        sem = np.where(np.isnan(sem), prior, np.fmax(sem, prior))
    keep = n_used > 0
    n_rej = np.bincount(group[rejected], minlength=n_groups)
    return Binned(index_key=occupied[keep], t_mean=t_mean[keep], mean=mean[keep],
                  sigma_of_mean=sem[keep], n_used=n_used[keep].astype(int),
                  n_rejected=n_rej[keep], rejected_mask=rejected, assigned=assigned)


def dropout_intervals(t, usable, *, max_gap: float, t_range: tuple[float, float] | None = None):
    """Intervals without usable samples longer than ``max_gap`` (e.g. DVL bottom-lock losses).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s, increasing.
    usable : array_like of bool, shape (n,)
        True where the sample is usable (DVL: ``valid`` and finite velocity).
    max_gap : float, keyword-only
        Shortest reported dropout, s.
    t_range : (float, float), optional, keyword-only
        Survey span; the stretches before the first and after the last usable sample count too.

    Returns
    -------
    ndarray, shape (m, 2)
        (start, end), s: the last usable sample before and the first after each dropout (or the
        ends of ``t_range``).
    """
    t = np.asarray(t, dtype=float)
    tu = t[np.asarray(usable, dtype=bool)]
    if t_range is not None:
        edges = np.concatenate([[t_range[0]], tu, [t_range[1]]])
    else:
        edges = tu
    if len(edges) < 2:
        return np.empty((0, 2))
    gap = np.diff(edges)
    i = np.flatnonzero(gap > max_gap)
    return np.column_stack([edges[i], edges[i + 1]])


@dataclass(frozen=True, eq=False)
class GnssScreen:
    """Result of :func:`screen_gnss`.

    Attributes
    ----------
    accepted : ndarray of bool, shape (n,)
    residual_enu : ndarray, shape (n, 3)
        Fix minus track (east, north, up), m.
    cluster : ndarray of int, shape (n,)
        Surfacing number of each fix (fixes closer than ``cluster_gap`` in time).
    reason : ndarray of str, shape (n,)
        "" for accepted fixes, else "cluster" (against its surfacing) or "track".
    """

    accepted: np.ndarray
    residual_enu: np.ndarray
    cluster: np.ndarray
    reason: np.ndarray

    @property
    def n_rejected(self) -> int:
        return int((~self.accepted).sum())


def screen_gnss(t_fix, r_fix_e, sigma_enu, lat, lon, t_track, r_track_e, *,
                track_sigma=100.0, cluster_gap: float = 60.0,
                threshold: float = DEFAULT_THRESHOLD, min_cluster: int = 4) -> GnssScreen:
    """Flag gross GNSS outliers; the rest are kept individually for the graph's robust loss.

    Within a surfacing (fixes less than ``cluster_gap`` apart) the dead-reckoned track drifts
    only slowly, so the fix-minus-track residuals of one surfacing share one offset: a fix whose
    residual differs from the surfacing's median residual by more than ``threshold`` robust
    sigmas (MAD, floored by the fix's own sigma) is rejected. Surfacings with fewer than
    ``min_cluster`` fixes are checked against the track itself with
    ``sqrt(sigma_fix^2 + track_sigma^2)``.

    Parameters
    ----------
    t_fix : array_like, shape (n,)
        Fix times, s.
    r_fix_e : array_like, shape (n, 3)
        Fix positions in ECEF (of the IMU reference point or of the antenna, consistently with
        ``r_track_e``), m.
    sigma_enu : array_like, shape (n, 3)
        1-sigma of each fix (east, north, up), m.
    lat, lon : array_like, shape (n,)
        Geodetic position of each fix, degrees (for the local ENU axes).
    t_track, r_track_e : array_like, shapes (p,), (p, 3)
        Reference track (ECEF, m), linearly interpolated to the fix times.
    track_sigma : float or array_like (n,), keyword-only
        1-sigma horizontal and vertical uncertainty of the track at each fix, m.
    cluster_gap, threshold, min_cluster : keyword-only
        See above.

    Returns
    -------
    GnssScreen
    """
    t_fix = np.asarray(t_fix, dtype=float)
    n = len(t_fix)
    r_fix_e = np.asarray(r_fix_e, dtype=float).reshape(n, 3)
    sigma_enu = np.asarray(sigma_enu, dtype=float).reshape(n, 3)
    t_track = np.asarray(t_track, dtype=float)
    r_track_e = np.asarray(r_track_e, dtype=float)
    if n == 0:
        return GnssScreen(np.zeros(0, bool), np.zeros((0, 3)), np.zeros(0, int),
                          np.zeros(0, dtype="<U7"))
    track_at = np.column_stack([np.interp(t_fix, t_track, r_track_e[:, c]) for c in range(3)])
    rot_en = enu_to_ecef_matrix(lat, lon)
    resid = np.einsum("nji,nj->ni", rot_en, r_fix_e - track_at)
    cluster = np.concatenate([[0], np.cumsum(np.diff(t_fix) > cluster_gap)])
    n_cl = int(cluster[-1]) + 1
    size = np.bincount(cluster, minlength=n_cl)
    reason = np.full(n, "", dtype="<U7")

    big = size[cluster] >= min_cluster
    # Detrended: at the surface the track may drift (no bottom lock) during the surfacing.
    bad_cluster = big & _spikes(cluster, t_fix, resid, np.ones(n, bool), n_cl,
                                threshold=threshold, floor=sigma_enu, detrend=True)
    reason[bad_cluster] = "cluster"

    ts = np.broadcast_to(np.asarray(track_sigma, dtype=float), (n,))
    scale = np.sqrt(sigma_enu**2 + ts[:, None] ** 2)
    bad_track = ~big & np.any(np.abs(resid) > threshold * scale, axis=1)
    reason[bad_track] = "track"
    return GnssScreen(accepted=~(bad_cluster | bad_track), residual_enu=resid, cluster=cluster,
                      reason=reason)
