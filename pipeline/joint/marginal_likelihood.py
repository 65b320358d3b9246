"""The field statistics by the marginal likelihood of all the survey's data.

The knot fit (:mod:`field_prior`) treats a first solve's knot values as data. They are not:
the first solve has already split the measured field between the field and the sensor errors,
with loose priors, and whatever error the crossings do not catch stays in the knots as field.
On the tide seeds before the gyro misalignments were modelled (their turns put several mGal
into the field), the evidence gave map errors of 1.72, 2.18, 2.30 and 5.39 mGal where the knot
fit gave 1.82, 2.67, 3.00 and 5.96 (seeds 2, 21, 3, 22); where the sensor model is right the
two agree (seamount).

Here every other variable (trajectory, biases, sea level, knots) is eliminated from the
linearised graph onto the field block ``x`` (sources, level, gradient), which leaves the data's
information on it as a Gaussian factor ``exp(-x^T I x / 2 + eta^T x)`` (the Schur
complement that also makes a campaign's survey contribution,
:func:`vgrav.pipeline.joint.field_block.data_information`). With the prior
``x ~ N(0, Lambda^-1)`` the data's marginal likelihood is, up to a constant (the evidence of a
linear-Gaussian model: MacKay 1992, Neural Computation 4, 415-447; Rasmussen and Williams 2006,
ch. 5)::

    log p(data | theta) = 1/2 log|Lambda| - 1/2 log|I + Lambda| + 1/2 eta^T (I + Lambda)^-1 eta

maximised over theta = the log sigmas of the source layers (optionally that of the regional
gradient too), with the same weak log-normal prior as the knot fit. The bias process, the
crossings, the ties and the attitude enter exactly as the graph models them. The pipeline keeps
the gradient's sigma from the vertical knots: the horizontal channel's long-wavelength errors
look like a regional gradient to the evidence of all the data.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from vgrav.pipeline.joint.field_block import sigma_groups
from vgrav.pipeline.joint.field_prior import (
    FieldStatistics,
    log_sigma_factors,
    minimise_with_log_prior,
)

__all__ = ["EvidenceFit", "fit_by_evidence", "fit_source_sigmas", "with_evidence"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvidenceFit:
    """Source-layer and gradient sigmas that maximise the data's marginal likelihood.

    Attributes
    ----------
    source_sigma : tuple of float
        Per layer (mGal).
    gradient_sigma : float
        Regional gradient parameters (mGal/km).
    log_evidence : float
        At the optimum, up to a constant (the hyperprior excluded).
    log_sigma_covariance : (n_layer + 1, n_layer + 1) ndarray
        Inverse Hessian of the negative log posterior of theta (layers, then gradient).
    at_bound : bool
        The optimum lies on the search's bounds (six widths of the weak prior from its
        centre, at most ``field_prior.MAX_LOG_RANGE``): the evidence has no maximum inside
        them.
    """

    source_sigma: tuple
    gradient_sigma: float
    log_evidence: float
    log_sigma_covariance: np.ndarray
    at_bound: bool = False


def _precision(theta: np.ndarray, layer: np.ndarray, level_sigma: np.ndarray) -> np.ndarray:
    """Diagonal prior precision of (sources, level (3), gradient (5)) for theta (one log
    sigma per layer, then the gradient's; the level's sigma fixed)."""
    lam = np.r_[np.zeros(layer.size), 1.0 / np.asarray(level_sigma, float) ** 2, np.zeros(5)]
    for value, idx in zip(theta, sigma_groups(layer, theta.size - 1), strict=True):
        lam[idx] = np.exp(-2.0 * value)
    return lam


def _evidence(theta, info, eta, layer, level_sigma):
    """Log evidence and its gradient in theta."""
    lam = _precision(theta, layer, level_sigma)
    a = info + np.diag(lam)
    try:
        c = cho_factor(a, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return -np.inf, np.zeros_like(theta)
    mu = cho_solve(c, eta, check_finite=False)
    value = (0.5 * np.sum(np.log(lam)) - np.sum(np.log(np.diag(c[0])))
             + 0.5 * float(eta @ mu))
    a_inv_diag = np.diag(cho_solve(c, np.eye(a.shape[0]), check_finite=False))
    grad = np.empty(theta.size)
    for i, idx in enumerate(sigma_groups(layer, theta.size - 1)):
        # dLambda/dtheta_i = -2 Lambda on the group
        d = -2.0 * lam[idx]
        grad[i] = (0.5 * np.sum(d / lam[idx]) - 0.5 * np.sum(a_inv_diag[idx] * d)
                   - 0.5 * np.sum(mu[idx] ** 2 * d))
    return value, grad


def fit_by_evidence(info: np.ndarray, eta: np.ndarray, layer: np.ndarray,
                    level_sigma: np.ndarray, initial: tuple, *, centre: tuple,
                    hyper_log_sigma: float = 1.5, fit_gradient: bool = True) -> EvidenceFit:
    """Maximise the data's marginal likelihood over the layer (and gradient) sigmas.

    Parameters
    ----------
    info, eta : (n_src + 8, n_src + 8), (n_src + 8,)
        The data's information on the field block (no prior) and its information vector
        (mGal, mGal/km units of the block).
    layer : (n_src,)
        Layer index of each source.
    level_sigma : (3,)
        Prior sigma of the level (mGal), fixed.
    initial : tuple
        Starting sigmas: one per layer, then the gradient's.
    centre : tuple
        The weak prior's centre, in the same order (the configuration's starting values).
    hyper_log_sigma : float
        Width of that prior (natural log).
    fit_gradient : bool
        Also fit the gradient's sigma; else it stays at its ``initial`` value (and has a zero
        row and column in the covariance).
    """
    layer = np.asarray(layer)
    x_all = np.log(np.asarray(initial, float))
    free = np.ones(x_all.size, bool)
    free[-1] = fit_gradient

    def full(theta):
        out = x_all.copy()
        out[free] = theta
        return out

    def nll(theta):
        value, grad = _evidence(full(theta), info, eta, layer, level_sigma)
        return -value, -grad[free]

    theta, objective, at_bound = minimise_with_log_prior(
        nll, x_all[free], np.log(np.asarray(centre, float))[free], hyper_log_sigma)
    # the Hessian by central differences of the analytic gradient
    m = theta.size
    hess = np.empty((m, m))
    step = 1e-4
    for i in range(m):
        e = np.eye(m)[i] * step
        hess[:, i] = (objective(theta + e)[1] - objective(theta - e)[1]) / (2 * step)
    hess = 0.5 * (hess + hess.T)
    try:
        cov_free = np.linalg.inv(hess)
        if np.any(np.linalg.eigvalsh(cov_free) <= 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov_free = np.eye(m) * hyper_log_sigma**2
    cov = np.zeros((x_all.size, x_all.size))
    cov[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T)
    theta = full(theta)
    sig = np.exp(theta)
    fit = EvidenceFit(source_sigma=tuple(float(v) for v in sig[:-1]),
                      gradient_sigma=float(sig[-1]),
                      log_evidence=float(_evidence(theta, info, eta, layer, level_sigma)[0]),
                      log_sigma_covariance=cov, at_bound=at_bound)
    factors = ", ".join(f"{v:.2f}" for v, f in zip(log_sigma_factors(cov), free,
                                                     strict=True) if f)
    log.info("field statistics by the data's marginal likelihood: source sigmas %s mGal "
             "(known to factors of %s), regional gradient %.3g mGal/km (%s)",
             ", ".join(f"{v:.3g}" for v in fit.source_sigma), factors, fit.gradient_sigma,
             "fitted with them" if fit_gradient else "kept")
    return fit


def fit_source_sigmas(info: np.ndarray, eta: np.ndarray, layer: np.ndarray, config,
                      start: tuple, gradient_sigma: float, centre: tuple | None = None
                      ) -> EvidenceFit:
    """:func:`fit_by_evidence` of the source-layer sigmas with the configuration's weak prior
    (``config``: a :class:`~vgrav.pipeline.joint.field_setup.FieldConfig`; the prior's centre
    is its starting values, or ``centre`` per layer), from ``start`` (per layer), the
    gradient's sigma kept."""
    centre = config.source_sigma if centre is None else centre
    return fit_by_evidence(info, eta, layer, np.asarray(config.level_sigma, float),
                           (*start, gradient_sigma),
                           centre=(*centre, config.gradient_sigma),
                           hyper_log_sigma=config.hyper_log_sigma, fit_gradient=False)


