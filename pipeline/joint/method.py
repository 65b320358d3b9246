"""The joint method: one factor graph over every tack, from preprocessed data to products.

Stages: graph inputs (:mod:`~vgrav.pipeline.joint.inputs`) -> graph -> Gauss-Newton -> the
field's statistics from the survey (:mod:`~vgrav.pipeline.joint.field_prior`) and a second
solve from the first -> covariance -> product tables. :func:`run_joint` returns the
:class:`~vgrav.pipeline.solution.Solution` that :mod:`vgrav.pipeline.products.writer` writes.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import gtsam
import numpy as np
import pandas as pd

from vgrav.factors.bias_model import error_rows
from vgrav.factors.state import A, B, F, K, L, M, Q, S, X
from vgrav.pipeline.config import RunConfig
from vgrav.pipeline.joint.covariance import IndeterminateSystem, selected_covariance
from vgrav.pipeline.joint.field_block import data_information
from vgrav.pipeline.joint.field_prior import fit_field_statistics
from vgrav.pipeline.joint.field_products import (
    covered_nodes,
    line_keyframes_xy,
    map_product,
    reference_departure,
    track_field,
)
from vgrav.pipeline.joint.graph import build_graph, with_field
from vgrav.pipeline.joint.inputs import graph_inputs
from vgrav.pipeline.joint.marginal_likelihood import with_evidence
from vgrav.pipeline.joint.qr_factor import gaussian_graph, qr_factor
from vgrav.pipeline.joint.solver import SolveResult, solve
from vgrav.pipeline.joint.statistics_uncertainty import with_statistics_uncertainty
from vgrav.pipeline.joint.tables import residual_table, sensor_table, track_table
from vgrav.pipeline.preprocess.prepared import Prepared
from vgrav.pipeline.preprocess.sea_surface import sea_surface
from vgrav.pipeline.solution import Solution, SolveFailed
from vgrav.pipeline.staged.line_values import RawStage, line_values

__all__ = ["JointHooks", "JointSolve", "run_joint", "solve_joint"]

log = logging.getLogger(__name__)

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


def _solve(graph, values, config: RunConfig, progress, *, max_iterations: int | None = None,
           order=None) -> SolveResult:
    """Solve; with ``max_iterations`` (a first solve) running out of iterations is fine."""
    solver_cfg = config.solver
    if max_iterations is not None:
        # a first solve runs its iterations to move the track for the field statistics: each
        # of them factorises (no step with a reused factor)
        solver_cfg = dataclasses.replace(
            solver_cfg, max_iterations=min(max_iterations, solver_cfg.max_iterations),
            reuse_factor_fraction=0.0)
    # the field block last: the first solve's last factor then holds the data's information
    # on it for the field statistics (field_block.data_information)
    result = solve(graph.builtin, graph.families, values, graph.to_estimate,
                   config=solver_cfg, progress=progress, order=order,
                   last_keys=(int(Q(0)), int(L(0))))
    if not result.converged and (max_iterations is None or result.failed):
        raise SolveFailed(f"the solve did not converge: {result.message}")
    return result


def _refit(inputs, graph, result: SolveResult, config: RunConfig, progress):
    """The field statistics from the first solve (its knots, and by default the data's
    marginal likelihood for the source-layer sigmas), then a solve from it with them.

    The knots also move to the first solve's trajectory (the dead-reckoned one they were
    placed on may be metres off), so their source kernel describes where the data were taken.
    """
    fs = inputs.field_setup
    est = graph.to_estimate(result.values)
    inside = fs.inside
    cfg = fs.config
    stats = fit_field_statistics(
        est.knots[inside, 2], fs.kernel[inside, 2], fs.basis[inside, 2], fs.knots.s[inside],
        fs.residual_length, fs.layer.layer, level_var=float(cfg.level_sigma[2]) ** 2,
        noise_sigma=cfg.knot_noise_sigma,
        initial=(*cfg.source_sigma, cfg.residual_sigma, cfg.gradient_sigma),
        hyper_log_sigma=cfg.hyper_log_sigma, max_knots=cfg.max_fit_knots,
        t=fs.knots.t[inside] - inputs.t_key[0], bias_process=_vertical_bias(inputs))
    if cfg.statistics_from == "evidence":
        # the knots hold the first solve's split of field and bias; the data's marginal
        # likelihood (every other variable eliminated onto the field) does not. It rests on
        # the first solve's last linearisation and factor, which must be near the solution.
        change = _last_cost_change(result)
        if change <= cfg.evidence_max_cost_change:
            block = data_information(graph, result, fs, at_last_factor=True)
            stats = with_evidence(stats, block, fs)
        else:
            log.warning("field statistics: the first solve's last iteration still lowered the "
                        "cost by %.2g of it (above [field].evidence_max_cost_change %.2g), too "
                        "far from the solution for the data's marginal likelihood; the knot "
                        "fit's statistics are used", change, cfg.evidence_max_cost_change)
    # the first solve's linear system and factor are not the final graph's: freed before the
    # second solve builds its own (about 0.5 GB on an 8 h survey)
    result.last_system = result.last_factor = result.last_values = None
    k_idx = np.clip(np.searchsorted(inputs.t_key, fs.knots.t), 0, inputs.t_key.size - 1)
    t_k = inputs.t_key
    k0 = np.clip(k_idx - 1, 0, t_k.size - 1)
    frac = np.where(t_k[k_idx] > t_k[k0], (fs.knots.t - t_k[k0]) / np.maximum(
        t_k[k_idx] - t_k[k0], 1e-12), 0.0)[:, None]
    knot_pos = est.pos_e[k0] + np.clip(frac, 0.0, 1.0) * (est.pos_e[k_idx] - est.pos_e[k0])
    new_fs = fs.with_statistics(stats.source_sigma, stats.residual_sigma,
                                stats.gradient_sigma).moved(knot_pos)
    inputs = dataclasses.replace(inputs, field_setup=new_fs)
    # only the field factors change: the IMU, bias and aiding factors and the elimination
    # order are the first solve's
    graph2 = with_field(graph, inputs)
    result2 = _solve(graph2, result.values, config, progress, order=result.order)
    result2.history = [*result.history, *result2.history]
    result2.initial_cost = result.initial_cost
    result2.iterations += result.iterations
    return inputs, graph2, result2, stats


def _last_cost_change(result: SolveResult) -> float:
    """The cost decrease of a solve's last iteration relative to its cost (0 if converged)."""
    if result.converged:
        return 0.0
    costs = [result.initial_cost, *(h["cost"] for h in result.history)]
    if len(costs) < 2 or not np.isfinite(costs[-2]):
        return float("inf")
    return float((costs[-2] - costs[-1]) / max(abs(costs[-1]), 1e-300))


