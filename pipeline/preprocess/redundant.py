"""Redundant sensor block: least-squares combination, parity residual, fault detection/isolation.

A block of M >= 4 single-axis sensors with calibrated axes ``e_i`` (body frame), scale factors
``K_i``, biases ``b_i`` and non-linearities ``a3_i`` (calibration.toml, source eq. (13)) measures
increments over (t_prev, t]::

    dm_i = K_i (e_i . dx + b_i dt + a3_i (e_i . dx)^2 / dt) + noise

The corrected sensor increments ``y_i`` give the body-frame increment ``dx`` by weighted least
squares, and the parity vector ``p = V W^(1/2) y`` (rows of V span the left null space of the
whitened geometry, ``V V^T = I``) carries everything the block measures that no body-frame vector
explains: noise and faults.

Fault detection and isolation (FDI) on a sliding window: per window of ``window`` seconds the
parity rate mean ``m_w`` is compared with a slowly adapting baseline (exponential moving average
with time constant ``baseline_time``, which absorbs constant or slowly varying parity offsets
from calibration errors; with ``model_error`` a regression on the body rate, which also absorbs
offsets that follow the motion). The statistic ``|m_w - b_(w-1)|^2 / var`` is chi-square with M - 3
degrees of freedom without a fault; an alarm needs ``confirm`` consecutive windows above the
threshold of the per-window false-alarm probability ``false_alarm``. The failed sensor is
isolated by the generalized likelihood ratio: for a fault in sensor i the parity moves along
``v_i`` (column i of V), and the sensor with the largest ``(v_i . d)^2 / |v_i|^2`` is chosen.
From the estimated onset (walking back over windows already deviating along ``v_i``, then one
more window) the sensor is excluded, the block is re-combined with the others and monitoring
continues (isolation needs at least five healthy sensors; with four
only detection is possible).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FaultEvent",
    "RedundantResult",
    "combine_redundant",
    "correct_sensors",
    "inject_fault",
    "parity_matrix",
]

#: Median of the chi-square distribution with one degree of freedom.
_CHI2_1_MEDIAN = 0.45493642311957283


@dataclass(frozen=True)
class FaultEvent:
    """A detected fault.

    ``t_detect`` time of the confirming window's end (s); ``t_onset`` the estimated onset
    (the sensor is excluded from here on); ``sensor`` 0-based index of the isolated sensor (None
    when it could not be isolated); ``statistic`` the chi-square value at detection;
    ``magnitude`` the estimated fault rate at detection (input units: rad/s or m/s^2);
    ``kind`` "isolated" or "detected".
    """

    t_detect: float
    t_onset: float
    sensor: int | None
    statistic: float
    magnitude: float
    kind: str


@dataclass(frozen=True, eq=False)
class RedundantResult:
    """Output of :func:`combine_redundant`.

    ``combined`` (n, 3) body-frame increments (row 0 is zero: the first row only marks the
    start); ``parity`` (n, M-3) whitened parity of the full block per sample, divided by
    ``sqrt(noise_density^2 dt)`` (standard normal without a fault); ``active`` (n, M) the
    sensors used at each sample; ``events`` the detected faults; ``window_t`` and
    ``window_statistic`` the end time and the test statistic of every tested window (of the
    sensor set active there); ``threshold`` the chi-square thresholds used per window;
    ``noise_density`` (M,) per sensor (input units per sqrt(Hz)).
    """

    combined: np.ndarray
    parity: np.ndarray
    active: np.ndarray
    events: list[FaultEvent]
    window_t: np.ndarray
    window_statistic: np.ndarray
    threshold: np.ndarray
    noise_density: np.ndarray


def parity_matrix(axes: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Parity matrix V, shape (M - 3, M): orthonormal rows with ``V W^(1/2) H = 0``."""
    h = np.asarray(axes, dtype=float)
    m = h.shape[0]
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=float)
    hw = h * np.sqrt(w)[:, None]
    u, s, _ = np.linalg.svd(hw, full_matrices=True)
    if m < 4 or s[-1] < 1e-9 * s[0]:
        raise ValueError(f"the {m} sensor axes do not span 3-D space with redundancy "
                         "(need M >= 4 axes, any three not coplanar)")
    return u[:, 3:].T


