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
from vgrav.factors.geodesy import ecef_to_enu, geodetic_to_ecef, resolve_ellipsoid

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


def _q_functions(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, dq/dx and d2q/dx2 at x = E/u (x > 0).

    q(x) = ((1 + 3/x^2) atan x - 3/x)/2 = sum_{k>=1} (-1)^(k+1) 2k / ((2k+1)(2k+3)) x^(2k+1).
    """
    q = np.empty_like(x)
    q_x = np.empty_like(x)
    q_xx = np.empty_like(x)
    small = x < _SERIES_MAX_X
    if np.any(small):
        xs = x[small]
        x2 = xs * xs
        x2_max = float(np.max(x2))
        n_terms = 2
        if x2_max > 0.0:
            n_terms = max(2, math.ceil(math.log(_SERIES_TOL) / math.log(x2_max)))
        # Horner in x^2 from the highest term down; coefficients with k = 1..n_terms.
        s_q = np.zeros_like(xs)
        s_qx = np.zeros_like(xs)
        s_qxx = np.zeros_like(xs)
        for k in range(n_terms, 0, -1):
            sign = 1.0 if k % 2 == 1 else -1.0
            c_qx = sign * 2.0 * k / (2.0 * k + 3.0)
            s_q = s_q * x2 + c_qx / (2.0 * k + 1.0)
            s_qx = s_qx * x2 + c_qx
            s_qxx = s_qxx * x2 + c_qx * 2.0 * k
        # q = x^3 * s_q(x^2), q_x = x^2 * s_qx, q_xx = x * s_qxx
        q[small] = xs * x2 * s_q
        q_x[small] = x2 * s_qx
        q_xx[small] = xs * s_qxx
    big = ~small
    if np.any(big):
        xb = x[big]
        at = np.arctan(xb)
        inv = 1.0 / xb
        inv2 = inv * inv
        one_x2 = 1.0 + xb * xb
        q[big] = 0.5 * ((1.0 + 3.0 * inv2) * at - 3.0 * inv)
        q_x[big] = 0.5 * (-6.0 * inv2 * inv * at + (1.0 + 3.0 * inv2) / one_x2 + 3.0 * inv2)
        q_xx[big] = 0.5 * (
            18.0 * inv2 * inv2 * at
            - 12.0 * inv2 * inv / one_x2
            - 2.0 * xb * (1.0 + 3.0 * inv2) / one_x2**2
            - 6.0 * inv2 * inv
        )
    return q, q_x, q_xx


class _Field:
    """Intermediate quantities of the normal field at ECEF points (shared by value/gradient)."""

    def __init__(self, r_e: np.ndarray, ell: Ellipsoid, *, hessian: bool) -> None:
        x = r_e[..., 0]
        y = r_e[..., 1]
        z = r_e[..., 2]
        big_e = ell.linear_eccentricity
        e_sq = big_e * big_e
        t = x * x + y * y + z * z - e_sq
        d = np.sqrt(t * t + 4.0 * e_sq * z * z)
        # s = u^2 without cancellation on either side of t = 0.
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(t >= 0.0, 0.5 * (t + d), 2.0 * e_sq * z * z / (d - t))
        if np.any(~(s > 0.0) & np.isfinite(s)):
            raise ValueError(
                "normal gravity is undefined on the focal disc (u = 0) of the ellipsoid; "
                "a point passed is within the focal disc, near the Earth's centre"
            )
        u = np.sqrt(s)
        xq = big_e / u
        q, q_x, q_xx = _q_functions(xq)
        # Derivatives with respect to u: dx/du = -x^2/E.
        dq = -q_x * xq * xq / big_e
        k = ell.omega**2 * ell.a**2 / (2.0 * ell.q0)
        gm = ell.gm
        # A(u) = GM/E atan(E/u) - k q / 3;  B(u) = k q / u^2
        s_e = s + e_sq
        a1 = -gm / s_e - k * dq / 3.0
        b0 = k * q / s
        b1 = k * (dq / s - 2.0 * q / (s * u))
        # grad s = x_i + M_i / D with M = t r + 2 E^2 z e_z
        m_vec = t[..., None] * r_e
        m_vec[..., 2] += 2.0 * e_sq * z
        grad_s = r_e + m_vec / d[..., None]
        grad_u = grad_s / (2.0 * u[..., None])
        c1 = a1 + b1 * z * z
        grav = c1[..., None] * grad_u
        grav[..., 2] += 2.0 * b0 * z
        self.gravitation = grav
        if not hessian:
            return
        ddq = (q_xx * xq**4 + 2.0 * q_x * xq**3) / e_sq
        a2 = 2.0 * gm * u / s_e**2 - k * ddq / 3.0
        b2 = k * (ddq / s - 4.0 * dq / (s * u) + 6.0 * q / (s * s))
        eye = np.eye(3)
        e_z = eye[2]
        dm = (
            2.0 * r_e[..., :, None] * r_e[..., None, :]
            + t[..., None, None] * eye
            + 2.0 * e_sq * np.outer(e_z, e_z)
        )
        hess_s = (
            eye
            + dm / d[..., None, None]
            - 2.0 * m_vec[..., :, None] * m_vec[..., None, :] / (d**3)[..., None, None]
        )
        hess_u = hess_s / (2.0 * u)[..., None, None] - grad_s[..., :, None] * grad_s[
            ..., None, :
        ] / (4.0 * u * s)[..., None, None]
        c2 = a2 + b2 * z * z
        hess = c2[..., None, None] * grad_u[..., :, None] * grad_u[..., None, :]
        hess += c1[..., None, None] * hess_u
        # 2 B' z (e_z grad_u^T + grad_u e_z^T) + 2 B e_z e_z^T
        coupling = 2.0 * b1 * z
        hess[..., 2, :] += coupling[..., None] * grad_u
        hess[..., :, 2] += coupling[..., None] * grad_u
        hess[..., 2, 2] += 2.0 * b0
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
    g_e = _Field(r_e, ell, hessian=False).gravitation
    if centrifugal:
        w2 = ell.omega**2
        g_e[..., 0] += w2 * r_e[..., 0]
        g_e[..., 1] += w2 * r_e[..., 1]
    return g_e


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
    hess = _Field(r_e, ell, hessian=True).gravitation_gradient
    if centrifugal:
        w2 = ell.omega**2
        hess[..., 0, 0] += w2
        hess[..., 1, 1] += w2
    return hess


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
    return ecef_to_enu(g_e, lat, lon)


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
