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

The per-point arithmetic runs in one loop compiled by numba on first use (cached on disk):
5.8 million points take about 0.6 s for the vector and
1 s for the gradient, against 1.5 s and 5 s for the same formulas as numpy array expressions.

Sign convention: gravity g = grad U points down (towards the Earth); ``normal_gravity_enu``
therefore has a negative up component, about -9.8 m/s^2.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import geodetic_to_ecef, resolve_ellipsoid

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


@numba.njit(cache=True, error_model="numpy")
def _q_scalar(x: float, second: bool) -> tuple[float, float, float]:
    """q, dq/dx and d2q/dx2 at x = E/u > 0.

    q(x) = ((1 + 3/x^2) atan x - 3/x)/2 = sum_{k>=1} (-1)^(k+1) 2k / ((2k+1)(2k+3)) x^(2k+1).
    The series (Horner in x^2, truncated where x^(2K) < 1e-18) serves below x = 0.5, where the
    closed forms cancel; the closed forms serve above.
    """
    if x < _SERIES_MAX_X:
        x2 = x * x
        n_terms = 2
        if x2 > 0.0:
            n_terms = max(2, 1 + int(math.log(_SERIES_TOL) / math.log(x2)))  # ceil
        s_q = 0.0
        s_qx = 0.0
        s_qxx = 0.0
        for k in range(n_terms, 0, -1):
            sign = 1.0 if k % 2 == 1 else -1.0
            c_qx = sign * 2.0 * k / (2.0 * k + 3.0)
            s_q = s_q * x2 + c_qx / (2.0 * k + 1.0)
            s_qx = s_qx * x2 + c_qx
            if second:
                s_qxx = s_qxx * x2 + c_qx * 2.0 * k
        # q = x^3 s_q(x^2), q_x = x^2 s_qx(x^2), q_xx = x s_qxx(x^2)
        return x * x2 * s_q, x2 * s_qx, x * s_qxx
    at = math.atan(x)
    inv = 1.0 / x
    inv2 = inv * inv
    one_x2 = 1.0 + x * x
    q = 0.5 * ((1.0 + 3.0 * inv2) * at - 3.0 * inv)
    q_x = 0.5 * (-6.0 * inv2 * inv * at + (1.0 + 3.0 * inv2) / one_x2 + 3.0 * inv2)
    q_xx = 0.0
    if second:
        q_xx = 0.5 * (
            18.0 * inv2 * inv2 * at
            - 12.0 * inv2 * inv / one_x2
            - 2.0 * x * (1.0 + 3.0 * inv2) / (one_x2 * one_x2)
            - 6.0 * inv2 * inv
        )
    return q, q_x, q_xx


