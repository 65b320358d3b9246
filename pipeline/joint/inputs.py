"""The joint method's inputs: the preprocessed survey arranged for the graph.

:func:`graph_inputs` turns a :class:`~vgrav.pipeline.preprocess.prepared.Prepared` survey into
:class:`~vgrav.pipeline.joint.graph.GraphInputs`: the keyframe trajectory and IMU samples, the
bias model from survey.toml, the gravity ties, the DVL's per-ping rotation, the product grid and
the field model's layout (:mod:`vgrav.pipeline.joint.field_setup`).
"""

from __future__ import annotations

import logging

import numpy as np

from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, geodetic_to_ecef
from vgrav.factors.earth.water import water_layer_gradient
from vgrav.factors.imu_factor import ImuNoise
from vgrav.pipeline.config import RunConfig
from vgrav.pipeline.joint.field_setup import field_setup, reference_setup, sea_level_model
from vgrav.pipeline.joint.graph import BiasModel, GraphInputs, TieRows, bias_epochs
from vgrav.pipeline.joint.layout import FieldLayout, SurveyExtent, shared_layout
from vgrav.pipeline.preprocess.prepared import Prepared
from vgrav.pipeline.preprocess.sea_surface import sea_surface

__all__ = ["epoch_mean_rate", "graph_inputs", "survey_extent"]

log = logging.getLogger(__name__)

_DEG_H = np.radians(1.0) / 3600.0  # rad/s per deg/h
_DEG_SQRT_H = np.radians(1.0) / 60.0  # rad/sqrt(s) per deg/sqrt(h)


def _tack_mask(prep: Prepared) -> np.ndarray:
    line_kind = dict(zip(prep.lines.line_id, prep.lines.kind, strict=False))
    kinds = np.array([line_kind.get(lid, "") for lid in prep.key_line])
    tack_mask = np.isin(kinds, ("tack", "tie"))
    if not tack_mask.any():
        tack_mask = np.ones(prep.t_key.size, bool)
        log.warning("no tack or tie lines: the map covers the whole track")
    return tack_mask


def _imu_intervals(prep: Prepared) -> np.ndarray:
    n_key = prep.t_key.size
    valid_by_interval = np.ones(n_key - 1, bool)
    np.logical_and.at(valid_by_interval, prep.sample_interval, prep.imu.valid)
    has_samples = np.bincount(prep.sample_interval, minlength=n_key - 1) > 0
    return np.flatnonzero(valid_by_interval & has_samples)


def survey_extent(prep: Prepared, survey) -> SurveyExtent:
    """What of the survey decides its field layout (:mod:`~vgrav.pipeline.joint.layout`):
    its tack and tie keyframes, their depth and sea surface, its deepest data, its grid
    settings.

    ``reference_depth = "mean"`` is the mean depth of the tack and tie keyframes; h_ref uses
    the mean sea-surface height there (the map surface is one height).
    """
    sc = survey.config
    lat_k, lon_k, h_k = ecef_to_geodetic(prep.trajectory.pos_e, prep.ellipsoid)
    tack_mask = _tack_mask(prep)
    surface = sea_surface(sc.survey.sea_surface_height)
    depth_k = surface.at(lat_k, lon_k, prep.t_key) - h_k  # of the IMU reference point
    imu_int = _imu_intervals(prep)
    used = np.zeros(prep.t_key.size, bool)
    used[imu_int] = used[imu_int + 1] = True
    return SurveyExtent(lon=lon_k[tack_mask], lat=lat_k[tack_mask], depth=depth_k[tack_mask],
                        ssh=(depth_k + h_k)[tack_mask], h_deepest=float(np.min(h_k[used])),
                        reference_depth=sc.survey.reference_depth, crs=sc.products.crs,
                        spacing=float(sc.products.grid_spacing), ellipsoid=prep.ellipsoid.name)


