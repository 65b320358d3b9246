"""The exact normal gravity field of a level ellipsoid, as a vector, and its gradient.

The normal potential of the level ellipsoid (Somigliana-Pizzetti field) in ellipsoidal-harmonic
coordinates (u, beta, lambda) is, Heiskanen & Moritz (1967), *Physical Geodesy*, eqs. (2-61),
(2-62), (2-126):

    U(u, beta) = GM/E atan(E/u) + (omega^2 a^2 / 2) (q(u)/q0) (sin^2 beta - 1/3)
                 + (omega^2 / 2) (u^2 + E^2) cos^2 beta,

    q(u) = ((1 + 3 u^2/E^2) atan(E/u) - 3 u/E) / 2,     q0 = q(b),

with E the linear eccentricity. The last term is the centrifugal potential
(omega^2/2)(x^2 + y^2); the first two are the gravitation V. The same construction underlies
GeographicLib's ``NormalGravity`` class (Karney), which was used for the reference values in the
tests; this module is an independent implementation that works in Cartesian ECEF coordinates:

    z = u sin(beta),  x^2 + y^2 = (u^2 + E^2) cos^2(beta),
    u^2 = s = (t + sqrt(t^2 + 4 E^2 z^2)) / 2,   t = x^2 + y^2 + z^2 - E^2,

so that V = A(u) + B(u) z^2 with A = GM/E atan(E/u) - k q(u)/3, B = k q(u)/u^2,
k = omega^2 a^2/(2 q0). The gradient and the Hessian follow by the chain rule through the
explicit s(x, y, z); no iteration and no series in the flattening are involved, so the field is
exact (to rounding) at any point outside the focal disc, above or below the ellipsoid surface
(under water the expression is the harmonic continuation of the exterior field, as in
GeographicLib). q and its derivatives are summed as power series in E/u where E/u < 0.5 (the
closed forms lose digits by cancellation there), and from the closed forms otherwise.

Sign convention: gravity g = grad U points down (towards the Earth); ``normal_gravity_enu``
therefore has a negative up component, about -9.8 m/s^2.
"""

from __future__ import annotations

import math

import numpy as np

from vgrav.factors.ellipsoids import Ellipsoid
from vgrav.factors.geodesy import geodetic_to_ecef, resolve_ellipsoid

__all__ = [
    "FIXTURE_W0_SQUARED",
    "fixture_gravity",
    "normal_gravity_ecef",
    "normal_gravity_enu",
    "normal_gravity_gradient_ecef",
    "normal_gravity_magnitude",
]

#: Below this E/u the series for q(u) is used (it converges like (E/u)^2 per term).
_SERIES_MAX_X = 0.5
#: Series truncation: stop when (E/u)^(2K) falls below this relative size.
_SERIES_TOL = 1e-18


def _q_series(x: np.ndarray, x2_max: float, *, second: bool):
    """q, dq/dx (and d2q/dx2) at x = E/u < 0.5 by the power series of q.

    q(x) = ((1 + 3/x^2) atan x - 3/x)/2 = sum_{k>=1} (-1)^(k+1) 2k / ((2k+1)(2k+3)) x^(2k+1).
    """
    n_terms = 2
    if x2_max > 0.0:
        n_terms = max(2, math.ceil(math.log(_SERIES_TOL) / math.log(x2_max)))
    x2 = x * x
    # Horner in x^2 from the highest term down (k = n_terms .. 1).
    s_q = np.zeros_like(x)
    s_qx = np.zeros_like(x)
    s_qxx = np.zeros_like(x) if second else None
    for k in range(n_terms, 0, -1):
        sign = 1.0 if k % 2 == 1 else -1.0
        c_qx = sign * 2.0 * k / (2.0 * k + 3.0)
        s_q *= x2
        s_q += c_qx / (2.0 * k + 1.0)
        s_qx *= x2
        s_qx += c_qx
        if second:
            s_qxx *= x2
            s_qxx += c_qx * 2.0 * k
    # q = x^3 s_q(x^2), q_x = x^2 s_qx(x^2), q_xx = x s_qxx(x^2)
    s_qx *= x2
    s_q *= x2
    s_q *= x
    if second:
        s_qxx *= x
    return s_q, s_qx, s_qxx


