"""Error-state extended Kalman filter and Rauch-Tung-Striebel smoother in ECEF (staged method).

The conventional navigation stage of strapdown gravimetry: an inertial mechanisation driven by
the resampled IMU increments (about 10 Hz,
:class:`~vgrav.pipeline.preprocess.imu_resample.Resampled`), an error-state Kalman filter with
closed-loop feedback at every keyframe, and a Rauch-Tung-Striebel (RTS) smoother backwards over the
keyframes. Everything runs in numba; 8 h of data (290 k IMU steps, 29 k keyframes, 25 states) take
seconds.

Nominal mechanisation (ECEF, per IMU step of length dt, source eqs. (30)-(32))::

    C(t+dt) = Rz(-W dt) C Exp(dtheta_b - b_g dt)
    v(t+dt) = v + Rz(-W dt/2) C (dvel_b - b_a dt) + (g(r_mid) - 2 W x v_mid) dt
    r(t+dt) = r + v dt + C (dpos_b - b_a dt^2/2) + (g - 2 W x v) dt^2/2

with ``g = gamma(r) + R_en (dg_enu + water) + u_up tide``: normal gravity including the
centrifugal acceleration (exact Somigliana-Pizzetti field, linearised about the dead-reckoned
keyframe position with its gradient tensor), the Longman tide, the filter's own estimate of the
gravity disturbance ``dg_enu`` and the known water-layer term that refers it to the map's
reference depth (so that it is continuous when the vehicle dives).

Error state (25): ``dr`` (3, ECEF m), ``dv`` (3, ECEF m/s), ``phi`` (3, ECEF rad; the true
attitude is ``(I + [phi x]) C``), accelerometer bias ``db_a`` (3, body m/s^2), gyro bias ``db_g``
(3, body rad/s), DVL scale ``ds`` (1), DVL mounting misalignment ``da`` (3, rad, a small rotation
of the DVL frame), the gravity disturbance ``ddg`` (3, ENU m/s^2 at the reference depth) and the
accelerometer bias drift rate ``dd_a`` (3, body m/s^3)::

    dr'   = dv
    dv'   = Gamma dr - 2 [W x] dv - [f_e x] phi - C db_a + R_en ddg + C n_a
    phi'  = -[W x] phi - C db_g - C n_g
    db_a' = dd_a + w_a                           (random constant + random walk + drift)
    db_g' = w_g                                  (random constant + random walk)
    dd_a' = 0                                    (random constant drift rate)
    ddg'  = -(|v| / L) ddg + w_dg                (Gauss-Markov in travelled distance)

The transition matrix of a keyframe interval is the third-order Taylor series of ``exp(F dt)``
with ``F`` from the interval's mean specific force and attitude; the process noise the matching
second-order series (Van Loan). The biases are a random constant (survey.toml ``*_bias_sigma``)
plus a random walk whose rate ``2 sigma^2 / tau`` is the short-term rate of the survey's
Gauss-Markov instability (plus any declared random walk): a single Gauss-Markov state would
pull the large constant part of the bias back to zero over ``tau``.

Measurements are processed at the first keyframe at or after their time (the nominal state is
interpolated to the measurement time; the error state at the measurement time is the
keyframe's, with the velocity term ``dr(t) = dr_k - dv_k (t_k - t)``):

- depth: pressure-port ellipsoidal height ``h(r + C l) = ssh - depth``;
- DVL: ``v_d = (1 + s) Exp(a)^T R_db (C^T v + w_eb x l)`` (body rate at the ping time);
- GNSS: antenna position ``r + C l``, per east/north/up component;
- zero velocity in every stationary period (ZUPT), at each keyframe;
- gravity tie: the tie position and ``-dg_up = g_tie - |gamma|`` once per tie (middle keyframe),
  and ``dg_north = -|gamma| xi``, ``dg_east = -|gamma| eta`` when the tie gives the deflection.

Rows whose normalised innovation exceeds ``gate`` are rejected (innovation gating). The smoother
uses the standard closed-loop form: with ``u_k`` the correction applied at keyframe k,
``x_s(k) = C_k (x_s(k+1) + u_(k+1))`` relative to the filtered nominal, ``C_k = P_k|k Phi^T
P_(k+1|k)^-1``, ``P_s(k) = P_k|k + C_k (P_s(k+1) - P_(k+1|k)) C_k^T``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np

from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef, normal_gravity_gradient_ecef
from vgrav.factors.earth.water import water_layer_gradient

__all__ = [
    "EkfConfig",
    "N_STATES",
    "NavigationSolution",
    "STATE_SLICES",
    "ekf_noise",
    "reference_depth",
    "run_ekf",
]

log = logging.getLogger(__name__)

_DEG_H = math.radians(1.0) / 3600.0  # rad/s per deg/h
_DEG_SQRT_H = math.radians(1.0) / 60.0  # rad/sqrt(s) per deg/sqrt(h)

# error-state layout
POS, VEL, ATT, BA, BG, SCALE, MIS, GRAV, DRIFT = 0, 3, 6, 9, 12, 15, 16, 19, 22
N_STATES = 25
#: Slices of the error state by name.
STATE_SLICES = {"position": slice(POS, POS + 3), "velocity": slice(VEL, VEL + 3),
                "attitude": slice(ATT, ATT + 3), "accel_bias": slice(BA, BA + 3),
                "gyro_bias": slice(BG, BG + 3), "dvl_scale": slice(SCALE, SCALE + 1),
                "dvl_misalignment": slice(MIS, MIS + 3), "gravity": slice(GRAV, GRAV + 3),
                "accel_drift": slice(DRIFT, DRIFT + 3)}


@dataclass(frozen=True)
class EkfConfig:
    """Filter settings of the staged method (configuration ``[staged.ekf]``).

    The sensor noise figures (IMU random walks and bias models, DVL, depth and GNSS sigmas, DVL
    scale prior) come from survey.toml; these are the filter's own choices.

    Attributes
    ----------
    initial_position_sigma : float
        m, per axis, at the first keyframe [10.0].
    initial_velocity_sigma : float
        m/s, per axis [0.5].
    initial_tilt_sigma : float
        arcsec, roll and pitch of the static alignment [30.0]: the alignment levels the
        accelerometers, so its tilt carries the horizontal bias and deflection (10 mGal is 2").
    initial_heading_sigma : float
        deg, the floor of the heading sigma; the alignment's own sigma times three is used when
        larger [0.2].
    dvl_misalignment_sigma : float
        deg per axis, prior of the DVL mounting misalignment on top of survey.toml's rotation [1.0].
    zupt_sigma : float
        m/s per axis, zero-velocity updates in the stationary periods [0.002].
    tie_zupt_sigma : float
        m/s per axis, zero-velocity updates during a gravity tie, where the vehicle rests on a
        fixed support (as the joint method's tie rows) [1e-4].
    zupt_max_depth_rate : float
        m/s: a stationary period found from the IMU alone (not a gravity tie) is used for
        zero-velocity updates only if the depth sensor's rate over it is below this [0.02]. A
        steady descent without bottom lock is as quiet to the IMU as rest.
    tie_position_sigma : float
        m per axis, the gravity tie's position [1.0].
    gravity_states : bool
        Estimate the gravity disturbance as Gauss-Markov states [True]. Without them the
        disturbance is left to the accelerometer bias states and to the along-track stage.
    gravity_sigma_dg : float
        mGal, prior sigma of the vertical disturbance state [30.0].
    gravity_sigma_deflection : float
        arcsec, prior sigma of each horizontal component (times |gamma|) [10.0].
    gravity_correlation_length : float
        m of travelled distance, correlation length of the Gauss-Markov disturbance [2000.0].
    gap_velocity_sigma : float
        m/s per sqrt(s): velocity random walk while the IMU has a gap [0.5].
    gap_attitude_sigma : float
        rad per sqrt(s): attitude random walk while the IMU has a gap [1e-3].
    gate : float
        Innovation gate in sigmas for depth, DVL and GNSS rows (0: off) [5.0].
    gate_max_run : int
        After this many consecutive rejected rows of one sensor the next row is used whatever
        its innovation, so that a filter that has drifted cannot lock itself out [10].
    accel_drift_sigma : float
        mGal/h, prior of the linear accelerometer bias drift rate when survey.toml does not
        declare ``accel_bias_drift`` (the source's 1e-4 m/s^2 per hour) [10.0]. The gyro drift
        rate is not a state (navigation-grade gyros: its effect is below the random walk).
    """

    initial_position_sigma: float = 10.0
    initial_velocity_sigma: float = 0.5
    initial_tilt_sigma: float = 30.0
    initial_heading_sigma: float = 0.2
    dvl_misalignment_sigma: float = 1.0
    zupt_sigma: float = 0.002
    tie_zupt_sigma: float = 1e-4
    zupt_max_depth_rate: float = 0.02
    tie_position_sigma: float = 1.0
    gravity_states: bool = True
    gravity_sigma_dg: float = 30.0
    gravity_sigma_deflection: float = 10.0
    gravity_correlation_length: float = 2000.0
    gap_velocity_sigma: float = 0.5
    gap_attitude_sigma: float = 1e-3
    gate: float = 5.0
    gate_max_run: int = 10
    accel_drift_sigma: float = 10.0


@dataclass(frozen=True, eq=False)
class NavigationSolution:
    """Smoothed (and filtered) navigation at the keyframes.

    Attributes
    ----------
    t : (K,) s
    pos_e, vel_e : (K, 3) smoothed ECEF position (m) and velocity (m/s)
    rot_eb : (K, 3, 3) smoothed body-to-ECEF attitude
    accel_bias, gyro_bias : (K, 3) m/s^2, rad/s (body)
    dvl_scale : (K,) relative scale error s (measured = (1 + s) true)
    dvl_misalignment : (K, 3) rad
    gravity_enu : (K, 3) m/s^2, the disturbance state at the reference depth
    accel_drift : (K, 3) m/s^3, accelerometer bias drift rate (body)
    cov : (K, 25, 25) smoothed error covariance (layout :data:`STATE_SLICES`)
    var_filtered : (K, 22) diagonal of the filtered covariance
    filtered : dict
        The filtered (forward-only) ``pos_e, vel_e, rot_eb, accel_bias, gravity_enu``.
    innovations : dict of str to dict
        Per sensor (``depth``, ``dvl``, ``gnss``): ``t``, ``key``, ``innovation`` (sensor units:
        m, m/s, m), ``sigma`` (sqrt of the innovation variance) and ``rejected``.
    reference_depth_m, h_ref : float
        Depth of the map surface (m, positive down) that ``gravity_enu`` refers to, and its
        ellipsoidal height.
    seconds : dict
        Wall time of the filter and the smoother.
    """

    t: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    rot_eb: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: np.ndarray
    dvl_scale: np.ndarray
    dvl_misalignment: np.ndarray
    gravity_enu: np.ndarray
    accel_drift: np.ndarray
    cov: np.ndarray
    var_filtered: np.ndarray
    filtered: dict
    innovations: dict
    reference_depth_m: float
    h_ref: float
    seconds: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------
# small numba helpers
#
# Why explicit loops: numba types and lowers every array expression, slice assignment and `@`
# separately, and its BLAS/LAPACK-backed `@`, np.outer, np.diag and np.linalg.solve each pull in
# a large implementation; written as loops over small dense arrays the kernels compile in a
# fraction of the time (cold cache) and run as fast at 3x3 and 25x25. The helpers write into
# preallocated C-contiguous float arrays so that each is compiled for one type signature.


@numba.njit(cache=True)
def _matmul_into(a, b, out):
    """``out = a @ b`` (``out`` must not alias ``a`` or ``b``).

    Zero entries of ``a`` are skipped: they only add exact zeros (the transition matrices are
    sparse)."""
    n, m = a.shape
    p = b.shape[1]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
        for k in range(m):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(p):
                    out[i, j] += aik * b[k, j]


@numba.njit(cache=True)
def _matmul_t_into(a, b, out):
    """``out = a @ b.T`` (``out`` must not alias ``a`` or ``b``).

    Zero entries of ``b`` are skipped (exact: see :func:`_matmul_into`); the sum over k runs in
    the same order as in ``_matmul_into(a, b_transposed, out)``."""
    n, m = a.shape
    p = b.shape[0]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
    for j in range(p):
        for k in range(m):
            bjk = b[j, k]
            if bjk != 0.0:
                for i in range(n):
                    out[i, j] += a[i, k] * bjk


@numba.njit(cache=True)
def _matvec_into(a, x, out):
    """``out = a @ x`` (``out`` must not alias ``x``)."""
    n, m = a.shape
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += a[i, j] * x[j]
        out[i] = s


@numba.njit(cache=True)
def _transpose_into(a, out):
    n, m = a.shape
    for i in range(n):
        for j in range(m):
            out[j, i] = a[i, j]


@numba.njit(cache=True)
def _copy_vec(src, dst):
    for i in range(src.size):
        dst[i] = src[i]


@numba.njit(cache=True)
def _copy_mat(src, dst):
    n, m = src.shape
    for i in range(n):
        for j in range(m):
            dst[i, j] = src[i, j]


@numba.njit(cache=True)
def _dot(a, b):
    s = 0.0
    for i in range(a.size):
        s += a[i] * b[i]
    return s


@numba.njit(cache=True)
def _quad(P, h):
    """``h @ P @ h``; zero entries of ``h`` are skipped (exact)."""
    n = h.size
    s = 0.0
    for j in range(n):
        t = 0.0
        for i in range(n):
            if h[i] != 0.0:
                t += h[i] * P[i, j]
        s += t * h[j]
    return s


@numba.njit(cache=True)
def _symmetrise(P):
    """``P = (P + P^T) / 2`` in place."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@numba.njit(cache=True)
def _skew(v):
    m = np.zeros((3, 3))
    m[0, 1] = -v[2]
    m[0, 2] = v[1]
    m[1, 0] = v[2]
    m[1, 2] = -v[0]
    m[2, 0] = -v[1]
    m[2, 1] = v[0]
    return m


@numba.njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@numba.njit(cache=True)
def _exp_so3(phi):
    """Rodrigues' formula: the rotation matrix of the rotation vector ``phi`` (rad)."""
    a = math.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
    k = _skew(phi)
    kk = np.empty((3, 3))
    _matmul_into(k, k, kk)
    if a < 1e-8:
        c1, c2 = 1.0, 0.5
    else:
        c1, c2 = math.sin(a) / a, (1.0 - math.cos(a)) / (a * a)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) + c1 * k[i, j] + c2 * kk[i, j]
    return out


@numba.njit(cache=True)
def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.zeros((3, 3))
    m[0, 0] = c
    m[0, 1] = -s
    m[1, 0] = s
    m[1, 1] = c
    m[2, 2] = 1.0
    return m


@numba.njit(cache=True)
def _geodetic(r, a, e2):
    """(lat rad, lon rad, h m) of an ECEF point (iterated, sub-micrometre near the surface)."""
    p = math.hypot(r[0], r[1])
    lat = math.atan2(r[2], p * (1.0 - e2))
    for _ in range(6):
        s = math.sin(lat)
        n = a / math.sqrt(1.0 - e2 * s * s)
        h = p * math.cos(lat) + r[2] * s - a * math.sqrt(1.0 - e2 * s * s)
        lat = math.atan2(r[2], p * (1.0 - e2 * n / (n + h)))
    s = math.sin(lat)
    h = p * math.cos(lat) + r[2] * s - a * math.sqrt(1.0 - e2 * s * s)
    return lat, math.atan2(r[1], r[0]), h


@numba.njit(cache=True)
def _up(lat, lon):
    u = np.empty(3)
    u[0] = math.cos(lat) * math.cos(lon)
    u[1] = math.cos(lat) * math.sin(lon)
    u[2] = math.sin(lat)
    return u


@numba.njit(cache=True)
def _scalar_update(P, dx, h, innov, r_var):
    """Sequential scalar update of the error state ``dx`` and covariance ``P`` (in place)."""
    n = h.size
    ph = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            if h[j] != 0.0:  # the rows are sparse; a zero adds an exact zero
                s += P[i, j] * h[j]
        ph[i] = s
    s = _dot(h, ph) + r_var
    for i in range(n):
        k = ph[i] / s
        dx[i] += k * innov
        for j in range(n):
            P[i, j] -= k * ph[j]
    return s


@numba.njit(cache=True)
def _interp_buffer(tb, pb, vb, m, t, rp, vp):
    """Nominal position ``rp`` and velocity ``vp`` at time t from the interval's boundary
    buffer (written in place)."""
    if m == 1 or t >= tb[m - 1]:
        j, w = m - 1, 0.0
    elif t <= tb[0]:
        j, w = 0, 0.0
    else:
        j = 0
        while tb[j + 1] < t:
            j += 1
        w = (t - tb[j]) / (tb[j + 1] - tb[j])
    for a in range(3):
        if w == 0.0:
            rp[a] = pb[j, a]
            vp[a] = vb[j, a]
        else:
            rp[a] = (1 - w) * pb[j, a] + w * pb[j + 1, a]
            vp[a] = (1 - w) * vb[j, a] + w * vb[j + 1, a]


@numba.njit(cache=True)
def _taylor_phi_q(F, qc, dt):
    """Transition matrix (third-order series of exp(F dt)) and discrete process noise."""
    n = F.shape[0]
    Fd = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Fd[i, j] = F[i, j] * dt
    F2 = np.empty((n, n))
    F3 = np.empty((n, n))
    _matmul_into(Fd, Fd, F2)
    _matmul_into(F2, Fd, F3)
    # F Qc with Qc = diag(qc), and (F Qc) F^T
    FQ = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            FQ[i, j] = F[i, j] * qc[j]
    FQF = np.empty((n, n))
    _matmul_t_into(FQ, F, FQF)
    phi = np.empty((n, n))
    q = np.empty((n, n))
    c3 = dt ** 3 / 3.0
    for i in range(n):
        for j in range(n):
            eye = 1.0 if i == j else 0.0
            phi[i, j] = eye + Fd[i, j] + 0.5 * F2[i, j] + F3[i, j] / 6.0
            q[i, j] = (eye * qc[i]) * dt + 0.5 * (FQ[i, j] + FQ[j, i]) * dt * dt + FQF[i, j] * c3
    return phi, q


@numba.njit(cache=True)
def mechanisation_step(r, v, C, dth, dvb, dpb, dt, g, omega):
    """One ECEF mechanisation step; returns the new r, v, C and the rotated dvel.

    ``dth``, ``dvb``, ``dpb``: the bias-corrected angle, velocity and position increments of the
    step (body, start-referred); ``g`` gravity at the step's midpoint (ECEF)."""
    w_ie = np.zeros(3)
    w_ie[2] = omega
    cdv = np.empty(3)
    _matvec_into(C, dvb, cdv)
    sf = np.empty(3)
    _matvec_into(_rot_z(-0.5 * omega * dt), cdv, sf)
    cdp = np.empty(3)
    _matvec_into(C, dpb, cdp)
    cor = _cross(w_ie, v)
    v_mid = np.empty(3)
    for a in range(3):
        v_mid[a] = v[a] + 0.5 * (sf[a] + (g[a] - 2.0 * cor[a]) * dt)
    cor_mid = _cross(w_ie, v_mid)
    r_new = np.empty(3)
    v_new = np.empty(3)
    for a in range(3):
        v_new[a] = v[a] + sf[a] + (g[a] - 2.0 * cor_mid[a]) * dt
        r_new[a] = r[a] + v[a] * dt + cdp[a] + 0.5 * (g[a] - 2.0 * cor[a]) * dt * dt
    rc = np.empty((3, 3))
    _matmul_into(_rot_z(-omega * dt), C, rc)
    C_new = np.empty((3, 3))
    _matmul_into(rc, _exp_so3(dth), C_new)
    return r_new, v_new, C_new, sf


@numba.njit(cache=True)
def corrected_step(r, v, C, dth_raw, dv_raw, dp_raw, ba, bg, dt, gam0_k, grad_k, r_ref_k,
                   g_extra, omega):
    """:func:`mechanisation_step` from one IMU sample's raw increments.

    The increments are corrected with the accelerometer and gyro biases ``ba``, ``bg``; gravity
    at the step's midpoint comes from the keyframe interval's linearisation
    ``gam0_k + grad_k (r_mid - r_ref_k) + g_extra`` (ECEF, m/s^2; ``g_extra`` holds what the
    caller adds: the filter's disturbance state and tide, the along-track stage's tide). Shared
    by the filter and :mod:`vgrav.pipeline.along_track`, which re-integrates each keyframe
    interval with the smoothed states."""
    dr = np.empty(3)
    for a in range(3):
        dr[a] = r[a] + 0.5 * v[a] * dt - r_ref_k[a]
    g = np.empty(3)
    _matvec_into(grad_k, dr, g)
    dth = np.empty(3)
    dvb = np.empty(3)
    dpb = np.empty(3)
    for a in range(3):
        g[a] = gam0_k[a] + g[a] + g_extra[a]
        dth[a] = dth_raw[a] - bg[a] * dt
        dvb[a] = dv_raw[a] - ba[a] * dt
        dpb[a] = dp_raw[a] - ba[a] * (0.5 * dt * dt)
    return mechanisation_step(r, v, C, dth, dvb, dpb, dt, g, omega)


@numba.njit(cache=True)
def _transition(grad_k, omega, f_e, C_avg, rot_en_k, speed, gap_frac, dT, par):
    """Transition matrix and process noise of one keyframe interval."""
    n = N_STATES
    q_vrw, q_arw = par[3], par[4]
    tau_a, var_a, rw_a = par[5], par[6], par[7]
    tau_g, var_g, rw_g = par[8], par[9], par[10]
    len_h, len_up, var_dgh, var_dgup = par[11], par[12], par[13], par[14]
    gap_v, gap_att = par[15], par[16]
    w_ie = np.zeros(3)
    w_ie[2] = omega
    skew_w = _skew(w_ie)
    skew_f = _skew(f_e)
    F = np.zeros((n, n))
    for a in range(3):
        F[POS + a, VEL + a] = 1.0
        F[BA + a, DRIFT + a] = 1.0
        for b in range(3):
            F[VEL + a, POS + b] = grad_k[a, b]
            F[VEL + a, VEL + b] = -2.0 * skew_w[a, b]
            F[VEL + a, ATT + b] = -skew_f[a, b]
            F[VEL + a, BA + b] = -C_avg[a, b]
            F[VEL + a, GRAV + b] = rot_en_k[a, b]
            F[ATT + a, ATT + b] = -skew_w[a, b]
            F[ATT + a, BG + b] = -C_avg[a, b]
    qc = np.zeros(n)
    for a in range(3):
        qc[VEL + a] = q_vrw + gap_v * gap_frac
        qc[ATT + a] = q_arw + gap_att * gap_frac
        qc[BA + a] = 2.0 * var_a / tau_a + rw_a
        qc[BG + a] = 2.0 * var_g / tau_g + rw_g
        ell = len_up if a == 2 else len_h
        var = var_dgup if a == 2 else var_dgh
        F[GRAV + a, GRAV + a] = -speed / ell
        qc[GRAV + a] = 2.0 * var * speed / ell
    return _taylor_phi_q(F, qc, dT)


@numba.njit(cache=True)
def _depth_row(P, dx, C, rp, lever, tau, z, var, a_ell, e2, gate, force):
    """Depth row: pressure-port height. Returns innovation, its sigma, rejected."""
    n = N_STATES
    cl = np.empty(3)
    _matvec_into(C, lever, cl)
    port = np.empty(3)
    for a in range(3):
        port[a] = rp[a] + cl[a]
    lat, lon, hp = _geodetic(port, a_ell, e2)
    up = _up(lat, lon)
    skew_cl = _skew(cl)
    h = np.zeros(n)
    for a in range(3):
        h[POS + a] = up[a]
        h[VEL + a] = -tau * up[a]
        h[ATT + a] = -(up[0] * skew_cl[0, a] + up[1] * skew_cl[1, a] + up[2] * skew_cl[2, a])
    innov = z - hp - _dot(h, dx)
    s = _quad(P, h) + var
    if gate > 0 and abs(innov) > gate * math.sqrt(s) and not force:
        return innov, math.sqrt(s), True
    _scalar_update(P, dx, h, innov, var)
    return innov, math.sqrt(s), False


@numba.njit(cache=True)
def _dvl_row(P, dx, C, vp, w_eb, tau, a_mis, s_dvl, rot_db, lever, z, var, gate, force,
             innov, sig):
    """DVL row: velocity in the DVL frame. Writes the innovations and their sigmas into
    ``innov``, ``sig``; returns rejected."""
    n = N_STATES
    rot_back = np.empty(3)
    for a in range(3):
        rot_back[a] = -tau * w_eb[a]
    c_p = np.empty((3, 3))
    _matmul_into(C, _exp_so3(rot_back), c_p)
    c_pt = np.empty((3, 3))
    _transpose_into(c_p, c_pt)
    M = np.empty((3, 3))
    _transpose_into(_exp_so3(a_mis), M)
    v_b = np.empty(3)
    _matvec_into(c_pt, vp, v_b)
    lever_rate = _cross(w_eb, lever)
    for a in range(3):
        v_b[a] += lever_rate[a]
    u = np.empty(3)
    _matvec_into(rot_db, v_b, u)
    mu = np.empty(3)
    _matvec_into(M, u, mu)
    m_db = np.empty((3, 3))
    _matmul_into(M, rot_db, m_db)
    Hv = np.empty((3, 3))
    _matmul_into(m_db, c_pt, Hv)
    for a in range(3):
        for b in range(3):
            Hv[a, b] *= 1.0 + s_dvl
    h_att = np.empty((3, 3))
    _matmul_into(Hv, _skew(vp), h_att)
    skew_mu = _skew(mu)
    rows = np.zeros((3, n))
    res = np.empty(3)
    for a in range(3):
        res[a] = z[a] - (1.0 + s_dvl) * mu[a]
        rows[a, SCALE] = mu[a]
        for b in range(3):
            rows[a, VEL + b] = Hv[a, b]
            rows[a, ATT + b] = h_att[a, b]
            rows[a, MIS + b] = (1.0 + s_dvl) * skew_mu[a, b]
    return _vector_rows(P, dx, rows, res, var, gate, force, innov, sig)


@numba.njit(cache=True)
def _gnss_row(P, dx, C, rp, lever, tau, z, ren, var, gate, force, innov, sig):
    """GNSS row: antenna position, east/north/up. Writes the innovations and their sigmas into
    ``innov``, ``sig``; returns rejected."""
    n = N_STATES
    cl = np.empty(3)
    _matvec_into(C, lever, cl)
    skew_cl = _skew(cl)
    base = np.zeros((3, n))
    diff = np.empty(3)
    for a in range(3):
        base[a, POS + a] = 1.0
        base[a, VEL + a] = -tau
        for b in range(3):
            base[a, ATT + b] = -skew_cl[a, b]
        diff[a] = z[a] - (rp[a] + cl[a])
    ren_t = np.empty((3, 3))
    _transpose_into(ren, ren_t)
    rows = np.empty((3, n))
    _matmul_into(ren_t, base, rows)
    res = np.empty(3)
    _matvec_into(ren_t, diff, res)
    return _vector_rows(P, dx, rows, res, var, gate, force, innov, sig)


@numba.njit(cache=True)
def _vector_rows(P, dx, rows, res, var, gate, force, innov, sig):
    """Gate a 3-row measurement on its per-axis innovations (written into ``innov``, ``sig``),
    then update axis by axis. Returns rejected."""
    n = rows.shape[1]
    h = np.empty(n)
    bad = False
    for a in range(3):
        for j in range(n):
            h[j] = rows[a, j]
        innov[a] = res[a] - _dot(h, dx)
        sig[a] = math.sqrt(_quad(P, h) + var[a])
        if gate > 0 and abs(innov[a]) > gate * sig[a]:
            bad = True
    if bad and not force:
        return True
    for a in range(3):
        for j in range(n):
            h[j] = rows[a, j]
        _scalar_update(P, dx, h, res[a] - _dot(h, dx), var[a])
    return False


# ------------------------------------------------------------------------------------------
# the filter


@numba.njit(cache=True)
def _filter_kernel(
        t_key, s_dt, s_dth, s_dv, s_dp, s_valid, s_key,
        gam0, grad, r_ref, rot_en, extra_up,
        x_pos, x_vel, x_rot, P0, par,
        d_key, d_t, d_z, d_var, lever_d,
        v_key, v_t, v_z, v_var, v_rate, rot_db, lever_v,
        g_key, g_t, g_z, g_ren, g_var, lever_g,
        zupt, tie_key, tie_pos, tie_dgup, tie_var_g, tie_var_pos, tie_defl, tie_var_defl):
    """Forward pass. ``par``: omega, a, e2, vrw^2, arw^2, tau_a, sig_a^2, rw_a^2, tau_g, sig_g^2,
    rw_g^2, L_h, L_up, sig_dg_h^2, sig_dg_up^2, gap_v^2, gap_att^2, gate, zupt_var."""
    n_key = t_key.size
    n = N_STATES
    omega, a_ell, e2 = par[0], par[1], par[2]
    len_h, len_up = par[11], par[12]
    gate, max_run = par[17], par[19]
    run_d, run_v, run_g = 0, 0, 0
    pos = np.empty((n_key, 3))
    vel = np.empty((n_key, 3))
    rot = np.empty((n_key, 3, 3))
    bias_a = np.zeros((n_key, 3))
    bias_g = np.zeros((n_key, 3))
    scale = np.zeros(n_key)
    mis = np.zeros((n_key, 3))
    grav = np.zeros((n_key, 3))
    drift = np.zeros((n_key, 3))
    P_f = np.empty((n_key, n, n))
    P_p = np.empty((n_key, n, n))
    Phi = np.empty((n_key, n, n))
    U = np.zeros((n_key, n))

    d_innov = np.full(d_key.size, np.nan)
    d_s = np.full(d_key.size, np.nan)
    d_rej = np.zeros(d_key.size, np.bool_)
    v_innov = np.full((v_key.size, 3), np.nan)
    v_s = np.full((v_key.size, 3), np.nan)
    v_rej = np.zeros(v_key.size, np.bool_)
    g_innov = np.full((g_key.size, 3), np.nan)
    g_s = np.full((g_key.size, 3), np.nan)
    g_rej = np.zeros(g_key.size, np.bool_)

    r = x_pos.copy()
    v = x_vel.copy()
    C = x_rot.copy()
    ba = np.zeros(3)
    bg = np.zeros(3)
    s_dvl = 0.0
    a_mis = np.zeros(3)
    dg = np.zeros(3)
    da = np.zeros(3)
    P = P0.copy()
    # work arrays
    P_tmp = np.empty((n, n))
    dx = np.zeros(n)
    h = np.zeros(n)
    f_e = np.empty(3)
    C_start = np.empty((3, 3))
    C_avg = np.empty((3, 3))
    dg_e = np.empty(3)
    g_extra = np.empty(3)
    d_att = np.empty(3)
    dr = np.empty(3)
    g = np.empty(3)
    rp = np.empty(3)
    vp = np.empty(3)

    max_sub = 2
    cnt = 0
    for i in range(1, s_key.size):
        if s_key[i] == s_key[i - 1]:
            cnt += 1
            if cnt + 2 > max_sub:
                max_sub = cnt + 2
        else:
            cnt = 0
    tb = np.empty(max_sub + 1)
    pb = np.empty((max_sub + 1, 3))
    vb = np.empty((max_sub + 1, 3))

    i = 0  # sample cursor
    id_, iv, ig, it = 0, 0, 0, 0
    for k in range(n_key):
        # ---- propagation over interval k-1 -> k --------------------------------------------
        m = 1
        tb[0] = t_key[k - 1] if k > 0 else t_key[0]
        for a in range(3):
            pb[0, a] = r[a]
            vb[0, a] = v[a]
        if k > 0:
            kk = k - 1
            f_sum = np.zeros(3)
            dist = 0.0
            gap_time = 0.0
            _copy_mat(C, C_start)
            t_now = t_key[kk]
            # the disturbance state and the vertical extra (tide) in ECEF, for the steps
            _matvec_into(rot_en[kk], dg, dg_e)
            for a in range(3):
                g_extra[a] = dg_e[a] + rot_en[kk, a, 2] * extra_up[kk]
            while i < s_key.size and s_key[i] == kk:
                dt = s_dt[i]
                if s_valid[i]:
                    speed_old = math.sqrt(_dot(v, v))
                    r, v, C, sf = corrected_step(r, v, C, s_dth[i], s_dv[i], s_dp[i], ba, bg,
                                                 dt, gam0[kk], grad[kk], r_ref[kk], g_extra,
                                                 omega)
                    dist += 0.5 * (speed_old + math.sqrt(_dot(v, v))) * dt
                    for a in range(3):
                        f_sum[a] += sf[a]
                else:  # unknown motion: hold velocity and attitude, inflate below
                    for a in range(3):
                        dr[a] = r[a] - r_ref[kk, a]
                    _matvec_into(grad[kk], dr, g)
                    dist += math.sqrt(_dot(v, v)) * dt
                    for a in range(3):
                        g[a] = gam0[kk, a] + g[a]
                        r[a] = r[a] + v[a] * dt
                        f_sum[a] -= g[a] * dt
                    gap_time += dt
                t_now += dt
                tb[m] = t_now
                for a in range(3):
                    pb[m, a] = r[a]
                    vb[m, a] = v[a]
                m += 1
                i += 1
            dT = t_key[k] - t_key[kk]
            # ---- covariance propagation over the interval ----------------------------------
            for a in range(3):
                f_e[a] = f_sum[a] / dT
                for b in range(3):
                    C_avg[a, b] = 0.5 * (C_start[a, b] + C[a, b])
            phi, q = _transition(grad[kk], omega, f_e, C_avg, rot_en[kk], dist / dT,
                                 gap_time / dT, dT, par)
            # P = phi P phi^T + q, symmetrised
            _matmul_into(phi, P, P_tmp)
            _matmul_t_into(P_tmp, phi, P)
            for a in range(n):
                for b in range(n):
                    P[a, b] += q[a, b]
                    Phi[k, a, b] = phi[a, b]
            _symmetrise(P)
            for a in range(3):
                ba[a] = ba[a] + da[a] * dT
            # the mean of the Gauss-Markov gravity state decays like its transition
            for a in range(3):
                ell = len_up if a == 2 else len_h
                dg[a] = dg[a] * math.exp(-dist / ell)
        else:
            for a in range(n):
                for b in range(n):
                    Phi[k, a, b] = 1.0 if a == b else 0.0
        _copy_mat(P, P_p[k])

        # ---- measurement updates at keyframe k ---------------------------------------------
        dx.fill(0.0)
        if zupt[k] > 0:
            for a in range(3):
                h.fill(0.0)
                h[VEL + a] = 1.0
                _scalar_update(P, dx, h, -v[a] - dx[VEL + a], zupt[k])
        while it < tie_key.size and tie_key[it] == k:
            for a in range(3):
                h.fill(0.0)
                h[POS + a] = 1.0
                _scalar_update(P, dx, h, tie_pos[it, a] - r[a] - dx[POS + a], tie_var_pos)
            h.fill(0.0)
            h[GRAV + 2] = 1.0
            _scalar_update(P, dx, h, tie_dgup[it] - dg[2] - dx[GRAV + 2], tie_var_g)
            if tie_var_defl[it] > 0:  # the tie's deflection: east, north disturbance
                for a in range(2):
                    h.fill(0.0)
                    h[GRAV + a] = 1.0
                    _scalar_update(P, dx, h, tie_defl[it, a] - dg[a] - dx[GRAV + a],
                                   tie_var_defl[it])
            it += 1
        # depth: pressure-port height
        while id_ < d_key.size and d_key[id_] == k:
            _interp_buffer(tb, pb, vb, m, d_t[id_], rp, vp)
            d_innov[id_], d_s[id_], d_rej[id_] = _depth_row(
                P, dx, C, rp, lever_d, t_key[k] - d_t[id_], d_z[id_], d_var[id_], a_ell, e2,
                gate, run_d >= max_run)
            run_d = run_d + 1 if d_rej[id_] else 0
            id_ += 1
        # DVL: velocity over the ground in the DVL frame
        while iv < v_key.size and v_key[iv] == k:
            _interp_buffer(tb, pb, vb, m, v_t[iv], rp, vp)
            v_rej[iv] = _dvl_row(
                P, dx, C, vp, v_rate[iv], t_key[k] - v_t[iv], a_mis, s_dvl, rot_db, lever_v,
                v_z[iv], v_var[iv], gate, run_v >= max_run, v_innov[iv], v_s[iv])
            run_v = run_v + 1 if v_rej[iv] else 0
            iv += 1
        # GNSS: antenna position, east/north/up
        while ig < g_key.size and g_key[ig] == k:
            _interp_buffer(tb, pb, vb, m, g_t[ig], rp, vp)
            g_rej[ig] = _gnss_row(
                P, dx, C, rp, lever_g, t_key[k] - g_t[ig], g_z[ig], g_ren[ig], g_var[ig], gate,
                run_g >= max_run, g_innov[ig], g_s[ig])
            run_g = run_g + 1 if g_rej[ig] else 0
            ig += 1
        _symmetrise(P)
        # ---- closed-loop feedback --------------------------------------------------------------
        for a in range(3):
            r[a] = r[a] + dx[POS + a]
            v[a] = v[a] + dx[VEL + a]
            ba[a] = ba[a] + dx[BA + a]
            bg[a] = bg[a] + dx[BG + a]
            a_mis[a] = a_mis[a] + dx[MIS + a]
            dg[a] = dg[a] + dx[GRAV + a]
            da[a] = da[a] + dx[DRIFT + a]
            d_att[a] = dx[ATT + a]
        s_dvl += dx[SCALE]
        C_new = np.empty((3, 3))
        _matmul_into(_exp_so3(d_att), C, C_new)
        C = C_new
        _copy_vec(dx, U[k])
        _copy_vec(r, pos[k])
        _copy_vec(v, vel[k])
        _copy_mat(C, rot[k])
        _copy_vec(ba, bias_a[k])
        _copy_vec(bg, bias_g[k])
        scale[k] = s_dvl
        _copy_vec(a_mis, mis[k])
        _copy_vec(dg, grav[k])
        _copy_vec(da, drift[k])
        _copy_mat(P, P_f[k])
    return (pos, vel, rot, bias_a, bias_g, scale, mis, grav, drift, P_f, P_p, Phi, U,
            d_innov, d_s, d_rej, v_innov, v_s, v_rej, g_innov, g_s, g_rej)


@numba.njit(cache=True)
def _solve_into(a, b, x):
    """Solve ``a x = b`` (square ``a``, matrix ``b``) by LU with partial pivoting; ``a`` is
    left untouched. Raises LinAlgError as np.linalg.solve does."""
    n, m = b.shape
    nonfinite = 0.0  # stays 0 unless an entry is inf or nan (0 * inf is nan)
    for i in range(n):
        for j in range(n):
            nonfinite += 0.0 * a[i, j]
        for j in range(m):
            nonfinite += 0.0 * b[i, j]
    if nonfinite != 0.0:
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    lu = a.copy()
    _copy_mat(b, x)
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(lu[r, c]) > abs(lu[p, c]):
                p = r
        if lu[p, c] == 0.0:
            raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
        if p != c:
            for j in range(n):
                lu[c, j], lu[p, j] = lu[p, j], lu[c, j]
            for j in range(m):
                x[c, j], x[p, j] = x[p, j], x[c, j]
        for r in range(c + 1, n):
            f = lu[r, c] / lu[c, c]
            if f != 0.0:
                for j in range(c + 1, n):
                    lu[r, j] -= f * lu[c, j]
                for j in range(m):
                    x[r, j] -= f * x[c, j]
    for c in range(n - 1, -1, -1):
        for r in range(c + 1, n):
            f = lu[c, r]
            if f != 0.0:
                for j in range(m):
                    x[c, j] -= f * x[r, j]
        for j in range(m):
            x[c, j] /= lu[c, c]


@numba.njit(cache=True)
def _smoother_kernel(P_f, P_p, Phi, U):
    """RTS smoother in place: returns the smoothed error corrections; P_f becomes P_s."""
    n_key, n = U.shape
    xs = np.zeros((n_key, n))
    d = np.empty(n)
    w = np.empty(n)
    Pn = np.empty((n, n))
    A = np.empty((n, n))
    Bt = np.empty((n, n))
    X = np.empty((n, n))
    G = np.empty((n, n))
    G_t = np.empty((n, n))
    D = np.empty((n, n))
    T = np.empty((n, n))
    Ps = np.empty((n, n))
    for k in range(n_key - 2, -1, -1):
        Pp = P_p[k + 1]
        # G = P_f[k] Phi^T Pp^-1, solved on the correlation matrix of Pp (its scales differ by
        # many orders of magnitude)
        for i in range(n):
            d[i] = math.sqrt(Pp[i, i])
        for i in range(n):
            for j in range(n):
                Pn[i, j] = Pp[i, j] / (d[i] * d[j])
        _matmul_t_into(P_f[k], Phi[k + 1], A)
        for i in range(n):
            for j in range(n):
                Bt[j, i] = A[i, j] / d[j]
        _solve_into(Pn, Bt, X)
        for i in range(n):
            for j in range(n):
                G[i, j] = X[j, i] / d[j]
            w[i] = xs[k + 1, i] + U[k + 1, i]
        _matvec_into(G, w, xs[k])
        for i in range(n):
            for j in range(n):
                D[i, j] = P_f[k + 1, i, j] - Pp[i, j]
        _matmul_into(G, D, T)
        _transpose_into(G, G_t)
        _matmul_into(T, G_t, Ps)
        for i in range(n):
            for j in range(n):
                Ps[i, j] += P_f[k, i, j]
        for i in range(n):
            for j in range(n):
                P_f[k, i, j] = 0.5 * (Ps[i, j] + Ps[j, i])
    return xs


# ------------------------------------------------------------------------------------------
# inputs from the preprocessed survey


def ekf_noise(survey) -> dict:
    """The survey's sensor figures in SI units (as the joint method converts them)."""
    imu = survey.config.imu
    return {
        "accel_vrw": imu.accel_vrw * MGAL,  # m/s^2/sqrt(Hz) = m/s/sqrt(s)
        "gyro_arw": imu.gyro_arw * _DEG_SQRT_H,  # rad/sqrt(s)
        "accel_bias_sigma": imu.accel_bias_sigma * MGAL,
        "accel_bias_instability": imu.accel_bias_instability * MGAL,
        "accel_bias_time": imu.accel_bias_time,
        "accel_bias_random_walk": imu.accel_bias_random_walk * MGAL / 60.0,  # per sqrt(s)
        "gyro_bias_sigma": imu.gyro_bias_sigma * _DEG_H,
        "gyro_bias_instability": imu.gyro_bias_instability * _DEG_H,
        "gyro_bias_time": imu.gyro_bias_time,
        "gyro_bias_random_walk": imu.gyro_bias_random_walk * _DEG_H / 60.0,
        "dvl_scale_sigma": survey.config.dvl.scale_sigma,
        # (m/s^2)/s; None: not declared (the filter setting is used)
        "accel_bias_drift": (None if getattr(imu, "accel_bias_drift", None) is None
                             else imu.accel_bias_drift * MGAL / 3600.0),
    }


def reference_depth(prep, survey, depth_k: np.ndarray) -> float:
    """Depth of the map surface: survey.toml's number, or the mean over tack and tie keyframes."""
    ref = survey.config.survey.reference_depth
    if ref != "mean":
        return float(ref)
    kinds = dict(zip(prep.lines.line_id, prep.lines.kind, strict=False))
    mask = np.isin(np.array([kinds.get(lid, "") for lid in prep.key_line]), ("tack", "tie"))
    if not mask.any():
        mask = np.ones(depth_k.size, bool)
    return float(np.mean(depth_k[mask]))


def _process_keys(t_key: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The first keyframe at or after each time (measurements are processed there)."""
    return np.clip(np.searchsorted(t_key, t - 1e-9, side="left"), 0, t_key.size - 1)


def _sorted_rows(keys: np.ndarray, *arrays):
    order = np.argsort(keys, kind="stable")
    return (keys[order], *(np.ascontiguousarray(a[order]) for a in arrays), order)


def run_ekf(prep, survey, config: EkfConfig | None = None) -> NavigationSolution:
    """Filter and smooth the preprocessed survey
    (:func:`vgrav.pipeline.preprocess.prepare.prepare`).

    Parameters
    ----------
    prep : Prepared
    survey : Survey
        The loaded survey (:func:`vgrav.surveys.reader.load_survey`): sensor figures, ties.
    config : EkfConfig, optional

    Returns
    -------
    NavigationSolution
    """
    from vgrav.pipeline.preprocess.sea_surface import sea_surface_function

    cfg = config or EkfConfig()
    ell = prep.ellipsoid
    sc = survey.config
    noise = ekf_noise(survey)
    t_key = np.asarray(prep.t_key, float)
    n_key = t_key.size
    traj = prep.trajectory
    imu = prep.imu

    lat_k, lon_k, h_k = ecef_to_geodetic(traj.pos_e, ell)
    ssh_at = sea_surface_function(sc.survey.sea_surface_height)
    depth_k = ssh_at(lat_k, lon_k) - h_k
    ref_depth = reference_depth(prep, survey, depth_k)
    h_ref = float(np.mean(ssh_at(lat_k, lon_k))) - ref_depth
    rot_en = np.ascontiguousarray(enu_to_ecef_matrix(lat_k, lon_k))
    gam0 = normal_gravity_ecef(traj.pos_e, ell, centrifugal=True)
    grad = normal_gravity_gradient_ecef(traj.pos_e, ell, centrifugal=True)
    # known vertical terms per interval: tide (positive up) and the water layer between the
    # vehicle and the reference depth; dg(depth) = dg(ref) + W (depth - ref), delta_g_up = -dg
    wg = water_layer_gradient(sc.survey.water_density)
    depth_mid = 0.5 * (depth_k[:-1] + depth_k[1:])
    water_up = -wg * (depth_mid - ref_depth)
    if not cfg.gravity_states:
        water_up = np.zeros_like(water_up)
    extra_up = np.asarray(prep.tide_up_interval, float) + water_up

    # attitude prior: tilt and heading in the local level frame, rotated to ECEF
    al = prep.alignment
    sig_h = max(3.0 * math.radians(al.sigma_heading), math.radians(cfg.initial_heading_sigma))
    sig_t = cfg.initial_tilt_sigma * ARCSEC
    att_enu = np.diag([sig_t ** 2, sig_t ** 2, sig_h ** 2])
    P0 = np.zeros((N_STATES, N_STATES))
    P0[POS:POS + 3, POS:POS + 3] = np.eye(3) * cfg.initial_position_sigma ** 2
    P0[VEL:VEL + 3, VEL:VEL + 3] = np.eye(3) * cfg.initial_velocity_sigma ** 2
    P0[ATT:ATT + 3, ATT:ATT + 3] = rot_en[0] @ att_enu @ rot_en[0].T
    P0[BA:BA + 3, BA:BA + 3] = np.eye(3) * noise["accel_bias_sigma"] ** 2
    P0[BG:BG + 3, BG:BG + 3] = np.eye(3) * noise["gyro_bias_sigma"] ** 2
    P0[SCALE, SCALE] = noise["dvl_scale_sigma"] ** 2
    P0[MIS:MIS + 3, MIS:MIS + 3] = np.eye(3) * math.radians(cfg.dvl_misalignment_sigma) ** 2
    gamma_mag = float(np.linalg.norm(gam0[0]))
    if cfg.gravity_states:
        sig_gh = cfg.gravity_sigma_deflection * ARCSEC * gamma_mag
        sig_gu = cfg.gravity_sigma_dg * MGAL
    else:  # frozen at zero: a tiny prior and no process noise
        sig_gh = sig_gu = 1e-12
    P0[GRAV:GRAV + 3, GRAV:GRAV + 3] = np.diag([sig_gh ** 2, sig_gh ** 2, sig_gu ** 2])
    drift = noise["accel_bias_drift"]
    if drift is None:
        drift = cfg.accel_drift_sigma * MGAL / 3600.0
    P0[DRIFT:DRIFT + 3, DRIFT:DRIFT + 3] = np.eye(3) * max(drift, 1e-15) ** 2
    big = 1e12
    par = np.array([
        ell.omega, ell.a, ell.e2, noise["accel_vrw"] ** 2, noise["gyro_arw"] ** 2,
        noise["accel_bias_time"], noise["accel_bias_instability"] ** 2,
        noise["accel_bias_random_walk"] ** 2, noise["gyro_bias_time"],
        noise["gyro_bias_instability"] ** 2, noise["gyro_bias_random_walk"] ** 2,
        cfg.gravity_correlation_length if cfg.gravity_states else big,
        cfg.gravity_correlation_length if cfg.gravity_states else big,
        sig_gh ** 2 if cfg.gravity_states else 0.0, sig_gu ** 2 if cfg.gravity_states else 0.0,
        cfg.gap_velocity_sigma ** 2, cfg.gap_attitude_sigma ** 2, cfg.gate,
        cfg.zupt_sigma ** 2, float(cfg.gate_max_run)])

    # measurement rows, each at the first keyframe at or after its time
    dep = prep.depth
    d_t = np.asarray(dep.t, float)
    # the rows' sigmas include the wave motion the pressure sensor does not see (preprocessing)
    d_key, d_t, d_z, d_sig, d_order = _sorted_rows(
        _process_keys(t_key, d_t), d_t, np.asarray(dep.data["h_measured"], float),
        np.asarray(dep.data["sigma"], float))
    dvl = prep.dvl
    v_t_all = np.asarray(dvl.t, float)
    # rows near the surface were left out by the preprocessing ([preprocess].dvl_min_depth)
    use_v = np.all(np.isfinite(dvl.data["vel_d"]), axis=1) & \
        np.all(np.isfinite(dvl.data["rate_eb_b"]), axis=1)
    v_idx = np.flatnonzero(use_v)
    v_sig = np.asarray(dvl.data["sigma"], float)
    v_sig = np.broadcast_to(v_sig.reshape(len(v_t_all), 1) if v_sig.ndim == 1 else v_sig,
                            (len(v_t_all), 3))
    v_key, v_t, v_z, v_sg, v_rate, v_order = _sorted_rows(
        _process_keys(t_key, v_t_all[v_idx]), v_t_all[v_idx],
        np.asarray(dvl.data["vel_d"], float)[v_idx], v_sig[v_idx],
        np.asarray(dvl.data["rate_eb_b"], float)[v_idx])
    v_order = v_idx[v_order]
    gn = prep.gnss
    g_t_all = np.asarray(gn.t, float)
    g_ren_all = enu_to_ecef_matrix(np.asarray(gn.data["lat"], float),
                                   np.asarray(gn.data["lon"], float)).reshape(-1, 3, 3)
    g_key, g_t, g_z, g_ren, g_sig, g_order = _sorted_rows(
        _process_keys(t_key, g_t_all), g_t_all,
        np.asarray(gn.data["pos_e"], float).reshape(-1, 3), g_ren_all,
        np.asarray(gn.data["sigma_enu"], float).reshape(-1, 3))

    # zero-velocity variance per keyframe (0: none); a tie's support is firmer than a quiet
    # period's, and wins where both hold
    zupt = np.zeros(n_key)
    for row in prep.stationary.itertuples():
        var = cfg.zupt_sigma ** 2
        if row.source == "gravity_tie":
            var = cfg.tie_zupt_sigma ** 2
        else:
            inside = (d_t >= row.t_start) & (d_t <= row.t_end)
            if inside.sum() >= 2:
                rate = np.polyfit(d_t[inside], d_z[inside], 1)[0]
                if abs(rate) > cfg.zupt_max_depth_rate:
                    log.info("EKF: no ZUPT on the quiet period %.1f..%.1f s: the depth changes "
                             "by %.3f m/s", row.t_start, row.t_end, rate)
                    continue
        inside = (t_key >= row.t_start) & (t_key <= row.t_end)
        zupt[inside] = np.where(zupt[inside] > 0, np.minimum(zupt[inside], var), var)
    tie_key, tie_pos, tie_dgup = [], [], []
    tie_sig_g = []
    tie_defl, tie_var_defl = [], []
    for tie in sc.gravity_ties:
        inside = np.flatnonzero((t_key >= tie.t_start) & (t_key <= tie.t_end))
        if inside.size == 0:
            continue
        p = geodetic_to_ecef(np.array([tie.lat]), np.array([tie.lon]), np.array([tie.h]),
                             ell)[0]
        tie_key.append(int(inside[inside.size // 2]))
        tie_pos.append(p)
        gmag = float(np.linalg.norm(normal_gravity_ecef(p, ell, centrifugal=True)))
        # the state refers to the reference depth: remove the water layer's part at the tie
        depth_tie = float(ssh_at(np.array([tie.lat]), np.array([tie.lon]))[0]) - tie.h
        dg_ref = (tie.gravity * MGAL - gmag) - (wg * (depth_tie - ref_depth)
                                                 if cfg.gravity_states else 0.0)
        tie_dgup.append(-dg_ref)
        tie_sig_g.append(tie.sigma * MGAL)
        xi, eta = getattr(tie, "xi", None), getattr(tie, "eta", None)
        dsig = getattr(tie, "deflection_sigma", None)
        if xi is not None and eta is not None and dsig and cfg.gravity_states:
            tie_defl.append([-gmag * eta * ARCSEC, -gmag * xi * ARCSEC])  # east, north
            tie_var_defl.append((gmag * dsig * ARCSEC) ** 2)
        else:
            tie_defl.append([0.0, 0.0])
            tie_var_defl.append(0.0)
    order = np.argsort(tie_key, kind="stable")
    tie_key = np.asarray(tie_key, np.int64)[order]
    tie_pos = np.asarray(tie_pos, float).reshape(-1, 3)[order]
    tie_dgup = np.asarray(tie_dgup, float)[order]
    tie_defl = np.asarray(tie_defl, float).reshape(-1, 2)[order]
    tie_var_defl = np.asarray(tie_var_defl, float)[order]
    tie_var_g = float(np.mean(tie_sig_g)) ** 2 if tie_sig_g else 1.0
    if not cfg.gravity_states:
        tie_var_g = 1.0  # no gravity state to inform (h row is on a frozen state)

    valid = np.asarray(imu.valid, bool)
    s_dt = np.asarray(imu.dt, float)
    zero = np.zeros((len(imu), 3))
    s_dth = np.where(valid[:, None], np.asarray(imu.dtheta_b, float), zero)
    s_dv = np.where(valid[:, None], np.asarray(imu.dvel_b, float), zero)
    s_dp = np.where(valid[:, None], np.nan_to_num(np.asarray(imu.dpos_b, float)), zero)
    s_key = np.asarray(prep.sample_interval, np.int64)

    rot_bd = np.asarray(dvl.data["rot_bd"], float)
    t0 = time.perf_counter()
    out = _filter_kernel(
        t_key, s_dt, s_dth, s_dv, s_dp, valid, s_key,
        gam0, grad, np.ascontiguousarray(traj.pos_e, dtype=float), rot_en, extra_up,
        np.asarray(traj.pos_e[0], float), np.asarray(traj.vel_e[0], float),
        np.ascontiguousarray(traj.rot_eb[0], dtype=float), P0, par,
        d_key.astype(np.int64), d_t, d_z, d_sig ** 2,
        np.asarray(dep.data["lever_arm_b"], float),
        v_key.astype(np.int64), v_t, v_z, v_sg ** 2, v_rate,
        np.ascontiguousarray(rot_bd.T), np.asarray(dvl.data["lever_arm_b"], float),
        g_key.astype(np.int64), g_t, g_z, g_ren, g_sig ** 2,
        np.asarray(gn.data["lever_arm_b"], float),
        zupt, tie_key, tie_pos, tie_dgup, tie_var_g, cfg.tie_position_sigma ** 2, tie_defl,
        tie_var_defl)
    t_filter = time.perf_counter() - t0
    (pos, vel, rot, ba, bg, scale, mis, grav, drift, P_f, P_p, Phi, U,
     d_in, d_s, d_rej, v_in, v_s, v_rej, g_in, g_s, g_rej) = out
    filtered = {"pos_e": pos.copy(), "vel_e": vel.copy(), "rot_eb": rot.copy(),
                "accel_bias": ba.copy(), "gravity_enu": grav.copy()}
    var_f = np.diagonal(P_f, axis1=1, axis2=2).copy()
    t1 = time.perf_counter()
    xs = _smoother_kernel(P_f, P_p, Phi, U)
    t_smooth = time.perf_counter() - t1
    del P_p, Phi
    rot_s = np.einsum("nij,njk->nik", _exp_batch(xs[:, ATT:ATT + 3]), rot)
    innovations = {
        "depth": {"t": d_t, "key": d_key, "row": d_order, "innovation": d_in, "sigma": d_s,
                  "rejected": d_rej},
        "dvl": {"t": v_t, "key": v_key, "row": v_order, "innovation": v_in, "sigma": v_s,
                "rejected": v_rej},
        "gnss": {"t": g_t, "key": g_key, "row": g_order, "innovation": g_in, "sigma": g_s,
                 "rejected": g_rej},
    }
    log.info("EKF: %d keyframes, %d IMU steps; filter %.2f s, smoother %.2f s; rejected %d "
             "depth, %d DVL, %d GNSS rows", n_key, len(imu), t_filter, t_smooth,
             int(d_rej.sum()), int(v_rej.sum()), int(g_rej.sum()))
    return NavigationSolution(
        t=t_key, pos_e=pos + xs[:, POS:POS + 3], vel_e=vel + xs[:, VEL:VEL + 3], rot_eb=rot_s,
        accel_bias=ba + xs[:, BA:BA + 3], gyro_bias=bg + xs[:, BG:BG + 3],
        dvl_scale=scale + xs[:, SCALE], dvl_misalignment=mis + xs[:, MIS:MIS + 3],
        gravity_enu=grav + xs[:, GRAV:GRAV + 3], accel_drift=drift + xs[:, DRIFT:DRIFT + 3],
        cov=P_f, var_filtered=var_f,
        filtered=filtered, innovations=innovations, reference_depth_m=ref_depth, h_ref=h_ref,
        seconds={"filter": t_filter, "smoother": t_smooth})


def _exp_batch(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for many rotation vectors (n, 3) -> (n, 3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(phi).as_matrix()
