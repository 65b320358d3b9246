"""The preprocessing stage of ``vgrav run``: from a loaded survey to arrays on keyframes.

:func:`prepare` wires the small modules of this stage together:

1. IMU to body-frame increments (``kind`` increments, rates or redundant), the calibration of
   calibration.toml applied (scale, bias, non-linearity, axes; a redundant block combined by
   least squares with fault detection, :mod:`vgrav.pipeline.preprocess.redundant`), then resampled
   to about ``resample_rate`` Hz (:mod:`~vgrav.pipeline.preprocess.imu_resample`), gaps kept apart;
2. keyframes every ``keyframe_interval`` s on the resampled interval boundaries;
3. stationary periods (``[[gravity_tie]]`` periods and the IMU's own quiet periods with the DVL
   at rest) and the static alignment on the first one (:mod:`~vgrav.pipeline.preprocess.alignment`);
4. depth (pressure converted with TEOS-10 at the survey latitude) and DVL binned onto the
   keyframes with spike rejection, DVL dropouts found (:mod:`~vgrav.pipeline.preprocess.aiding`);
5. dead reckoning (:mod:`~vgrav.pipeline.preprocess.dead_reckoning`), once without GNSS to screen
   the fixes for gross outliers, and again pulled to the accepted fixes;
6. lines from lines.csv or detected (:mod:`~vgrav.pipeline.preprocess.segmentation`);
7. the Longman tide at every keyframe and interval (:mod:`vgrav.factors.earth.tides`).

Every decision is logged (logger ``vgrav.pipeline.preprocess.prepare``) and kept in
``Prepared.log``. All times stay on the survey scale (s since ``[survey].time_origin``); aiding
samples outside the IMU span are dropped (and counted).
"""

from __future__ import annotations

import datetime as _dt
import logging

import numpy as np
import pandas as pd

from vgrav.factors.earth.ellipsoids import MGAL, get_ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, geodetic_to_ecef
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler
from vgrav.pipeline.preprocess.aiding import (
    bin_measurements,
    dropout_intervals,
    screen_gnss,
)
from vgrav.pipeline.preprocess.alignment import (
    align_increments,
    detect_stationary,
)
from vgrav.pipeline.preprocess.dead_reckoning import (
    DepthInput,
    DvlInput,
    FixInput,
    dead_reckon,
    rotation_rates,
)
from vgrav.pipeline.preprocess.imu_resample import (
    nominal_interval,
    rates_to_increments,
    resample_increments,
)
from vgrav.pipeline.preprocess.prepared import AidingRows, Prepared, PreprocessConfig
from vgrav.pipeline.preprocess.sea_surface import sea_surface
from vgrav.pipeline.preprocess.segmentation import detect_lines
from vgrav.surveys import columns as C
from vgrav.surveys.errors import InputError

__all__ = ["choose_keyframes", "imu_body_increments", "prepare", "prepare_for_solve"]

log = logging.getLogger(__name__)

_DEG_PER_H = np.pi / 180.0 / 3600.0  # deg/h -> rad/s
_DEG_PER_SQRT_H = np.pi / 180.0 / 60.0  # deg/sqrt(h) -> rad/sqrt(s)


class _Log(list):
    def __call__(self, message: str, *args, level: int = logging.INFO) -> None:
        text = message % args if args else message
        self.append(text)
        log.log(level, "%s", text)


# ------------------------------------------------------------------------------------------
# IMU


def _apply_triad_calibration(t, dx, block, dt):
    """Invert the triad's sensor model: body-frame increments from raw sensor increments."""
    from vgrav.pipeline.preprocess.redundant import correct_sensors

    y = correct_sensors(dx, dt, block.scale, block.bias, block.nonlinearity)
    return y @ np.linalg.inv(np.asarray(block.axes)).T


def _note_redundant(note, block: str, m: int, res, fdi) -> None:
    """One log line per block: the combination, the noise check, the events."""
    from vgrav.pipeline.preprocess.fdi_products import describe_event

    scale = res.noise_scale[0] if res.noise_scale is not None and res.noise_scale.size else None
    noise = ""
    if scale is not None and res.noise_declared:
        noise = f"; parity noise {scale:.3g} x the declared {'ARW' if block == 'gyro' else 'VRW'}"
        if abs(scale - 1.0) > fdi.noise_mismatch:
            note("IMU: %s block: the parity noise is %.3g times what survey.toml [imu] declares "
                 "(%s): the declared figure is off, or the sensors are noisier; the fault "
                 "test uses the measured noise", block, scale,
                 "gyro_arw" if block == "gyro" else "accel_vrw", level=logging.WARNING)
    note("IMU: %d %s sensors combined by least squares%s; %d fault event(s)%s", m, block, noise,
         len(res.events), "".join(f"; {describe_event(block, e)}" for e in res.events))