def _vertical_bias(inputs) -> tuple:
    """The declared vertical accelerometer bias process in mGal units (field_prior's
    ``bias_process``); the body z axis is taken as the vertical (a level vehicle)."""
    from vgrav.factors.earth.ellipsoids import MGAL

    bm = inputs.bias_model
    rw = 0.0 if bm.random_walk is None else float(bm.random_walk[2])
    return (float(bm.sigma_initial[2]) / MGAL, float(bm.sigma_drift[2]) / MGAL, rw / MGAL,
            float(bm.sigma_gm[2]) / MGAL, float(bm.tau[2]))


def _covariances(graph, result: SolveResult) -> dict:
    """Posterior covariances the products need, from one factorisation.

    The joint block of (sources, level) for the map; marginal blocks of the keyframe
    positions, the knots, each bias epoch with the triads' error terms (the physical bias is
    the effective one minus them), the DVL's scale and mounting.
    """
    # the solver's last factorisation, one converged step before the solution (the step is
    # far inside every sigma), saves a linearisation and a factorisation
    if result.last_factor is not None:
        system, factor = result.last_system, result.last_factor
    else:
        system, factor = result.linearize(graph.builtin), None
    pose_keys = [int(X(k)) for k in range(graph.n_key)]
    n_bias = graph.t_bias.size
    # each epoch's effective bias with the terms its physical bias is taken from
    terms = error_rows(graph.force_epoch_b, graph.rate_epoch_b)
    with_terms = [int(key) for _, key in terms]
    bias_req = [[int(B(j)), *with_terms] if with_terms else int(B(j)) for j in range(n_bias)]
    knot_keys = [int(F(i)) for i in range(graph.n_knots)]
    extra = [int(S(0)), int(A(0)), *with_terms]
    def qr(layout, order):
        gfg = gaussian_graph(graph.builtin, result.families, result.values)
        return qr_factor(gfg, layout, order)

    sel = selected_covariance(system, result.values, [int(Q(0)), int(L(0))],
                              [*((k, slice(3, 6)) for k in pose_keys), *bias_req, *extra,
                               *knot_keys], fallback=qr, factor=factor)
    est = graph.to_estimate(result.values)
    # Pose3 tangent: [rotation (body), translation (body)]; the position covariance in ECEF is
    # R C_t R^T with R the body-to-ECEF rotation of the solution
    pos_cov = np.array([est.rot_eb[k] @ sel.blocks[key] @ est.rot_eb[k].T
                        for k, key in enumerate(pose_keys)])
    if with_terms:
        bias_cov = []
        for j in range(n_bias):
            block = sel.blocks[(int(B(j)), *with_terms)]
            # d physical / d (B, k, m): I, then each term's rows at this epoch
            t = np.concatenate([np.eye(6), *(rows[j] for rows, _ in terms)], axis=1)
            bias_cov.append(t @ block @ t.T)
        bias_cov = np.array(bias_cov)
    else:
        bias_cov = np.array([sel.blocks[int(B(j))] for j in range(n_bias)])
    return {"map": sel.joint, "pos": pos_cov, "knots": np.array([sel.blocks[k] for k in
                                                                  knot_keys]),
            "bias": bias_cov,
            "accel_error": sel.blocks[int(K(0))] if int(K(0)) in with_terms else None,
            "gyro_error": sel.blocks[int(M(0))] if int(M(0)) in with_terms else None,
            "dvl_scale": float(np.sqrt(sel.blocks[int(S(0))][0, 0])),
            "dvl_misalignment": np.sqrt(np.diag(sel.blocks[int(A(0))]))}


