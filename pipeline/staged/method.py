"""The staged (conventional) method: EKF + RTS -> along-track gravity -> levelling -> gridding.

``vgrav run --method staged`` processes a survey the way published AUV, ship and airborne
strapdown gravimetry does, one stage after the other:

1. navigation: error-state EKF and RTS smoother (:mod:`vgrav.pipeline.preprocess.ekf`);
2. along-track gravity per line, low-passed, no crossover coupling
   (:mod:`vgrav.pipeline.staged.along_track`);
3. crossover levelling of the lines: least-squares offset (and drift) per line per component,
   as GMT ``x2sys_solve`` (:func:`vgrav.pipeline.crossovers.levelling.level_lines`);
4. gridding of the levelled values with verde (block means, then a damped biharmonic spline,
   Sandwell 1987) onto the joint method's product grid, at the reference depth.

:func:`run_staged` returns a :class:`~vgrav.pipeline.solution.Solution`, so ``vgrav run``
writes the same products. See docs/staged.md for the equations, settings and what is simplified.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, product_crs
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned
from vgrav.factors.earth.water import water_layer_gradient
from vgrav.factors.grid import MapGrid
from vgrav.pipeline.preprocess.ekf.config import STATE_SLICES, NavigationSolution
from vgrav.pipeline.preprocess.ekf.run import run_ekf
from vgrav.pipeline.preprocess.prepared import rejection_summary
from vgrav.pipeline.solution import MapProduct, Solution, SolveFailed
from vgrav.pipeline.staged import kernel_warmup
from vgrav.pipeline.staged.along_track import along_track_gravity

if TYPE_CHECKING:
    from vgrav.pipeline.config import RunConfig

__all__ = ["LEVELLING_MODES", "level_along_track", "product_grid", "run_staged"]

log = logging.getLogger(__name__)

#: Levelling modes: GMT x2sys_solve's c (offset), t (offset + drift in time), d (offset + drift
#: in distance), or none.
LEVELLING_MODES = ("c", "t", "d", "none")
_COMPONENTS = ("dg", "xi", "eta")


def product_grid(prep, survey, config: RunConfig) -> MapGrid:
    """The product grid, built as the joint method builds it (from the dead-reckoned track)."""
    ell = prep.ellipsoid
    lat_k, lon_k, _ = ecef_to_geodetic(prep.trajectory.pos_e, ell)
    tack = _survey_mask(prep)
    lat_c, lon_c = float(np.mean(lat_k[tack])), float(np.mean(lon_k[tack]))
    crs = product_crs(survey.config.products.crs, lon_c, lat_c)
    x, y = MapGrid(crs, 0.0, 0.0, 1.0, 2, 2).to_xy(lon_k, lat_k)
    return MapGrid.covering(crs, x[tack], y[tack], spacing=survey.config.products.grid_spacing,
                            margin=config.map.margin)


def _survey_mask(prep) -> np.ndarray:
    kinds = dict(zip(prep.lines.line_id.astype(str), prep.lines.kind.astype(str), strict=False))
    mask = np.isin(np.array([kinds.get(lid, "") for lid in np.asarray(prep.key_line, str)]),
                   ("tack", "tie"))
    return mask if mask.any() else np.ones(len(prep.key_line), bool)


def level_along_track(table: pd.DataFrame, x: np.ndarray, y: np.ndarray, lat: np.ndarray,
                      lon: np.ndarray, *, mode: str = "t", datum: str = "mean",
                      min_angle: float = 10.0, min_dt: float = 60.0):
    """Crossover levelling of along-track values, line by line (GMT x2sys_solve style).

    Parameters
    ----------
    table : DataFrame
        ``t, line_id, dg, xi, eta`` (rows with NaN dg do not take part).
    x, y, lat, lon : ndarray
        Position of every row (grid CRS m, degrees).
    mode, datum
        :func:`vgrav.pipeline.crossovers.levelling.level_lines` options (``mode="none"``: no
        levelling).
    min_angle, min_dt
        :func:`vgrav.pipeline.crossovers.crossings.find_crossings` options.

    Returns
    -------
    levelled : DataFrame
        ``table`` with dg, xi, eta corrected.
    crossovers : DataFrame
        Crossover errors, stages ``raw`` and ``levelled``.
    results : dict
        LevellingResult per component.
    """
    from vgrav.pipeline.crossovers.coe import crossover_errors
    from vgrav.pipeline.crossovers.crossings import along_track_distance, find_crossings
    from vgrav.pipeline.crossovers.levelling import apply_levelling, level_lines

    if mode not in LEVELLING_MODES:
        raise ValueError(f"levelling mode must be one of {LEVELLING_MODES}, got {mode!r}")
    use = np.isfinite(table["dg"].to_numpy(float))
    sel = table.loc[use]
    cross = find_crossings(sel["t"], x[use], y[use], sel["line_id"], lat=lat[use], lon=lon[use],
                           min_angle=min_angle, min_dt=min_dt)
    raw = crossover_errors(cross, {"raw": table})
    out = table.copy()
    results = {}
    if mode == "none" or len(raw) == 0:
        return out, raw, results
    g = table.groupby("line_id")["t"]
    refs = {str(k): float(v) for k, v in ((g.min() + g.max()) / 2).items()}
    if mode == "d":
        codes, _ = pd.factorize(table["line_id"].astype(str))
        order = np.lexsort((table["t"].to_numpy(float), codes))
        dist = along_track_distance(x, y, codes, order)
        coord = dist
        refs = None
    else:
        coord = table["t"].to_numpy(float)
    for comp in _COMPONENTS:
        if not np.isfinite(raw[f"coe_{comp}"]).any():
            continue
        res = level_lines(raw, component=comp, mode=mode, datum=datum, line_refs=refs)
        results[comp] = res
        corr = res.correction(table["line_id"], coord)
        out[comp] = table[comp].to_numpy(float) - corr
    levelled = apply_levelling(raw, results) if results else raw.iloc[:0]
    return out, pd.concat([raw, levelled], ignore_index=True), results


def _grid_component(x, y, values, weights, grid: MapGrid, *, block: float, damping: float,
                    cv_splits: int = 5):
    """Block means then a damped biharmonic spline (verde), predicted at the grid nodes.

    Returns the node values, the block coordinates and the rms of the spline's block
    cross-validation residuals (folds of grid-spacing blocks; NaN with too few blocks): the
    gridder's own interpolation error away from the data.
    """
    import verde as vd

    reducer = vd.BlockMean(spacing=block, uncertainty=True)
    coords, data, w = reducer.filter((x, y), values, weights=weights)
    spline = vd.Spline(damping=damping or None)
    spline.fit(coords, data, weights=w)
    xn, yn = grid.node_xy()
    cv = np.nan
    if cv_splits >= 2 and data.size >= 4 * cv_splits:
        folds = vd.BlockKFold(spacing=grid.spacing, n_splits=cv_splits, shuffle=True,
                              random_state=0, balance=False)
        resid = []
        xy = np.column_stack(coords)
        try:
            splits = list(folds.split(xy))
        except ValueError:  # fewer spacing blocks than folds: no cross-validation
            splits = []
        for train, test in splits:
            if train.size < 3 or test.size == 0:
                continue
            fold = vd.Spline(damping=damping or None)
            fold.fit((coords[0][train], coords[1][train]), data[train], weights=w[train])
            resid.append(fold.predict((coords[0][test], coords[1][test])) - data[test])
        if resid:
            r = np.concatenate(resid)
            cv = float(np.sqrt(np.mean(r ** 2)))
    return spline.predict((xn, yn)), coords, cv


def run_staged(prep, survey, config: RunConfig, *, progress=None) -> Solution:
    """The staged method, from the preprocessed survey to the product tables.

    Parameters
    ----------
    prep : Prepared
    survey : Survey
    config : RunConfig
        Uses ``config.staged`` and ``config.map`` (grid margin, depth tolerance).
    progress : callable, optional
        Unused (the stages report through logging); accepted for ``vgrav run``'s interface.

    Returns
    -------
    Solution
        Same fields as the joint method's; ``solver`` describes the stages.
    """
    from scipy.spatial import cKDTree

    from vgrav.pipeline.preprocess.sea_surface import sea_surface_function

    cfg = config.staged
    stage = {}
    ell = prep.ellipsoid
    sc = survey.config
    t0 = time.perf_counter()
    # a first run (empty numba cache): the kernel warm-up compiles the filter's kernel, this
    # process the kernels it has not reached, and the filter then loads them from the cache
    kernel_warmup.before_first_use("staged", compile_here=True)
    nav = run_ekf(prep, survey, cfg.ekf)
    stage["ekf"] = time.perf_counter() - t0
    if not (np.all(np.isfinite(nav.pos_e)) and np.all(np.isfinite(nav.cov[:, 0, 0]))):
        raise SolveFailed("the Kalman filter diverged (non-finite states)")
    t1 = time.perf_counter()
    along = along_track_gravity(prep, survey, cfg.along_track, navigation=nav)
    stage["along_track"] = time.perf_counter() - t1

    # --- positions on the product grid --------------------------------------------------------
    t2 = time.perf_counter()
    grid = product_grid(prep, survey, config)
    lat, lon, h = ecef_to_geodetic(nav.pos_e, ell)
    x, y = grid.to_xy(lon, lat)
    depth = sea_surface_function(sc.survey.sea_surface_height)(lat, lon) - h
    levelled, crossovers, lev = level_along_track(
        along, x, y, lat, lon, mode=cfg.levelling_mode, datum=cfg.levelling_datum,
        min_angle=cfg.min_angle, min_dt=cfg.min_dt)
    stage["levelling"] = time.perf_counter() - t2

    # --- gridding at the reference depth -------------------------------------------------------
    t3 = time.perf_counter()
    ref_depth = nav.reference_depth_m
    wg = water_layer_gradient(sc.survey.water_density)
    data = levelled.copy()
    data["dg"] = data["dg"] - wg * (depth - ref_depth) / MGAL
    near = np.abs(depth - ref_depth) <= cfg.depth_tolerance
    use = near & np.all(np.isfinite(data[list(_COMPONENTS)].to_numpy(float)), axis=1)
    if use.sum() < 3:
        raise SolveFailed("fewer than three along-track values near the reference depth: "
                          "nothing to grid")
    block = cfg.block_spacing or 0.25 * grid.spacing
    max_dist = cfg.max_distance or grid.spacing
    shape = (grid.ny, grid.nx)
    bands = {}
    block_xy = None
    internal = {}
    cv = {}
    for comp in _COMPONENTS:
        sig = data[f"{comp}_sigma"].to_numpy(float)[use]
        pred, block_xy, cv[comp] = _grid_component(
            x[use], y[use], data[comp].to_numpy(float)[use], 1.0 / np.maximum(sig, 1e-6) ** 2,
            grid, block=block, damping=cfg.spline_damping, cv_splits=cfg.cv_splits)
        bands[comp] = pred.reshape(shape)
        # levelled crossovers, unless the levelling left no degrees of freedom (then they are
        # zero by construction): the raw ones
        res = lev.get(comp)
        stage_name = "levelled" if res is not None and res.dof > 0 else "raw"
        lv = crossovers[crossovers["stage"] == stage_name]
        coe = lv[f"coe_{comp}"].to_numpy(float) if len(lv) else np.zeros(0)
        coe = coe[np.isfinite(coe)]
        internal[comp] = float(np.sqrt(np.mean(coe ** 2)) / np.sqrt(2.0)) if coe.size else 0.0
    # node sigma: the along-track sigma of the data near the node (inverse-distance mean of the
    # nearest values within max_distance), the levelled crossovers' internal accuracy and the
    # spline's cross-validation rms, in quadrature (see docs/staged.md)
    xn, yn = grid.node_xy()
    tree = cKDTree(np.column_stack([x[use], y[use]]))
    k_near = min(16, int(use.sum()))
    dist, idx = tree.query(np.column_stack([xn, yn]), k=k_near)
    dist = dist.reshape(len(xn), -1)
    idx = idx.reshape(len(xn), -1)
    constrained = (dist[:, 0] <= max_dist).reshape(shape)
    wts = 1.0 / np.maximum(dist, 0.1 * block)
    for comp in _COMPONENTS:
        sig = data[f"{comp}_sigma"].to_numpy(float)[use][idx]
        s_node = np.sum(wts * sig, axis=1) / np.sum(wts, axis=1)
        cv_c = cv[comp] if np.isfinite(cv[comp]) else 0.0
        bands[f"{comp}_sigma"] = np.sqrt(s_node ** 2 + internal[comp] ** 2
                                         + cv_c ** 2).reshape(shape)
    map_product = MapProduct(grid=grid, constrained=constrained, reference_depth_m=ref_depth,
                             **bands)
    stage["gridding"] = time.perf_counter() - t3

    track = _track_table(prep, nav, lat, lon, h, depth, along, levelled)
    sensors = _sensor_table(nav, cfg.sensors_interval)
    residuals, rejected = _residuals(prep, nav)
    solver = {
        "method": "staged", "converged": True,
        "n_keyframes": int(nav.t.size), "n_imu_intervals": len(prep.imu),
        "ekf_seconds": dict(nav.seconds), "filter_sigma_m": along.attrs.get("filter_sigma_m"),
        "n_crossovers": int((crossovers["stage"] == "raw").sum()) if len(crossovers) else 0,
        "levelling": {c: {"mode": r.mode, "n_used": r.n_used, "sigma0": r.sigma0,
                          "dof": r.dof, "rank_deficiency": r.rank_deficiency,
                          "notes": list(r.notes)} for c, r in lev.items()},
        "internal_accuracy": internal,
        "cross_validation_rms": cv,
        "gridding": {"block_spacing_m": block, "spline_damping": cfg.spline_damping,
                     "max_distance_m": max_dist, "n_blocks": len(block_xy[0]),
                     "n_data": int(use.sum())},
        "n_map_nodes": grid.n_nodes, "n_constrained_nodes": int(constrained.sum()),
    }
    return Solution(map_product=map_product, track=track, sensors=sensors,
                    residuals=residuals, solver=solver, rejected=rejected,
                    stage_seconds=stage)


def _track_table(prep, nav: NavigationSolution, lat, lon, h, depth, along, levelled):
    rot_en = enu_to_ecef_matrix(lat, lon)
    vel_enu = np.einsum("nji,nj->ni", rot_en, nav.vel_e)
    rot_nb = np.einsum("nji,njk->nik", rot_e_ned(lat, lon), nav.rot_eb)
    roll, pitch, heading = euler_from_rot_nb(rot_nb)
    sl = STATE_SLICES["position"]
    pos_cov = nav.cov[:, sl, sl]
    pos_cov_enu = np.einsum("nji,njk,nkl->nil", rot_en, pos_cov, rot_en)
    track = pd.DataFrame({
        "t": nav.t, "line_id": np.asarray(prep.key_line, str), "lat": lat, "lon": lon, "h": h,
        "depth": depth, "v_east": vel_enu[:, 0], "v_north": vel_enu[:, 1],
        "v_up": vel_enu[:, 2], "roll": roll, "pitch": pitch, "heading": heading,
        "dg": levelled["dg"].to_numpy(float), "xi": levelled["xi"].to_numpy(float),
        "eta": levelled["eta"].to_numpy(float),
        "sigma_east": np.sqrt(pos_cov_enu[:, 0, 0]), "sigma_north": np.sqrt(pos_cov_enu[:, 1, 1]),
        "sigma_up": np.sqrt(pos_cov_enu[:, 2, 2]),
        "dg_sigma": along["dg_sigma"].to_numpy(float),
        "xi_sigma": along["xi_sigma"].to_numpy(float),
        "eta_sigma": along["eta_sigma"].to_numpy(float)})
    for comp in _COMPONENTS:  # the raw (unlevelled) stage for the report's crossovers
        track[f"{comp}_raw"] = along[comp].to_numpy(float)
        track[f"{comp}_raw_sigma"] = along[f"{comp}_sigma"].to_numpy(float)
    return track


def _sensor_table(nav: NavigationSolution, interval: float) -> pd.DataFrame:
    step = max(1, round(interval / max(float(np.median(np.diff(nav.t))), 1e-9)))
    rows = np.unique(np.r_[np.arange(0, nav.t.size, step), nav.t.size - 1])
    var = np.diagonal(nav.cov[rows], axis1=1, axis2=2)
    sig = np.sqrt(np.clip(var, 0.0, None))
    out = {"t": nav.t[rows]}
    names = (("accel_bias", nav.accel_bias, STATE_SLICES["accel_bias"]),
             ("gyro_bias", nav.gyro_bias, STATE_SLICES["gyro_bias"]))
    for name, est, sl in names:
        for i, ax in enumerate("xyz"):
            out[f"{name}_{ax}"] = est[rows, i]
            out[f"{name}_{ax}_sigma"] = sig[:, sl.start + i]
    out["dvl_scale"] = 1.0 + nav.dvl_scale[rows]
    out["dvl_scale_sigma"] = sig[:, STATE_SLICES["dvl_scale"].start]
    for i, ax in enumerate("xyz"):
        out[f"dvl_misalignment_{ax}"] = nav.dvl_misalignment[rows, i]
        out[f"dvl_misalignment_{ax}_sigma"] = sig[:, STATE_SLICES["dvl_misalignment"].start + i]
    return pd.DataFrame(out)


def _residuals(prep, nav: NavigationSolution):
    rows, rejected = [], {}
    key_line = np.asarray(prep.key_line, str)
    for name, inn in nav.innovations.items():
        if len(inn["t"]) == 0:
            continue
        val = np.asarray(inn["innovation"], float).reshape(len(inn["t"]), -1)
        sig = np.asarray(inn["sigma"], float).reshape(len(inn["t"]), -1)
        norm = np.sqrt(np.sum(val ** 2, axis=1))
        normalized = np.sqrt(np.sum((val / sig) ** 2, axis=1))
        rej = np.asarray(inn["rejected"], bool)
        line = key_line[np.asarray(inn["key"], int)]
        rows.append(pd.DataFrame({"t": inn["t"], "sensor": name, "line_id": line,
                                  "residual": norm, "normalized": normalized,
                                  "rejected": rej.astype(int)}))
        rejected[name] = rejection_summary(prep, name, rej.size, rej, line)
    return (pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()), rejected
