"""The map's error from estimating the field statistics on the survey itself.

The map is the posterior mean under a prior whose sigmas (one per source layer, the regional
gradient) were fitted to this survey's own data (:mod:`field_prior`, :mod:`marginal_likelihood`).
Its posterior covariance is that of the *plug-in* estimate: it treats the fitted sigmas as
known. On a small survey (four tacks and two tie lines) they are not, and the map moves with
them: on tide-given seed 22, before the gyro misalignments were modelled, the fit gave source
sigmas of 5.4 and 7.9 mGal where the same field on other seeds gives 0.6-1.9 and 1.6-2.9, and
fixed at the quieter values the dg map error fell from 6.0 to 2.2 mGal.

The first-order correction of Kackar and Harville (1984, J. Am. Stat. Assoc. 79, 853-862; for
kriging with estimated covariance parameters: Zimmerman and Cressie 1992, Ann. Inst. Stat. Math.
44, 27-43) adds the spread the estimate would have over the statistics' own uncertainty::

    MSE ~= P + sum_ij S_ij Cov(dx/dtheta_i, dx/dtheta_j)

with theta the natural-log sigmas and S their covariance (the fit's inverse Fisher information
plus its weak prior). For the field block x (sources, level, gradient) of a linear-Gaussian
posterior with mean x = P b and prior precision Lambda(theta), ``dx/dtheta_i = -P D_i x`` with
``D_i = dLambda/dtheta_i`` (diagonal: ``-2 / sigma_i^2`` on the parameters that sigma sets), so
over the data the model predicts::

    Cov(dx/dtheta_i, dx/dtheta_j) = P D_i V D_j P,    V = Cov(x) = C_prior - P

(the covariance of a posterior mean under a zero-mean prior). Only the field block of the
posterior is needed, the one the map's covariance already uses. The unrepresented field's
sigma acts on the knots, not on this block: its uncertainty enters S (the fit estimates it
jointly) but its own effect on the map is left out.
"""

from __future__ import annotations

import numpy as np

from vgrav.pipeline.joint.field_block import sigma_groups
from vgrav.pipeline.joint.field_prior import log_sigma_factors

__all__ = ["statistics_covariance", "with_statistics_uncertainty"]


def statistics_covariance(cov: np.ndarray, source_sigma: np.ndarray, layer: np.ndarray,
                          level_prior_sigma: np.ndarray, log_sigma_covariance: np.ndarray,
                          ) -> np.ndarray:
    """Covariance the estimated statistics add to the field block (Kackar-Harville).

    Parameters
    ----------
    cov : (n_src + 8, n_src + 8)
        Posterior covariance of (sources, level and gradient) under the fitted statistics
        (mGal, mGal/km).
    source_sigma : (n_src,)
        Prior sigma of each source (mGal).
    layer : (n_src,)
        Layer index of each source.
    level_prior_sigma : (8,)
        Prior sigmas of the level (3, mGal) and the regional gradient (5, mGal/km).
    log_sigma_covariance : (n_layer + 2, n_layer + 2)
        Covariance of the fitted log sigmas in the fit's order: layers, residual, gradient.

    Returns
    -------
    (n_src + 8, n_src + 8) ndarray
        Symmetric positive semi-definite addition to ``cov``.
    """
    cov = np.asarray(cov, float)
    prior_var = np.r_[np.asarray(source_sigma, float) ** 2,
                      np.asarray(level_prior_sigma, float) ** 2]
    groups = sigma_groups(layer)
    n_layer = len(groups) - 1
    # D_i as vectors on the field block, for the layers and the gradient; the residual sigma
    # (index n_layer of the fit's order) has none here
    derivs = []
    for idx in groups:
        d = np.zeros(prior_var.size)
        d[idx] = -2.0 / prior_var[idx]
        derivs.append(d)
    rows = [*range(n_layer), n_layer + 1]
    s = np.asarray(log_sigma_covariance, float)[np.ix_(rows, rows)]
    v = np.diag(prior_var) - cov
    # M_i = P D_i; the sum over i, j of S_ij M_i V M_j^T
    m = [cov * d[None, :] for d in derivs]
    vm = [v @ mi.T for mi in m]
    extra = np.zeros_like(cov)
    for i, mi in enumerate(m):
        mixed = sum(s[i, j] * vm[j] for j in range(len(m)))
        extra += mi @ mixed
    extra = 0.5 * (extra + extra.T)
    return extra


def with_statistics_uncertainty(cov: dict, fs, log_sigma_covariance: np.ndarray
                                ) -> tuple[dict, dict]:
    """The covariances the products use, with the statistics' own uncertainty added.

    Parameters
    ----------
    cov : dict
        ``"map"``: the (sources, level) block; ``"knots"``: (n_knot, 3, 3) knot marginals
        (O frame, mGal); other entries pass unchanged.
    fs : FieldSetup
        The field setup with the fitted statistics.
    log_sigma_covariance : ndarray
        The fit's :attr:`FieldStatistics.log_sigma_covariance`.

    Returns
    -------
    cov : dict
        A new dict: ``"map"`` plus the addition, each knot's block plus its rows' share
        (the knots follow the sources: their own residual is a tenth of a mGal).
    info : dict
        What changed, for the log and summary.json: the statistics' one-sigma factors and the
        median and largest relative increase of a field parameter's variance.
    """
    extra = statistics_covariance(cov["map"], fs.source_sigma, fs.layer.layer,
                                  fs.config.level_prior_sigma(), log_sigma_covariance)
    out = dict(cov)
    out["map"] = cov["map"] + extra
    if cov.get("knots") is not None and len(cov["knots"]):
        rows = np.concatenate([fs.kernel, fs.basis], axis=2)  # (n_knot, 3, n_src + 8)
        # (rows extra) rows^T per knot: a matrix product first (a three-operand einsum loops
        # over knots x 9 x n^2 without BLAS: 35 s on a 28 h survey of 1,150 sources)
        out["knots"] = cov["knots"] + (rows @ extra) @ rows.transpose(0, 2, 1)
    base = np.maximum(np.diag(cov["map"]), 1e-300)
    ratio = np.diag(extra) / base
    info = {"log_sigma_factor": log_sigma_factors(log_sigma_covariance),
            "variance_increase_median": float(np.median(ratio)),
            "variance_increase_max": float(np.max(ratio))}
    return out, info
