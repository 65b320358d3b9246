"""One survey's information on the campaign's field: the Schur complement at its solution.

The survey's joint graph is solved on the campaign's layout
(:func:`vgrav.pipeline.joint.method.solve_joint`); at the solution the data's information on
the field block (sources, level) is the Schur complement of the linearised system with the
survey's own variables (trajectory, biases, knots, sea level, DVL terms) eliminated, the
field's prior taken out so that the campaign counts one prior
(:func:`vgrav.pipeline.joint.field_block.data_information`): ``(H_d, eta)``, whose cost in the
field is ``1/2 q^T H_d q - eta^T q + const``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from vgrav.pipeline.joint.field_block import data_information

__all__ = ["Contribution", "contribution_from_solve", "survey_contribution"]

log = logging.getLogger(__name__)

#: format version of contribution.npz (2: with the solution's values)
FORMAT = 2


@dataclasses.dataclass
class Contribution:
    """A survey's information on the field (sources then level, in the layout's order).

    Attributes
    ----------
    name : str
    key : str
        Hash of the survey folder, the configuration and the layout it was computed for.
    info : (n, n)
        ``H_d``: the data's information on the field, prior removed.
    eta : (n,)
        Its information vector (``H_d q_hat`` plus the gradient left at the solution).
    theta : (n,)
        The survey's own solution of the field.
    prior_sigma : (n,)
        The prior it was solved with (per source, then level and gradient).
    gradient : (n,)
        ``g_S``, the Schur gradient at the solution (a measure of convergence).
    line_xy : (m, 2)
        Product-CRS positions of its tack and tie keyframes (m), for the covered nodes.
    statistics : dict
        Fitted field statistics (``source_sigma`` per layer, ``residual_sigma``,
        ``gradient_sigma``) and the water-layer constant ``water``.
    meta : dict
        Solver figures for summary.json.
    values : str
        The survey's solution (``gtsam.Values.serialize``): the starting point of its
        back-substitution.
    """

    name: str
    key: str
    info: np.ndarray
    eta: np.ndarray
    theta: np.ndarray
    prior_sigma: np.ndarray
    gradient: np.ndarray
    line_xy: np.ndarray
    statistics: dict
    meta: dict
    values: str = ""

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, info=self.info, eta=self.eta, theta=self.theta,
                 prior_sigma=self.prior_sigma, gradient=self.gradient, line_xy=self.line_xy,
                 values=np.array(self.values),
                 header=np.array(json.dumps({"format": FORMAT, "name": self.name,
                                             "key": self.key, "statistics": self.statistics,
                                             "meta": self.meta})))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Contribution:
        with np.load(path) as z:
            head = json.loads(str(z["header"]))
            if head.get("format") != FORMAT:
                raise ValueError(f"{path}: contribution format {head.get('format')}, "
                                 f"expected {FORMAT}")
            return cls(name=head["name"], key=head["key"], info=z["info"], eta=z["eta"],
                       theta=z["theta"], prior_sigma=z["prior_sigma"], gradient=z["gradient"],
                       line_xy=z["line_xy"], statistics=head["statistics"], meta=head["meta"],
                       values=str(z["values"]))


def contribution_from_solve(js, *, name: str, key: str, line_xy: np.ndarray,
                            meta: dict | None = None, minus=None,
                            log_sigma_covariance=None) -> Contribution:
    """The contribution of a solved survey (:class:`~vgrav.pipeline.joint.method.JointSolve`).

    ``minus`` (:class:`~vgrav.factors.field_information.FieldInformation`): information that
    the graph held besides the survey's own (the other surveys', in a back-substitution),
    taken out again. ``log_sigma_covariance``: how well the survey determined its field
    statistics, for a solve that did not fit them (a back-substitution keeps its first
    solve's)."""
    graph, result = js.graph, js.result
    fs = js.inputs.field_setup
    block = data_information(graph, result, fs)
    info, eta, theta, g_s = block.info, block.eta, block.theta, block.gradient
    prior_sigma = block.prior_sigma
    if minus is not None:
        info = info - minus.information
        eta = eta - minus.vector
    cfg = fs.config
    stats = {"source_sigma": [float(v) for v in cfg.source_sigma],
             "residual_sigma": float(cfg.residual_sigma),
             "gradient_sigma": float(cfg.gradient_sigma), "water": float(fs.water)}
    fitted = getattr(js.stats, "log_sigma_covariance", None)
    if fitted is not None:
        log_sigma_covariance = fitted
    if log_sigma_covariance is not None:
        stats["log_sigma_covariance"] = np.asarray(log_sigma_covariance, float).tolist()
    return Contribution(name=name, key=key, info=info, eta=eta, theta=theta,
                        prior_sigma=prior_sigma, gradient=g_s, line_xy=line_xy,
                        statistics=stats, meta=dict(meta or {}),
                        values=result.values.serialize())


def survey_contribution(survey_dir: str | Path, *, name: str, cache_key: str, config, layout,
                        path: str | Path | None = None) -> Contribution:
    """Load, preprocess and solve one survey on ``layout``; its contribution (saved to
    ``path`` when given). This is the campaign's per-survey task."""
    from vgrav.pipeline.joint.field_products import line_keyframes_xy
    from vgrav.pipeline.joint.method import JointHooks, solve_joint
    from vgrav.pipeline.preprocess.prepare import prepare_for_solve
    from vgrav.surveys.reader import load_survey

    t0 = time.perf_counter()
    survey, prep = prepare_for_solve(load_survey(Path(survey_dir)), config.preprocess)
    js = solve_joint(prep, survey, config, hooks=JointHooks(layout=layout))
    line_xy = line_keyframes_xy(prep, js.info)
    res = js.result
    meta = {"survey": survey.config.survey.name, "folder": str(survey_dir),
            "converged": bool(res.converged), "iterations": int(res.iterations),
            "final_cost": float(res.final_cost), "n_keyframes": int(js.graph.n_key),
            "time_origin": survey.config.survey.time_origin.isoformat(),
            "ellipsoid": survey.config.survey.ellipsoid}
    contrib = contribution_from_solve(js, name=name, key=cache_key, line_xy=line_xy,
                                      meta=meta)
    contrib.meta["solve_seconds"] = time.perf_counter() - t0
    log.info("campaign: %s solved in %.1f s (%d iterations), |g_S| %.2e", name,
             contrib.meta["solve_seconds"], res.iterations, float(np.linalg.norm(contrib.gradient)))
    if path is not None:
        contrib.save(Path(path))
    return contrib
