"""Gravity tie: the vehicle at rest at a point of known absolute gravity.

For every IMU interval k inside the stationary period, the magnitude of gravity at the IMU
reference point (gravitation variable plus the centrifugal acceleration at the position, tide
removed: absolute gravity values are tide-free) equals the tie value::

    g_vec = g_k - u_up tide_k + Omega^2 (x, y, 0)
    r = (|g_vec| - g_tie) / (sigma_tie sqrt(n_intervals))

The sigma is inflated by sqrt(n) so that the n rows of one tie carry the information of a single
tie measurement; the vehicle's zero velocity and known position are separate built-in priors.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import G, X

__all__ = ["gravity_tie_family"]


def gravity_tie_family(intervals: np.ndarray, gravity_tie: float, sigma: float,
                       omega: float, tide_up_e: np.ndarray) -> FactorFamily:
    """Rows for the intervals of one tie.

    Parameters
    ----------
    intervals : int array (n,)
    gravity_tie : float
        Absolute gravity at the IMU reference point (m/s^2).
    sigma : float
        1-sigma of the tie (m/s^2).
    omega : float
        Earth rotation rate (rad/s).
    tide_up_e : array (n, 3)
        Tide vector (m/s^2, ECEF: tide value times the up unit vector) at each interval.
    """
    k = np.asarray(intervals, int)
    n = k.size
    inv = 1.0 / (float(sigma) * np.sqrt(n))
    cent = np.diag([omega**2, omega**2, 0.0])
    tide = np.asarray(tide_up_e, float)

    def evaluate(est) -> Linearization:
        p = est.pos_e[k]
        g_vec = est.grav_e[k] - tide + p @ cent
        mag = np.linalg.norm(g_vec, axis=1)
        unit = g_vec / mag[:, None]
        r = ((mag - gravity_tie) * inv)[:, None]
        j_g = (unit * inv)[:, None, :]
        j_pose = np.zeros((n, 1, 6))
        j_pose[:, 0, 3:] = np.einsum("ni,ij,njk->nk", unit, cent, est.rot_eb[k]) * inv
        return Linearization(residual=r, jacobians=[j_g, j_pose])

    return FactorFamily(name="gravity_tie", keys=stack_keys(G(k), X(k)), evaluate=evaluate)