def _q_closed(x: np.ndarray, *, second: bool):
    """q, dq/dx (and d2q/dx2) at x = E/u from the closed forms (used for x >= 0.5)."""
    at = np.arctan(x)
    inv = 1.0 / x
    inv2 = inv * inv
    one_x2 = 1.0 + x * x
    q = 0.5 * ((1.0 + 3.0 * inv2) * at - 3.0 * inv)
    q_x = 0.5 * (-6.0 * inv2 * inv * at + (1.0 + 3.0 * inv2) / one_x2 + 3.0 * inv2)
    q_xx = None
    if second:
        q_xx = 0.5 * (
            18.0 * inv2 * inv2 * at
            - 12.0 * inv2 * inv / one_x2
            - 2.0 * x * (1.0 + 3.0 * inv2) / one_x2**2
            - 6.0 * inv2 * inv
        )
    return q, q_x, q_xx


def _q_functions(x: np.ndarray, *, second: bool = True):
    """q, dq/dx and d2q/dx2 at x = E/u > 0: series below 0.5, closed forms above."""
    small = x < _SERIES_MAX_X
    if np.all(small):
        return _q_series(x, float(np.max(x, initial=0.0)) ** 2, second=second)
    if not np.any(small):
        return _q_closed(x, second=second)
    out = [np.empty_like(x), np.empty_like(x), np.empty_like(x) if second else None]
    xs = x[small]
    parts_small = _q_series(xs, float(np.max(xs)) ** 2, second=second)
    parts_big = _q_closed(x[~small], second=second)
    for o, a, b in zip(out, parts_small, parts_big, strict=True):
        if o is not None:
            o[small] = a
            o[~small] = b
    return tuple(out)


class _Field:
    """Intermediate quantities of the normal field at ECEF points (shared by value/gradient).

    Works on the three coordinate arrays separately (component-wise arithmetic is several
    times faster in numpy than (..., 3, 3) broadcasting for millions of points).
    """

    def __init__(self, r_e: np.ndarray, ell: Ellipsoid, *, hessian: bool) -> None:
        x = r_e[..., 0]
        y = r_e[..., 1]
        z = r_e[..., 2]
        big_e = ell.linear_eccentricity
        e_sq = big_e * big_e
        zz = z * z
        t = x * x + y * y + zz - e_sq
        d = np.sqrt(t * t + 4.0 * e_sq * zz)
        s = 0.5 * (t + d)
        neg = t < 0.0
        if np.any(neg):
            # s = u^2 without cancellation when t < 0 (points within E of the centre).
            s[neg] = 2.0 * e_sq * zz[neg] / (d[neg] - t[neg])
        if np.any(~(s > 0.0) & np.isfinite(s)):
            raise ValueError(
                "normal gravity is undefined on the focal disc (u = 0) of the ellipsoid; "
                "a point passed is within the focal disc, near the Earth's centre"
            )
        u = np.sqrt(s)
        xq = big_e / u
        q, q_x, q_xx = _q_functions(xq, second=hessian)
        # Derivatives with respect to u: dx/du = -x^2/E.
        xq2 = xq * xq
        dq = -q_x * xq2 / big_e
        k = ell.omega**2 * ell.a**2 / (2.0 * ell.q0)
        gm = ell.gm
        # V = A(u) + B(u) z^2 with A = GM/E atan(E/u) - k q / 3, B = k q / u^2.
        s_e = s + e_sq
        inv_s = 1.0 / s
        a1 = -gm / s_e - (k / 3.0) * dq
        b0 = k * q * inv_s
        b1 = k * inv_s * (dq - 2.0 * q / u)
        # grad s = r + M / D with M = t r + 2 E^2 z e_z, i.e. grad s = (1 + t/D) r + 2E^2 z/D e_z
        inv_d = 1.0 / d
        f_r = 1.0 + t * inv_d
        f_z = 2.0 * e_sq * z * inv_d
        inv_2u = 0.5 / u
        gu_x = f_r * x * inv_2u
        gu_y = f_r * y * inv_2u
        gu_z = (f_r * z + f_z) * inv_2u
        c1 = a1 + b1 * zz
        grav = np.empty(r_e.shape)
        grav[..., 0] = c1 * gu_x
        grav[..., 1] = c1 * gu_y
        grav[..., 2] = c1 * gu_z + 2.0 * b0 * z
        self.gravitation = grav
        if not hessian:
            return
        ddq = (q_xx * xq2 * xq2 + 2.0 * q_x * xq2 * xq) / e_sq
        a2 = 2.0 * gm * u / (s_e * s_e) - (k / 3.0) * ddq
        b2 = k * inv_s * (ddq - 4.0 * dq / u + 6.0 * q * inv_s)
        c2 = a2 + b2 * zz
        coupling = 2.0 * b1 * z
        # d2s/dxi dxj = delta_ij + (2 x_i x_j + t delta_ij + 2 E^2 dz_i dz_j)/D - 2 M_i M_j / D^3
        # d2u/dxi dxj = d2s/(2u) - ds_i ds_j / (4 u s);  ds_i = 2 u gu_i
        m_x = t * x
        m_y = t * y
        m_z = t * z + 2.0 * e_sq * z
        inv_d3 = inv_d * inv_d * inv_d
        diag = 1.0 + t * inv_d
        comps = {"x": (x, m_x, gu_x), "y": (y, m_y, gu_y), "z": (z, m_z, gu_z)}
        hess = np.empty((*r_e.shape, 3))
        names = "xyz"
        for i in range(3):
            xi, mi, gi = comps[names[i]]
            for j in range(i, 3):
                xj, mj, gj = comps[names[j]]
                hs = 2.0 * xi * xj * inv_d - 2.0 * mi * mj * inv_d3
                if i == j:
                    hs += diag
                if i == 2 and j == 2:
                    hs += 2.0 * e_sq * inv_d
                # hess_u = hs/(2u) - gu_i gu_j / u   (since ds_i ds_j/(4us) = gu_i gu_j u / s)
                h_ij = c2 * gi * gj + c1 * (hs * inv_2u - gi * gj / u)
                if j == 2:
                    h_ij += coupling * gi
                if i == 2:
                    h_ij += coupling * gj
                if i == 2 and j == 2:
                    h_ij += 2.0 * b0
                hess[..., i, j] = h_ij
                hess[..., j, i] = h_ij
        self.gravitation_gradient = hess


