"""The EKF's models as numba kernels: the ECEF mechanisation, the error-state transition and the
measurement rows.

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

Rows whose normalised innovation exceeds ``gate`` are rejected (innovation gating).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vgrav.pipeline.preprocess.ekf.config import (
    ATT,
    BA,
    BG,
    DRIFT,
    GRAV,
    MIS,
    N_STATES,
    POS,
    SCALE,
    VEL,
)
from vgrav.pipeline.preprocess.ekf.linalg import (
    _cross,
    _dot,
    _exp_so3,
    _matmul_into,
    _matmul_t_into,
    _matvec_into,
    _quad,
    _rot_z,
    _skew,
    _transpose_into,
)

__all__ = ["corrected_step", "mechanisation_step"]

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
    by the filter and :mod:`vgrav.pipeline.staged.along_track`, which re-integrates each keyframe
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
