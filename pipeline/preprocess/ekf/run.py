"""Error-state extended Kalman filter and Rauch-Tung-Striebel smoother in ECEF (staged method):
:func:`run_ekf`.

The conventional navigation stage of strapdown gravimetry: an inertial mechanisation driven by
the resampled IMU increments (about 10 Hz,
:class:`~vgrav.pipeline.preprocess.imu_resample.Resampled`), an error-state Kalman filter with
closed-loop feedback at every keyframe (:mod:`~vgrav.pipeline.preprocess.ekf.filter`, the models
in :mod:`~vgrav.pipeline.preprocess.ekf.models`), and a Rauch-Tung-Striebel (RTS) smoother
backwards over the keyframes (:mod:`~vgrav.pipeline.preprocess.ekf.smoother`). Everything runs in
numba; 8 h of data (290 k IMU steps, 29 k keyframes, 25 states) take seconds. This module turns
the preprocessed survey into the kernels' arrays and their output into a
:class:`~vgrav.pipeline.preprocess.ekf.config.NavigationSolution`.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef, normal_gravity_gradient_ecef
from vgrav.factors.earth.water import water_layer_gradient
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
    EkfConfig,
    NavigationSolution,
)
from vgrav.pipeline.preprocess.ekf.filter import _filter_kernel
from vgrav.pipeline.preprocess.ekf.smoother import _smoother_kernel

__all__ = ["ekf_noise", "reference_depth", "run_ekf"]

log = logging.getLogger(__name__)

_DEG_H = math.radians(1.0) / 3600.0  # rad/s per deg/h
_DEG_SQRT_H = math.radians(1.0) / 60.0  # rad/sqrt(s) per deg/sqrt(h)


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