def _as_points(r_e) -> np.ndarray:
    r_e = np.asarray(r_e, dtype=float)
    if r_e.shape[-1:] != (3,):
        raise ValueError(f"r_e must have shape (..., 3), got {r_e.shape}")
    return r_e


def normal_gravity_ecef(r_e, ellipsoid: Ellipsoid | str, *, centrifugal: bool = True) -> np.ndarray:
    """Normal gravity (or gravitation) vector at ECEF points.

    Parameters
    ----------
    r_e : array_like, shape (..., 3)
        ECEF positions, m. Any point outside the focal disc (|r| above ~ 521 km).
    ellipsoid : Ellipsoid or str
    centrifugal : bool, keyword-only
        True (default): gravity = gravitation + centrifugal acceleration omega^2 (x, y, 0).
        False: gravitation only (what a rotating-frame mechanisation such as GTSAM's ECEF
        preintegration with the Coriolis/centrifugal terms expects).

    Returns
    -------
    g_e : ndarray, shape (..., 3)
        Acceleration in ECEF axes, m/s^2 (points towards the Earth).
    """
    ell = resolve_ellipsoid(ellipsoid)
    r_e = _as_points(r_e)
    flat = r_e.reshape(-1, 3)
    g_e = _Field(flat, ell, hessian=False).gravitation
    if centrifugal:
        w2 = ell.omega**2
        g_e[:, 0] += w2 * flat[:, 0]
        g_e[:, 1] += w2 * flat[:, 1]
    return g_e.reshape(r_e.shape)


def normal_gravity_gradient_ecef(
    r_e, ellipsoid: Ellipsoid | str, *, centrifugal: bool = True
) -> np.ndarray:
    """Gradient tensor d g_e / d r_e of the normal gravity (or gravitation) vector.

    Parameters
    ----------
    r_e : array_like, shape (..., 3)
        ECEF positions, m.
    ellipsoid : Ellipsoid or str
    centrifugal : bool, keyword-only
        Include the centrifugal part, whose gradient is omega^2 diag(1, 1, 0).

    Returns
    -------
    gamma_grad_e : ndarray, shape (..., 3, 3)
        ``[..., i, j] = d g_i / d x_j``, s^-2. Symmetric (a potential field); the trace is 0 for
        gravitation (Laplace) and 2 omega^2 for gravity (Poisson). About 3.1e-6 s^-2 vertically.
    """
    ell = resolve_ellipsoid(ellipsoid)
    r_e = _as_points(r_e)
    hess = _Field(r_e.reshape(-1, 3), ell, hessian=True).gravitation_gradient
    if centrifugal:
        w2 = ell.omega**2
        hess[:, 0, 0] += w2
        hess[:, 1, 1] += w2
    return hess.reshape((*r_e.shape, 3))


