"""The field's own statistics, estimated from the survey: the prior of the equivalent sources.

A map's sigmas are only as honest as its prior, and the field's roughness differs from survey
to survey by an order of magnitude. Instead of fixed roughness settings, the source sigma of
each layer and the sigma of the unrepresented (short-wavelength) field are chosen by maximum
likelihood from the survey's own along-track vertical field: the knots of a first solve, which
the data determine to a fraction of a mGal. Their vertical values are modelled as

    f_u = K_u s + B_u c + e + n,    s_j ~ N(0, sigma_layer(j)^2),
    c ~ N(0, diag(sigma_level^2, sigma_gradient^2 ...)),
    e Gauss-Markov in path length (sigma_e, L),  n ~ N(0, sigma_n^2 I),  + b(t)

(``B_u`` the vertical rows of the level and regional-gradient basis) and the sigmas (layers,
gradient, residual) maximise the Gaussian likelihood of the observed knots (the covariance fit of
least-squares collocation, done on the estimate rather than on defaults), with a weak
log-normal prior around the starting values so that a layer the data cannot tell from another
does not collapse to zero. ``sigma_n`` is the knots' own estimation noise (configuration).
``b(t)`` is the vertical accelerometer bias process of survey.toml (constant, drift, random
walk and Gauss-Markov terms at the knots' times): at long periods the first solve's knots
carry the sensor's error, and without it in the likelihood that error would be taken for a
long-wavelength field (a regional gradient of 100 mGal/km was fitted on tsl-reference).
The vertical component alone is used: it is what the survey measures best, and the
horizontal components follow from the same sources (a potential field).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

__all__ = ["MAX_LOG_RANGE", "FieldStatistics", "bias_covariance", "fit_field_statistics",
           "log_sigma_factors", "minimise_with_log_prior"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FieldStatistics:
    """Maximum-likelihood field statistics.

    Attributes
    ----------
    source_sigma : tuple of float
        Per layer (mGal).
    residual_sigma : float
        Vertical sigma of the unrepresented field (mGal).
    gradient_sigma : float
        Regional gradient parameters (mGal/km).
    log_likelihood : float
    n_knots : int
        Knots the fit used.
    log_sigma_covariance : (n_layer + 2, n_layer + 2) ndarray, optional
        Covariance of the fitted natural-log sigmas (layers, residual, gradient): the inverse
        of the Fisher information of the knot likelihood plus the weak prior's precision. How
        well the survey determines its own statistics; :mod:`statistics_uncertainty` carries
        it into the map's covariance.
    method : str
        ``"knots"`` (this fit) or ``"evidence"`` (source and gradient sigmas replaced by the
        data's marginal likelihood, :mod:`marginal_likelihood`).
    """

    source_sigma: tuple
    residual_sigma: float
    gradient_sigma: float
    log_likelihood: float
    n_knots: int
    log_sigma_covariance: np.ndarray | None = None
    method: str = "knots"


def bias_covariance(t: np.ndarray, sigma_initial: float, sigma_drift: float,
                    random_walk: float, sigma_gm: float, tau: float) -> np.ndarray:
    """Covariance of a bias ``c + d t + w(t) + m(t)`` at times ``t`` (from 0): constant,
    linear drift, random walk and first-order Gauss-Markov terms."""
    t = np.asarray(t, float)
    tt = np.minimum(t[:, None], t[None, :])
    cov = sigma_initial**2 + sigma_drift**2 * np.outer(t, t) + random_walk**2 * tt
    if sigma_gm > 0 and tau > 0:
        cov = cov + sigma_gm**2 * np.exp(-np.abs(t[:, None] - t[None, :]) / tau)
    return cov


def fit_field_statistics(f_up: np.ndarray, kernel_up: np.ndarray, basis_up: np.ndarray,
                         s: np.ndarray, length: float, layer: np.ndarray, *, level_var: float,
                         noise_sigma: float, initial: tuple, hyper_log_sigma: float = 1.5,
                         max_knots: int = 800, t: np.ndarray | None = None,
                         bias_process: tuple | None = None) -> FieldStatistics:
    """Maximum-likelihood source and residual sigmas from the vertical knot values.

    Parameters
    ----------
    f_up : (n,)
        Vertical knot values of a first solve (mGal, O frame up).
    kernel_up : (n, n_src)
        Vertical source kernel at the knots.
    basis_up : (n, 8)
        Vertical rows of the level and gradient basis at the knots.
    s : (n,)
        Path length of the knots (m).
    length : float
        Correlation length of the unrepresented field (m).
    layer : (n_src,)
        Layer index of each source.
    level_var : float
        Prior variance of the vertical level (mGal^2).
    noise_sigma : float
        Estimation noise of the knot values (mGal).
    initial : tuple
        Starting sigmas: one per layer, then the residual sigma (mGal) and the gradient sigma
        (mGal/km); the weak prior's centre.
    hyper_log_sigma : float
        Width of that prior (natural log).
    max_knots : int
        Knots used at most (evenly thinned).
    t : (n,), optional
        Knot times relative to the first IMU sample (s); with ``bias_process``.
    bias_process : tuple, optional
        ``(sigma_initial, sigma_drift, random_walk, sigma_gm, tau)`` of the vertical
        accelerometer bias in mGal, mGal/s, mGal/sqrt(s), mGal, s.
    """
    n = f_up.size
    if n > max_knots:
        keep = np.unique(np.linspace(0, n - 1, max_knots).round().astype(int))
        f_up, kernel_up, basis_up, s = f_up[keep], kernel_up[keep], basis_up[keep], s[keep]
        t = t[keep] if t is not None else None
        n = f_up.size
    n_layer = int(layer.max()) + 1
    kks = [kernel_up[:, layer == i] @ kernel_up[:, layer == i].T for i in range(n_layer)]
    gm = np.exp(-np.abs(s[:, None] - s[None, :]) / length)
    lev = basis_up[:, :3] @ basis_up[:, :3].T
    grad = basis_up[:, 3:] @ basis_up[:, 3:].T
    base = level_var * lev + noise_sigma**2 * np.eye(n)
    if bias_process is not None and t is not None:
        base = base + bias_covariance(t, *bias_process)
    x0 = np.log(np.asarray(initial, float))

    parts = [*kks, gm, grad]  # d cov / d (sigma_i^2), in the order of theta

    def nll(theta):
        """Negative log-likelihood and its gradient in theta = log sigma.

        d nll / d theta_i = sigma_i^2 tr((C^-1 - a a^T) P_i), a = C^-1 f (the standard
        Gaussian-process likelihood gradient; P_i the covariance part of parameter i).
        """
        sig2 = np.exp(2.0 * theta)
        c = _covariance_factor(base, parts, sig2)
        if c is None:
            return np.inf, np.zeros_like(theta)
        alpha = cho_solve(c, f_up, check_finite=False)
        value = 0.5 * (f_up @ alpha) + np.sum(np.log(np.diag(c[0])))
        inner = cho_solve(c, np.eye(n), check_finite=False) - np.outer(alpha, alpha)
        grad_nll = np.array([v * np.einsum("ij,ji->", inner, part)
                             for v, part in zip(sig2, parts, strict=True)])
        return value, grad_nll

    theta, _, at_bound = minimise_with_log_prior(nll, x0, x0, hyper_log_sigma)
    sig = np.exp(theta)
    if at_bound:
        log.warning("field statistics: the knots' likelihood has no maximum inside the search's "
                    "bounds (source sigmas %s, unrepresented field %.3g mGal, gradient %.3g "
                    "mGal/km; started from %s): a statistic at the bound is the prior's, not "
                    "the data's", ", ".join(f"{v:.3g}" for v in sig[:-2]), sig[-2], sig[-1],
                    ", ".join(f"{v:.3g}" for v in initial))
    fisher = _fisher_information(base, parts, np.exp(2.0 * theta))
    if fisher is not None:
        precision = fisher + np.eye(fisher.shape[0]) / hyper_log_sigma**2
        log_cov = np.linalg.inv(precision)
        log_cov = 0.5 * (log_cov + log_cov.T)
    else:
        log_cov = None
    stats = FieldStatistics(source_sigma=tuple(float(v) for v in sig[:-2]),
                            residual_sigma=float(sig[-2]), gradient_sigma=float(sig[-1]),
                            log_likelihood=float(-nll(theta)[0] - 0.5 * n * np.log(2 * np.pi)),
                            n_knots=n, log_sigma_covariance=log_cov)
    log.info("field statistics by maximum likelihood from %d knots: source sigmas %s mGal, "
             "unrepresented field %.3g mGal, regional gradient %.3g mGal/km (started from %s)",
             n, ", ".join(f"{v:.3g}" for v in stats.source_sigma), stats.residual_sigma,
             stats.gradient_sigma, ", ".join(f"{v:.3g}" for v in initial))
    if log_cov is not None:
        log.info("field statistics: their own uncertainty (factor, one sigma) %s",
                 ", ".join(f"{v:.2f}" for v in log_sigma_factors(log_cov)))
    return stats


#: The search for a field statistic stays within this distance (natural log) of the weak prior's
#: centre, whatever the prior's width: the default's six widths (6 x 1.5), a factor of about 8100
#: either way. A wider prior (``[field].hyper_log_sigma = 6``) let the knot fit of a gravimeter
#: survey take the unrepresented field to 2e-16 mGal (ten mGal times e^-36); its prior precision
#: of 1e31 made the next solve's normal equations indefinite and the solve fail.
MAX_LOG_RANGE = 9.0


def minimise_with_log_prior(nll, start: np.ndarray, centre: np.ndarray, width: float
                            ) -> tuple[np.ndarray, object, bool]:
    """Minimise ``nll(theta) -> (value, gradient)`` plus the weak log-normal prior
    ``1/2 |(theta - centre) / width|^2`` of the field statistics, theta = log sigma, within
    six widths of the centre and at most :data:`MAX_LOG_RANGE` from it (L-BFGS-B).

    Returns
    -------
    theta : ndarray
        The optimum.
    objective : callable
        The penalised objective ``theta -> (value, gradient)`` (its Hessian is the posterior
        precision of theta); ``inf`` where ``nll`` is, as 1e30.
    at_bound : bool
        The optimum lies on the bounds: no maximum of the posterior inside them.
    """
    start, centre = np.asarray(start, float), np.asarray(centre, float)
    width2 = width**2

    def objective(theta):
        value, grad = nll(theta)
        if not np.isfinite(value):
            return 1e30, np.zeros_like(theta)
        return (value + 0.5 * np.sum((theta - centre) ** 2) / width2,
                grad + (theta - centre) / width2)

    reach = min(6.0 * width, MAX_LOG_RANGE)
    lo, hi = centre - reach, centre + reach
    res = minimize(objective, np.clip(start, lo, hi), jac=True, method="L-BFGS-B",
                   bounds=list(zip(lo, hi, strict=True)), options={"maxiter": 200})
    at_bound = bool(np.any(np.minimum(res.x - lo, hi - res.x) < 1e-3 * width))
    return res.x, objective, at_bound


def log_sigma_factors(log_sigma_covariance: np.ndarray) -> list[float]:
    """One-sigma factors ``exp(sd(log sigma))`` of fitted statistics (for logs and summary)."""
    sd = np.sqrt(np.clip(np.diag(np.asarray(log_sigma_covariance, float)), 0.0, None))
    return [float(v) for v in np.exp(sd)]


def _covariance_factor(base: np.ndarray, parts: list, sig2: np.ndarray):
    """Cholesky factor of ``base + sum_i sig2_i P_i`` (scipy's cho_factor), None when it is
    not positive definite."""
    cov = base.copy()
    for v, part in zip(sig2, parts, strict=True):
        cov += v * part
    try:
        return cho_factor(cov, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None


def _fisher_information(base: np.ndarray, parts: list, sig2: np.ndarray) -> np.ndarray | None:
    """Fisher information of the knot likelihood in theta = log sigma.

    ``I_ij = 1/2 tr(C^-1 dC_i C^-1 dC_j)`` with ``dC_i = 2 sigma_i^2 P_i`` (the expected
    information of a zero-mean Gaussian; positive semi-definite, unlike the observed Hessian
    away from the optimum). None when the covariance is not positive definite.
    """
    c = _covariance_factor(base, parts, sig2)
    if c is None:
        return None
    scaled = [cho_solve(c, 2.0 * v * part, check_finite=False)
              for v, part in zip(sig2, parts, strict=True)]
    m = len(scaled)
    info = np.empty((m, m))
    for i in range(m):
        for j in range(i, m):
            info[i, j] = info[j, i] = 0.5 * np.einsum("ij,ji->", scaled[i], scaled[j])
    return info