def correct_sensors(increments: np.ndarray, dt: np.ndarray, scale, bias, nonlinearity, *,
                    iterations: int = 2) -> np.ndarray:
    """Invert the sensor model: the input increment along each sensor's axis, (n, M).

    ``increments`` (n, M) raw output increments, ``dt`` (n,) interval lengths (s).
    """
    k = np.asarray(scale, dtype=float)
    b = np.asarray(bias, dtype=float)
    a3 = np.asarray(nonlinearity, dtype=float)
    dt = np.asarray(dt, dtype=float)[:, None]
    y = increments / k - b * dt
    if np.any(a3 != 0):
        with np.errstate(divide="ignore", invalid="ignore"):
            s = y.copy()
            for _ in range(iterations):        # fixed point of s = y - a3 s^2 / dt
                s = y - a3 * s * s / dt
        y = np.where(np.isfinite(s), s, y)
    return y


def _window_edges(t: np.ndarray, start: int, window: float) -> np.ndarray:
    """Indices i0 < i1 < ... of window boundaries from sample ``start`` (window = (i_k, i_k+1])."""
    t0 = t[start]
    n_win = int(np.floor((t[-1] - t0) / window))
    if n_win < 1:
        return np.array([start], dtype=int)
    edges_t = t0 + window * np.arange(n_win + 1)
    idx = np.searchsorted(t, edges_t, side="right") - 1
    idx[0] = start
    return np.unique(idx)


def _fdi_pass(t, dt, y, axes, weights, active, start, *, window, baseline_time, threshold_fn,
              confirm, model_error, combined_rate_scale, onset_sigma):
    """Monitor samples from ``start`` with sensor set ``active``: first event or None."""
    from scipy.signal import lfilter

    idx = np.flatnonzero(active)
    h = axes[idx]
    w = weights[idx]
    v = parity_matrix(h, w)
    dof = v.shape[0]
    edges = _window_edges(t, start, window)
    if edges.size < 3 or dof < 1:
        return None, np.empty(0), np.empty(0), np.empty(0)
    yw = y[start + 1:, idx] * np.sqrt(w)                 # whitened sensor increments
    # Window sums of the whitened increments; parity and body rate are linear in them.
    cy = np.vstack([np.zeros((1, idx.size)), np.cumsum(yw, axis=0)])
    ct = np.concatenate([[0.0], np.cumsum(dt[start + 1:])])
    rel = edges - start
    ysum = np.diff(cy[rel], axis=0)
    psum = ysum @ v.T
    tsum = np.diff(ct[rel])
    ok = tsum > 0
    m = np.where(ok[:, None], psum / np.where(ok, tsum, 1.0)[:, None], 0.0)
    lam = float(np.exp(-window / baseline_time))
    base = lfilter([1.0 - lam], [1.0, -lam], m, axis=0, zi=lam * m[:1])[0]
    k = np.arange(m.shape[0])
    var_base = lam ** (2 * k) / tsum[0] + (1 - lam) ** 2 * (1 - lam ** (2 * k)) / (
        (1 - lam**2) * np.median(tsum))
    d = m[1:] - base[:-1]
    var = 1.0 / np.where(ok[1:], tsum[1:], np.inf) + var_base[:-1]
    if model_error > 0:
        # Parity offsets that follow the body rate (axis and scale errors of the calibration):
        # model each window's parity mean as b + C x (x the window's body rate) and fit (b, C)
        # by exponentially weighted least squares over the earlier windows, with a prior sigma
        # on C from model_error. Faults do not follow x, so they stay in the residual.
        hw = h * np.sqrt(w)[:, None]
        xm = ysum @ np.linalg.pinv(hw).T / np.where(ok, tsum, 1.0)[:, None]
        sx = np.std(xm, axis=0)
        sx = np.where(sx > 0, sx, 1.0)
        n_w = m.shape[0]
        u = np.column_stack([np.ones(n_w), xm / sx])
        tw = np.where(ok, tsum, 0.0)
        uu = (tw[:, None, None] * u[:, :, None] * u[:, None, :]).reshape(n_w, 16)
        um = (tw[:, None, None] * u[:, :, None] * m[:, None, :]).reshape(n_w, 4 * dof)
        a_sum = lfilter([1.0], [1.0, -lam], uu, axis=0).reshape(n_w, 4, 4)
        b_sum = lfilter([1.0], [1.0, -lam], um, axis=0).reshape(n_w, 4, dof)
        sig_c = model_error * combined_rate_scale * sx
        prior = np.diag(np.concatenate([[0.0], 1.0 / sig_c**2]))
        a_inv = np.linalg.inv(a_sum + prior)
        theta = a_inv @ b_sum
        d = m[1:] - np.einsum("wi,wij->wj", u[1:], theta[:-1])
        var = (1.0 / np.where(ok[1:], tsum[1:], np.inf)
               + np.einsum("wi,wij,wj->w", u[1:], a_inv[:-1], u[1:]))
    stat = np.sum(d * d, axis=1) / var
    stat[~ok[1:]] = 0.0
    thr = threshold_fn(dof)
    t_end = t[edges[2:]]
    alarm = stat > thr
    vn = v / np.linalg.norm(v, axis=0)[None, :]          # unit columns v_i / |v_i|
    glr = (d @ vn) ** 2                                   # (windows, sensors)
    best = np.argmax(glr, axis=1)
    run = 0
    for j in np.flatnonzero(alarm):
        run = run + 1 if (j > 0 and alarm[j - 1] and best[j] == best[j - 1]) else 1
        if run >= confirm:
            j0 = j - confirm + 1
            # Walk back over windows where the parity already moved the same way along the
            # isolated sensor's direction by more than onset_sigma (a ramp starts quietly).
            col = best[j]
            proj = (d @ vn[:, col]) * np.sign(d[j] @ vn[:, col]) / np.sqrt(var)
            while j0 > 0 and proj[j0 - 1] > onset_sigma:
                j0 -= 1
            sensor = int(idx[best[j]]) if dof >= 2 else None
            # Fault rate (input units) along the isolated sensor: d = f sqrt(w_i) v_i.
            mag = float(d[j] @ v[:, col] / (np.sum(v[:, col] ** 2) * np.sqrt(w[col])))
            # Exclude from one window before the first alarm: a fault that began inside that
            # window may not have been strong enough there to alarm.
            ev = FaultEvent(t_detect=float(t_end[j]), t_onset=float(t[edges[j0]]),
                            sensor=sensor, statistic=float(stat[j]), magnitude=mag,
                            kind="isolated" if sensor is not None else "detected")
            n_keep = j + 1
            return ev, t_end[:n_keep], stat[:n_keep], np.full(n_keep, thr)
    return None, t_end, stat, np.full(stat.size, thr)