@dataclasses.dataclass
class JointSolve:
    """The solved graph of one survey: its inputs, graph, solver result and field statistics."""

    inputs: object  # GraphInputs
    info: dict
    graph: object  # SurveyGraph
    result: SolveResult
    stats: object | None


@dataclasses.dataclass(frozen=True)
class JointHooks:
    """What a caller adds to one survey's joint solve (a campaign's back-substitution).

    Attributes
    ----------
    layout : FieldLayout, optional
        A shared field layout (the campaign's) instead of the survey's own.
    extra_families : tuple of FactorFamily
        Factors appended to the survey's graph (after the field's: a refit keeps them), e.g.
        the other surveys' information on the field.
    on_solved : callable, optional
        ``on_solved(js)`` with the :class:`JointSolve` once the final solve is done, before
        the covariance.
    initial_values : gtsam.Values, optional
        The starting point of the solve (an earlier solution of the same graph) instead of
        the dead-reckoned one; ignored unless it has exactly the graph's variables.
    log_sigma_covariance : ndarray, optional
        How well field statistics given from elsewhere (a campaign's, with ``fit_statistics``
        off) are known: the covariance of their log sigmas, added to the map's covariance as
        for fitted ones.
    """

    layout: object | None = None
    extra_families: tuple = ()
    on_solved: object | None = None
    initial_values: object | None = None
    log_sigma_covariance: object | None = None