def imu_body_increments(survey, config: PreprocessConfig, note) -> tuple:
    """Body-frame (t, dtheta_b, dvel_b) from any IMU kind, calibration applied.

    Row 0 only marks the start time (:func:`resample_increments` ignores it). Increments
    without a calibration are the survey's own (read-only) arrays, not copies: on an 8 h,
    200 Hz survey a copy is 0.28 GB, at the peak of the preprocessing.
    """
    imu = survey.imu
    sc = survey.config
    cal = survey.calibration
    t = np.asarray(imu.t, dtype=float)
    dt = np.concatenate([[0.0], np.diff(t)])
    redundant = None
    if imu.kind == "increments" and cal is None:
        return t, np.asarray(imu.dtheta_b, dtype=float), np.asarray(imu.dvel_b, dtype=float), None
    if imu.kind == "increments":
        dth = np.array(imu.dtheta_b, dtype=float)
        dv = np.array(imu.dvel_b, dtype=float)
    elif imu.kind == "rates":
        dth, dv = rates_to_increments(t, imu.gyro_b, imu.accel_b)
    else:
        from vgrav.pipeline.preprocess.redundant import combine_redundant, declared_noise

        redundant = {}
        out = {}
        for block, data in (("gyro", imu.gyro), ("accel", imu.accel)):
            b = getattr(cal, block)
            if len(b) < 4:
                raise InputError(f"calibration.toml: [{block}] has {len(b)} sensors: a redundant "
                                 "IMU needs at least 4 per block (a triad is [imu].kind "
                                 '"increments" or "rates")')
            density, walk, drift, instability = declared_noise(sc.imu, block, config.fdi)
            res = combine_redundant(t, np.asarray(data, dtype=float), np.asarray(b.axes),
                                    scale=b.scale, bias=b.bias, nonlinearity=b.nonlinearity,
                                    noise_density=density, bias_walk=walk, bias_drift=drift,
                                    bias_instability=instability,
                                    detect=config.redundant_detect, config=config.fdi,
                                    gap_factor=config.gap_factor)
            redundant[block] = res
            out[block] = np.array(res.combined, dtype=float)
            _note_redundant(note, block, data.shape[1], res, config.fdi)
        dth, dv = out["gyro"], out["accel"]
        return t, dth, dv, redundant
    if cal is not None:
        dth[1:] = _apply_triad_calibration(t, dth, cal.gyro, dt)[1:]
        dv[1:] = _apply_triad_calibration(t, dv, cal.accel, dt)[1:]
        note("IMU: calibration.toml applied to the %s triad (scale, bias, non-linearity, axes)",
             imu.kind)
    dth[0] = 0.0
    dv[0] = 0.0
    return t, dth, dv, redundant


def choose_keyframes(t_b: np.ndarray, interval: float) -> np.ndarray:
    """Keyframe times: the boundaries nearest to t_b[0] + j * interval (unique, both ends)."""
    targets = np.arange(t_b[0], t_b[-1] + 0.5 * interval, interval)
    j = np.clip(np.searchsorted(t_b, targets), 1, len(t_b) - 1)
    pick = np.where(np.abs(t_b[j - 1] - targets) <= np.abs(t_b[j] - targets), j - 1, j)
    idx = np.unique(np.concatenate([[0], pick, [len(t_b) - 1]]))
    return t_b[idx]


# ------------------------------------------------------------------------------------------
# helpers


def _utc(time_origin: _dt.datetime) -> np.datetime64:
    if time_origin.tzinfo is not None:
        time_origin = time_origin.astimezone(_dt.UTC).replace(tzinfo=None)
    return np.datetime64(time_origin, "ns")


def _clusters(t, gap):
    return np.concatenate([[0], np.cumsum(np.diff(t) > gap)]) if len(t) else np.zeros(0, int)


def _sigma_column(table_sigma, default, n):
    if table_sigma is None:
        return np.full(n, float(default))
    s = np.asarray(table_sigma, dtype=float)
    return np.where(np.isfinite(s), s, float(default))


