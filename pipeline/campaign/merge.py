"""The merged field: the surveys' contributions summed with one prior, solved, and mapped.

``(P + sum_s H_s) q = sum_s eta_s`` (:mod:`vgrav.pipeline.campaign.contribution`) with P the
campaign's prior on the sources and the level, counted once; the covariance of the merged
field is the inverse of that matrix. The map and its sigmas come from
:func:`vgrav.pipeline.joint.field_products.map_product`, as for one survey.

The campaign's field statistics: the per-layer source sigmas maximise the marginal likelihood
of all the surveys' data (:func:`vgrav.pipeline.joint.marginal_likelihood.fit_by_evidence` on
``sum_s H_s`` and ``sum_s eta_s``, the evidence one joint graph of every survey would give,
with the weak log prior of one survey's fit counted once); the unrepresented field's and the
regional gradient's sigmas, which each survey fits from its own knots, are the geometric means
of the surveys' ones. With one survey, its own statistics (its run fitted them by the same
evidence from the same data). How well they are known (the campaign evidence's log-sigma
covariance for the layers, the mean of the surveys' for the rest: their sum over M^2) is added
to the merged map's covariance as for one survey
(:mod:`vgrav.pipeline.joint.statistics_uncertainty`).

Why not the geometric mean of the surveys' source sigmas, as before: the evidence of one 2 h
survey is flat where the sources are small, and its weak prior (centred on the configuration's
10 mGal) then sets the sigma. On six-surveys seed 1 the surveys' fits of the shallow layer were
0.18-0.36 mGal (mean 0.23), the evidence of all six 0.17 with a clear maximum (4 nats down at
0.1, 20 at 0.4); the merged dg sigma was conservative (z 0.71 over four seeds).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla

from vgrav.factors.earth.ellipsoids import ELLIPSOIDS
from vgrav.pipeline.joint.field_products import covered_nodes, map_product
from vgrav.pipeline.joint.field_setup import FieldConfig, FieldSetup
from vgrav.pipeline.joint.layout import FieldLayout
from vgrav.pipeline.joint.marginal_likelihood import fit_source_sigmas
from vgrav.pipeline.joint.statistics_uncertainty import statistics_covariance

__all__ = ["MergedField", "campaign_statistics", "covered_nodes", "field_map", "merge"]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class MergedField:
    """The merged field (sources then level), its covariance and the prior used."""

    theta: np.ndarray
    cov: np.ndarray
    prior_sigma: np.ndarray
    statistics: dict


def campaign_statistics(contribs: Sequence, field_config: FieldConfig,
                        layer: np.ndarray) -> dict:
    """The campaign's field statistics (module docstring) and the mean water constant.

    Parameters
    ----------
    contribs : sequence of Contribution
        The surveys' contributions on one layout.
    field_config : FieldConfig
        The weak prior of the evidence fit (``source_sigma``, ``gradient_sigma`` as its centre,
        ``hyper_log_sigma``) and the level's prior sigma.
    layer : (n_src,) int
        Layer index of each source of the layout.
    """
    def gmean(values, axis=None):
        return np.exp(np.mean(np.log(np.asarray(values, float)), axis=axis))

    src = gmean([c.statistics["source_sigma"] for c in contribs], axis=0)
    stats = {"source_sigma": [float(v) for v in src],
             "residual_sigma": float(gmean([c.statistics["residual_sigma"] for c in contribs])),
             "gradient_sigma": float(gmean([c.statistics["gradient_sigma"] for c in contribs])),
             "water": float(np.mean([c.statistics["water"] for c in contribs])),
             "method": "survey" if len(contribs) == 1 else "geometric mean"}
    # the mean of M independent fits' log sigmas: covariance sum / M^2 (every survey must say)
    covs = [c.statistics.get("log_sigma_covariance") for c in contribs]
    cov = None
    if all(v is not None for v in covs) and len({np.shape(v) for v in covs}) == 1:
        cov = np.sum([np.asarray(v, float) for v in covs], axis=0) / len(covs) ** 2
    if len(contribs) > 1:
        fit = fit_source_sigmas(np.sum([c.info for c in contribs], axis=0),
                                np.sum([c.eta for c in contribs], axis=0), layer,
                                field_config, src, stats["gradient_sigma"])
        if fit.at_bound:
            log.warning("campaign field statistics: the evidence of all the surveys has no "
                        "maximum within the search's bounds (source sigmas %s mGal); the "
                        "geometric means of the surveys' fits are kept",
                        ", ".join(f"{v:.3g}" for v in fit.source_sigma))
        else:
            stats["source_sigma"] = list(fit.source_sigma)
            stats["method"] = "campaign evidence"
            if cov is not None:
                n_layer = src.size
                cov[:n_layer, :n_layer] = fit.log_sigma_covariance[:n_layer, :n_layer]
                cov[:n_layer, n_layer:] = cov[n_layer:, :n_layer] = 0.0
    if cov is not None:
        stats["log_sigma_covariance"] = cov.tolist()
    return stats


def campaign_config(field_config: FieldConfig, stats: dict) -> FieldConfig:
    return dataclasses.replace(field_config, source_sigma=tuple(stats["source_sigma"]),
                               residual_sigma=stats["residual_sigma"],
                               gradient_sigma=stats["gradient_sigma"])


def prior_sigma(layout: FieldLayout, config: FieldConfig) -> np.ndarray:
    """Per-parameter prior sigma: each source by its layer, then level and gradient."""
    return np.r_[np.asarray(config.source_sigma, float)[layout.layer.layer],
                 config.level_prior_sigma()]


def solve_information(info: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``info^-1 eta`` and ``info^-1`` by Cholesky (Jacobi-scaled: the level's and the
    sources' information differ by orders of magnitude)."""
    s = 1.0 / np.sqrt(np.diag(info))
    fac = sla.cho_factor(info * np.outer(s, s), lower=True)
    theta = s * sla.cho_solve(fac, s * eta)
    cov = sla.cho_solve(fac, np.eye(info.shape[0])) * np.outer(s, s)
    return theta, 0.5 * (cov + cov.T)