@numba.njit(cache=True, error_model="numpy")
def _field_kernel(r_e, e_sq, gm, k, w2, g_out, h_out, second):
    """Gravity (g_out, (n, 3)) and, if ``second``, its gradient (h_out, (n, 3, 3)) at r_e (n, 3).

    V = A(u) + B(u) z^2 with A = GM/E atan(E/u) - k q/3, B = k q/u^2, k = omega^2 a^2/(2 q0),
    u^2 = s = (t + sqrt(t^2 + 4 E^2 z^2))/2, t = |r|^2 - E^2; the centrifugal part
    w2 (x, y, 0) and w2 diag(1, 1, 0) is added with weight w2 (0 for gravitation).
    Returns the number of points on the focal disc (u = 0), where the field is undefined.
    """
    big_e = math.sqrt(e_sq)
    n_bad = 0
    for n in range(r_e.shape[0]):
        x = r_e[n, 0]
        y = r_e[n, 1]
        z = r_e[n, 2]
        zz = z * z
        t = x * x + y * y + zz - e_sq
        d = math.sqrt(t * t + 4.0 * e_sq * zz)
        # s = u^2 without cancellation on either side of t = 0
        s = 0.5 * (t + d) if t >= 0.0 else 2.0 * e_sq * zz / (d - t)
        if s <= 0.0:  # (NaN input propagates to NaN output instead)
            n_bad += 1
            for i in range(3):
                g_out[n, i] = math.nan
            continue
        u = math.sqrt(s)
        xq = big_e / u
        q, q_x, q_xx = _q_scalar(xq, second)
        xq2 = xq * xq
        dq = -q_x * xq2 / big_e  # dq/du, since dx/du = -x^2/E
        s_e = s + e_sq
        inv_s = 1.0 / s
        a1 = -gm / s_e - (k / 3.0) * dq
        b0 = k * q * inv_s
        b1 = k * inv_s * (dq - 2.0 * q / u)
        # grad u = grad s / (2u), grad s = (1 + t/D) r + (2 E^2 z / D) e_z
        inv_d = 1.0 / d
        f_r = 1.0 + t * inv_d
        inv_2u = 0.5 / u
        gu0 = f_r * x * inv_2u
        gu1 = f_r * y * inv_2u
        gu2 = (f_r * z + 2.0 * e_sq * z * inv_d) * inv_2u
        c1 = a1 + b1 * zz
        g_out[n, 0] = c1 * gu0 + w2 * x
        g_out[n, 1] = c1 * gu1 + w2 * y
        g_out[n, 2] = c1 * gu2 + 2.0 * b0 * z
        if not second:
            continue
        ddq = (q_xx * xq2 * xq2 + 2.0 * q_x * xq2 * xq) / e_sq  # d2q/du2
        a2 = 2.0 * gm * u / (s_e * s_e) - (k / 3.0) * ddq
        b2 = k * inv_s * (ddq - 4.0 * dq / u + 6.0 * q * inv_s)
        c2 = a2 + b2 * zz
        coupling = 2.0 * b1 * z
        inv_d3 = inv_d * inv_d * inv_d
        pos = (x, y, z)
        m_vec = (t * x, t * y, t * z + 2.0 * e_sq * z)
        g_u = (gu0, gu1, gu2)
        for i in range(3):
            for j in range(i, 3):
                # d2s/dxi dxj = delta_ij (1 + t/D) + 2 x_i x_j / D + 2 E^2 dz_i dz_j / D
                #               - 2 M_i M_j / D^3,  M = t r + 2 E^2 z e_z
                hs = 2.0 * pos[i] * pos[j] * inv_d - 2.0 * m_vec[i] * m_vec[j] * inv_d3
                if i == j:
                    hs += f_r
                    if i == 2:
                        hs += 2.0 * e_sq * inv_d
                # d2u = d2s/(2u) - grad_u grad_u^T / u
                h_ij = c2 * g_u[i] * g_u[j] + c1 * (hs * inv_2u - g_u[i] * g_u[j] / u)
                # + 2 B' z (e_z grad_u^T + grad_u e_z^T) + 2 B e_z e_z^T
                if j == 2:
                    h_ij += coupling * g_u[i]
                if i == 2:
                    h_ij += coupling * g_u[j]
                    h_ij += 2.0 * b0
                if i == j and i < 2:
                    h_ij += w2
                h_out[n, i, j] = h_ij
                h_out[n, j, i] = h_ij
    return n_bad


def _evaluate(r_e: np.ndarray, ell: Ellipsoid, *, centrifugal: bool, second: bool):
    flat = np.ascontiguousarray(r_e.reshape(-1, 3), dtype=float)
    g_out = np.empty_like(flat)
    h_out = np.empty((flat.shape[0], 3, 3)) if second else np.empty((0, 3, 3))
    k = ell.omega**2 * ell.a**2 / (2.0 * ell.q0)
    w2 = ell.omega**2 if centrifugal else 0.0
    n_bad = _field_kernel(flat, ell.linear_eccentricity**2, ell.gm, k, w2, g_out, h_out, second)
    if n_bad:
        raise ValueError(
            "normal gravity is undefined on the focal disc (u = 0) of the ellipsoid; "
            f"{n_bad} point(s) passed lie within it, near the Earth's centre"
        )
    return g_out, h_out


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
    g_e, _ = _evaluate(r_e, ell, centrifugal=centrifugal, second=False)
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
    _, hess = _evaluate(r_e, ell, centrifugal=centrifugal, second=True)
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
