"""Sea pressure to depth (TEOS-10) and the water-layer gravity gradient.

Depth here is metres below the instantaneous sea surface, positive down (SURVEY_FORMAT.md).
"""

from __future__ import annotations

import math

import numpy as np

from vgrav.factors.earth.ellipsoids import G_NEWTON

__all__ = ["pressure_to_depth", "water_layer_dg", "water_layer_gradient"]


def pressure_to_depth(p_dbar, lat) -> np.ndarray:
    """Depth below the sea surface from sea pressure, TEOS-10 (``gsw.z_from_p``).

    Parameters
    ----------
    p_dbar : array_like
        *Sea* pressure, dbar: absolute pressure minus the atmospheric 10.1325 dbar, i.e. zero at
        the sea surface (what ``[depth] quantity = "pressure"`` files hold).
    lat : array_like
        Latitude, degrees (local gravity enters through it).

    Returns
    -------
    depth : ndarray
        m, positive down: ``-gsw.z_from_p(p, lat)``. gsw integrates the hydrostatic equation
        for the standard ocean (SA = 35.16504 g/kg, CT = 0 degC) with the 75-term TEOS-10
        specific volume; about 990.8 m at 1000 dbar and 30 degrees. A real water column
        differs by its dynamic height anomaly divided by gravity (decimetres at 1000 m), which
        the pressure-port lever arm and the depth factor's noise absorb. NaN stays NaN.
    """
    import gsw

    p = np.asarray(p_dbar, dtype=float)
    lat = np.asarray(lat, dtype=float)
    bad = np.abs(lat) > 90.0
    if np.any(bad):
        raise ValueError(f"latitude must lie in [-90, 90] degrees, got {float(lat[bad].flat[0])!r}")
    return -np.asarray(gsw.z_from_p(p, lat), dtype=float)


def water_layer_gradient(rho_w: float) -> float:
    """Change of the gravity disturbance per metre of depth, relative to free air.

    Parameters
    ----------
    rho_w : float
        Sea-water density, kg/m^3 (``survey.water_density``, typically 1027).

    Returns
    -------
    float
        d(dg)/d(depth) = -4 pi G rho_w, in s^-2 (m/s^2 per metre of depth; divide by
        :data:`~vgrav.factors.earth.ellipsoids.MGAL` for mGal/m): -8.614e-7 s^-2 = -0.08614 mGal/m
        for 1027 kg/m^3.

    Notes
    -----
    Sign convention: the disturbance dg = |g| - |gamma| measured by a vehicle at ``depth`` is
    ``dg(depth) = dg(d0) + water_layer_gradient(rho_w) * (depth - d0)``, i.e. it *decreases*
    with depth. Normal gravity gamma (a harmonic field, the free-air case) grows downwards by
    about 0.3086 mGal/m, but true gravity under water grows only by 0.3086 - 0.0861 mGal/m: by
    Poisson's equation the vertical gradient in matter of density rho differs from the
    free-air one by 4 pi G rho (the Bouguer slab: going down by dz moves a layer of water of
    thickness dz from below the point, pulling down with 2 pi G rho dz, to above it, pulling
    up with the same). This is the infinite-slab (horizontal layer) approximation; it changes
    dg only, not the horizontal components.
    """
    rho = float(rho_w)
    if not (math.isfinite(rho) and rho > 0.0):
        raise ValueError(f"water density must be a positive number of kg/m^3, got {rho_w!r}")
    return -4.0 * math.pi * G_NEWTON * rho


def water_layer_dg(depth, reference_depth, rho_w: float) -> np.ndarray:
    """dg at ``depth`` minus dg at ``reference_depth`` from the water layer between them, m/s^2.

    ``water_layer_gradient(rho_w) * (depth - reference_depth)``: negative when the vehicle is
    deeper than the reference (map) depth. Depths in m, positive down.
    """
    return water_layer_gradient(rho_w) * (
        np.asarray(depth, dtype=float) - np.asarray(reference_depth, dtype=float)
    )