def normal_gravity_enu(
    lat, lon, h, ellipsoid: Ellipsoid | str, *, centrifugal: bool = True
) -> np.ndarray:
    """Normal gravity vector in the local east-north-up frame of the ellipsoid normal.

    Parameters
    ----------
    lat, lon : array_like
        Geodetic latitude and longitude, degrees.
    h : array_like
        Ellipsoidal height, m (negative below the ellipsoid).
    ellipsoid : Ellipsoid or str
    centrifugal : bool, keyword-only
        See :func:`normal_gravity_ecef`.

    Returns
    -------
    g_enu : ndarray, shape (..., 3)
        (east, north, up) components, m/s^2. East is zero by symmetry; north is the small
        tilt of the normal plumb line away from the ellipsoid normal off the surface (zero on
        it for gravity); up is about -9.8.
    """
    ell = resolve_ellipsoid(ellipsoid)
    lat, lon, h = np.broadcast_arrays(
        np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(h, dtype=float)
    )
    r_e = geodetic_to_ecef(lat, lon, h, ell)
    g_e = normal_gravity_ecef(r_e, ell, centrifugal=centrifugal)
    # Rotate component-wise (R^T g with the columns of enu_to_ecef_matrix), without 3x3 arrays.
    phi = np.radians(lat)
    lam = np.radians(lon)
    sphi, cphi = np.sin(phi), np.cos(phi)
    slam, clam = np.sin(lam), np.cos(lam)
    gx, gy, gz = g_e[..., 0], g_e[..., 1], g_e[..., 2]
    horiz = clam * gx + slam * gy
    g_enu = np.empty(g_e.shape)
    g_enu[..., 0] = clam * gy - slam * gx
    g_enu[..., 1] = cphi * gz - sphi * horiz
    g_enu[..., 2] = cphi * horiz + sphi * gz
    return g_enu


def normal_gravity_magnitude(lat, h, ellipsoid: Ellipsoid | str) -> np.ndarray:
    """Magnitude of normal gravity (with centrifugal) at geodetic latitude (deg) and height (m).

    Returns
    -------
    gamma : ndarray
        m/s^2 (positive).
    """
    ell = resolve_ellipsoid(ellipsoid)
    lat, h = np.broadcast_arrays(np.asarray(lat, dtype=float), np.asarray(h, dtype=float))
    r_e = geodetic_to_ecef(lat, 0.0, h, ell)
    return np.linalg.norm(normal_gravity_ecef(r_e, ell), axis=-1)


#: Schuler frequency squared of the source's formula (9), s^-2.
FIXTURE_W0_SQUARED = 1.543e-6


def fixture_gravity(lat, h, *, w0_squared: float = FIXTURE_W0_SQUARED) -> np.ndarray:
    """The source's calibration-fixture gravity, formula (9).

    g_T(phi, h) = 9.78030 (1 + 0.005302 sin^2 phi - 0.000007 sin^2 2phi) - 2 w0^2 h,
    w0^2 = 1.543e-6 s^-2 (the Schuler frequency squared; 2 w0^2 = 0.3086 mGal/m is the
    free-air gradient).

    Parameters
    ----------
    lat : array_like
        Geodetic latitude of the fixture site, degrees.
    h : array_like
        Height of the site, m.
    w0_squared : float, keyword-only
        s^-2.

    Returns
    -------
    g_t : ndarray
        Gravity magnitude, m/s^2. The latitude part is Helmert's 1901 normal gravity
        formula; it lies 2.7 to 4.0 mGal below GRS80 normal gravity on the ellipsoid. It is
        kept only to reproduce the source's fixture calibration; use
        :func:`normal_gravity_magnitude` for anything else.
    """
    phi = np.radians(np.asarray(lat, dtype=float))
    s2 = np.sin(phi) ** 2
    s2_2 = np.sin(2.0 * phi) ** 2
    return 9.78030 * (1.0 + 0.005302 * s2 - 0.000007 * s2_2) - 2.0 * w0_squared * np.asarray(
        h, dtype=float
    )
