"""Accuracy of a fixture calibration: pooled 95 % errors and the closed-form variances.

Our reading of the source (docs/calibration.md):

* (26) is read as
  ``D a1 = D_du / (2 N K^2) + D_p0 / (2 N) + g^2 cos^2 alpha (1 - r2^2) D_db / (4 N)``
  (our derivation gives the same). For (27), (28) see :func:`closed_form_accuracy` (our derivation
  for this estimator) and :func:`source_accuracy` (our reading of the printed formulas).
* (29) for gyros: ``D_da -> D_dchi + D_dphi``, ``D_thy -> D_thy sin^2 phi + D_dpsi cos^2 phi``
  (:meth:`~vgrav.surveys.fixture_model.FixtureErrors.equivalent`).
"""

from __future__ import annotations

import math

import numpy as np

from vgrav.surveys.fixture_model import BlockParameters, FixtureDesign, FixtureErrors

__all__ = [
    "accuracy_summary",
    "closed_form_accuracy",
    "perp_eigen",
    "quantile_95",
    "source_accuracy",
]

def _prob_norm2d_below(x, lam1, lam2, n_nodes: int = 96):
    """P(|v| <= x) for zero-mean 2-D Gaussians with covariance eigenvalues lam1 <= lam2.

    ``P = int_{-pi/2}^{pi/2} phi(a sin t) erf(x cos t / sqrt(2 lam1)) a cos t dt``,
    ``a = x / sqrt(lam2)`` (condition on the larger component; z = a sin t removes the square
    root at the ends). Gauss-Legendre; exact limits for lam1 = 0.
    """
    from scipy.special import erf

    lo = np.minimum(lam1, lam2)[..., None]
    hi = np.maximum(np.maximum(lam1, lam2), 1e-300)[..., None]
    node, weight = np.polynomial.legendre.leggauss(n_nodes)
    t = 0.5 * np.pi * node
    a = x / np.sqrt(hi)
    with np.errstate(divide="ignore"):
        arg = np.where(lo > 0, x * np.cos(t) / np.sqrt(2.0 * np.where(lo > 0, lo, 1.0)), np.inf)
    z = a * np.sin(t)
    f = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi) * erf(arg) * a * np.cos(t)
    return 0.5 * np.pi * np.sum(f * weight, axis=-1)


def quantile_95(kind: str, var, *, p: float = 0.95) -> float:
    """The value exceeded with probability 1 - p by the pooled error of several sensors.

    ``kind="scalar"``: ``var`` (M,) variances of zero-mean Gaussian scalars, the quantile of
    ``|x|`` over the equal mixture. ``kind="angle"``: ``var`` (M, 2) covariance eigenvalues of the
    axis error (two components perpendicular to the axis), the quantile of the error angle.
    """
    from scipy.optimize import brentq
    from scipy.special import erf

    var = np.asarray(var, dtype=float)
    if var.size == 0 or not np.all(np.isfinite(var)):
        raise ValueError(f"quantile_95: variances must be finite, got {var!r}")
    if kind == "scalar":
        sig = np.sqrt(np.maximum(var, 1e-300))

        def cdf(x):
            return float(np.mean(erf(x / (np.sqrt(2.0) * sig))))
        hi = 10.0 * float(np.max(sig))
    elif kind == "angle":
        lam = np.maximum(var, 1e-300)

        def cdf(x):
            return float(np.mean(_prob_norm2d_below(x, lam[:, 0], lam[:, 1])))
        hi = 10.0 * float(np.sqrt(np.max(lam.sum(axis=1))))
    else:
        raise ValueError(f"kind must be 'scalar' or 'angle', got {kind!r}")
    hi = max(hi, 1e-300)
    while cdf(hi) < p:      # a mixture with one wide component: widen the bracket
        hi *= 4.0
    return brentq(lambda x: cdf(x) - p, 0.0, hi, xtol=hi * 1e-10)


