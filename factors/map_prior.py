"""Prior of the disturbance map: smoothness and the curl-free coupling of the horizontal parts.

The map is the disturbance vector (east, north, up; mGal) on the nodes of a regular grid at the
reference surface. Its prior has three parts:

- *Smoothness*: neighbouring nodes differ by a zero-mean amount with sigma ``sigma_diff``
  (per component, mGal per grid step): a first-order random-walk field, the discrete analogue
  of a Gauss-Markov field at distances well below its correlation length.
- *Curl-free*: the horizontal disturbance is the gradient of the disturbing potential, so
  d(east)/dy = d(north)/dx. Per cell, with the central-difference stencil on its four nodes::

      r = [(E_NW + E_NE - E_SW - E_SE) - (N_SE + N_NE - N_SW - N_NW)] / 2 / sigma_curl

  (mGal per grid step; ``sigma_curl`` small compared with ``sigma_diff``).
- *Absolute*: a weak zero-mean prior (``sigma_abs``) so that nodes far from every track stay
  defined and their sigmas honest (they come out near ``sigma_abs``), added by the caller as
  built-in ``PriorFactorVector``.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.grid import MapGrid
from vgrav.factors.state import M

__all__ = ["curl_family", "curvature_family", "smoothness_family"]


def smoothness_family(grid: MapGrid, sigma_diff: np.ndarray) -> FactorFamily:
    """First differences of all three components between x- and y-neighbours."""
    idx = np.arange(grid.n_nodes).reshape(grid.ny, grid.nx)
    a = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    b = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    inv = 1.0 / np.asarray(sigma_diff, float)
    n = a.size
    j_a = np.broadcast_to(np.diag(inv), (n, 3, 3))
    j_b = -j_a

    def evaluate(est) -> Linearization:
        r = (est.map_enu[a] - est.map_enu[b]) * inv
        return Linearization(residual=r, jacobians=[j_a, j_b])

    return FactorFamily(name="map_smoothness", keys=stack_keys(M(a), M(b)), evaluate=evaluate)


def curvature_family(grid: MapGrid, sigma_curvature: np.ndarray) -> FactorFamily:
    """Second differences ``m_a - 2 m_b + m_c`` of all three components along x and y.

    A field from sources well below the map is smooth at the grid scale: its second
    differences are much smaller than its first, so between lines this prior interpolates
    (nearly linearly) where the first-difference one only spreads the neighbours' values.
    """
    idx = np.arange(grid.n_nodes).reshape(grid.ny, grid.nx)
    a = np.concatenate([idx[:, :-2].ravel(), idx[:-2, :].ravel()])
    b = np.concatenate([idx[:, 1:-1].ravel(), idx[1:-1, :].ravel()])
    c = np.concatenate([idx[:, 2:].ravel(), idx[2:, :].ravel()])
    inv = 1.0 / np.asarray(sigma_curvature, float)
    n = a.size
    j_a = np.broadcast_to(np.diag(inv), (n, 3, 3))
    j_b = -2.0 * j_a

    def evaluate(est) -> Linearization:
        r = (est.map_enu[a] - 2.0 * est.map_enu[b] + est.map_enu[c]) * inv
        return Linearization(residual=r, jacobians=[j_a, j_b, j_a])

    return FactorFamily(name="map_curvature", keys=stack_keys(M(a), M(b), M(c)),
                        evaluate=evaluate)


def curl_family(grid: MapGrid, sigma_curl: float) -> FactorFamily:
    """Curl-free condition of the horizontal components on every cell."""
    idx = np.arange(grid.n_nodes).reshape(grid.ny, grid.nx)
    sw, se = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    nw, ne = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    n = sw.size
    s = 0.5 / float(sigma_curl)
    # coefficient of (E, N, U) of each corner
    coef = {"sw": np.array([-1.0, 1.0, 0.0]), "se": np.array([-1.0, -1.0, 0.0]),
            "nw": np.array([1.0, 1.0, 0.0]), "ne": np.array([1.0, -1.0, 0.0])}
    corners = [("sw", sw), ("se", se), ("nw", nw), ("ne", ne)]
    jacs = [np.broadcast_to(s * coef[name][None, :], (n, 1, 3)) for name, _ in corners]

    def evaluate(est) -> Linearization:
        r = np.zeros(n)
        for name, nodes in corners:
            r += est.map_enu[nodes] @ coef[name]
        return Linearization(residual=(s * r)[:, None], jacobians=jacs)

    keys = stack_keys(*(M(nodes) for _, nodes in corners))
    return FactorFamily(name="map_curl", keys=keys, evaluate=evaluate)
