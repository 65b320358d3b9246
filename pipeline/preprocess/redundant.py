"""Redundant sensor block: least-squares combination, parity residual, fault detection/isolation.

A block of M >= 4 single-axis sensors with calibrated axes ``e_i`` (body frame), scale factors
``K_i``, biases ``b_i`` and non-linearities ``a3_i`` (calibration.toml, source eq. (13)) measures
increments over (t_prev, t]::

    dm_i = K_i (e_i . dx + b_i dt + a3_i (e_i . dx)^2 / dt) + noise

The corrected sensor increments ``y_i`` give the body-frame increment ``dx`` by weighted least
squares, and the parity vector ``p = V W^(1/2) y`` (rows of V span the left null space of the
whitened geometry, ``V V^T = I``) carries everything the block measures that no body-frame vector
explains: noise and faults.

Fault detection and isolation (:mod:`vgrav.pipeline.preprocess.fdi`): a GLR test of a step or
a ramp along each sensor's parity direction, over growing windows after every candidate onset,
against a Kalman-filtered model of the healthy parity (level random walk from the survey's bias
figures, any constant drift, a term that follows the motion for calibration errors), with the
threshold of a design false-alarm rate per hour. An isolated sensor is excluded from the start
of its onset's likelihood interval, the block is re-combined with the others and monitoring
continues (isolation needs at least five healthy sensors; with four only detection is
possible).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.pipeline.preprocess.fdi import (
    HYPOTHESES,
    FdiConfig,
    glr_pass,
    make_windows,
    noise_scale,
)

_DEG_PER_H = math.pi / 180.0 / 3600.0        # deg/h -> rad/s
_DEG_PER_SQRT_H = math.pi / 180.0 / 60.0     # deg/sqrt(h) -> rad/sqrt(s)

__all__ = [
    "FaultEvent",
    "RedundantResult",
    "combine_redundant",
    "correct_sensors",
    "declared_noise",
    "inject_fault",
    "parity_matrix",
]

@dataclass(frozen=True)
class FaultEvent:
    """A detected fault.

    ``t_detect`` end of the confirming window (s); ``t_onset`` the estimated onset (the lag
    that maximises the GLR); ``t_exclude`` the start of the onset's likelihood interval,
    from where the sensor is excluded; ``sensor`` 0-based index of the isolated sensor (None
    when it could not be isolated); ``statistic`` the GLR statistic at detection; ``magnitude``
    the estimated fault: a step's rate (input units, rad/s or m/s^2) or a ramp's rate of change
    (input units per s); ``kind`` "isolated" or "detected"; ``hypothesis`` "step" or "ramp".
    """

    t_detect: float
    t_onset: float
    sensor: int | None
    statistic: float
    magnitude: float
    kind: str
    hypothesis: str = "step"
    t_exclude: float = math.nan


@dataclass(frozen=True, eq=False)
class RedundantResult:
    """Output of :func:`combine_redundant`.

    ``combined`` (n, 3) body-frame increments (row 0 is zero: the first row only marks the
    start); ``parity`` (n, M-3) whitened parity of the full block per sample, divided by
    ``sqrt(noise_density^2 dt)`` (standard normal without a fault, apart from its offset);
    ``active`` (n, M) the sensors used at each sample; ``events`` the detected faults.

    Per FDI window (``window_t`` its end time, s): ``window_parity`` (n_w, M-3) the full
    block's whitened parity mean (NaN: no data), ``window_statistic`` the largest GLR statistic
    of the sensors tested there (up to a detection those of the detecting pass) and
    ``threshold`` its threshold (NaN: not tested),
    ``window_sensor`` the sensor of that statistic (-1 none), ``window_hypothesis`` 0 step /
    1 ramp (-1 none), ``window_lag`` its onset lag (s), ``window_active`` the number of sensors
    in the combination. ``noise_density`` (M,) per sensor (input units per sqrt(Hz)),
    ``noise_declared`` whether it was given, ``noise_scale`` the measured parity noise over it,
    per FDI pass.
    """

    combined: np.ndarray
    parity: np.ndarray
    active: np.ndarray
    events: list[FaultEvent]
    window_t: np.ndarray
    window_statistic: np.ndarray
    threshold: np.ndarray
    noise_density: np.ndarray
    window_parity: np.ndarray | None = None
    window_sensor: np.ndarray | None = None
    window_hypothesis: np.ndarray | None = None
    window_lag: np.ndarray | None = None
    window_active: np.ndarray | None = None
    noise_scale: np.ndarray | None = None
    noise_declared: bool = False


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


def _active_geometry(axes, weights, act):
    """Parity matrix, unit fault directions and combination operator of an active set."""
    idx = np.flatnonzero(act)
    v = parity_matrix(axes[idx], weights[idx])
    norms = np.linalg.norm(v, axis=0)
    u = v / np.where(norms > 0, norms, 1.0)[None, :]
    op = np.linalg.pinv(axes[idx] * np.sqrt(weights[idx])[:, None])     # (3, k)
    return idx, v, u, norms, op


def combine_redundant(t: np.ndarray, increments: np.ndarray, axes: np.ndarray, *,
                      scale=1.0, bias=0.0, nonlinearity=0.0,
                      noise_density: np.ndarray | float | None = None,
                      bias_walk: np.ndarray | float = 0.0,
                      bias_drift: np.ndarray | float | None = None,
                      bias_instability: tuple[float, float] | None = None,
                      detect: bool = True, config: FdiConfig | None = None,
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
        rad/sqrt(s); m/s^2/sqrt(Hz)): the survey's ARW / VRW. Sets the weights and the test
        scale; where the parity noise measured robustly against it (``noise_scale``) is
        larger, the test uses the measured. If None one density is estimated robustly from
        the parity.
    bias_walk : float or ndarray (M,)
        Random walk of each healthy sensor's bias, input units per s per sqrt(s) (the survey's
        bias random walk): the parity level the detector lets wander without an alarm.
    bias_drift : float or ndarray (M,), optional
        One sigma of each healthy sensor's constant bias drift rate, input units per s (the
        survey's ``*_bias_drift``): the prior of the drift the detector learns; None: diffuse.
    bias_instability : (float, float), optional
        The healthy bias instability: one sigma (input units) and correlation time (s) of a
        first-order Gauss-Markov process per sensor (the survey's ``*_bias_instability`` and
        ``*_bias_time``).
    detect : bool
        Run the FDI; False only combines.
    config : FdiConfig, optional
        Detector options (:class:`vgrav.pipeline.preprocess.fdi.FdiConfig`).
    gap_factor : float
        A row whose interval exceeds ``gap_factor`` times the median interval follows a gap;
        per SURVEY_FORMAT.md it holds only its own nominal interval's increment, so the median
        interval is used for its bias correction and its weight in the tests.
    """
    cfg = config or FdiConfig()
    t = np.asarray(t, dtype=float)
    inc = np.asarray(increments, dtype=float)
    axes = np.asarray(axes, dtype=float)
    n, m = inc.shape
    if axes.shape != (m, 3):
        raise ValueError(f"axes must be ({m}, 3) for {m} sensors, got {axes.shape}")
    if t.shape != (n,) or n < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing with one entry per row of increments")
    dt = np.concatenate([[np.nan], np.diff(t)])
    nominal = float(np.median(dt[1:]))
    dt[1:] = np.where(dt[1:] > gap_factor * nominal, nominal, dt[1:])
    y = np.zeros_like(inc)
    y[1:] = correct_sensors(inc[1:], dt[1:], scale, bias, nonlinearity)
    declared = noise_density is not None
    if not declared:
        # One density for all: the robust scale of the unweighted parity (first differences:
        # right whatever the parity's mean, which holds the healthy sensors' bias errors).
        density = np.full(m, noise_scale(y, dt, parity_matrix(axes)))
        density = np.where(density > 0, density, 1.0)
    else:
        density = np.broadcast_to(np.asarray(noise_density, dtype=float), (m,)).copy()
        if np.any(~(density > 0)):
            raise ValueError("noise_density must be positive")
    walk = np.broadcast_to(np.asarray(bias_walk, dtype=float), (m,)).copy()
    weights = 1.0 / density**2
    yw = y * np.sqrt(weights)
    v_full = parity_matrix(axes, weights)
    parity = np.zeros((n, m - 3))
    parity[1:] = (yw[1:] @ v_full.T) / np.sqrt(dt[1:, None])
    active = np.ones((n, m), dtype=bool)
    events: list[FaultEvent] = []
    win = make_windows(t, dt, yw, cfg.window)
    n_w = win.n
    okw = win.duration > 0
    dur_ = np.where(okw, win.duration, 1.0)[:, None]
    w_par = np.where(okw[:, None], (win.ysum @ v_full.T) / dur_, np.nan)
    w_stat = np.full(n_w, np.nan)
    w_thr = np.full(n_w, np.nan)
    w_sensor = np.full(n_w, -1)
    w_hyp = np.full(n_w, -1)
    w_lag = np.zeros(n_w)
    w_nact = np.full(n_w, m)
    scales = []
    if detect and n_w >= 3:
        first = 0
        shown = 0           # windows from here on report this pass (earlier: the detecting one)
        act = np.ones(m, dtype=bool)
        while act.sum() >= 4:
            idx, v, u, norms, op = _active_geometry(axes, weights, act)
            mw = (win.ysum[:, idx] @ v.T) / dur_
            xw = (win.ysum[:, idx] @ op.T) / dur_
            s = noise_scale(yw[:, idx], dt, v)
            scales.append(s)
            q2 = float(np.mean(walk[idx] ** 2 * weights[idx]))
            c_sigma = cfg.model_error * float(np.sqrt(np.mean(weights[idx])))
            rate_sigma = (None if bias_drift is None else float(np.sqrt(np.mean(
                np.broadcast_to(np.asarray(bias_drift, float), (m,))[idx] ** 2 * weights[idx]))))
            # The measured noise when it exceeds the declared (noisier sensors must not
            # alarm), the declared when it is lower (quieter is no reason to test tighter).
            noise_var = max(s * s, 1.0) if declared else max(s * s, 1e-24)
            gm = None
            if bias_instability is not None and bias_instability[0] > 0:
                gm = (float(np.mean(bias_instability[0] ** 2 * weights[idx])),
                      float(bias_instability[1]))
            res, hit = glr_pass(win, mw, xw, u, first, cfg, noise_var, q2, c_sigma, rate_sigma,
                                gm)
            sl = slice(shown, n_w)
            w_stat[sl] = res.stat[sl]
            w_thr[sl] = np.where(np.isfinite(res.stat[sl]), res.threshold, np.nan)
            w_sensor[sl] = np.where(res.sensor[sl] >= 0, idx[np.maximum(res.sensor[sl], 0)], -1)
            w_hyp[sl] = res.hypothesis[sl]
            w_lag[sl] = res.lag[sl] * win.length
            if not hit:
                break
            k, j, hyp, th_hat, th_lo, est = hit
            isolated = v.shape[0] >= 2
            sensor = int(idx[j]) if isolated else None
            # The fault along the sensor: parity shift f sqrt(w_i) |v_i| per unit fault.
            mag = est / (np.sqrt(weights[idx[j]]) * norms[j])
            t_onset = float(win.t_edge[th_hat + 1])
            t_excl = float(win.t_edge[max(th_lo, 0)])
            events.append(FaultEvent(
                t_detect=float(win.t_edge[k + 1]), t_onset=t_onset, sensor=sensor,
                statistic=float(res.stat[k]), magnitude=float(mag),
                kind="isolated" if isolated else "detected",
                hypothesis=HYPOTHESES[hyp], t_exclude=t_excl))
            if not isolated:
                break
            # Re-test from the exclusion on with the others; the windows after the detection
            # report the new pass (up to it, the detecting one: the evidence).
            first = max(th_lo, 0)
            shown = k + 1
            act = act.copy()
            act[sensor] = False
            start = int(np.searchsorted(t, t_excl, side="left"))
            active[start + 1:, sensor] = False
            w_nact[first:] = act.sum()
            w_stat[shown:] = np.nan
    combined = np.zeros((n, 3))
    # The active set only changes at the exclusions: combine segment by segment.
    cuts = sorted({1, n, *(int(np.searchsorted(t, e.t_exclude, side="left")) + 1
                           for e in events if e.sensor is not None)})
    for a, b in itertools.pairwise(cuts):
        if b <= a:
            continue
        idx = np.flatnonzero(active[a])
        hw = axes[idx] * np.sqrt(weights[idx])[:, None]
        op = np.linalg.pinv(hw)                              # (3, k): (H^T W H)^-1 H^T W^(1/2)
        combined[a:b] = yw[a:b][:, idx] @ op.T
    return RedundantResult(
        combined=combined, parity=parity, active=active, events=events,
        window_t=win.t_edge[1:].copy(), window_statistic=w_stat, threshold=w_thr,
        noise_density=density, window_parity=w_par, window_sensor=w_sensor,
        window_hypothesis=w_hyp, window_lag=w_lag, window_active=w_nact,
        noise_scale=np.array(scales), noise_declared=declared)


