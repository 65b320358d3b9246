"""Fault detection and isolation of a redundant sensor block: a GLR test on the parity vector
over growing windows, against a Kalman-filtered model of the healthy parity.

The whitened parity (:mod:`vgrav.pipeline.preprocess.redundant`) of the active sensors, averaged
over windows of ``window`` seconds (``m_k``, covariance ``s^2 I / T_k``), holds everything the
block measures that no body-frame vector explains. Healthy, it is white noise plus

* a slowly varying level: the healthy sensors' bias errors projected into the parity space,
  a random walk from the survey's declared bias random walk and instability (``walk_var``)
  plus a constant drift rate (prior sigma: the declared bias drift), estimated;
* a term that follows the motion, ``C x_k`` (``x_k`` the window's body rate or specific force):
  the calibration's axis and scale errors, prior sigma ``model_error``.

A Kalman filter (:func:`nuisance_filter`) follows that model window by window. A fault of
sensor i moves the parity along the unit direction ``u_i`` of its column of the parity matrix:
a step (``f u_i`` from an onset on) or a ramp (``rho (t - t_onset) u_i``). For every window k
and every onset lag on a grid (1 .. ``max_lag`` seconds, geometric), the state filtered up to
the onset predicts the parity after it; the generalized likelihood ratio of the step and the
ramp along each ``u_i`` is the squared projection of the prediction residual over its
variance: white noise, the state's covariance at the onset, and the level random walk since
(:func:`glr_pass`). Under no fault each is chi-square with one degree of freedom; the largest
over lags, hypotheses and sensors is compared with the threshold that gives the design
``false_alarm_rate`` per hour (Bonferroni over the tests of a window: conservative, as the
tests are correlated; the rate is measured in docs/calibration.md). ``confirm`` consecutive
windows above it with the same sensor make an event; the onset is the lag that maximises the
statistic, with its ``1 - onset_p`` likelihood interval, and the sensor is excluded from that
interval's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["FdiConfig", "PassResult", "Windows", "glr_pass", "make_windows", "nuisance_filter",
           "onset_lags"]

#: Diffuse prior variances of the level (whitened units^2) and the drift rate (per s^2).
_LEVEL_PRIOR = 1e10
_RATE_PRIOR = 1.0
STEP, RAMP = 0, 1
HYPOTHESES = ("step", "ramp")


@dataclass(frozen=True)
class FdiConfig:
    """Options of the fault detection of a redundant IMU (``[preprocess.fdi]``).

    Attributes
    ----------
    window : float
        s, length of the windows the parity is averaged over [1.0].
    false_alarm_rate : float
        Design false alarms per hour and sensor block; sets the threshold [0.01].
    confirm : int
        Consecutive windows above the threshold, with the same sensor, for an event [2].
    max_lag : float
        s, the longest window after an onset that is tested (the slowest ramps) [10800].
    lag_ratio : float
        Ratio of consecutive onset lags beyond the first eight windows [1.25].
    model_error : float
        Prior sigma (rad, relative) of the calibration's axis and scale errors: the parity term
        that follows the motion. 0: no motion term (for perfect calibrations only) [1e-3].
    onset_p : float
        The sensor is excluded from the start of the ``1 - onset_p`` likelihood interval of the
        onset [0.05] ...
    exclusion_margin : float
        ... or from ``exclusion_margin`` times the detection latency before the estimated onset,
        whichever is earlier (the interval assumes the model; a ramp's onset is poorly
        defined) [1.0].
    gyro_walk_floor : float
        deg/h/sqrt(h): least level random walk of a gyro's bias assumed, added to the survey's
        declared random walk and instability [0.001].
    accel_walk_floor : float
        mGal/sqrt(h): the same for accelerometers [0.5].
    gyro_drift_floor, accel_drift_floor : float
        deg/h per h, mGal/h: least prior sigma of a healthy sensor's constant drift rate when
        survey.toml declares one (``*_bias_drift``; not declared: no prior) [0.001, 1.0].
    noise_mismatch : float
        Relative: a measured parity noise that differs from the declared ARW / VRW by more is
        reported in the preprocessing log [0.25].
    """

    window: float = 1.0
    false_alarm_rate: float = 0.01
    confirm: int = 2
    max_lag: float = 10800.0
    lag_ratio: float = 1.25
    model_error: float = 1e-3
    onset_p: float = 0.05
    exclusion_margin: float = 1.0
    gyro_walk_floor: float = 0.001
    accel_walk_floor: float = 0.5
    gyro_drift_floor: float = 0.001
    accel_drift_floor: float = 1.0
    noise_mismatch: float = 0.25

    def __post_init__(self):
        for name in ("window", "false_alarm_rate", "max_lag"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FdiConfig.{name} must be positive, got {getattr(self, name)!r}")
        if not self.lag_ratio > 1:
            raise ValueError(f"FdiConfig.lag_ratio must exceed 1, got {self.lag_ratio!r}")
        if int(self.confirm) != self.confirm or self.confirm < 1:
            raise ValueError(f"FdiConfig.confirm must be a positive integer, got {self.confirm!r}")
        if not 0 < self.onset_p < 1:
            raise ValueError(f"FdiConfig.onset_p must be in (0, 1), got {self.onset_p!r}")
        for name in ("model_error", "gyro_walk_floor", "accel_walk_floor", "noise_mismatch",
                     "exclusion_margin", "gyro_drift_floor", "accel_drift_floor"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"FdiConfig.{name} must be >= 0, got {getattr(self, name)!r}")


# --------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Windows:
    """Regular windows over a record: ``edges`` (n_w + 1) sample indices (window k holds the
    samples ``edges[k] + 1 .. edges[k + 1]``), ``t_edge`` (n_w + 1) s, ``duration`` (n_w) s of
    data in each (gap rows count their nominal interval), ``ysum`` (n_w, M) the whitened sensor
    increments summed over each window, ``length`` the nominal window length, s."""

    edges: np.ndarray
    t_edge: np.ndarray
    duration: np.ndarray
    ysum: np.ndarray
    length: float

    @property
    def n(self) -> int:
        return int(self.duration.size)


def make_windows(t: np.ndarray, dt: np.ndarray, yw: np.ndarray, window: float) -> Windows:
    """Windows of ``window`` s from the first sample; ``yw`` (n, M) whitened increments
    (row 0 only marks the start), ``dt`` (n,) the intervals used (nominal after gaps)."""
    n_w = int(np.floor((t[-1] - t[0]) / window + 1e-9))
    t_edge = t[0] + window * np.arange(n_w + 1)
    edges = np.searchsorted(t, t_edge, side="right") - 1
    edges[0] = 0
    cy = np.vstack([np.zeros((1, yw.shape[1])), np.cumsum(yw[1:], axis=0)])
    ct = np.concatenate([[0.0], np.cumsum(dt[1:])])
    return Windows(edges=edges, t_edge=t_edge, duration=np.diff(ct[edges]),
                   ysum=np.diff(cy[edges], axis=0), length=float(window))


def onset_lags(cfg: FdiConfig) -> np.ndarray:
    """Onset lags (windows): 1..8, then geometric by ``lag_ratio`` up to ``max_lag``."""
    top = max(1, round(cfg.max_lag / cfg.window))
    count = math.ceil(math.log(max(top / 8.0, 1.0)) / math.log(cfg.lag_ratio)) + 1
    geo = np.round(8.0 * cfg.lag_ratio ** np.arange(1, count + 1)).astype(int)
    lags = np.unique(np.concatenate([np.arange(1, min(8, top) + 1), geo[geo <= top]]))
    return lags[lags <= top]


# --------------------------------------------------------------------------------------------
# The healthy parity: a Kalman filter over the windows
# --------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _filter_kernel(m, x, dur, step, noise_var, walk_var, prior, x_out, p_out):
    """State ``[level, rate, c_1, c_2, c_3]`` (rows) per parity component (columns), one
    covariance shared by the components (isotropic noise and priors): posterior after each
    window into ``x_out`` (n, 5, dof) and ``p_out`` (n, 5, 5). Joseph-form updates."""
    n, dof = m.shape
    state = np.zeros((5, dof))
    cov = np.zeros((5, 5))
    for i in range(5):
        cov[i, i] = prior[i]
    ph = np.zeros(5)
    gain = np.zeros(5)
    h = np.zeros(5)
    a = np.zeros((5, 5))
    tmp = np.zeros((5, 5))
    for k in range(n):
        if k > 0:
            # level += rate * step; the rate and the motion terms are constant
            for j in range(dof):
                state[0, j] += step * state[1, j]
            for i in range(5):
                cov[0, i] += step * cov[1, i]
            for i in range(5):
                cov[i, 0] += step * cov[i, 1]
            cov[0, 0] += walk_var * step
        if dur[k] <= 0.0:
            for i in range(5):
                for j in range(dof):
                    x_out[k, i, j] = state[i, j]
                for j in range(5):
                    p_out[k, i, j] = cov[i, j]
            continue
        r = noise_var / dur[k]
        h[0] = 1.0
        h[1] = 0.0
        h[2] = x[k, 0]
        h[3] = x[k, 1]
        h[4] = x[k, 2]
        s = r
        for i in range(5):
            acc = 0.0
            for j in range(5):
                acc += cov[i, j] * h[j]
            ph[i] = acc
            s += h[i] * acc
        for i in range(5):
            gain[i] = ph[i] / s
        for j in range(dof):
            innov = m[k, j]
            for i in range(5):
                innov -= h[i] * state[i, j]
            for i in range(5):
                state[i, j] += gain[i] * innov
        # Joseph form: (I - K h^T) P (I - K h^T)^T + K K^T r
        for i in range(5):
            for j in range(5):
                a[i, j] = (1.0 if i == j else 0.0) - gain[i] * h[j]
        for i in range(5):
            for j in range(5):
                acc = 0.0
                for q in range(5):
                    acc += a[i, q] * cov[q, j]
                tmp[i, j] = acc
        for i in range(5):
            for j in range(i, 5):
                acc = 0.0
                for q in range(5):
                    acc += tmp[i, q] * a[j, q]
                acc += gain[i] * gain[j] * r
                cov[i, j] = acc
                cov[j, i] = acc
        for i in range(5):
            for j in range(dof):
                x_out[k, i, j] = state[i, j]
            for j in range(5):
                p_out[k, i, j] = cov[i, j]


def nuisance_filter(m: np.ndarray, x: np.ndarray, duration: np.ndarray, step: float,
                    noise_var: float, walk_var: float, c_sigma: float,
                    rate_sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Filter the healthy-parity model over the windows.

    Parameters
    ----------
    m : ndarray (n, dof)
        Window means of the whitened parity (centred: any constant may be removed).
    x : ndarray (n, 3)
        Window means of the body rate or specific force (input units; centred likewise).
    duration : ndarray (n,)
        s of data per window (0: no measurement).
    step : float
        s between window centres.
    noise_var : float
        Variance of the whitened parity per unit time (1 when the declared noise is right).
    walk_var : float
        Level random walk, whitened units^2 per s.
    c_sigma : float
        Prior sigma of each motion coefficient (whitened units per input unit).
    rate_sigma : float, optional
        Prior sigma of the drift rate (whitened units per s): the survey's declared bias drift;
        None: diffuse.

    Returns
    -------
    (ndarray (n, 5, dof), ndarray (n, 5, 5))
        Posterior state ``[level, rate, c_1..c_3]`` and its covariance after each window.
    """
    n, dof = m.shape
    x_out = np.empty((n, 5, dof))
    p_out = np.empty((n, 5, 5))
    rate_var = _RATE_PRIOR if rate_sigma is None else min(rate_sigma**2, _RATE_PRIOR)
    prior = np.array([_LEVEL_PRIOR, rate_var, c_sigma**2, c_sigma**2, c_sigma**2])
    _filter_kernel(np.ascontiguousarray(m, dtype=float), np.ascontiguousarray(x, dtype=float),
                   np.ascontiguousarray(duration, dtype=float), float(step), float(noise_var),
                   float(walk_var), prior, x_out, p_out)
    return x_out, p_out


