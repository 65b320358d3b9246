"""Prior knowledge of the field on the product surface: a reference field (SURVEY_FORMAT v1.1).

A global gravity model evaluated on the map surface, an altimetry grid or an earlier survey's
map.csv gives dg, xi, eta at points ``p_r`` with 1-sigma errors that are correlated over
``length`` metres. It is information, not truth: rows on the field model's sources and level::

    r_c = L_c^-1 (A_c(p_r) [s; c] + o_c - y_c)        per component c (up, north, east)

``A`` maps the sources and the level to the disturbance at the points (their own east, north,
up), ``o`` the water layer at the reference depth (up only), ``y`` the reference values as
disturbance components (``up = -dg``, ``north = -|gamma| xi``, ``east = -|gamma| eta``), and
``L_c`` the Cholesky factor of the errors' covariance ``sigma_i sigma_j exp(-d_ij / length)``:
exponentially correlated errors whiten exactly, so many points of one smooth model carry about
the information of its correlation cells, not of its points. The rows are linear.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import L, Q

__all__ = ["reference_field_families"]


def reference_field_families(a_src: np.ndarray, a_level: np.ndarray, offset: np.ndarray,
                             observed: np.ndarray, sigma: np.ndarray, xy: np.ndarray,
                             length: float) -> list[FactorFamily]:
    """One family per component with data: a single whitened row block over all its points.

    Parameters
    ----------
    a_src, a_level : (n, 3, n_src), (n, 3, n_level)
        The points' disturbance (their own east, north, up; mGal) per source strength and per
        level parameter.
    offset : (n, 3)
        Known part of the disturbance at the points (the water layer), mGal.
    observed : (n, 3)
        Reference values as disturbance components east, north, up (mGal), NaN where a
        component is not given.
    sigma : (n, 3)
        Their 1-sigma errors (mGal).
    xy : (n, 2)
        Projected positions (m), for the error correlation.
    length : float
        Correlation length of the errors (m).
    """
    fams = []
    amat = np.concatenate([a_src, a_level], axis=2)
    n_src = a_src.shape[2]
    names = {0: "east", 1: "north", 2: "up"}
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    for c in (2, 1, 0):
        use = np.isfinite(observed[:, c]) & np.isfinite(sigma[:, c]) & (sigma[:, c] > 0)
        if not use.any():
            continue
        idx = np.flatnonzero(use)
        s = sigma[idx, c]
        cov = s[:, None] * s[None, :] * np.exp(-dist[np.ix_(idx, idx)] / float(length))
        chol = np.linalg.cholesky(cov)
        a = np.linalg.solve(chol, amat[idx, c, :])  # (m, n_src + n_level)
        y = np.linalg.solve(chol, observed[idx, c] - offset[idx, c])
        j_q = a[None, :, :n_src]
        j_l = a[None, :, n_src:]

        def evaluate(est, a=a, y=y, j_q=j_q, j_l=j_l) -> Linearization:
            x = np.r_[est.sources, est.level]
            return Linearization(residual=(a @ x - y)[None], jacobians=[j_q, j_l])

        fams.append(FactorFamily(name=f"reference_{names[c]}",
                                 keys=stack_keys([Q(0)], [L(0)]), evaluate=evaluate))
    return fams