def declared_noise(imu_cfg, block: str, fdi) -> tuple:
    """The survey's noise figures for one sensor of a block, in input units.

    ``imu_cfg`` is survey.toml's ``[imu]`` (:class:`vgrav.surveys.schema.ImuSection`, or the
    simulator's :class:`vgrav.surveys.scenario_sections.ImuSpec`) and ``fdi`` the
    :class:`~vgrav.pipeline.preprocess.fdi.FdiConfig` (its floors). Returns ``(density, walk,
    drift, instability)``:

    * density: ``[imu].gyro_arw`` (deg/sqrt(h) -> rad/sqrt(s)) or ``accel_vrw`` (mGal/sqrt(Hz)
      -> m/s^2/sqrt(Hz)); None (estimated from the parity) when not positive;
    * walk, per s per sqrt(s): the declared bias random walk, at least the floor;
    * drift, per s: ``[imu].*_bias_drift`` (deg/h per h, mGal/h), at least the floor; None when
      not given;
    * instability: (sigma, tau) of ``*_bias_instability`` (deg/h, mGal) and ``*_bias_time``
      (s), or None.
    """
    if block == "gyro":
        density = imu_cfg.gyro_arw * _DEG_PER_SQRT_H
        unit = _DEG_PER_H / 60.0                              # deg/h/sqrt(h) -> rad/s/sqrt(s)
        rw, inst, tau = (imu_cfg.gyro_bias_random_walk, imu_cfg.gyro_bias_instability,
                         imu_cfg.gyro_bias_time)
        floor = fdi.gyro_walk_floor * unit
        inst_unit = _DEG_PER_H
        drift = imu_cfg.gyro_bias_drift
        drift = None if drift is None else max(drift, fdi.gyro_drift_floor) * _DEG_PER_H / 3600.0
    else:
        density = imu_cfg.accel_vrw * MGAL
        unit = MGAL / 60.0                                    # mGal/sqrt(h) -> m/s^2/sqrt(s)
        rw, inst, tau = (imu_cfg.accel_bias_random_walk, imu_cfg.accel_bias_instability,
                         imu_cfg.accel_bias_time)
        floor = fdi.accel_walk_floor * unit
        inst_unit = MGAL
        drift = imu_cfg.accel_bias_drift
        drift = None if drift is None else max(drift, fdi.accel_drift_floor) * MGAL / 3600.0
    instability = (inst * inst_unit, float(tau)) if inst > 0 and tau > 0 else None
    return (density if density > 0 else None), float(max(rw * unit, floor)), drift, instability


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