# --------------------------------------------------------------------------------------------
# GLR over growing windows
# --------------------------------------------------------------------------------------------
def _walk_factors(lag: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Variance factors of a unit level random walk (per s) for the step estimate (the mean
    of the windows after the onset) and the ramp estimate, for ``lag`` regular windows."""
    n = lag.astype(float)
    s1 = n * (n + 1) * (2 * n + 1) / 6.0                  # sum_ij min(i, j) = sum_i i^2
    s4 = n * (n + 1) * (2 * n + 1) * (3 * n * n + 3 * n - 1) / 30.0
    s2 = n * (n + 1) * s1 - s4                            # sum_ij i j min(i, j)
    return step * s1 / (n * n), s2 / (step * s1 * s1)


def _gm_factors(lag: np.ndarray, step: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Variance factors of a unit-variance first-order Gauss-Markov process (correlation time
    ``tau``) for the step and the ramp estimate after an onset, for ``lag`` regular windows:
    the process's changes since the onset, ``Cov(g_i - g_0, g_j - g_0) = rho^|i-j| - rho^i -
    rho^j + 1``, ``rho = exp(-step / tau)``. A random walk of ``2 sigma^2 / tau`` for short lags;
    bounded (the instability saturates) for long ones."""
    lag = np.asarray(lag, dtype=int)
    top = int(lag.max()) if lag.size else 1
    rho = math.exp(-step / tau)
    i = np.arange(1, top + 1, dtype=float)
    out = []
    for w in (np.ones(top), i):
        from scipy.signal import lfilter

        c = lfilter([0.0, rho], [1.0, -rho], w)            # sum_{j<i} w_j rho^(i-j)
        a = np.cumsum(w * (w + 2.0 * c))                    # sum_ij w_i w_j rho^|i-j|
        b = np.cumsum(w * rho**i)
        ws = np.cumsum(w)
        out.append(np.maximum(a - 2.0 * b * ws + ws * ws, 0.0))
    n = lag.astype(float)
    s_step = out[0][lag - 1] / (n * n)
    q = n * (n + 1) * (2 * n + 1) / 6.0
    s_ramp = out[1][lag - 1] / (step * step * q * q)
    return s_step, s_ramp


@dataclass(frozen=True, eq=False)
class PassResult:
    """GLR statistics of one pass (one active sensor set) per window.

    ``stat`` (n_w) the largest statistic (NaN where not tested), ``sensor`` (n_w) its sensor
    (index into the pass's active sensors, -1 none), ``hypothesis`` (n_w) STEP or RAMP,
    ``lag`` (n_w) its onset lag in windows, ``estimate`` (n_w) the fault along that sensor in
    whitened units (per s for a ramp), ``threshold``, ``n_tests`` per window, ``noise_var``.
    """

    stat: np.ndarray
    sensor: np.ndarray
    hypothesis: np.ndarray
    lag: np.ndarray
    estimate: np.ndarray
    threshold: float
    n_tests: int
    noise_var: float


class _Sums:
    """Prefix sums over windows for the residual sums of any (onset, end) pair."""

    def __init__(self, m, x, dur):
        idx = np.arange(dur.size, dtype=float)

        def pre(a):
            a = np.asarray(a, dtype=float)
            z = np.zeros((1, *a.shape[1:]))
            return np.concatenate([z, np.cumsum(a, axis=0)])
        self.t = pre(dur)
        self.tw = pre(dur * idx)
        self.tww = pre(dur * idx * idx)
        self.m = pre(dur[:, None] * m)
        self.wm = pre((dur * idx)[:, None] * m)
        self.x = pre(dur[:, None] * x)
        self.wx = pre((dur * idx)[:, None] * x)

    def between(self, theta, k, step):
        """Sums over the windows theta+1 .. k (arrays of indices), tau = (w - theta) step."""
        a, b = theta + 1, k + 1
        th = theta.astype(float)
        s_t = self.t[b] - self.t[a]
        s_tw = self.tw[b] - self.tw[a]
        s_tau = step * (s_tw - th * s_t)
        s_tau2 = step * step * ((self.tww[b] - self.tww[a]) - 2 * th * s_tw + th * th * s_t)
        s_m = self.m[b] - self.m[a]
        s_taum = step * ((self.wm[b] - self.wm[a]) - th[:, None] * s_m)
        s_x = self.x[b] - self.x[a]
        s_taux = step * ((self.wx[b] - self.wx[a]) - th[:, None] * s_x)
        return s_t, s_tau, s_tau2, s_m, s_taum, s_x, s_taux


def _glr(sums, theta, k, step, state, cov, noise_var, walk_var, u, gm=None):
    """Step and ramp statistics (len, M) and estimates for onsets ``theta`` ending at ``k``.

    ``walk_var`` the level random walk and ``gm`` = (variance, correlation time) of the
    bias instability since the onset (None: none)."""
    lag = k - theta
    s_t, s_tau, s_tau2, s_m, s_taum, s_x, s_taux = sums.between(theta, k, step)
    st = state[theta]                                          # (len, 5, dof)
    cv = cov[theta]
    level, rate, coef = st[:, 0, :], st[:, 1, :], st[:, 2:5, :]
    r0 = (s_m - level * s_t[:, None] - rate * s_tau[:, None]
          - np.einsum("ni,nij->nj", s_x, coef))
    r1 = (s_taum - level * s_tau[:, None] - rate * s_tau2[:, None]
          - np.einsum("ni,nij->nj", s_taux, coef))
    ok = (s_t > 0) & (s_tau2 > 0)
    s_t_ = np.where(ok, s_t, 1.0)
    s_tau2_ = np.where(ok, s_tau2, 1.0)
    g = np.column_stack([np.ones_like(s_t), s_tau / s_t_, s_x / s_t_[:, None]])
    h = np.column_stack([s_tau / s_tau2_, np.ones_like(s_t), s_taux / s_tau2_[:, None]])
    w_step, w_ramp = _walk_factors(lag, step)
    var_s = (noise_var / s_t_ + np.einsum("ni,nij,nj->n", g, cv, g) + walk_var * w_step)
    var_r = (noise_var / s_tau2_ + np.einsum("ni,nij,nj->n", h, cv, h) + walk_var * w_ramp)
    if gm is not None and gm[0] > 0:
        g_step, g_ramp = _gm_factors(lag, step, gm[1])
        var_s = var_s + gm[0] * g_step
        var_r = var_r + gm[0] * g_ramp
    f = (r0 / s_t_[:, None]) @ u                              # (len, M) along each sensor
    rho = (r1 / s_tau2_[:, None]) @ u
    lam_s = np.where(ok[:, None], f * f / var_s[:, None], 0.0)
    lam_r = np.where(ok[:, None], rho * rho / var_r[:, None], 0.0)
    return lam_s, lam_r, f, rho


def _onset(m, x, dur, state, cov, ref, k, k_end, step, noise_var, u_i, drop):
    """The onset of a fault along ``u_i`` after window ``ref``, before the detecting window
    ``k``, from the data up to ``k_end``.

    The parity after ``ref`` minus its prediction from the state at ``ref`` (the motion term
    and the drift known by then) is fitted, for each candidate onset, with a correction of
    the level and rate (what the prediction got wrong, with the state's covariance at ``ref``
    as their prior: a free rate would take a ramp for itself) plus a step or a ramp from the
    onset, by weighted least squares. The best (hypothesis, onset) and the
    earliest onset at which either hypothesis is within ``drop`` of the best (the likelihood
    interval) are returned with the fault estimate: ``(hypothesis, theta_hat, theta_lo,
    estimate)``.
    """
    w = np.arange(ref + 1, k_end + 1)
    st = state[ref]
    tau = (w - ref) * step
    pred = st[0][None, :] + tau[:, None] * st[1][None, :] + x[w] @ st[2:5]
    r = (m[w] - pred) @ u_i
    t_w = dur[w] / noise_var
    z = (w - ref).astype(float)                      # window index from the reference

    def suffix(a):
        return np.concatenate([np.cumsum(a[::-1])[::-1], [0.0]])
    # totals over all windows (the local baseline 1, z) and suffix sums over w > theta
    tot = {p: float(np.sum(t_w * z**p)) for p in range(3)}
    tot_r = (float(np.sum(t_w * r)), float(np.sum(t_w * z * r)))
    sfx = {p: suffix(t_w * z**p) for p in range(5)}
    sfx_r = (suffix(t_w * r), suffix(t_w * z * r), suffix(t_w * z * z * r))
    # prior information on the (level, rate per window) correction, residual units
    p2 = cov[ref][:2, :2] * np.array([[1.0, step], [step, step * step]]) / noise_var
    prior_info = np.linalg.inv(p2 + 1e-12 * np.eye(2) * max(np.trace(p2), 1e-30))
    theta = np.arange(ref, k)
    j = theta - ref                                   # suffix index of the first faulty window
    c = (theta - ref).astype(float)                   # the onset in z units
    lam = {}
    est = {}
    for hyp in (STEP, RAMP):
        # fault regressor g: 1 (step) or (z - c) (ramp) for z > c
        if hyp == STEP:
            gg, g1, gz, gr = sfx[0][j], sfx[0][j], sfx[1][j], sfx_r[0][j]
        else:
            gg = sfx[2][j] - 2 * c * sfx[1][j] + c * c * sfx[0][j]
            g1 = sfx[1][j] - c * sfx[0][j]
            gz = sfx[2][j] - c * sfx[1][j]
            gr = sfx_r[1][j] - c * sfx_r[0][j]
        # normal equations of [1, z, g]: the fault coefficient and its variance by the Schur
        # complement of the baseline block
        a = np.array([[tot[0], tot[1]], [tot[1], tot[2]]]) + prior_info
        a_inv = np.linalg.inv(a)
        bg = np.stack([g1, gz], axis=1)                       # (n, 2)
        schur = gg - np.einsum("ni,ij,nj->n", bg, a_inv, bg)
        rb = np.array(tot_r)
        num = gr - bg @ (a_inv @ rb)
        ok = schur > 1e-12 * np.maximum(gg, 1e-300)
        lam[hyp] = np.where(ok, num * num / np.where(ok, schur, 1.0), 0.0)
        est[hyp] = np.where(ok, num / np.where(ok, schur, 1.0), 0.0)
    hyp = STEP if lam[STEP].max() >= lam[RAMP].max() else RAMP
    best = lam[hyp]
    i_hat = int(np.argmax(best))
    # the interval: every onset at which either hypothesis is within ``drop`` of the best (a
    # weak ramp fits nearly as well as a later step)
    inside = np.flatnonzero((lam[STEP] >= best[i_hat] - drop) | (lam[RAMP] >= best[i_hat] - drop))
    i_lo = int(inside[0]) if inside.size else i_hat
    value = est[hyp][i_hat] / (step if hyp == RAMP else 1.0)
    return hyp, int(theta[i_hat]), int(theta[i_lo]), float(value)


def glr_pass(win: Windows, m: np.ndarray, x: np.ndarray, u: np.ndarray, first: int,
             cfg: FdiConfig, noise_var: float, walk_var: float, c_sigma: float,
             rate_sigma: float | None = None,
             gm: tuple[float, float] | None = None) -> tuple[PassResult, tuple]:
    """Run the filter and the GLR tests of one active sensor set.

    Parameters
    ----------
    win : Windows
    m : ndarray (n_w, dof)
        Window means of the active set's whitened parity.
    x : ndarray (n_w, 3)
        Window means of the body rate or specific force (input units).
    u : ndarray (dof, M_active)
        Unit fault directions of the active sensors in the parity space.
    first : int
        First window tested (earlier windows only train the filter).
    cfg : FdiConfig
    noise_var, walk_var, c_sigma, rate_sigma : float
        See :func:`nuisance_filter`.
    gm : (float, float), optional
        Variance (whitened units^2) and correlation time (s) of the healthy bias instability.
        The filter takes it as a level walk of ``2 variance / time`` (conservative over long
        lags); the tests take its exact covariance since the onset (bounded: a slow ramp is
        not hidden in a walk that the instability does not have).

    Returns
    -------
    (PassResult, tuple)
        The per-window statistics, and ``(k, sensor, hypothesis, theta_hat, theta_lo,
        estimate)`` of the first confirmed alarm (window indices; sensor into ``u``), or ().
    """
    from scipy.stats import chi2

    n = win.n
    step = win.length
    dur = win.duration
    ok = dur > 0
    centre_m = np.median(m[ok], axis=0) if ok.any() else np.zeros(m.shape[1])
    centre_x = np.median(x[ok], axis=0) if ok.any() else np.zeros(3)
    mc = np.where(ok[:, None], m - centre_m, 0.0)
    xc = np.where(ok[:, None], x - centre_x, 0.0)
    kf_walk = walk_var + (2.0 * gm[0] / gm[1] if gm is not None and gm[0] > 0 else 0.0)
    state, cov = nuisance_filter(mc, xc, dur, step, noise_var, kf_walk, c_sigma, rate_sigma)
    sums = _Sums(mc, xc, dur)
    lags = onset_lags(cfg)
    n_sens = u.shape[1]
    n_tests = int(lags.size * 2 * n_sens)
    alpha = cfg.false_alarm_rate * step / 3600.0
    thr = float(chi2.isf(min(alpha / n_tests, 0.5), 1))
    best = np.zeros(n)
    b_sens = np.full(n, -1)
    b_hyp = np.zeros(n, dtype=int)
    b_lag = np.zeros(n, dtype=int)
    b_est = np.zeros(n)
    for lag in lags:
        k = np.arange(max(lag, first), n)
        if not k.size:
            continue
        theta = k - lag
        lam_s, lam_r, f, rho = _glr(sums, theta, k, step, state, cov, noise_var, walk_var, u,
                                    gm)
        for hyp, lam, est in ((STEP, lam_s, f), (RAMP, lam_r, rho)):
            j = np.argmax(lam, axis=1)
            val = lam[np.arange(k.size), j]
            better = val > best[k]
            kk = k[better]
            best[kk] = val[better]
            b_sens[kk] = j[better]
            b_hyp[kk] = hyp
            b_lag[kk] = lag
            b_est[kk] = est[np.arange(k.size), j][better]
    best[~ok] = 0.0
    # windows that no onset lag reaches (the first) or without data are not tested
    untested = ~ok | (np.arange(n) < max(first, int(lags[0])))
    best[untested] = np.nan
    result = PassResult(stat=best, sensor=b_sens, hypothesis=b_hyp, lag=b_lag, estimate=b_est,
                        threshold=thr, n_tests=n_tests, noise_var=noise_var)
    alarm = np.nan_to_num(best) > thr
    run = 0
    for k in np.flatnonzero(alarm):
        same = k > 0 and alarm[k - 1] and b_sens[k] == b_sens[k - 1]
        run = run + 1 if same else 1
        if run < cfg.confirm:
            continue
        sensor = int(b_sens[k])
        lag = int(b_lag[k])
        # The onset from the data after the detection too (post-mission; a ramp starts
        # quietly and at its detection its onset is poorly defined), against the baseline
        # predicted from well before the detecting onset.
        k_end = min(n - 1, k + max(3 * lag, round(60.0 / step)))
        # the reference before the onset, as far again as the detecting lag (the local
        # baseline of the onset fit comes from the windows between)
        ref = max(first - 1, 0, k - 2 * lag - round(60.0 / step))
        hyp, th_hat, th_lo, est = _onset(mc, xc, dur, state, cov, ref, k, k_end, step,
                                         noise_var, u[:, sensor], chi2.isf(cfg.onset_p, 1))
        # the likelihood interval assumes the model; a margin of the detection latency (from
        # the estimated onset, and from the detecting lag's) on top: excluding a healthy sensor
        # early costs a little noise, late leaves the fault in
        margin = cfg.exclusion_margin
        th_margin = int(min(th_hat - margin * (k - th_hat), k - (1.0 + margin) * lag))
        th_lo = max(0, first - 1, min(th_lo, th_margin))
        return result, (int(k), sensor, hyp, th_hat, th_lo, est)
    return result, ()


def noise_scale(yw: np.ndarray, dt: np.ndarray, v: np.ndarray, *,
                max_pairs: int = 400_000) -> float:
    """Robust scale of the whitened parity per sample: 1 when the declared densities are right.

    From first differences of the per-sample parity (offsets and slow drifts cancel), the
    median absolute deviation scaled to a sigma: right on clean data whatever the parity's mean.
    At most ``max_pairs`` pairs of consecutive samples, evenly spread, are used (a median does
    not need every sample).
    """
    n = yw.shape[0]
    if n < 3:
        return 1.0
    i = np.arange(1, n - 1, max(1, (n - 2) // max_pairs))
    a = (yw[i] @ v.T) / np.sqrt(dt[i, None])
    b = (yw[i + 1] @ v.T) / np.sqrt(dt[i + 1, None])
    d = (b - a).ravel()
    return float(1.482602218505602 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))