def solve_joint(prep: Prepared, survey, config: RunConfig, *, progress=None, notify=None,
                hooks: JointHooks | None = None) -> JointSolve:
    """Build the survey's graph (with ``hooks``: on a campaign's shared layout, with extra
    factors, from a given starting point) and solve it: a first solve, the field statistics
    from it, and the final solve."""
    hooks = hooks or JointHooks()
    notify = notify or (lambda name: None)
    notify("build_graph")
    inputs, info = graph_inputs(prep, survey, config, layout=hooks.layout)
    # the DVL scale prior is the survey's own figure
    graph_cfg = dataclasses.replace(config.graph,
                                    dvl_scale_sigma=survey.config.dvl.scale_sigma)
    graph = build_graph(inputs, graph_cfg)
    if hooks.extra_families:
        graph = dataclasses.replace(graph, families=[*graph.families, *hooks.extra_families])
    notify("solve")
    first = config.field.first_solve_iterations if config.field.fit_statistics else None
    start, initial_values = graph.values, hooks.initial_values
    if initial_values is not None:
        if set(initial_values.keys()) == set(graph.values.keys()):
            start = initial_values
            log.info("solve: from the given starting point (%d variables)", start.size())
        else:
            log.warning("solve: the given starting point has other variables than the graph "
                        "(%d against %d); starting from dead reckoning", initial_values.size(),
                        graph.values.size())
    result = _solve(graph, start, config, progress, max_iterations=first)
    stats = None
    if config.field.fit_statistics:
        inputs, graph, result, stats = _refit(inputs, graph, result, config, progress)
    return JointSolve(inputs=inputs, info=info, graph=graph, result=result, stats=stats)


def run_joint(prep: Prepared, survey, config: RunConfig, *, progress=None,
              on_stage=None, hooks: JointHooks | None = None) -> Solution:
    """Solve the survey jointly and assemble the product tables.

    ``progress(iteration, cost)`` is called after every solver iteration, ``on_stage(name)``
    when a stage (``build_graph``, ``solve``, ``covariance``, ``line_values``) begins;
    ``hooks`` adds a shared layout, factors and a callback (:class:`JointHooks`).
    """
    hooks = hooks or JointHooks()
    stage = {}
    notify = on_stage or (lambda name: None)
    clock = {}

    def timed(name: str) -> None:
        now = time.perf_counter()
        if clock:
            stage[clock["name"]] = now - clock["t"]
        clock.update(name=name, t=now)
        notify(name)

    # the raw line values need only the preprocessed survey: on the second core meanwhile
    raw_stage = (RawStage(prep, survey, config.staged, parallel=config.map.parallel_line_values)
                 if config.map.line_values else None)
    try:
        return _run_joint(prep, survey, config, progress, notify, timed, clock, stage, hooks,
                          raw_stage)
    finally:
        if raw_stage is not None:  # a failed run leaves no child behind
            raw_stage.close()