# ------------------------------------------------------------------------------------------
# the stage


def prepare(survey, config: PreprocessConfig | None = None) -> Prepared:
    """Preprocess a loaded survey (:func:`vgrav.surveys.reader.load_survey`) for the graph.

    Raises
    ------
    InputError
        When the survey lacks what the stage needs: an absolute position (a gravity tie or a
        GNSS fix) or a period quiet enough for the initial alignment.
    """
    cfg = config or PreprocessConfig()
    note = _Log()
    sc = survey.config
    ell = get_ellipsoid(sc.survey.ellipsoid)
    toml = "survey.toml"

    # --- IMU -------------------------------------------------------------------------------------
    t_imu, dth, dv, redundant = imu_body_increments(survey, cfg, note)
    dt_nom = nominal_interval(t_imu)
    factor = max(1, round(1.0 / (dt_nom * cfg.resample_rate)))
    imu = resample_increments(t_imu, dth, dv, factor=factor, nominal_dt=dt_nom,
                              gap_factor=cfg.gap_factor)
    gaps = imu.gaps
    note("IMU: %d samples at %.6g Hz combined %d to 1 into %d intervals of %.4g s; %d gap(s)%s",
         len(t_imu), 1.0 / dt_nom, factor, len(imu), factor * dt_nom, len(gaps),
         "".join(f"; {a:.3f}..{b:.3f} s" for a, b in gaps[:10]) + (" ..." if len(gaps) > 10
                                                                    else ""))
    t_b = np.concatenate([imu.t_start[:1], imu.t_end])
    t0, t1 = float(t_b[0]), float(t_b[-1])
    t_key = choose_keyframes(t_b, cfg.keyframe_interval)
    sample_interval = np.clip(np.searchsorted(t_key, imu.t_start, side="right") - 1, 0,
                              len(t_key) - 2)
    note("keyframes: %d every %.3g s from %.3f to %.3f s", len(t_key), cfg.keyframe_interval,
         t0, t1)

    # --- absolute position anchor and site latitude ----------------------------------------------
    gnss = survey.gnss
    ties = [tie for tie in sc.gravity_ties if tie.t_end > t0 and tie.t_start < t1]
    g_t = np.asarray(gnss.t, dtype=float)
    in_span = (g_t >= t0) & (g_t <= t1)
    if len(g_t) - in_span.sum():
        note("GNSS: %d fix(es) outside the IMU span dropped", len(g_t) - int(in_span.sum()))
    g_idx = np.flatnonzero(in_span)
    g_cluster = _clusters(g_t[g_idx], cfg.gnss_cluster_gap)
    if ties:
        tie0 = min(ties, key=lambda x: x.t_start)
        anchor_llh = (tie0.lat, tie0.lon, tie0.h)
        t_anchor = float(np.clip(tie0.t_start, t0, t1))
        anchor_is_antenna = False
        note("position anchor: gravity tie at %.6f, %.6f, %.2f m (t = %.1f s)", *anchor_llh,
             t_anchor)
    elif len(g_idx):
        first = g_idx[g_cluster == 0]
        anchor_llh = (float(np.median(gnss.lat[first])), float(np.median(gnss.lon[first])),
                      float(np.median(gnss.h[first])))
        t_anchor = float(np.median(g_t[first]))
        anchor_is_antenna = True
        note("position anchor: median of the first surfacing's %d GNSS fixes (t = %.1f s)",
             len(first), t_anchor)
    else:
        raise InputError(f"{gnss.file}: no GNSS fix within the IMU span and {toml} has no "
                         "[[gravity_tie]]: the survey has no absolute position")
    lat0, lon0 = anchor_llh[0], anchor_llh[1]

    # --- depth -----------------------------------------------------------------------------------
    dep = survey.depth
    d_t = np.asarray(dep.t, dtype=float)
    if dep.quantity == "pressure":
        from vgrav.factors.earth.water import pressure_to_depth

        depth_m = pressure_to_depth(dep.pressure, lat0)
        note("depth: sea pressure converted with TEOS-10 (gsw) at latitude %.4f", lat0)
        # dbar -> m: the local slope of the conversion (about 0.99 m/dbar).
        ratio = np.gradient(pressure_to_depth(np.array([100.0, 101.0]), lat0))[0]
        d_sigma = _sigma_column(dep.sigma, sc.depth.sigma / ratio, len(d_t)) * ratio
    else:
        depth_m = np.asarray(dep.depth, dtype=float)
        d_sigma = _sigma_column(dep.sigma, sc.depth.sigma, len(d_t))
    half = 0.5 * cfg.keyframe_interval
    d_bin = bin_measurements(d_t, depth_m, t_key, half_window=half,
                             threshold=cfg.spike_threshold, scale_floor=sc.depth.sigma,
                             sigma=d_sigma)
    note("depth: %d samples into %d keyframe bins; %d spike(s) rejected; %d outside the "
         "keyframe windows", int(d_bin.assigned.sum()), len(d_bin), d_bin.total_rejected,
         int((~d_bin.assigned).sum()))
    depth_ok = np.where(d_bin.rejected_mask, np.nan, depth_m)

    # --- DVL -------------------------------------------------------------------------------------
    dvl = survey.dvl
    v_t = np.asarray(dvl.t, dtype=float)
    usable = np.asarray(dvl.valid, bool) & np.all(np.isfinite(dvl.vel_d), axis=1)
    # a ping beyond the first or last keyframe has no attitude to rotate it with (it would be
    # interpolated outside the trajectory): not used, as the check's coverage warning says
    usable &= (v_t >= t_key[0]) & (v_t <= t_key[-1])
    note("DVL: %d of %d pings with bottom lock", int(usable.sum()), len(v_t))
    v_sigma = _sigma_column(dvl.sigma, sc.dvl.sigma, len(v_t))
    vel = np.where(usable[:, None], np.asarray(dvl.vel_d, dtype=float), np.nan)
    v_bin = bin_measurements(v_t, vel, t_key, half_window=half, threshold=cfg.spike_threshold,
                             scale_floor=sc.dvl.sigma, sigma=v_sigma)
    usable_ok = usable & ~v_bin.rejected_mask
    dropouts = dropout_intervals(v_t, usable_ok, max_gap=cfg.dvl_max_gap, t_range=(t0, t1))
    note("DVL: %d spike(s) rejected; %d dropout(s) longer than %.3g s (%.0f s in total)",
         v_bin.total_rejected, len(dropouts), cfg.dvl_max_gap,
         float(np.sum(dropouts[:, 1] - dropouts[:, 0])) if len(dropouts) else 0.0)
    rot_bd = rot_nb_from_euler(*sc.dvl.rotation)

    # --- stationary periods and alignment --------------------------------------------------------
    speed = np.linalg.norm(vel, axis=1)
    rows = [(float(tie.t_start), float(tie.t_end), "gravity_tie") for tie in ties]
    for a, b in detect_stationary(imu.t_start, imu.t_end, imu.dtheta_b, imu.dvel_b,
                                  valid=imu.valid, t_speed=v_t, speed=speed,
                                  t_depth=d_t, depth=depth_m, options=cfg.stationary):
        # The detection resolves a window: a gentle start or stop can hide in the window at
        # each end, so one window is given up on both sides (except at the data's ends).
        w = cfg.stationary.window
        a2 = a if a <= t0 else a + w
        b2 = b if b >= t1 else b - w
        if b2 - a2 <= 0:
            continue
        rows.append((float(a2), float(b2), "imu"))
        note("stationary: %.1f..%.1f s from the IMU (std |f| <= %.3g m/s^2, |w| <= %.3g rad/s "
             "in %.3g s windows, DVL speed and depth rate <= %.3g m/s; %.1f..%.1f s detected, "
             "one window given up at each inner end)", a2, b2, cfg.stationary.accel_std_max,
             cfg.stationary.gyro_mean_max, w, cfg.stationary.speed_max, a, b)
    for tie in ties:
        note("stationary: %.1f..%.1f s declared by a [[gravity_tie]]", tie.t_start, tie.t_end)
    stationary = pd.DataFrame(rows, columns=["t_start", "t_end", "source"]).sort_values(
        ["t_start", "source"], ignore_index=True)
    sig = {"accel_bias_sigma": sc.imu.accel_bias_sigma * MGAL,
           "gyro_bias_sigma": sc.imu.gyro_bias_sigma * _DEG_PER_H,
           "accel_vrw": sc.imu.accel_vrw * MGAL,
           "gyro_arw": sc.imu.gyro_arw * _DEG_PER_SQRT_H, "omega": ell.omega}
    if len(stationary):
        first = stationary.iloc[0]
        period = (max(float(first.t_start), t0), min(float(first.t_end), t1))
        why = f"the first stationary period ({first.source})"
    else:
        quiet = detect_stationary(imu.t_start, imu.t_end, imu.dtheta_b, imu.dvel_b,
                                  valid=imu.valid, options=cfg.stationary)
        if not len(quiet):
            raise InputError(f"{survey.imu.file}: no stationary or quiet period for the initial "
                             f"alignment (add a [[gravity_tie]] period to {toml}, or relax the "
                             "stationary thresholds)")
        period = (float(quiet[0, 0]), float(quiet[0, 1]))
        why = "a quiet period of steady motion"
        note("alignment: no period at rest found; aligning on the quiet period %.1f..%.1f s "
             "of steady motion (the transport rate and any acceleration are ignored)",
             *period, level=logging.WARNING)
    try:
        align = align_increments(imu.t_start, imu.t_end, imu.dtheta_b, imu.dvel_b, lat0,
                                 period=period, valid=imu.valid, start_referred=True,
                                 **sig)
    except ValueError as exc:
        raise InputError(f"{survey.imu.file}: static alignment on {period[0]:.1f}..{period[1]:.1f}"
                         f" s failed: {exc}") from None
    res = align.earth_rate_residual(lat0, omega=ell.omega)
    note("alignment on %.1f..%.1f s, %s: roll %.4f, pitch %.4f, heading %.4f deg (1 sigma "
         "%.2g, %.2g, %.2g deg); |f| = %.6f m/s^2; Earth-rate residual north %.2e, down %.2e "
         "rad/s", period[0], period[1], why, align.roll, align.pitch, align.heading,
         align.sigma_roll, align.sigma_pitch, align.sigma_heading, align.gravity, res[0], res[1])
    rot_eb_ref = align.rot_eb(lat0, lon0)
    t_ref = period[1]
    static_periods = stationary[["t_start", "t_end"]].to_numpy(dtype=float)

    # --- dead reckoning: unaided pass, GNSS screening, aided pass --------------------------------
    lever_gnss = np.asarray(sc.gnss.lever_arm, dtype=float)
    r_anchor = geodetic_to_ecef(*anchor_llh, ell)
    if anchor_is_antenna:
        r_anchor = r_anchor - rot_eb_ref @ lever_gnss
    surface = sea_surface(sc.survey.sea_surface_height)
    ssh_f = surface.static
    dvl_in = DvlInput(v_t, np.nan_to_num(vel), usable_ok, rot_bd,
                      np.asarray(sc.dvl.lever_arm, dtype=float))
    depth_in = DepthInput(d_t, depth_ok, np.asarray(sc.depth.lever_arm, dtype=float),
                          ssh=ssh_f)
    common = {"rot_eb_ref": rot_eb_ref, "t_ref": t_ref, "r_anchor_e": r_anchor,
              "t_anchor": t_anchor, "ellipsoid": ell, "dvl": dvl_in, "depth": depth_in,
              "static_periods": static_periods, "options": cfg.dead_reckoning}
    args = (t_key, imu.t_start, imu.t_end, imu.dtheta_b, imu.dvel_b, imu.valid)
    free = dead_reckon(*args, **common)

    g_sig = np.asarray(gnss.sigma_enu, dtype=float)[g_idx]
    ant_e = geodetic_to_ecef(gnss.lat[g_idx], gnss.lon[g_idx], gnss.h[g_idx], ell)
    track_ant = free.pos_e + np.einsum("nij,j->ni", free.rot_eb, lever_gnss)
    anchor_times = np.array([t_anchor] + [tie.t_start for tie in ties])
    since = np.min(np.abs(g_t[g_idx][:, None] - anchor_times[None, :]), axis=1)
    screen = screen_gnss(g_t[g_idx], ant_e, g_sig, gnss.lat[g_idx], gnss.lon[g_idx], t_key,
                         track_ant, track_sigma=cfg.gnss_track_sigma
                         + cfg.gnss_track_drift * since, cluster_gap=cfg.gnss_cluster_gap,
                         threshold=cfg.gnss_threshold)
    acc = screen.accepted
    note("GNSS: %d fix(es) in %d surfacing(s); %d gross outlier(s) rejected (%d against their "
         "surfacing, %d against the dead-reckoned track)", len(g_idx),
         int(g_cluster[-1]) + 1 if len(g_cluster) else 0, screen.n_rejected,
         int((screen.reason == "cluster").sum()), int((screen.reason == "track").sum()))
    fixes = None
    if acc.any():
        ia = g_idx[acc]
        fixes = FixInput(g_t[ia], gnss.lat[ia], gnss.lon[ia], gnss.h[ia], lever_gnss,
                         weight=1.0 / np.maximum(g_sig[acc, 0] ** 2 + g_sig[acc, 1] ** 2,
                                                 1e-6))
    traj = dead_reckon(*args, fixes=fixes, **common)
    for t_c, de, dn, du in traj.fix_offsets:
        note("dead reckoning: surfacing at %.1f s: fixes minus unaided track east %.2f, north "
             "%.2f, up %.2f m (horizontal part applied)", t_c, de, dn, du)
    note("dead reckoning: %d DVL dropout(s) bridged by the IMU", len(traj.dropouts))

    # --- rows for the graph ----------------------------------------------------------------------
    lat_k, lon_k, _h_k = ecef_to_geodetic(traj.pos_e, ell)
    kd = d_bin.index_key
    ssh_rows = ssh_f(np.interp(d_bin.t_mean, t_key, lat_k), np.interp(d_bin.t_mean, t_key,
                                                                        lon_k))
    ssh_rows = ssh_rows + surface.tide(d_bin.t_mean)  # the known tide: h = ssh(t) - depth
    # the wave motion is correlated over a bin (7 s waves, 1 s bins): added after the mean
    wave = cfg.depth_wave_sigma * np.exp(-cfg.depth_wave_decay
                                         * np.clip(d_bin.mean[:, 0], 0.0, None))
    depth_rows = AidingRows(
        key_index=kd, dt=d_bin.t_mean - t_key[kd], t=d_bin.t_mean,
        data={"depth": d_bin.mean[:, 0], "h_measured": ssh_rows - d_bin.mean[:, 0],
              "sigma": np.hypot(d_bin.sigma_of_mean[:, 0], wave), "n_used": d_bin.n_used,
              "lever_arm_b": np.asarray(sc.depth.lever_arm, dtype=float)},
        n_rejected=d_bin.total_rejected, rejected_t=d_t[d_bin.rejected_mask])
    kv = v_bin.index_key
    from scipy.spatial.transform import Rotation, Slerp

    rot_at = Slerp(t_key, Rotation.from_matrix(traj.rot_eb))(v_bin.t_mean).as_matrix() if len(
        kv) else np.zeros((0, 3, 3))
    rate = rotation_rates(imu.t_start, imu.t_end, imu.dtheta_b, imu.valid, v_bin.t_mean, rot_at,
                          omega=ell.omega) if len(kv) else np.zeros((0, 3))
    depth_v = (ssh_f(np.interp(v_bin.t_mean, t_key, lat_k), np.interp(v_bin.t_mean, t_key, lon_k))
               + surface.tide(v_bin.t_mean) - np.interp(v_bin.t_mean, t_key, _h_k))
    deep = depth_v >= cfg.dvl_min_depth
    if not deep.all():
        note("DVL: %d of %d rows near the surface (depth < %.1f m) not used by the processing",
             int((~deep).sum()), deep.size, cfg.dvl_min_depth)
    # a ping inside an IMU gap has no body rate for its lever-arm term (NaN): not used
    in_gap = deep & ~np.isfinite(rate).all(axis=1)
    if in_gap.any():
        note("DVL: %d row(s) inside IMU gaps not used (no body rate for the lever arm), "
             "first at t = %.3f s", int(in_gap.sum()), float(v_bin.t_mean[in_gap][0]))
        deep = deep & ~in_gap
    dvl_rows = AidingRows(
        key_index=kv[deep], dt=(v_bin.t_mean - t_key[kv])[deep], t=v_bin.t_mean[deep],
        data={"vel_d": v_bin.mean[deep], "sigma": v_bin.sigma_of_mean[deep],
              "rate_eb_b": rate[deep], "n_used": v_bin.n_used[deep], "rot_bd": rot_bd,
              "lever_arm_b": np.asarray(sc.dvl.lever_arm, dtype=float)},
        n_rejected=v_bin.total_rejected, rejected_t=v_t[v_bin.rejected_mask])
    ia = g_idx[acc]
    tg = g_t[ia]
    kg = np.clip(np.searchsorted(t_key, tg), 1, len(t_key) - 1)
    kg = np.where(np.abs(t_key[kg - 1] - tg) <= np.abs(t_key[kg] - tg), kg - 1, kg)
    gnss_rows = AidingRows(
        key_index=kg, dt=tg - t_key[kg], t=tg,
        data={"pos_e": ant_e[acc], "lat": np.asarray(gnss.lat)[ia],
              "lon": np.asarray(gnss.lon)[ia], "h": np.asarray(gnss.h)[ia],
              "sigma_enu": g_sig[acc], "lever_arm_b": lever_gnss},
        n_rejected=screen.n_rejected, rejected_t=g_t[g_idx][~acc])

    # --- lines -----------------------------------------------------------------------------------
    if survey.lines is not None and len(survey.lines):
        lt = survey.lines
        lines = pd.DataFrame({"line_id": np.asarray(lt.line_id, dtype=str),
                              "t_start": np.asarray(lt.t_start, float),
                              "t_end": np.asarray(lt.t_end, float),
                              "kind": np.asarray(lt.kind, dtype=str)}, columns=list(C.LINES))
        source = "lines.csv"
        note("lines: %d from lines.csv", len(lines))
    else:
        heading = euler_from_rot_nb(np.einsum("nji,njk->nik", rot_e_ned(lat_k, lon_k),
                                              traj.rot_eb))[2]
        depth_k = np.interp(t_key, d_bin.t_mean, d_bin.mean[:, 0]) if len(d_bin) else np.full(
            len(t_key), np.nan)
        lines = detect_lines(t_key, heading, depth_k, options=cfg.segmentation)
        source = "detected"
        counts = lines.kind.value_counts()
        note("lines: lines.csv absent; detected %s (straight runs >= %.0f s within %.0f deg and "
             "%.1f m)", ", ".join(f"{counts.get(k, 0)} {k}" for k in C.LINE_KINDS),
             cfg.segmentation.min_duration, cfg.segmentation.heading_tol,
             cfg.segmentation.depth_tol)
    key_line = np.full(len(t_key), "", dtype=object)
    for row in lines.itertuples():
        key_line[(t_key >= row.t_start) & (t_key <= row.t_end)] = row.line_id

    # --- tide ------------------------------------------------------------------------------------
    tide_key = np.zeros(len(t_key))
    tide_int = np.zeros(len(t_key) - 1)
    if cfg.tide:
        from vgrav.factors.earth.tides import longman_tide

        origin = _utc(sc.survey.time_origin)
        t_mid = 0.5 * (t_key[1:] + t_key[:-1])
        tt = np.concatenate([t_key, t_mid])
        lat_all = np.interp(tt, t_key, lat_k)
        lon_all = np.interp(tt, t_key, np.unwrap(lon_k, period=360.0))
        h_all = np.interp(tt, t_key, _h_k)
        utc = origin + np.round(tt * 1e9).astype("timedelta64[ns]")
        tide = longman_tide(utc, lat_all, lon_all, h_all)
        tide_key, tide_int = tide[:len(t_key)], tide[len(t_key):]
        note("tide: Longman vertical tide %.4f..%.4f mGal along the track", tide.min() / MGAL,
             tide.max() / MGAL)

    return Prepared(ellipsoid=ell, time_origin=sc.survey.time_origin, imu=imu,
                    imu_factor=factor, imu_gaps=gaps, t_key=t_key,
                    sample_interval=sample_interval, trajectory=traj, alignment=align,
                    alignment_period=period, stationary=stationary, depth=depth_rows,
                    dvl=dvl_rows, dvl_dropouts=dropouts, gnss=gnss_rows, gnss_screen=screen,
                    lines=lines, lines_source=source, key_line=key_line.astype(str),
                    tide_up_key=tide_key, tide_up_interval=tide_int, redundant=redundant,
                    log=list(note))


def prepare_for_solve(survey, config: PreprocessConfig | None = None):
    """:func:`prepare`, and the survey without its raw IMU samples
    (:meth:`~vgrav.surveys.reader.Survey.without_imu_samples`): the solve and the products use
    the preprocessed increments, and the raw samples would stay in memory through the solve's
    peak (0.33 GB of tsl-reference's 2 GB). For every solve: ``vgrav run`` and a campaign's
    per-survey task.

    Returns
    -------
    survey : Survey
    prep : Prepared
    """
    prep = prepare(survey, config)
    return survey.without_imu_samples(), prep