def graph_inputs(prep: Prepared, survey, config: RunConfig, *,
                 layout: FieldLayout | None = None) -> tuple[GraphInputs, dict]:
    """Arrange the preprocessed survey for :func:`~vgrav.pipeline.joint.graph.build_graph`.

    ``layout``: the field's grid, frame, reference surface and source layers (a campaign's,
    shared by its surveys); by default the survey's own (:func:`survey_extent`).
    """
    ell = prep.ellipsoid
    sc = survey.config
    traj = prep.trajectory
    t_key = prep.t_key
    n_key = t_key.size
    lat_k, lon_k, _ = ecef_to_geodetic(traj.pos_e, ell)
    tack_mask = _tack_mask(prep)
    surface = sea_surface(sc.survey.sea_surface_height)
    ssh_at = surface.static
    if layout is None:
        layout = shared_layout([survey_extent(prep, survey)], config.field,
                               margin=config.map.margin, ellipsoid=ell)
    elif layout.ellipsoid != ell.name:
        raise ValueError(f"the survey's ellipsoid is {ell.name}, the layout's "
                         f"{layout.ellipsoid}")
    grid = layout.grid
    ref_depth, h_ref = layout.reference_depth, layout.h_ref
    lon_c, lat_c = layout.origin_lonlat
    x_k, y_k = grid.to_xy(lon_k, lat_k)
    log.info("map grid: %d x %d nodes at %.0f m in %s; reference depth %.1f m",
             grid.nx, grid.ny, grid.spacing, grid.crs.name, ref_depth)

    imu = prep.imu
    imu_int = _imu_intervals(prep)
    keep = imu.valid
    g_cfg = config.graph
    gyro_sigma = _triad_sigmas(g_cfg.gyro_scale_sigma, g_cfg.gyro_misalignment_sigma)
    accel_sigma = _triad_sigmas(sc.imu.accel_scale_sigma or 0.0, g_cfg.accel_misalignment_sigma)
    turn_angle = None
    if gyro_sigma is not None or accel_sigma is not None:
        # the angle turned in each keyframe interval: the norm of its summed angle increments
        turned = np.zeros((t_key.size - 1, 3))
        np.add.at(turned, prep.sample_interval[keep], imu.dtheta_b[keep])
        turn_angle = np.linalg.norm(turned, axis=1)
    bias_index, t_bias = bias_epochs(t_key, g_cfg.bias_epoch, turn_angle=turn_angle,
                                     max_turn=np.deg2rad(g_cfg.epoch_turn))
    if turn_angle is not None:
        log.info("bias epochs: %d, each at most %.0f s and %.3g deg of turn (%.0f deg turned "
                 "in all)", t_bias.size, g_cfg.bias_epoch, g_cfg.epoch_turn,
                 np.rad2deg(turn_angle.sum()))
    epoch = bias_index[prep.sample_interval[keep]]
    force = epoch_mean_rate(imu.dvel_b[keep], imu.dt[keep], epoch, t_bias.size)
    rate = epoch_mean_rate(imu.dtheta_b[keep], imu.dt[keep], epoch, t_bias.size)

    imu_cfg = sc.imu
    # drift: the survey's declared 1-sigma rate, else the configuration's
    accel_drift = (imu_cfg.accel_bias_drift * MGAL if imu_cfg.accel_bias_drift is not None
                   else config.map.accel_drift_sigma)
    gyro_drift = (imu_cfg.gyro_bias_drift if imu_cfg.gyro_bias_drift is not None
                  else config.map.gyro_drift_sigma)
    bias = BiasModel(
        sigma_initial=np.r_[np.full(3, imu_cfg.accel_bias_sigma * MGAL),
                            np.full(3, imu_cfg.gyro_bias_sigma * _DEG_H)],
        sigma_gm=np.r_[np.full(3, imu_cfg.accel_bias_instability * MGAL),
                       np.full(3, imu_cfg.gyro_bias_instability * _DEG_H)],
        tau=np.r_[np.full(3, imu_cfg.accel_bias_time), np.full(3, imu_cfg.gyro_bias_time)],
        sigma_drift=np.r_[np.full(3, accel_drift / 3600.0),
                          np.full(3, gyro_drift * _DEG_H / 3600.0)],
        # per sqrt(h) -> per sqrt(s)
        random_walk=np.r_[np.full(3, imu_cfg.accel_bias_random_walk * MGAL / 60.0),
                          np.full(3, imu_cfg.gyro_bias_random_walk * _DEG_H / 60.0)])
    noise = ImuNoise(gyro_arw=imu_cfg.gyro_arw * _DEG_SQRT_H, accel_vrw=imu_cfg.accel_vrw * MGAL)

    ties = []
    for tie in sc.gravity_ties:
        ints = np.flatnonzero((t_key[:-1] >= tie.t_start) & (t_key[1:] <= tie.t_end))
        keys = np.flatnonzero((t_key >= tie.t_start) & (t_key <= tie.t_end))
        if keys.size == 0:
            continue
        pos = geodetic_to_ecef(np.array([tie.lat]), np.array([tie.lon]), np.array([tie.h]),
                               ell)[0]
        defl = None
        if tie.deflection_sigma is not None:
            defl = (tie.xi * ARCSEC, tie.eta * ARCSEC, tie.deflection_sigma * ARCSEC)
        ties.append(TieRows(intervals=ints, keyframes=keys, gravity=tie.gravity * MGAL,
                            sigma=tie.sigma * MGAL, pos_e=pos, deflection=defl))

    dvl = prep.dvl
    if dvl.key_index.size:
        # body rotation from the keyframe to the ping time (dead-reckoned attitude)
        from scipy.spatial.transform import Rotation, Slerp

        rot_at = Slerp(t_key, Rotation.from_matrix(traj.rot_eb))(dvl.t).as_matrix()
        dvl.data["rot_delta"] = np.einsum("nji,njk->nik", traj.rot_eb[dvl.key_index], rot_at)
        # kinematic acceleration (dead reckoning) moves the keyframe velocity to the ping time:
        # in a turn, 0.06 m/s^2 over half a keyframe interval is ten times the DVL noise
        accel_key = np.gradient(traj.vel_e, t_key, axis=0)
        dvl.data["accel_e"] = accel_key[dvl.key_index]
    used = np.zeros(n_key, bool)
    used[imu_int] = used[imu_int + 1] = True
    sea = sea_level_model(float(t_key[0]), float(t_key[-1]),
                          series=surface.is_series,
                          sigma=config.graph.sea_level_sigma,
                          series_sigma=config.graph.sea_level_series_sigma,
                          period=config.graph.sea_level_period,
                          quality=config.graph.sea_level_quality,
                          step=config.graph.sea_level_step)
    mid = 0.5 * (traj.pos_e[:-1] + traj.pos_e[1:])
    lat_m, lon_m, _ = ecef_to_geodetic(mid, ell)
    fs = field_setup(config.field, ellipsoid=ell, t_key=t_key, pos_e=traj.pos_e, used_key=used,
                     line_mask=tack_mask, grid=grid, origin_lonlat=(lon_c, lat_c), h_ref=h_ref,
                     reference_depth=ref_depth, ssh_interval=ssh_at(lat_m, lon_m),
                     water=-water_layer_gradient(sc.survey.water_density), sea_level=sea,
                     tide_interval=surface.tide(0.5 * (t_key[:-1] + t_key[1:])),
                     layer=layout.layer)
    ref_table = sc.survey.reference_field
    if ref_table is not None:
        fs.reference = reference_setup(ref_table, fs, grid, ell,
                                       max_points=config.field.reference_max_points)
    inputs = GraphInputs(
        ellipsoid=ell, t_key=t_key, rot_eb=traj.rot_eb, pos_e=traj.pos_e, vel_e=traj.vel_e,
        sample_dt=np.where(keep, imu.dt, 1.0)[keep], dtheta_b=imu.dtheta_b[keep],
        dvel_b=imu.dvel_b[keep], dpos_b=imu.dpos_b[keep],
        sample_interval=prep.sample_interval[keep], imu_intervals=imu_int, imu_noise=noise,
        bias_model=bias, grid=grid, field_setup=fs, tide_up=prep.tide_up_interval,
        accel_error_sigma=accel_sigma, force_epoch_b=force if accel_sigma is not None else None,
        gyro_error_sigma=gyro_sigma, rate_epoch_b=rate if gyro_sigma is not None else None,
        bias_epochs=(bias_index, t_bias),
        depth=prep.depth, dvl=dvl, gnss=prep.gnss, ties=ties)
    info = {"reference_depth_m": ref_depth, "h_ref": h_ref, "lat_k": lat_k, "lon_k": lon_k,
            "x_k": x_k, "y_k": y_k, "n_imu_intervals": int(imu_int.size)}
    return inputs, info