def perp_eigen(cov_e: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Two largest eigenvalues of the axis covariance projected perpendicular to the axis."""
    proj = np.eye(3) - np.outer(axis, axis)
    lam = np.linalg.eigvalsh(proj @ cov_e @ proj)
    return lam[1:]


def accuracy_summary(covariance: np.ndarray, params: BlockParameters,
                     design: FixtureDesign) -> dict[str, np.ndarray | float]:
    """Per-sensor sigmas and pooled 95 % errors from a covariance of [K, e, a1, a3].

    Returns sigma_bias (input units), sigma_scale (relative), sigma_align (rad, rms angle),
    sigma_nonlinearity, and the pooled 95 % values bias_95, scale_95, align_95.
    """
    axis_p = params.axes @ design.block_to_fixture.T
    lam = np.array([perp_eigen(c[1:4, 1:4], e) for c, e in zip(covariance, axis_p, strict=True)])
    var_b = covariance[:, 4, 4]
    var_k = covariance[:, 0, 0] / params.scale**2
    return {
        "sigma_bias": np.sqrt(var_b),
        "sigma_scale": np.sqrt(var_k),
        "sigma_align": np.sqrt(lam.sum(axis=1)),
        "sigma_nonlinearity": np.sqrt(covariance[:, 5, 5]),
        "bias_95": quantile_95("scalar", var_b),
        "scale_95": quantile_95("scalar", var_k),
        "align_95": quantile_95("angle", lam),
    }


def closed_form_accuracy(design: FixtureDesign, errors: FixtureErrors, axis_p: np.ndarray, *,
                         scale: float | np.ndarray = 1.0) -> dict[str, np.ndarray]:
    """Our closed-form variances for the uniform design (8), a3 not estimated.

    Derived to first order for this estimator (docs/calibration.md) with ``r = e_P``,
    ``c = cos alpha``, ``s = sin alpha``, ``G = |n|``, ``D_e = D_thx + D_da`` (gyros: (29)),
    ``D_u`` the white reading variance in input units::

        D a1   = D_u / (2N) + G^2 c^2 (1 - r2^2) D_db / (4N)                          (26)
        D K/K^2 = D_e [(1 - r2^2) tan a - r2^2 cot a]^2
                + D_db / (4N) [(1 - r2^2)^2 + r2^2 (1 - r2^2) cot^2 a]
                + D_u / (N G^2) [(1 - r2^2) / c^2 + r2^2 / (2 s^2)]                   (27)
        D th   = D_e r2^2 (1 - r2^2) (tan^2 a + cot^2 a + 2)
                + D_db (1 - r2^2) / (4N) [3 + r2^2 + (1 - r2^2) cot^2 a]
                + D_u / (N G^2) [(1 + r2^2) / c^2 + (1 - r2^2) / (2 s^2)]             (28)

    ``theta_y`` (and the gyro's meridian error) cancel between the two block orientations to first
    order. ``D th`` is the variance of the total error angle of the axis. An error of the assumed
    magnitude ``|n|`` (the site gravity) adds its relative variance to ``D K/K^2`` whole.

    Returns bias (input units^2), scale (relative^2), align (rad^2), each (M,).
    """
    r = np.atleast_2d(np.asarray(axis_p, dtype=float))
    r2 = r[:, 1] ** 2
    n = design.n_turns
    a = design.alpha
    c, s, t = math.cos(a), math.sin(a), math.tan(a)
    g = design.magnitude
    d_thx, d_da, _ = errors.equivalent(design.kind, design.latitude)
    d_e = d_thx + d_da
    d_b = errors.delta_beta**2
    d_u = errors.reading_variance(scale, design.duration) / np.asarray(scale, dtype=float) ** 2
    bias = d_u / (2 * n) + g**2 * c**2 * (1 - r2) * d_b / (4 * n)
    k = (d_e * ((1 - r2) * t - r2 / t) ** 2
         + d_b / (4 * n) * ((1 - r2) ** 2 + r2 * (1 - r2) / t**2)
         + d_u / (n * g**2) * ((1 - r2) / c**2 + r2 / (2 * s**2))
         + errors.magnitude**2)
    th = (d_e * r2 * (1 - r2) * (t**2 + 1 / t**2 + 2)
          + d_b * (1 - r2) / (4 * n) * (3 + r2 + (1 - r2) / t**2)
          + d_u / (n * g**2) * ((1 + r2) / c**2 + (1 - r2) / (2 * s**2)))
    return {"bias": bias, "scale": k, "align": th}


def source_accuracy(design: FixtureDesign, errors: FixtureErrors, axis_p: np.ndarray, *,
                    scale: float | np.ndarray = 1.0) -> dict[str, np.ndarray]:
    """Our reading of the source's printed (26)-(28) with (29) (docs/calibration.md).

    (26) as in :func:`closed_form_accuracy`. (27): the instrument terms as printed, reading the
    first bracket as ``(1 - r2^2)^2 tan^2 a`` (a lost square; without it the term is not a
    perfect square and can go negative); the printed noise term is illegible, ours is used.
    (28): the printed ``D_e``, ``D_thy`` and ``D_db`` terms, reading the last as
    ``D_db/(2N) [(1 - r2^2) cot^2 a / 2 + (1 - r2^2)(3 + r2^2) - 2 r1^2 r3^2]``; noise term ours.
    """
    r = np.atleast_2d(np.asarray(axis_p, dtype=float))
    r1s, r2, r3s = r[:, 0] ** 2, r[:, 1] ** 2, r[:, 2] ** 2
    n = design.n_turns
    a = design.alpha
    c, s, t = math.cos(a), math.sin(a), math.tan(a)
    g = design.magnitude
    d_thx, d_da, d_thy = errors.equivalent(design.kind, design.latitude)
    d_e = d_thx + d_da
    d_b = errors.delta_beta**2
    d_u = errors.reading_variance(scale, design.duration) / np.asarray(scale, dtype=float) ** 2
    bias = d_u / (2 * n) + g**2 * c**2 * (1 - r2) * d_b / (4 * n)
    k = (d_e * ((1 - r2) ** 2 * t**2 + r2 * (r2 / t**2 - 2 * (1 - r2)))
         + d_b / (2 * n) * ((1 - r2) ** 2 + r2 * (1 - r2) / t**2 + 2 * r1s * r3s)
         + d_u / (n * g**2) * ((1 - r2) / c**2 + r2 / (2 * s**2)))
    th = (d_e * r2 * (1 - r2) * (t**2 + 1 / t**2 + 2) + d_thy / c**2 * (1 - r2)
          + d_b / (2 * n) * (0.5 * (1 - r2) / t**2 + (1 - r2) * (3 + r2) - 2 * r1s * r3s)
          + d_u / (n * g**2) * ((1 + r2) / c**2 + (1 - r2) / (2 * s**2)))
    return {"bias": bias, "scale": k, "align": th}