def with_evidence(knot_stats: FieldStatistics, block, fs) -> FieldStatistics:
    """The knot fit's statistics with the source-layer sigmas by the evidence, or the knot
    fit's unchanged when the evidence has no maximum inside the search's bounds.

    Parameters
    ----------
    knot_stats : FieldStatistics
        The knot fit (its unrepresented-field sigma is kept, and its values start the search).
    block : FieldBlockInformation
        The data's information on the field block
        (:func:`vgrav.pipeline.joint.field_block.data_information`).
    fs : FieldSetup
        The layers of the sources and the configuration (the weak prior's centre and width,
        the level's sigma).
    """
    cfg = fs.config
    # the gradient's sigma stays the vertical knots': the horizontal channel's long-wavelength
    # errors look like a regional gradient, and the evidence of all the data took them for
    # one (long seed 8: 3.8 mGal/km against 0.8, and a relative xi error of 0.93 arcsec
    # against 0.14)
    centre = knot_stats.source_sigma if cfg.evidence_prior_centre == "knots" else None
    fit = fit_source_sigmas(block.info, block.eta, fs.layer.layer, cfg,
                            knot_stats.source_sigma, knot_stats.gradient_sigma, centre=centre)
    if fit.at_bound:
        log.warning("field statistics: the data's marginal likelihood has no maximum inside the "
                    "search's bounds around the starting values (source sigmas %s mGal, "
                    "gradient %.3g mGal/km at the bound); the knot fit's are kept",
                    ", ".join(f"{v:.3g}" for v in fit.source_sigma), fit.gradient_sigma)
        return knot_stats
    # the combined covariance in the knot fit's order (layers, residual, gradient): the
    # evidence's layer block and the knot fit's residual and gradient block (the
    # correlations between the two fits dropped)
    n_layer = len(fit.source_sigma)
    cov = np.zeros((n_layer + 2, n_layer + 2))
    cov[:n_layer, :n_layer] = fit.log_sigma_covariance[:n_layer, :n_layer]
    if knot_stats.log_sigma_covariance is not None:
        cov[n_layer:, n_layer:] = knot_stats.log_sigma_covariance[n_layer:, n_layer:]
    else:
        cov[n_layer:, n_layer:] = np.eye(2) * cfg.hyper_log_sigma**2
    return dataclasses.replace(knot_stats, source_sigma=fit.source_sigma,
                               gradient_sigma=fit.gradient_sigma, log_sigma_covariance=cov,
                               method="evidence")