def combine_redundant(t: np.ndarray, increments: np.ndarray, axes: np.ndarray, *,
                      scale=1.0, bias=0.0, nonlinearity=0.0,
                      noise_density: np.ndarray | float | None = None,
                      detect: bool = True, window: float = 1.0, baseline_time: float = 300.0,
                      false_alarm: float = 1e-9, confirm: int = 2,
                      model_error: float = 1e-3, onset_sigma: float = 2.0,
                      gap_factor: float = 1.5) -> RedundantResult:
    """Combine a redundant block into body-frame increments, with fault detection and isolation.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s, strictly increasing; row 0 only marks the start.
    increments : ndarray, shape (n, M)
        Each sensor's output increment over (t_prev, t] (output units x s, e.g. rad or m/s).
    axes : ndarray, shape (M, 3)
        Unit sensor axes in the body frame.
    scale, bias, nonlinearity : float or ndarray (M,)
        Calibration (calibration.toml): output per input unit, input units, per input unit.
    noise_density : float or ndarray (M,), optional
        White-noise density of each sensor, input units per sqrt(Hz) (rad/s/sqrt(Hz) =
        rad/sqrt(s); m/s^2/sqrt(Hz)). Sets the weights and the test scale. If None the sensors
        are weighted equally and one density is estimated robustly (median) from the parity.
    detect : bool
        Run the FDI; False only combines.
    window : float
        FDI window length, s.
    baseline_time : float
        Time constant of the parity baseline, s.
    false_alarm : float
        False-alarm probability of one window's chi-square test.
    confirm : int
        Consecutive alarmed windows with the same isolated sensor needed for an event.
    onset_sigma : float
        After an alarm, earlier windows whose parity already moved along the isolated sensor's
        direction by more than this many sigma are counted as faulty too (onset estimate).
    gap_factor : float
        A row whose interval exceeds ``gap_factor`` times the median interval follows a gap;
        per SURVEY_FORMAT.md it holds only its own nominal interval's increment, so the median
        interval is used for its bias correction and its weight in the tests.
    model_error : float
        Prior sigma (rad, relative) of the calibration's axis and scale errors. With
        ``model_error > 0`` the baseline is a regression of the parity on the body rate, so
        parity offsets that follow the motion (a miscalibrated axis in a turn) are learned
        instead of raising alarms; 0 uses a constant baseline (only for perfect calibrations).
    """
    from scipy.stats import chi2

    t = np.asarray(t, dtype=float)
    inc = np.asarray(increments, dtype=float)
    axes = np.asarray(axes, dtype=float)
    n, m = inc.shape
    if axes.shape != (m, 3):
        raise ValueError(f"axes must be ({m}, 3) for {m} sensors, got {axes.shape}")
    if t.shape != (n,) or n < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing with one entry per row of increments")
    for name, val in (("window", window), ("baseline_time", baseline_time)):
        if not val > 0:
            raise ValueError(f"{name} must be positive, got {val!r}")
    if not 0 < false_alarm < 1 or int(confirm) != confirm or confirm < 1:
        raise ValueError("false_alarm must be in (0, 1) and confirm a positive integer")
    dt = np.concatenate([[np.nan], np.diff(t)])
    nominal = float(np.median(dt[1:]))
    dt[1:] = np.where(dt[1:] > gap_factor * nominal, nominal, dt[1:])
    y = np.zeros_like(inc)
    y[1:] = correct_sensors(inc[1:], dt[1:], scale, bias, nonlinearity)
    if noise_density is None:
        v = parity_matrix(axes)
        p = (y[1:] @ v.T) / np.sqrt(dt[1:, None])
        q = float(np.median(p * p) / _CHI2_1_MEDIAN)
        density = np.full(m, np.sqrt(q))
    else:
        density = np.broadcast_to(np.asarray(noise_density, dtype=float), (m,)).copy()
        if np.any(~(density > 0)):
            raise ValueError("noise_density must be positive")
    weights = 1.0 / density**2
    v_full = parity_matrix(axes, weights)
    parity = np.zeros((n, m - 3))
    parity[1:] = ((y[1:] * np.sqrt(weights)) @ v_full.T) / np.sqrt(dt[1:, None])
    active = np.ones((n, m), dtype=bool)
    events: list[FaultEvent] = []
    wt, ws, wthr = [], [], []
    if detect:
        start = 0
        act = np.ones(m, dtype=bool)
        rate_scale = float(np.sqrt(np.max(weights)))
        while act.sum() >= 4:
            ev, te, st, th = _fdi_pass(
                t, dt, y, axes, weights, act, start, window=window,
                baseline_time=baseline_time, threshold_fn=lambda k: chi2.isf(false_alarm, k),
                confirm=int(confirm), model_error=model_error, combined_rate_scale=rate_scale,
                onset_sigma=onset_sigma)
            wt.append(te)
            ws.append(st)
            wthr.append(th)
            if ev is None:
                break
            events.append(ev)
            if ev.sensor is None:
                break
            start = int(np.searchsorted(t, ev.t_onset, side="left"))
            act = act.copy()
            act[ev.sensor] = False
            active[start + 1:, ev.sensor] = False
            # Windows after the onset are re-tested with the reduced set.
            keep = wt[-1] <= ev.t_onset
            wt[-1], ws[-1], wthr[-1] = wt[-1][keep], ws[-1][keep], wthr[-1][keep]
    combined = np.zeros((n, 3))
    # The active set only changes at event onsets: combine segment by segment.
    cuts = sorted({1, n, *(int(np.searchsorted(t, e.t_onset, side="left")) + 1
                           for e in events if e.sensor is not None)})
    for a, b in itertools.pairwise(cuts):
        if b <= a:
            continue
        idx = np.flatnonzero(active[a])
        hw = axes[idx] * np.sqrt(weights[idx])[:, None]
        op = np.linalg.pinv(hw)                              # (3, k): (H^T W H)^-1 H^T W^(1/2)
        combined[a:b] = (y[a:b][:, idx] * np.sqrt(weights[idx])) @ op.T
    def cat(a):
        return (np.concatenate(a) if a else np.empty(0))
    return RedundantResult(combined=combined, parity=parity, active=active, events=events,
                           window_t=cat(wt), window_statistic=cat(ws), threshold=cat(wthr),
                           noise_density=density)


def inject_fault(t: np.ndarray, increments: np.ndarray, sensor: int, *, kind: str,
                 t0: float, size: float) -> np.ndarray:
    """Return a copy of ``increments`` with a fault added to one sensor from time ``t0``.

    ``kind="step"``: the sensor's output rate jumps by ``size`` (output units) at t0;
    ``kind="ramp"``: it drifts by ``size`` per second from t0. Each sample gets the fault
    integrated over its own interval.
    """
    t = np.asarray(t, dtype=float)
    out = np.array(increments, dtype=float, copy=True)
    if kind == "step":
        def integral(tt):
            return size * np.maximum(tt - t0, 0.0)
    elif kind == "ramp":
        def integral(tt):
            return 0.5 * size * np.maximum(tt - t0, 0.0) ** 2
    else:
        raise ValueError(f"kind must be 'step' or 'ramp', got {kind!r}")
    f = integral(t)
    out[1:, sensor] += np.diff(f)
    return out
