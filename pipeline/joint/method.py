"""The joint method: one factor graph over every tack, from preprocessed data to products.

Stages: graph inputs from the preprocessed survey -> graph -> Gauss-Newton -> covariance ->
product tables. :func:`run_joint` returns the :class:`~vgrav.pipeline.solution.Solution` that
:mod:`vgrav.pipeline.products.writer` writes.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import gtsam
import numpy as np
import pandas as pd

from vgrav.factors.earth.disturbance import disturbance_to_components
from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.geodesy import (
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    product_crs,
)
from vgrav.factors.earth.normal_gravity import normal_gravity_enu
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned
from vgrav.factors.earth.water import water_layer_gradient
from vgrav.factors.grid import MapGrid
from vgrav.factors.imu_factor import ImuNoise
from vgrav.factors.state import A, B, M, S, X
from vgrav.pipeline.config import RunConfig
from vgrav.pipeline.joint.covariance import IndeterminateSystem, selected_covariance
from vgrav.pipeline.joint.graph import BiasModel, GraphInputs, TieRows, build_graph
from vgrav.pipeline.joint.solver import SolveResult, solve
from vgrav.pipeline.preprocess.prepared import Prepared, rejection_summary
from vgrav.pipeline.preprocess.sea_surface import sea_surface_function
from vgrav.pipeline.solution import MapProduct, Solution, SolveFailed
from vgrav.pipeline.staged.line_values import line_values

__all__ = ["graph_inputs", "run_joint"]

log = logging.getLogger(__name__)

_DEG_H = np.radians(1.0) / 3600.0  # rad/s per deg/h
_DEG_SQRT_H = np.radians(1.0) / 60.0  # rad/sqrt(s) per deg/sqrt(h)


#: residuals.csv rows per factor family: the components' names (sensor column ``family_axis``)
_RESIDUAL_AXES = {"depth": ("",), "dvl": ("x", "y", "z"), "gnss": ("east", "north", "up")}


def _reference(survey, depth_k: np.ndarray, ssh_k: np.ndarray, tack_mask: np.ndarray):
    """Reference depth of the map (m, positive down) and its ellipsoidal height h_ref (m).

    ``reference_depth = "mean"`` is the mean depth of the tack and tie keyframes; h_ref uses the
    mean sea-surface height there (the map surface is one height: a sea surface that varies by
    decimetres over the area moves it by less than the depth tolerance).
    """
    ref = survey.config.survey.reference_depth
    ref_depth = float(np.mean(depth_k[tack_mask])) if ref == "mean" else float(ref)
    return ref_depth, float(np.mean(ssh_k[tack_mask])) - ref_depth


def graph_inputs(prep: Prepared, survey, config: RunConfig) -> tuple[GraphInputs, dict]:
    """Arrange the preprocessed survey for :func:`~vgrav.pipeline.joint.graph.build_graph`."""
    ell = prep.ellipsoid
    sc = survey.config
    traj = prep.trajectory
    t_key = prep.t_key
    n_key = t_key.size
    lat_k, lon_k, h_k = ecef_to_geodetic(traj.pos_e, ell)
    line_kind = dict(zip(prep.lines.line_id, prep.lines.kind, strict=False))
    kinds = np.array([line_kind.get(lid, "") for lid in prep.key_line])
    tack_mask = np.isin(kinds, ("tack", "tie"))
    if not tack_mask.any():
        tack_mask = np.ones(n_key, bool)
        log.warning("no tack or tie lines: the map covers the whole track")
    ssh_at = sea_surface_function(sc.survey.sea_surface_height)
    depth_k = ssh_at(lat_k, lon_k) - h_k  # of the IMU reference point
    ref_depth, h_ref = _reference(survey, depth_k, depth_k + h_k, tack_mask)
    lat_c, lon_c = float(np.mean(lat_k[tack_mask])), float(np.mean(lon_k[tack_mask]))
    crs = product_crs(sc.products.crs, lon_c, lat_c)
    grid0 = MapGrid(crs, 0.0, 0.0, 1.0, 2, 2)
    x_k, y_k = grid0.to_xy(lon_k, lat_k)
    grid = MapGrid.covering(crs, x_k[tack_mask], y_k[tack_mask],
                            spacing=sc.products.grid_spacing, margin=config.map.margin)
    log.info("map grid: %d x %d nodes at %.0f m in %s; reference depth %.1f m",
             grid.nx, grid.ny, grid.spacing, crs.name, ref_depth)

    imu = prep.imu
    valid_by_interval = np.ones(n_key - 1, bool)
    np.logical_and.at(valid_by_interval, prep.sample_interval, imu.valid)
    has_samples = np.bincount(prep.sample_interval, minlength=n_key - 1) > 0
    imu_int = np.flatnonzero(valid_by_interval & has_samples)
    keep = imu.valid
    # Intervals inside the grid observe the map: near the reference depth with all three
    # components; away from it (surfacings, gravity ties, dives) only horizontally, since the
    # map has no model of the vertical continuation of the anomaly (the deflections change
    # little over tens of metres of height, the vertical component does).
    mid_h = 0.5 * (h_k[:-1] + h_k[1:])
    mid_x, mid_y = 0.5 * (x_k[:-1] + x_k[1:]), 0.5 * (y_k[:-1] + y_k[1:])
    inside = grid.bilinear(mid_x, mid_y).inside
    near_ref = np.abs(mid_h - h_ref) <= config.map.depth_tolerance
    map_int = np.flatnonzero(inside & near_ref)
    horizontal_int = np.flatnonzero(inside & ~near_ref)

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
    inputs = GraphInputs(
        ellipsoid=ell, t_key=t_key, rot_eb=traj.rot_eb, pos_e=traj.pos_e, vel_e=traj.vel_e,
        sample_dt=np.where(keep, imu.dt, 1.0)[keep], dtheta_b=imu.dtheta_b[keep],
        dvel_b=imu.dvel_b[keep], dpos_b=imu.dpos_b[keep],
        sample_interval=prep.sample_interval[keep], imu_intervals=imu_int, imu_noise=noise,
        bias_model=bias, grid=grid, h_ref=h_ref,
        water_gradient=water_layer_gradient(sc.survey.water_density), map_intervals=map_int,
        horizontal_intervals=horizontal_int,
        tide_up=prep.tide_up_interval, depth=prep.depth, dvl=dvl, gnss=prep.gnss, ties=ties)
    info = {"reference_depth_m": ref_depth, "h_ref": h_ref, "lat_k": lat_k, "lon_k": lon_k,
            "x_k": x_k, "y_k": y_k, "n_map_intervals": int(map_int.size),
            "n_imu_intervals": int(imu_int.size),
            "n_horizontal_intervals": int(horizontal_int.size)}
    return inputs, info


def _covariances(graph, result: SolveResult, grid: MapGrid):
    """Map joint covariance and per-keyframe position / per-epoch bias marginals.

    One factorisation of the information matrix at the solution and batched solves
    (:mod:`vgrav.pipeline.joint.covariance`).
    """
    gfg = result.linearize(graph.builtin)
    map_keys = [int(M(j)) for j in range(grid.n_nodes)]
    pose_keys = [int(X(k)) for k in range(graph.n_key)]
    bias_keys = [int(B(j)) for j in range(graph.t_bias.size)]
    sel = selected_covariance(gfg, result.values, map_keys,
                              [*((k, slice(3, 6)) for k in pose_keys), *bias_keys, int(S(0)),
                               int(A(0))])
    cov_map = sel.joint
    # Pose3 tangent: [rotation (body), translation (body)]; the position covariance in ECEF is
    # R C_t R^T with R the body-to-ECEF rotation of the solution
    est = graph.to_estimate(result.values)
    pos_cov = np.array([est.rot_eb[k] @ sel.blocks[key] @ est.rot_eb[k].T
                        for k, key in enumerate(pose_keys)])
    bias_cov = np.array([sel.blocks[key] for key in bias_keys])
    scale_sigma = float(np.sqrt(sel.blocks[int(S(0))][0, 0]))
    mis_sigma = np.sqrt(np.diag(sel.blocks[int(A(0))]))
    return cov_map, pos_cov, bias_cov, (scale_sigma, mis_sigma)


_POSE_COMPONENTS = ("rotation x", "rotation y", "rotation z", "translation x",
                    "translation y", "translation z")


def _describe(exc: IndeterminateSystem, t_key: np.ndarray) -> str:
    """The variable an :class:`IndeterminateSystem` names, in the survey's words."""
    if exc.key is None:
        return "a variable"
    sym = gtsam.Symbol(exc.key)
    name, index = chr(sym.chr()), int(sym.index())
    if name in ("x", "v") and index < t_key.size:
        what = "pose" if name == "x" else "velocity"
        comp = (_POSE_COMPONENTS[exc.component] + " (body axes)" if name == "x"
                else "ECEF " + "xyz"[exc.component])
        return f"the {what} at t = {t_key[index]:.1f} s, {comp},"
    return f"variable {name}{index} (component {exc.component})"


