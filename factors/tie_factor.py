"""Gravity tie: the vehicle at rest at a point of known absolute gravity.

For every IMU interval k inside the stationary period, the magnitude of gravity at the IMU
reference point (gravitation variable plus the centrifugal acceleration at the position, tide
removed: absolute gravity values are tide-free) equals the tie value::

    g_vec = g_k - u_up tide_k + Omega^2 (x, y, 0)
    r = (|g_vec| - g_tie) / (sigma_tie sqrt(n_intervals))

The sigma is inflated by sqrt(n) so that the n rows of one tie carry the information of a single
tie measurement; the vehicle's zero velocity and known position are separate built-in priors.
A tie may also give the deflection of the vertical at its point (:func:`deflection_tie_family`).
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef, normal_gravity_gradient_ecef
from vgrav.factors.state import G, X

__all__ = ["deflection_tie_family", "gravity_tie_family"]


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


def deflection_tie_family(intervals: np.ndarray, xi: float, eta: float, sigma: float,
                          ellipsoid, tide_up_e: np.ndarray) -> FactorFamily:
    """Rows for the intervals of one tie with a known deflection of the vertical.

    The horizontal disturbance at the tie point (gravitation variable minus normal gravitation,
    tide removed; the centrifugal parts of g and gamma are equal and cancel) equals the one the
    tie's deflection implies (``delta_g_east = -|gamma| eta``, ``delta_g_north = -|gamma| xi``,
    SURVEY_FORMAT.md)::

        d = E_h(p)^T (g_k - u_up tide_k - gamma_grav(p))
        r = (d - (-|gamma| eta, -|gamma| xi)) / (|gamma| sigma sqrt(n_intervals))

    Without it the absolute level of both deflections is not observable: a constant tilt of the
    platform and a constant deflection give the same specific force (only their difference is
    seen), so the level would rest on the loose attitude prior.

    Parameters
    ----------
    intervals : int array (n,)
    xi, eta : float
        Deflection at the tie point (rad).
    sigma : float
        1-sigma of each component (rad).
    ellipsoid : Ellipsoid
    tide_up_e : array (n, 3)
        Tide vector (m/s^2, ECEF) at each interval.
    """
    k = np.asarray(intervals, int)
    n = k.size
    tide = np.asarray(tide_up_e, float)

    def evaluate(est) -> Linearization:
        p = est.pos_e[k]
        lat, lon, _ = ecef_to_geodetic(p, ellipsoid)
        e_h = enu_to_ecef_matrix(lat, lon)[:, :, :2]  # (n, 3, 2): east, north columns
        gam = normal_gravity_ecef(p, ellipsoid, centrifugal=False)
        gam_mag = np.linalg.norm(normal_gravity_ecef(p, ellipsoid), axis=1)
        inv = 1.0 / (gam_mag * float(sigma) * np.sqrt(n))
        d = np.einsum("nij,ni->nj", e_h, est.grav_e[k] - tide - gam)
        expect = -gam_mag[:, None] * np.array([eta, xi])[None, :]
        r = (d - expect) * inv[:, None]
        j_g = np.transpose(e_h, (0, 2, 1)) * inv[:, None, None]
        grad = normal_gravity_gradient_ecef(p, ellipsoid, centrifugal=False)
        j_pose = np.zeros((n, 2, 6))
        # the frame's rotation with p acts on d (about 1e-4 m/s^2) only: 2e-11 per metre, dropped
        j_pose[:, :, 3:] = -np.einsum("nij,nik,nkl->njl", e_h, grad, est.rot_eb[k]) * inv[:, None,
                                                                                          None]
        return Linearization(residual=r, jacobians=[j_g, j_pose])

    return FactorFamily(name="deflection_tie", keys=stack_keys(G(k), X(k)), evaluate=evaluate)