def epoch_mean_rate(increment_b: np.ndarray, dt: np.ndarray, epoch: np.ndarray,
                    n_epoch: int) -> np.ndarray:
    """Mean measured rate of each bias epoch (body frame), (n_epoch, 3): the specific force
    (m/s^2) from velocity increments, the angular rate (rad/s) from angle increments.

    The scale-error and misalignment rows of the bias model need them
    (:mod:`vgrav.factors.bias_model`); an epoch without samples gets its neighbours' value.
    """
    sums = np.zeros((n_epoch, 3))
    np.add.at(sums, epoch, increment_b)
    time_sum = np.bincount(epoch, weights=dt, minlength=n_epoch)
    ok = time_sum > 0
    force = np.zeros((n_epoch, 3))
    force[ok] = sums[ok] / time_sum[ok, None]
    if (~ok).any() and ok.any():
        idx = np.arange(n_epoch)
        for c in range(3):
            force[~ok, c] = np.interp(idx[~ok], idx[ok], force[ok, c])
    return force


def _triad_sigmas(scale_ppm: float, misalignment_arcsec: float) -> np.ndarray | None:
    """The 9 prior sigmas of a triad's error variable (``factors.bias_model``: 3 scale errors,
    then 6 axis misalignments; dimensionless and rad), None when both are zero: no states.

    A zero sigma fixes its part (1e-12: rounding, not information).
    """
    if scale_ppm <= 0 and misalignment_arcsec <= 0:
        return None
    return np.maximum(np.r_[np.full(3, scale_ppm * 1e-6), np.full(6, misalignment_arcsec * ARCSEC)],
                      1e-12)
