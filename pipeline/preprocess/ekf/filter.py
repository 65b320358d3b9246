"""The EKF's forward pass over the keyframes as one numba kernel (:func:`_filter_kernel`):
mechanisation of every IMU step, transition and process noise per keyframe interval, then the
measurement rows of the interval (depth, DVL, GNSS, zero velocity, gravity ties) with innovation
gating, closed-loop feedback at every keyframe (:mod:`vgrav.pipeline.preprocess.ekf.models`).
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
    _copy_mat,
    _copy_vec,
    _dot,
    _exp_so3,
    _matmul_into,
    _matmul_t_into,
    _matvec_into,
    _symmetrise,
)
from vgrav.pipeline.preprocess.ekf.models import (
    _depth_row,
    _dvl_row,
    _gnss_row,
    _scalar_update,
    _transition,
    corrected_step,
)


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