def run_joint(prep: Prepared, survey, config: RunConfig, *, progress=None,
              on_stage=None) -> Solution:
    """Solve the survey jointly and assemble the product tables.

    ``progress(iteration, cost)`` is called after every solver iteration, ``on_stage(name)``
    when a stage (``build_graph``, ``solve``, ``covariance``, ``line_values``) begins.
    """
    stage = {}
    notify = on_stage or (lambda name: None)
    notify("build_graph")
    t0 = time.perf_counter()
    inputs, info = graph_inputs(prep, survey, config)
    # the DVL scale prior is the survey's own figure
    graph_cfg = dataclasses.replace(config.graph,
                                    dvl_scale_sigma=survey.config.dvl.scale_sigma)
    graph = build_graph(inputs, graph_cfg)
    stage["build_graph"] = time.perf_counter() - t0
    notify("solve")
    t1 = time.perf_counter()
    result = solve(graph.builtin, graph.families, graph.values, graph.to_estimate,
                   config=config.solver, progress=progress)
    stage["solve"] = time.perf_counter() - t1
    if not result.converged:
        raise SolveFailed(f"the solve did not converge: {result.message}")
    notify("covariance")
    t2 = time.perf_counter()
    try:
        cov_map, pos_cov, bias_cov, scale_sigma = _covariances(graph, result, inputs.grid)
    except IndeterminateSystem as exc:
        raise SolveFailed(f"the solution is indeterminate: {_describe(exc, inputs.t_key)} has "
                          "no information in some direction, so no honest sigmas exist "
                          "(a stretch without any absolute position or attitude: no GNSS "
                          "fix, tie or link to the rest of the survey?)") from exc
    stage["covariance"] = time.perf_counter() - t2
    est = graph.to_estimate(result.values)
    sol = _tables(prep, survey, inputs, info, graph, est, cov_map, pos_cov, bias_cov,
                  scale_sigma, config)
    if config.map.line_values:
        notify("line_values")
        t3 = time.perf_counter()
        lines = line_values(prep, survey, config.staged, bias_e=est.bias,
                            bias_index=graph.bias_index, rot_eb=est.rot_eb)
        sol.track = pd.concat([sol.track, lines], axis=1)
        stage["line_values"] = time.perf_counter() - t3
    sol.solver = {"converged": result.converged, "iterations": result.iterations,
                  "initial_cost": result.initial_cost, "final_cost": result.final_cost,
                  "history": result.history, "message": result.message,
                  "n_keyframes": graph.n_key, "n_bias_epochs": int(graph.t_bias.size),
                  "n_map_nodes": inputs.grid.n_nodes,
                  "n_map_intervals": info["n_map_intervals"],
                  "n_imu_intervals": info["n_imu_intervals"],
                  "n_builtin_factors": int(graph.builtin.size()),
                  "families": {f.name: f.size for f in graph.families}}
    sol.stage_seconds = stage
    return sol


