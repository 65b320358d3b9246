"""Along-track gravity: smoothed kinematic acceleration minus specific force minus normal gravity.

The conventional ("raw") along-track result of strapdown gravimetry, each line on its own with no
crossover coupling. It is the second stage of the staged method and the ``raw`` crossover stage
of the joint method's QA report.

For every keyframe interval ``[t_k, t_k+1]`` with complete IMU data the smoothed navigation
(:func:`vgrav.pipeline.preprocess.ekf.run.run_ekf`) gives the velocity at both ends; the IMU
increments of the interval, corrected with the smoothed biases and rotated with the smoothed
attitude, are integrated from ``t_k`` with normal gravity (including the centrifugal acceleration),
the Coriolis term and the tide only. What that prediction misses at ``t_k+1`` is the mean gravity
disturbance over the interval, at the vehicle::

    delta_g_e = (v_s(t_k+1) - v_pred(t_k+1)) / (t_k+1 - t_k)

In the local east-north-up frame it gives ``dg, xi, eta`` (:func:`~vgrav.factors.earth.disturbance.
disturbance_to_components`; mGal, arcsec, the products' sign conventions). The values are then
low-passed along each line by a zero-phase Gaussian in travelled distance (standard deviation
``filter_sigma``, default half the product grid spacing; truncated at ``truncate`` sigmas and
renormalised at the line ends) and evaluated at the keyframes.

Uncertainty. The error of one interval's value is, to first order,
``(dv(k+1) - dv(k)) / dt - [f_e x] phi - C db_a - Gamma dr`` with the navigation errors of the
smoother. The first term is the velocity noise that the low-pass removes; the slowly varying
rest (tilt, accelerometer bias, position) it does not, so its variance ``g P_s g^T`` from the
smoothed covariance is kept whole. The fast part is the smoothed velocity errors of the
keyframes passed through the low-pass of their differences (taken as independent between
keyframes): small inside a line, large where the window is cut at a line's end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from vgrav.factors.earth.disturbance import disturbance_to_components
from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import (
    normal_gravity_ecef,
    normal_gravity_enu,
    normal_gravity_gradient_ecef,
)
from vgrav.pipeline.preprocess.ekf.config import ATT, BA, POS, VEL, EkfConfig, NavigationSolution
from vgrav.pipeline.preprocess.ekf.models import corrected_step
from vgrav.pipeline.preprocess.ekf.run import run_ekf

__all__ = ["ALONG_TRACK_COLUMNS", "AlongTrackConfig", "along_track_gravity", "gaussian_lowpass",
           "interval_disturbance"]

ALONG_TRACK_COLUMNS = ("t", "line_id", "dg", "xi", "eta", "dg_sigma", "xi_sigma", "eta_sigma")
_SURVEY_KINDS = ("tack", "tie")


@dataclass(frozen=True)
class AlongTrackConfig:
    """Along-track stage settings (configuration ``[staged.along_track]``).

    Attributes
    ----------
    filter_sigma : float
        m, standard deviation of the Gaussian low-pass in travelled distance; 0 chooses half the
        product grid spacing (survey.toml ``[products] grid_spacing``) [0.0].
    truncate : float
        The Gaussian is cut at this many sigmas [3.0].
    lines : str
        ``"survey"``: values on tack and tie lines only (NaN elsewhere); ``"all"``: on every
        labelled line (turns, transits, surface periods too) ["survey"].
    """

    filter_sigma: float = 0.0
    truncate: float = 3.0
    lines: str = "survey"


@numba.njit(cache=True)
def _difference_kernel(t_key, pos, vel, rot, ba, bg, s_dt, s_dth, s_dv, s_dp, s_valid, s_key,
                       gam0, grad, r_ref, tide_up, up_e, omega):
    # Written as loops over the three axes: numba compiles array expressions and slice
    # assignments one by one, and this kernel took 8.6 s to compile that way (cold cache).
    n_int = t_key.size - 1
    d = np.full((n_int, 3), np.nan)
    f_mean = np.zeros((n_int, 3))
    rot_mid = np.zeros((n_int, 3, 3))
    tide = np.empty(3)
    f_sum = np.empty(3)
    i = 0
    for k in range(n_int):
        r = pos[k].copy()
        v = vel[k].copy()
        C = rot[k].copy()
        ok = True
        for a in range(3):
            f_sum[a] = 0.0
            tide[a] = up_e[k, a] * tide_up[k]
        n_sub = 0
        while i < s_key.size and s_key[i] == k:
            dt = s_dt[i]
            if not s_valid[i]:
                ok = False
            else:
                # the filter's own step, with the smoothed biases of this keyframe
                r, v, C, sf = corrected_step(r, v, C, s_dth[i], s_dv[i], s_dp[i], ba[k], bg[k],
                                             dt, gam0[k], grad[k], r_ref[k], tide, omega)
                for a in range(3):
                    f_sum[a] += sf[a]
            n_sub += 1
            i += 1
        dT = t_key[k + 1] - t_key[k]
        for a in range(3):
            for b in range(3):
                rot_mid[k, a, b] = 0.5 * (rot[k, a, b] + rot[k + 1, a, b])
        if ok and n_sub > 0:
            for a in range(3):
                d[k, a] = (vel[k + 1, a] - v[a]) / dT
                f_mean[k, a] = f_sum[a] / dT
    return d, f_mean, rot_mid


def interval_disturbance(prep, nav: NavigationSolution) -> dict:
    """Mean gravity disturbance of every keyframe interval from the smoothed navigation.

    Returns
    -------
    dict
        ``delta_g_e`` (K-1, 3) m/s^2 (ECEF; NaN for intervals with an IMU gap), ``f_e`` (K-1, 3)
        mean specific force (ECEF, m/s^2), ``rot_eb`` (K-1, 3, 3) mean attitude, ``pos_e``
        (K-1, 3) midpoint position, ``t`` (K-1,) midpoint time.
    """
    ell = prep.ellipsoid
    imu = prep.imu
    valid = np.asarray(imu.valid, bool)
    zero = np.zeros((len(imu), 3))
    s_dth = np.where(valid[:, None], np.asarray(imu.dtheta_b, float), zero)
    s_dv = np.where(valid[:, None], np.asarray(imu.dvel_b, float), zero)
    s_dp = np.where(valid[:, None], np.nan_to_num(np.asarray(imu.dpos_b, float)), zero)
    pos = np.ascontiguousarray(nav.pos_e)
    lat, lon, _ = ecef_to_geodetic(pos, ell)
    up_e = np.ascontiguousarray(enu_to_ecef_matrix(lat, lon)[:, :, 2])
    d, f_e, rot_mid = _difference_kernel(
        np.asarray(nav.t, float), pos, np.ascontiguousarray(nav.vel_e),
        np.ascontiguousarray(nav.rot_eb), np.ascontiguousarray(nav.accel_bias),
        np.ascontiguousarray(nav.gyro_bias), np.asarray(imu.dt, float), s_dth, s_dv, s_dp,
        valid, np.asarray(prep.sample_interval, np.int64),
        normal_gravity_ecef(pos, ell, centrifugal=True),
        normal_gravity_gradient_ecef(pos, ell, centrifugal=True), pos,
        np.asarray(prep.tide_up_interval, float), up_e, ell.omega)
    return {"delta_g_e": d, "f_e": f_e, "rot_eb": rot_mid, "pos_e": 0.5 * (pos[1:] + pos[:-1]),
            "t": 0.5 * (nav.t[1:] + nav.t[:-1])}


@numba.njit(cache=True)
def _gauss_kernel(s_data, y, ok, s_out, sigma, truncate):
    n_out = s_out.size
    out = np.full((n_out, y.shape[1]), np.nan)
    wsq = np.full(n_out, np.nan)
    n_c = y.shape[1]
    acc = np.zeros(n_c)
    lo = 0
    for k in range(n_out):
        while lo < s_data.size and s_data[lo] < s_out[k] - truncate * sigma:
            lo += 1
        acc[:] = 0.0
        wsum = 0.0
        w2 = 0.0
        j = lo
        while j < s_data.size and s_data[j] <= s_out[k] + truncate * sigma:
            if ok[j]:
                z = (s_data[j] - s_out[k]) / sigma
                w = math.exp(-0.5 * z * z)
                for c in range(n_c):
                    acc[c] += w * y[j, c]
                wsum += w
                w2 += w * w
            j += 1
        if wsum > 0:
            for c in range(n_c):
                out[k, c] = acc[c] / wsum
            wsq[k] = math.sqrt(w2) / wsum
    return out, wsq


@numba.njit(cache=True)
def _velocity_term_kernel(s_data, dt, ok, s_out, sigma, truncate, var_v):
    """Variance of the low-passed velocity differences: interval j's value holds
    (v_(j+1) - v_j) / dt_j, so keyframe i enters with (w_(i-1)/dt_(i-1) - w_i/dt_i) / sum w;
    keyframe velocity errors taken as independent (var_v (n + 1, c))."""
    n_out = s_out.size
    n = s_data.size
    n_c = var_v.shape[1]
    out = np.full((n_out, n_c), np.nan)
    w = np.zeros(n)
    lo = 0
    for k in range(n_out):
        while lo < n and s_data[lo] < s_out[k] - truncate * sigma:
            lo += 1
        hi = lo
        wsum = 0.0
        while hi < n and s_data[hi] <= s_out[k] + truncate * sigma:
            w[hi] = 0.0
            if ok[hi]:
                z = (s_data[hi] - s_out[k]) / sigma
                w[hi] = math.exp(-0.5 * z * z)
                wsum += w[hi]
            hi += 1
        if wsum <= 0:
            continue
        for c in range(n_c):
            acc = 0.0
            for i in range(lo, hi + 1):  # keyframes lo .. hi bound intervals lo .. hi-1
                prev = w[i - 1] / dt[i - 1] if i - 1 >= lo else 0.0
                cur = w[i] / dt[i] if i < hi else 0.0
                coef = (prev - cur) / wsum
                acc += coef * coef * var_v[i, c]
            out[k, c] = acc
    return out


def gaussian_lowpass(s_data, y, s_out, *, sigma: float, truncate: float = 3.0):
    """Zero-phase Gaussian low-pass of samples ``y`` (n, c) at coordinates ``s_data`` (sorted).

    Evaluated at ``s_out`` (sorted); NaN samples are skipped and the weights renormalised (so the
    window is one-sided at the ends). Returns the filtered values (m, c) and, per output,
    ``sqrt(sum w^2) / sum w``: the factor by which white noise is reduced.
    """
    y = np.asarray(y, float)
    y2 = y.reshape(len(y), -1)
    ok = np.all(np.isfinite(y2), axis=1)
    out, wsq = _gauss_kernel(np.asarray(s_data, float), np.ascontiguousarray(y2), ok,
                             np.asarray(s_out, float), float(sigma), float(truncate))
    return out.reshape((len(s_out), *y.shape[1:])), wsq


def _distance(pos_e, ell) -> np.ndarray:
    """Cumulative horizontal distance along positions (m)."""
    lat, lon, _ = ecef_to_geodetic(pos_e, ell)
    rot = enu_to_ecef_matrix(lat, lon)
    step = np.einsum("nji,nj->ni", rot[1:], np.diff(pos_e, axis=0))
    return np.concatenate([[0.0], np.cumsum(np.hypot(step[:, 0], step[:, 1]))])


def along_track_gravity(prep, survey, config: AlongTrackConfig | None = None, *,
                        ekf: EkfConfig | None = None,
                        navigation: NavigationSolution | None = None) -> pd.DataFrame:
    """Per-line along-track gravity disturbance at the keyframes (no crossover coupling).

    Parameters
    ----------
    prep : Prepared
        :func:`vgrav.pipeline.preprocess.prepare.prepare` output.
    survey : Survey
        The loaded survey (sensor figures, ties, grid spacing).
    config : AlongTrackConfig, optional
        ``[staged.along_track]`` (defaults when None).
    ekf : EkfConfig, optional
        ``[staged.ekf]``, for the navigation when ``navigation`` is not given (defaults when
        None).
    navigation : NavigationSolution, optional
        A smoothed navigation of this ``prep`` (:func:`vgrav.pipeline.preprocess.ekf.run.run_ekf`);
        computed when not given.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`ALONG_TRACK_COLUMNS` (``t, line_id, dg, xi, eta, dg_sigma, xi_sigma,
        eta_sigma``) at ``prep.t_key``: mGal and arcsec at the vehicle's depth, signs as in
        track.csv. NaN outside the selected lines and where the window holds no complete IMU
        interval. ``attrs``: ``filter_sigma_m`` and the navigation ``seconds``.
    """
    cfg = config or AlongTrackConfig()
    if cfg.lines not in ("survey", "all"):
        raise ValueError(f"[staged.along_track] lines must be 'survey' or 'all', got "
                         f"{cfg.lines!r}")
    nav = navigation if navigation is not None else run_ekf(prep, survey, ekf or EkfConfig())
    ell = prep.ellipsoid
    sigma_s = cfg.filter_sigma or 0.5 * float(survey.config.products.grid_spacing)

    raw = interval_disturbance(prep, nav)
    d_e = raw["delta_g_e"]
    # error of the slowly varying part: -[f_e x] phi - C db_a - Gamma dr (smoothed covariance)
    n_int = d_e.shape[0]
    f = raw["f_e"]
    fx = np.zeros((n_int, 3, 3))
    fx[:, 0, 1], fx[:, 0, 2], fx[:, 1, 2] = -f[:, 2], f[:, 1], -f[:, 0]
    fx -= np.transpose(fx, (0, 2, 1))
    # only the position, attitude and accelerometer-bias columns of g are non-zero
    cols = np.r_[POS:POS + 3, ATT:ATT + 3, BA:BA + 3]
    g = np.concatenate([-normal_gravity_gradient_ecef(raw["pos_e"], ell, centrifugal=True),
                        -fx, -raw["rot_eb"]], axis=2)
    sub = nav.cov[:, cols[:, None], cols[None, :]]
    cov_mid = 0.5 * (sub[1:] + sub[:-1])
    cov_e = np.einsum("nij,njk,nlk->nil", g, cov_mid, g, optimize=True)

    lat, lon, h = ecef_to_geodetic(raw["pos_e"], ell)
    rot_en = enu_to_ecef_matrix(lat, lon)
    d_enu = np.einsum("nji,nj->ni", rot_en, d_e)
    cov_enu = np.einsum("nji,njk,nkl->nil", rot_en, cov_e, rot_en)
    gamma = normal_gravity_enu(lat, lon, h, ell)
    gmag = np.linalg.norm(gamma, axis=1)
    dg, xi, eta = disturbance_to_components(d_enu, gamma)
    vals = np.column_stack([dg, xi, eta])
    to_arcsec = MGAL / gmag / ARCSEC
    slow_sigma = np.column_stack([np.sqrt(cov_enu[:, 2, 2]) / MGAL,
                                  np.sqrt(cov_enu[:, 1, 1]) / MGAL * to_arcsec,
                                  np.sqrt(cov_enu[:, 0, 0]) / MGAL * to_arcsec])

    t_key = np.asarray(prep.t_key, float)
    dt_int = np.diff(t_key)
    # smoothed velocity variances at the keyframes in (dg, xi, eta) order: up, north, east
    lat_k, lon_k, h_k = ecef_to_geodetic(nav.pos_e, ell)
    rot_k = enu_to_ecef_matrix(lat_k, lon_k)
    vsl = slice(VEL, VEL + 3)
    cov_v = np.einsum("nji,njk,nkl->nil", rot_k, nav.cov[:, vsl, vsl], rot_k)
    var_v = np.ascontiguousarray(np.diagonal(cov_v, axis1=1, axis2=2)[:, ::-1])
    g_k = np.linalg.norm(normal_gravity_enu(lat_k, lon_k, h_k, ell), axis=1)
    to_as_k = MGAL / g_k / ARCSEC
    vel_scale = np.column_stack([np.full(t_key.size, 1.0 / MGAL ** 2),
                                 (to_as_k / MGAL) ** 2, (to_as_k / MGAL) ** 2])
    key_line = np.asarray(prep.key_line).astype(str)
    kinds = dict(zip(prep.lines.line_id.astype(str), prep.lines.kind.astype(str), strict=False))
    s_key = _distance(nav.pos_e, ell)
    s_mid = 0.5 * (s_key[1:] + s_key[:-1])
    out = np.full((t_key.size, 3), np.nan)
    out_sig = np.full((t_key.size, 3), np.nan)
    # runs of consecutive keyframes on one line
    change = np.flatnonzero(key_line[1:] != key_line[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [t_key.size]])
    for a, b in zip(starts, ends, strict=True):
        line = key_line[a]
        if not line or (cfg.lines == "survey" and kinds.get(line) not in _SURVEY_KINDS):
            continue
        if b - a < 2:
            continue
        ints = np.arange(a, b - 1)  # intervals with both ends on the line
        lp, _ = gaussian_lowpass(s_mid[ints], vals[ints], s_key[a:b], sigma=sigma_s,
                                   truncate=cfg.truncate)
        # fast part: the smoothed velocity errors at the keyframes through the low-pass of
        # their differences (the window's ends weigh most)
        ok = np.all(np.isfinite(vals[ints]), axis=1)
        fast_var = _velocity_term_kernel(s_mid[ints], dt_int[ints], ok, s_key[a:b],
                                         float(sigma_s), float(cfg.truncate),
                                         np.ascontiguousarray(var_v[a:b]))
        slow = np.column_stack([np.interp(t_key[a:b], raw["t"][ints], slow_sigma[ints, c])
                                for c in range(3)])
        out[a:b] = lp
        out_sig[a:b] = np.sqrt(slow ** 2 + fast_var * vel_scale[a:b])
        out_sig[a:b][~np.isfinite(lp)] = np.nan
    frame = pd.DataFrame({"t": t_key, "line_id": key_line, "dg": out[:, 0], "xi": out[:, 1],
                          "eta": out[:, 2], "dg_sigma": out_sig[:, 0],
                          "xi_sigma": out_sig[:, 1], "eta_sigma": out_sig[:, 2]},
                         columns=list(ALONG_TRACK_COLUMNS))
    frame.attrs["filter_sigma_m"] = sigma_s
    frame.attrs["navigation_seconds"] = dict(nav.seconds)
    return frame