def merge(contribs: Sequence, layout: FieldLayout, field_config: FieldConfig,
          *, prior: np.ndarray | None = None) -> MergedField:
    """The merged field of the ``contribs`` with the campaign prior (``prior``: sigmas to use
    instead of the campaign statistics')."""
    stats = campaign_statistics(contribs, field_config, layout.layer.layer)
    sig = prior if prior is not None else prior_sigma(layout, campaign_config(field_config,
                                                                              stats))
    info = np.diag(1.0 / sig**2)
    eta = np.zeros(sig.size)
    for c in contribs:
        if c.info.shape != info.shape:
            raise ValueError(f"survey {c.name}: contribution of {c.info.shape[0]} field "
                             f"parameters, the layout has {info.shape[0]}")
        info = info + c.info
        eta = eta + c.eta
    theta, cov = solve_information(info, eta)
    return MergedField(theta=theta, cov=cov, prior_sigma=sig, statistics=stats)


def _field_setup(layout: FieldLayout, config: FieldConfig, water: float) -> FieldSetup:
    """The parts of a FieldSetup the map products read (no knots)."""
    empty = np.zeros(0)
    return FieldSetup(layer=layout.layer, knots=None, kernel=np.zeros((0, 3, 0)),
                      basis=np.zeros((0, 3, 8)), inside=np.zeros(0, bool), residual_length=0.0,
                      ssh_interval=empty, tide_interval=empty, water=water,
                      h_ref=layout.h_ref, reference_depth=layout.reference_depth,
                      sea_level=None, config=config,
                      source_sigma=np.asarray(config.source_sigma, float)[layout.layer.layer])


def field_map(layout: FieldLayout, field_config: FieldConfig, stats: dict, theta: np.ndarray,
              cov: np.ndarray, covered: np.ndarray, *, constrained_fraction: float):
    """Map product and level of a field solution on the layout's grid."""
    cfg = campaign_config(field_config, stats)
    fs = _field_setup(layout, cfg, stats["water"])
    n_src = layout.layer.n
    if cfg.statistics_uncertainty and stats.get("log_sigma_covariance") is not None:
        # as for one survey (joint.method): the statistics' own uncertainty
        cov = cov + statistics_covariance(cov, fs.source_sigma, layout.layer.layer,
                                          cfg.level_prior_sigma(),
                                          np.asarray(stats["log_sigma_covariance"], float))
    return map_product(fs, ELLIPSOIDS[layout.ellipsoid], layout.grid, theta[:n_src],
                       theta[n_src:], cov, covered, constrained_fraction=constrained_fraction)


def survey_alone(contrib, prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One survey's field and covariance on the campaign layout with the prior ``prior``."""
    info = contrib.info + np.diag(1.0 / prior**2)
    return solve_information(info, contrib.eta)