def _run_joint(prep, survey, config, progress, notify, timed, clock, stage, hooks,
               raw_stage) -> Solution:
    js = solve_joint(prep, survey, config, progress=progress, notify=timed, hooks=hooks)
    stage["solve"] = time.perf_counter() - clock["t"]
    if hooks.on_solved is not None:
        hooks.on_solved(js)
    inputs, info, graph, result, stats = js.inputs, js.info, js.graph, js.result, js.stats
    notify("covariance")
    t2 = time.perf_counter()
    try:
        cov = _covariances(graph, result)
    except IndeterminateSystem as exc:
        raise SolveFailed(f"the solution is indeterminate: {_describe(exc, inputs.t_key)} has "
                          "no information in some direction, so no honest sigmas exist "
                          "(a stretch without any absolute position or attitude: no GNSS "
                          "fix, tie or link to the rest of the survey?)") from exc
    stage["covariance"] = time.perf_counter() - t2
    # the covariances were the last use of the solver's factorisation (0.2 GB on an 8 h
    # survey, otherwise alive through the line values and the products)
    result.last_system = result.last_factor = result.last_values = None
    est = graph.to_estimate(result.values)
    fs = inputs.field_setup
    ell = inputs.ellipsoid
    grid = inputs.grid
    covered = covered_nodes(grid, [line_keyframes_xy(prep, info)])
    uncertainty = None
    log_cov = hooks.log_sigma_covariance if stats is None else stats.log_sigma_covariance
    if log_cov is not None and fs.config.statistics_uncertainty:
        cov, uncertainty = with_statistics_uncertainty(cov, fs, np.asarray(log_cov, float))
        log.info("map covariance: the fitted field statistics are known to factors of %s (one "
                 "sigma: layers, unrepresented field, gradient); their uncertainty raises a "
                 "field parameter's variance by %.0f %% (median), %.0f %% at most",
                 ", ".join(f"{v:.2f}" for v in uncertainty["log_sigma_factor"]),
                 100 * uncertainty["variance_increase_median"],
                 100 * uncertainty["variance_increase_max"])
    product, level = map_product(fs, ell, grid, est.sources, est.level, cov["map"], covered,
                                 constrained_fraction=config.map.constrained_fraction)
    from vgrav.factors.earth.geodesy import ecef_to_geodetic

    lat, lon, _ = ecef_to_geodetic(est.pos_e, ell)
    surface = sea_surface(survey.config.survey.sea_surface_height)
    ssh = surface.static(lat, lon)
    moving = surface.tide(inputs.t_key)
    if fs.sea_level is not None:
        moving = moving + fs.sea_level.level(est.sea_level, inputs.t_key)
    field = track_field(fs, ell, est.pos_e, est.knots, cov["knots"], ssh, moving)
    track = track_table(prep, ell, est, cov["pos"], field, ssh + moving)
    sensors = sensor_table(graph, est, cov)
    residuals, rejected = residual_table(prep, graph)
    sol = Solution(map_product=product, track=track, sensors=sensors, residuals=residuals,
                   solver={}, rejected=rejected)
    if config.map.line_values:
        notify("line_values")
        t3 = time.perf_counter()
        lines = line_values(prep, survey, config.staged, bias_e=est.bias,
                            bias_index=graph.bias_index, rot_eb=est.rot_eb,
                            raw_stage=raw_stage)
        sol.track = pd.concat([sol.track, lines], axis=1)
        stage["line_values"] = time.perf_counter() - t3
    sol.solver = {"converged": result.converged, "iterations": result.iterations,
                  "initial_cost": result.initial_cost, "final_cost": result.final_cost,
                  "history": result.history, "message": result.message,
                  "n_keyframes": graph.n_key, "n_bias_epochs": int(graph.t_bias.size),
                  "n_map_nodes": grid.n_nodes, "n_imu_intervals": info["n_imu_intervals"],
                  "n_builtin_factors": int(graph.builtin.size()),
                  "n_variables": int(graph.values.size()), "n_unknowns": int(graph.values.dim()),
                  "families": {f.name: f.size for f in graph.families}}
    sol.field_model = {
        "sources": fs.layer.n, "layers": fs.config.layer_specs(grid.spacing),
        "knots": fs.knots.n, "knot_spacing_m": fs.knots.spacing,
        "source_sigma_mgal": list(fs.config.source_sigma),
        "unrepresented_sigma_mgal": fs.config.residual_sigma,
        "gradient_sigma_mgal_per_km": fs.config.gradient_sigma,
        "statistics_fitted": stats is not None,
        "statistics_method": stats.method if stats is not None else None,
        "statistics_uncertainty": uncertainty,
        "sea_level_sigma_m": fs.sea_level.sigma if fs.sea_level is not None else 0.0,
        "level": level.as_dict()}
    if fs.reference is not None:
        sol.field_model["reference_field"] = reference_departure(fs.reference, est.sources,
                                                                 est.level)
    sol.stage_seconds = stage
    return sol