def _components(dist_enu_mgal, lat, lon, h, ell):
    gamma = normal_gravity_enu(lat, lon, h, ell)
    return disturbance_to_components(dist_enu_mgal * MGAL, gamma), np.linalg.norm(gamma, axis=-1)


def _tables(prep, survey, inputs: GraphInputs, info, graph, est, cov_map, pos_cov, bias_cov,
            scale_sigma, config: RunConfig) -> Solution:
    ell = inputs.ellipsoid
    grid = inputs.grid
    n_nodes = grid.n_nodes
    # --- map -----------------------------------------------------------------------------
    xn, yn = grid.node_xy()
    lon_n, lat_n = grid.to_lonlat(xn, yn)
    (dg, xi, eta), gmag = _components(est.map_enu, lat_n, lon_n, np.full(n_nodes, inputs.h_ref),
                                      ell)
    var = np.diagonal(cov_map).reshape(n_nodes, 3)
    sig_e, sig_n, sig_u = np.sqrt(var).T
    to_arcsec = MGAL / gmag / ARCSEC
    dg_sigma, xi_sigma, eta_sigma = sig_u, sig_n * to_arcsec, sig_e * to_arcsec
    prior_up = config.graph.map_sigma_abs[2]
    constrained = dg_sigma < config.map.constrained_fraction * prior_up
    shape = (grid.ny, grid.nx)
    map_product = MapProduct(
        grid=grid, dg=dg.reshape(shape), xi=xi.reshape(shape), eta=eta.reshape(shape),
        dg_sigma=dg_sigma.reshape(shape), xi_sigma=xi_sigma.reshape(shape),
        eta_sigma=eta_sigma.reshape(shape), constrained=constrained.reshape(shape),
        reference_depth_m=info["reference_depth_m"])

    # --- track -----------------------------------------------------------------------------
    lat, lon, h = ecef_to_geodetic(est.pos_e, ell)
    rot_en = enu_to_ecef_matrix(lat, lon)
    vel_enu = np.einsum("nji,nj->ni", rot_en, est.vel_e)
    rot_nb = np.einsum("nji,njk->nik", rot_e_ned(lat, lon), est.rot_eb)
    roll, pitch, heading = euler_from_rot_nb(rot_nb)
    pos_cov_enu = np.einsum("nji,njk,nkl->nil", rot_en, pos_cov, rot_en)
    depth = sea_surface_function(survey.config.survey.sea_surface_height)(lat, lon) - h
    x, y = grid.to_xy(lon, lat)
    w = grid.bilinear(x, y)
    dist = w.interpolate(est.map_enu)
    dist[:, 2] += inputs.water_gradient * (h - inputs.h_ref) / MGAL
    (dg_t, xi_t, eta_t), gmag_t = _components(dist, lat, lon, h, ell)
    # sigma of the interpolated field: w^T C w per component from the nodes' joint covariance
    idx = (w.nodes[:, :, None] * 3 + np.arange(3)[None, None, :])  # (n, 4, 3)
    field_sig = np.zeros((lat.size, 3))
    for c in range(3):
        ii = idx[:, :, c]
        sub = cov_map[ii[:, :, None], ii[:, None, :]]  # (n, 4, 4)
        field_sig[:, c] = np.sqrt(np.einsum("ni,nij,nj->n", w.weights, sub, w.weights))
    to_arcsec_t = MGAL / gmag_t / ARCSEC
    outside = ~w.inside
    for arr in (dg_t, xi_t, eta_t):
        arr[outside] = np.nan
    field_sig[outside] = np.nan
    track = pd.DataFrame({
        "t": prep.t_key, "line_id": prep.key_line, "lat": lat, "lon": lon, "h": h,
        "depth": depth, "v_east": vel_enu[:, 0], "v_north": vel_enu[:, 1],
        "v_up": vel_enu[:, 2], "roll": roll, "pitch": pitch, "heading": heading,
        "dg": dg_t, "xi": xi_t, "eta": eta_t,
        "sigma_east": np.sqrt(pos_cov_enu[:, 0, 0]), "sigma_north": np.sqrt(pos_cov_enu[:, 1, 1]),
        "sigma_up": np.sqrt(pos_cov_enu[:, 2, 2]), "dg_sigma": field_sig[:, 2],
        "xi_sigma": field_sig[:, 1] * to_arcsec_t, "eta_sigma": field_sig[:, 0] * to_arcsec_t})

    # --- sensors ---------------------------------------------------------------------------
    bsig = np.sqrt(np.diagonal(bias_cov, axis1=1, axis2=2))
    sensors = {"t": graph.t_bias}
    # SI units, as truth/sensors.csv: m/s^2, rad/s; the DVL scale as a factor (1 + error)
    for i, ax in enumerate("xyz"):
        sensors[f"accel_bias_{ax}"] = est.bias[:, i]
        sensors[f"accel_bias_{ax}_sigma"] = bsig[:, i]
    for i, ax in enumerate("xyz"):
        sensors[f"gyro_bias_{ax}"] = est.bias[:, 3 + i]
        sensors[f"gyro_bias_{ax}_sigma"] = bsig[:, 3 + i]
    sensors["dvl_scale"] = np.full(graph.t_bias.size, 1.0 + est.dvl_scale)
    sensors["dvl_scale_sigma"] = np.full(graph.t_bias.size, scale_sigma[0])
    for i, ax in enumerate("xyz"):  # small rotation of the DVL frame, rad
        sensors[f"dvl_misalignment_{ax}"] = np.full(graph.t_bias.size, est.dvl_misalignment[i])
        sensors[f"dvl_misalignment_{ax}_sigma"] = np.full(graph.t_bias.size, scale_sigma[1][i])

    # --- residuals and rejections --------------------------------------------------------------
    rows, rejected = [], {}
    for fam in graph.families:
        if fam.name not in _RESIDUAL_AXES:
            continue
        rej = fam.rejected()
        keys = fam.keys[:, 0]
        k_idx = np.array([gtsam.Symbol(int(k)).index() for k in keys])
        line = prep.key_line[k_idx]
        times = fam.times if fam.times is not None else prep.t_key[k_idx]
        # one row per component, signed: the factors whiten prediction minus measurement, the
        # product is measurement minus prediction in the sensor's unit
        white = -fam.residuals()
        sigma = fam.sigma if fam.sigma is not None else np.ones_like(white)
        for c, axis in enumerate(_RESIDUAL_AXES[fam.name]):
            name = fam.name if axis == "" else f"{fam.name}_{axis}"
            rows.append(pd.DataFrame({"t": times, "sensor": name, "line_id": line,
                                      "residual": white[:, c] * sigma[:, c],
                                      "normalized": white[:, c], "rejected": rej.astype(int)}))
        rejected[fam.name] = rejection_summary(prep, fam.name, fam.size, rej, line)
    residuals = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()
    return Solution(map_product=map_product, track=track, sensors=pd.DataFrame(sensors),
                    residuals=residuals, solver={}, rejected=rejected)
