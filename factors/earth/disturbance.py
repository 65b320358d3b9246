"""Gravity disturbance vector <-> (dg, xi, eta), with the sign conventions of SURVEY_FORMAT.md.

Definitions (SURVEY_FORMAT.md, "Gravity disturbance vector"):

- delta_g = g - gamma, both at the same point and both including the centrifugal acceleration,
  given in the local east-north-up frame of the ellipsoid normal, m/s^2;
- dg = |g| - |gamma| (products in mGal);
- xi, eta (products in arcsec): positive when the plumb-line zenith lies north (xi) or east (eta)
  of the normal direction, defined by delta_g_north = -|gamma| xi and
  delta_g_east = -|gamma| eta (angles in radians).

What is exact and what is linearised:

- ``dg`` is exact: |gamma + delta_g| - |gamma| evaluated without cancellation; it includes the
  second-order contribution of the horizontal disturbance (|delta_g_h|^2 / (2|gamma|), 1.2e-5 mGal
  for 10 arcsec).
- ``xi`` and ``eta`` are *defined* linearly by the two relations above, so both directions of the
  conversion are exact inverses of each other. As angles they are the deflection of the plumb
  line -g from the direction of normal gravity -gamma at the point to first order: the exact
  angle differs by a relative O(|delta_g| / |gamma|) (1e-5 for 100 mGal). Normal gravity itself
  tilts away from the ellipsoid normal off the surface (0.5" at 3000 m depth at 45 deg); that
  tilt belongs to gamma and is not part of xi, eta.
- The inverse recovers the vertical component from dg exactly (the downward root of
  |gamma + delta_g| = |gamma| + dg), not from the linear delta_g_up = -dg.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL

__all__ = ["components_to_disturbance", "disturbance_to_components"]


def _check_vec(name: str, v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (..., 3) (east, north, up), got {v.shape}")
    return v


def disturbance_to_components(dgv_enu, gamma_enu) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Disturbance vector to (dg, xi, eta).

    Parameters
    ----------
    dgv_enu : array_like, shape (..., 3)
        delta_g = g - gamma, (east, north, up), m/s^2.
    gamma_enu : array_like, shape (..., 3)
        Normal gravity vector at the same points, (east, north, up), m/s^2 (up about -9.8),
        e.g. from :func:`vgrav.factors.earth.normal_gravity.normal_gravity_enu`.

    Returns
    -------
    dg : ndarray
        |g| - |gamma|, mGal (exact).
    xi, eta : ndarray
        -delta_g_north / |gamma| and -delta_g_east / |gamma|, arcsec.
    """
    dgv = _check_vec("dgv_enu", dgv_enu)
    gamma = _check_vec("gamma_enu", gamma_enu)
    dgv, gamma = np.broadcast_arrays(dgv, gamma)
    gamma_mag = np.linalg.norm(gamma, axis=-1)
    # |g| - |gamma| = (|g|^2 - |gamma|^2) / (|g| + |gamma|) = (2 gamma.dgv + |dgv|^2) / (...)
    g_mag = np.linalg.norm(gamma + dgv, axis=-1)
    num = np.sum(dgv * (2.0 * gamma + dgv), axis=-1)
    dg = num / (g_mag + gamma_mag) / MGAL
    xi = -dgv[..., 1] / gamma_mag / ARCSEC
    eta = -dgv[..., 0] / gamma_mag / ARCSEC
    return dg, xi, eta


def components_to_disturbance(dg, xi, eta, gamma_enu) -> np.ndarray:
    """(dg, xi, eta) to the disturbance vector: the exact inverse of the forward conversion.

    Parameters
    ----------
    dg : array_like
        |g| - |gamma|, mGal.
    xi, eta : array_like
        Deflection components, arcsec (north, east; see the module docstring).
    gamma_enu : array_like, shape (..., 3)
        Normal gravity vector, (east, north, up), m/s^2, with a downward up component.

    Returns
    -------
    dgv_enu : ndarray, shape (..., 3)
        delta_g = g - gamma, (east, north, up), m/s^2.
    """
    gamma = _check_vec("gamma_enu", gamma_enu)
    dg = np.asarray(dg, dtype=float) * MGAL
    xi = np.asarray(xi, dtype=float) * ARCSEC
    eta = np.asarray(eta, dtype=float) * ARCSEC
    gamma_mag = np.linalg.norm(gamma, axis=-1)
    dg, xi, eta, gamma_mag = np.broadcast_arrays(dg, xi, eta, gamma_mag)
    gamma = np.broadcast_to(gamma, (*gamma_mag.shape, 3))
    if np.any(gamma[..., 2] >= 0.0):
        raise ValueError("gamma_enu must point down (negative up component)")
    d_e = -gamma_mag * eta
    d_n = -gamma_mag * xi
    g_mag = gamma_mag + dg
    g_e = gamma[..., 0] + d_e
    g_n = gamma[..., 1] + d_n
    vert2 = g_mag * g_mag - g_e * g_e - g_n * g_n
    if np.any(vert2 <= 0.0):
        raise ValueError("no gravity vector has this magnitude and these horizontal components")
    # d_u = g_u - gamma_u with g_u = -sqrt(vert2); written as a ratio to avoid cancellation:
    # vert2 - gamma_u^2 = dg (2|gamma| + dg) - (2 gamma_h . d_h + |d_h|^2)
    num = dg * (2.0 * gamma_mag + dg) - (
        d_e * (2.0 * gamma[..., 0] + d_e) + d_n * (2.0 * gamma[..., 1] + d_n)
    )
    d_u = -num / (np.sqrt(vert2) - gamma[..., 2])
    return np.stack([d_e, d_n, d_u], axis=-1)
