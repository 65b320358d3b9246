"""The source's navigation-output algorithms, equations (40)-(53).

Geodetic coordinates from the ECEF position, east/north/up velocity, heading/pitch/roll from
the attitude matrix, the control angles of the velocity vector, speed heading, speed roll and
drift angle, and guidance to a target point (turn angle and spherical range). Our reading of
the damaged typesetting and the measured accuracy of each formula are in docs/navigation.md.

The source writes these algorithms in its inertial frame "I"; this module works in ECEF
(Earth-centred, Earth-fixed), where the source's inertial longitude Lambda equals the geodetic
longitude (equations (41) and (53) with t = 0 and lambda_0 = 0). Dot and cross products do not
depend on the frame, so every other formula carries over unchanged.

Conventions (SURVEY_FORMAT.md): degrees at the API, body frame FRD, attitude Z-Y-X from NED to
body, heading and course clockwise from true north in [0, 360), pitch and flight-path angle
positive up, roll positive starboard down. Local velocity is (east, north, up). Undefined
angles (zero speed, vertical velocity, target at the vehicle's point or its antipode) are NaN,
without warnings.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vgrav.factors.earth.rotations import (
    DEFAULT_GIMBAL_TOL,
    _euler_from_axes,
    euler_from_rot_nb,
    rot_e_ned,
)

__all__ = [
    "BodyVelocityAngles",
    "Guidance",
    "TrackAngles",
    "body_velocity_angles",
    "enu_axes_from_up",
    "euler_from_rot_be",
    "geodetic_from_ecef_source",
    "guidance_to_target",
    "track_angles",
    "vel_enu_from_ecef",
]

#: Speed (m/s) below which a velocity has no direction: its angles are NaN.
DEFAULT_SPEED_TOL = 1e-6
#: Central angle (rad) below which the vehicle is at the target or its antipode: the plane of
#: shortest travel is undefined (1e-12 rad is 6 micrometres on the Earth).
DEFAULT_ANGLE_TOL = 1e-12

_POLAR_AXIS_E = np.array([0.0, 0.0, 1.0])


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def _as_vectors(values, name):
    arr = np.asarray(values, dtype=float)
    if arr.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (..., 3), got {arr.shape}")
    return arr


def _safe_unit(vectors, tol):
    """Unit vectors and a mask of the ones shorter than ``tol`` (returned as NaN vectors)."""
    norm = np.linalg.norm(vectors, axis=-1)
    short = norm <= tol
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = vectors / np.where(short, np.nan, norm)[..., None]
    return unit, norm, short


def _heading_range(angle_deg):
    """Map degrees to [0, 360); NaN stays NaN."""
    out = np.mod(angle_deg, 360.0)
    return np.where(out >= 360.0, 0.0, out) + 0.0


def _signed_range(angle_deg):
    """Map degrees to [-180, 180); NaN stays NaN."""
    return _heading_range(np.asarray(angle_deg) + 180.0) - 180.0


def _mean_radius(a, f):
    # R1 = (2a + b) / 3 (IUGG mean radius); b = a (1 - f).
    return a * (1.0 - f / 3.0)


def geodetic_from_ecef_source(pos_e, *, a, f):
    """Geodetic latitude, longitude and height by the source's formulas (40), (41), (52).

    This is the source's first-order (in e^2) onboard algorithm, reproduced for fidelity. Its
    errors are systematic: latitude up to 0.00084 deg (93 m) near |lat| = 30 deg, height up to
    36 m at the poles (measured against GeographicLib, docs/navigation.md). Use the exact
    geodesy of ``vgrav.factors.earth.geodesy`` for products.

    Parameters
    ----------
    pos_e : array_like, shape (..., 3)
        ECEF position R_E in metres.
    a : float, keyword-only
        Semi-major axis of the ellipsoid in metres.
    f : float, keyword-only
        Flattening of the ellipsoid.

    Returns
    -------
    lat : ndarray
        Geodetic latitude in degrees, [-90, 90].
    lon : ndarray
        Longitude in degrees, (-180, 180] (atan2 of the signed coordinates; at a pole 0 for
        +0 coordinates).
    h : ndarray
        Ellipsoidal height in metres. NaN for the Earth's centre.

    Notes
    -----
    With l_R = R_E / |R_E| = (E_R1, E_R2, E_R3):

    - geocentric latitude phi* = atan2(E_R3, sqrt(E_R1^2 + E_R2^2)) (the source's
      arctg(E_R3 / sqrt(1 - E_R3^2)), evaluated without cancellation near the poles);
    - geodetic latitude phi = phi* + e^2 (1 - h / a) E_R3 sqrt(1 - E_R3^2)            (40);
    - longitude lambda = atan2(E_R2, E_R1)                                              (41);
    - height from the source's radius formula (52), R = a (1 - e^2 sin^2(phi) / 2) + h,
      inverted: h = |R_E| - a (1 - e^2 sin^2(phi) / 2). (40) needs h and (52) needs phi; h is
      first taken with phi*, then phi from (40), then h again with phi (the second pass
      lowers the height error from 48 m to 36 m; the h in (40) changes phi by < 1e-7 rad).
    """
    pos_e = _as_vectors(pos_e, "pos_e")
    e2 = f * (2.0 - f)
    radius = np.linalg.norm(pos_e, axis=-1)
    rho = np.hypot(pos_e[..., 0], pos_e[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        at_centre = radius == 0.0
        safe_radius = np.where(at_centre, np.nan, radius)
        sin_gc = pos_e[..., 2] / safe_radius  # E_R3
        cos_gc = rho / safe_radius  # sqrt(1 - E_R3^2)
    lat_gc = np.arctan2(sin_gc, cos_gc)
    h_first = radius - a * (1.0 - 0.5 * e2 * sin_gc**2)
    lat = lat_gc + e2 * (1.0 - h_first / a) * sin_gc * cos_gc
    h = radius - a * (1.0 - 0.5 * e2 * np.sin(lat) ** 2)
    lon = np.degrees(np.arctan2(pos_e[..., 1], pos_e[..., 0]))
    lon = np.where(at_centre, np.nan, lon)
    return np.degrees(lat), lon + 0.0, h


def enu_axes_from_up(up_e):
    """East, north, up unit vectors from a unit vertical, the source's (43).

    Parameters
    ----------
    up_e : array_like, shape (..., 3)
        Upward vertical r in ECEF (need not be exactly unit length): the ellipsoid normal, or
        the normal plumb line -gamma / |gamma| as the source's (42) uses.

    Returns
    -------
    axes_e : ndarray, shape (..., 3, 3)
        Columns: east E = Z x r / |Z x r|, north N = r x E and the unit vertical r, in ECEF
        (Z the polar axis). A vertical along the polar axis (a pole) has no Z x r; there E is
        taken as (-sin lambda, cos lambda, 0) with lambda = atan2(r_y, r_x) of the signed zeros,
        the limit along that meridian, which equals Z x r / |Z x r| everywhere else.
    """
    up = _as_vectors(up_e, "up_e")
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    lam = np.arctan2(up[..., 1], up[..., 0])
    east = np.stack([-np.sin(lam), np.cos(lam), np.zeros_like(lam)], axis=-1)
    north = np.cross(up, east)
    return np.stack([east, north, up], axis=-1)


def vel_enu_from_ecef(vel_e, lat, lon):
    """East, north and up velocity from the ECEF velocity, the source's (42)-(43).

    Parameters
    ----------
    vel_e : array_like, shape (..., 3)
        Velocity relative to the Earth in ECEF, m/s.
    lat, lon : array_like
        Geodetic latitude and longitude of the point in degrees (broadcast with ``vel_e``).

    Returns
    -------
    vel_enu : ndarray, shape (..., 3)
        (U_E, U_N, H) = (U . E, U . N, U . r) in m/s, with r the ellipsoid normal and E, N from
        (43). At a pole the axes are those of the meridian ``lon``.

    Notes
    -----
    The source's r in (42) is the direction of the normal gravity vector; it deviates from the
    ellipsoid normal by the curvature of the normal plumb line (0.02 arcsec at 100 m depth,
    0.5 arcsec at 3000 m). The survey's v_east, v_north, v_up are defined on the ellipsoid
    normal, so that is used here; :func:`enu_axes_from_up` builds the source's triad from any
    vertical.
    """
    vel_e = _as_vectors(vel_e, "vel_e")
    rot = rot_e_ned(lat, lon)
    # v_n = rot^T v_e: the north, east and down components.
    vel_ned = np.einsum("...ji,...j->...i", rot, vel_e)
    return np.stack([vel_ned[..., 1], vel_ned[..., 0], -vel_ned[..., 2]], axis=-1)


def euler_from_rot_be(rot_be, lat, lon, *, gimbal_tol=DEFAULT_GIMBAL_TOL):
    """Heading, pitch and roll from the source's attitude matrix A_{o/E}, (44)-(45).

    Parameters
    ----------
    rot_be : array_like, shape (..., 3, 3)
        The source's A_{o/E}: maps ECEF coordinates to body (FRD) coordinates,
        ``v_b = rot_be @ v_e`` (so A^T n_o in (30) is the specific force in ECEF). Its rows are
        the body x, y, z axes in ECEF.
    lat, lon : array_like
        Geodetic latitude and longitude of the vehicle in degrees; they fix the local vertical
        (ellipsoid normal) and north. At a pole, north is that of the meridian ``lon``.
    gimbal_tol : float, keyword-only
        cos(pitch) threshold for the singular case pitch = +-90 deg: there roll is returned as 0
        and the whole rotation about the vertical as heading (see
        :func:`vgrav.factors.earth.rotations.euler_from_rot_nb`).

    Returns
    -------
    roll, pitch, heading : ndarray
        Degrees: roll in [-180, 180] (starboard down positive), pitch in [-90, 90] (bow up
        positive), heading in [0, 360) clockwise from true north.

    Notes
    -----
    Z1 = (x x r) / |x x r| with |x x r| = cos(pitch) (44); heading = atan2(-N . Z1, E . Z1),
    pitch = atan2(x . r, |x x r|), roll = atan2(-z . Z1, y . Z1) (45), all in ECEF.
    """
    rot_be = np.asarray(rot_be, dtype=float)
    if rot_be.shape[-2:] != (3, 3):
        raise ValueError(f"rot_be must have shape (..., 3, 3), got {rot_be.shape}")
    rot = rot_e_ned(lat, lon)
    north, east, down = rot[..., :, 0], rot[..., :, 1], rot[..., :, 2]
    return _euler_from_axes(
        rot_be[..., 0, :],
        rot_be[..., 1, :],
        rot_be[..., 2, :],
        east,
        north,
        -down,
        gimbal_tol=gimbal_tol,
    )


class TrackAngles(NamedTuple):
    """Speed and direction of the velocity vector in the local frame (arrays)."""

    #: |U| in m/s.
    speed: np.ndarray
    #: Horizontal speed U_G = sqrt(U_E^2 + U_N^2) in m/s (43).
    horizontal_speed: np.ndarray
    #: Speed heading (course over ground) psi_a = atan2(U_E, U_N) in degrees, [0, 360) (47);
    #: NaN when the horizontal speed is below the tolerance.
    course: np.ndarray
    #: Flight-path (trajectory elevation) angle theta = atan2(H, U_G) in degrees, [-90, 90],
    #: positive climbing (46); NaN when the speed is below the tolerance.
    flight_path: np.ndarray


def track_angles(vel_enu, *, speed_tol=DEFAULT_SPEED_TOL):
    """Course (speed heading) and flight-path angle of the velocity, the source's (46)-(47).

    Parameters
    ----------
    vel_enu : array_like, shape (..., 3)
        Velocity (east, north, up) in m/s, e.g. from :func:`vel_enu_from_ecef`.
    speed_tol : float, keyword-only
        Speed in m/s at or below which a direction is undefined: course is NaN when the
        horizontal speed is at or below it (vertical velocity or rest), the flight-path angle
        when the speed is (rest). A vertical velocity has flight-path angle +-90 deg.

    Returns
    -------
    TrackAngles
        ``speed``, ``horizontal_speed`` (m/s), ``course`` and ``flight_path`` (degrees).
    """
    vel = _as_vectors(vel_enu, "vel_enu")
    horizontal = np.hypot(vel[..., 0], vel[..., 1])
    speed = np.hypot(horizontal, vel[..., 2])
    course = _heading_range(np.degrees(np.arctan2(vel[..., 0], vel[..., 1])))
    course = np.where(horizontal <= speed_tol, np.nan, course)
    # atan2(U . r, U_G) is the source's arctg(l_U . r / sqrt(1 - (l_U . r)^2)).
    flight_path = np.degrees(np.arctan2(vel[..., 2], horizontal))
    flight_path = np.where(speed <= speed_tol, np.nan, flight_path)
    return TrackAngles(speed, horizontal, course, flight_path)


class BodyVelocityAngles(NamedTuple):
    """Angles between the velocity vector and the body (arrays, degrees)."""

    #: Angle of attack alpha = atan2(w, u), (u, v, w) the body FRD velocity: positive when the
    #: velocity has a body-down component (bow above the velocity vector) (46). NaN when
    #: sqrt(u^2 + w^2) is below the tolerance.
    attack: np.ndarray
    #: Sideslip beta = atan2(v, sqrt(u^2 + w^2)) = asin(v / |U|), positive when the velocity
    #: points to starboard of the body x-z plane (46). NaN at rest.
    sideslip: np.ndarray
    #: Speed roll gamma_a: rotation about the velocity vector from the plane (velocity,
    #: vertical) to the plane (velocity, body -z), positive starboard down (47). NaN when the
    #: velocity is vertical or along the body z axis, or at rest.
    speed_roll: np.ndarray
    #: Drift angle course - heading in [-180, 180): positive when the vehicle moves to
    #: starboard of its heading. NaN when course or heading is undefined.
    drift: np.ndarray


def body_velocity_angles(
    vel_enu, rot_nb, *, speed_tol=DEFAULT_SPEED_TOL, gimbal_tol=DEFAULT_GIMBAL_TOL
):
    """Angle of attack, sideslip, speed roll and drift angle, the source's (46)-(47).

    The velocity is the velocity over ground (the source's U), so these are kinematic angles;
    with a water current they differ from the hydrodynamic ones.

    Parameters
    ----------
    vel_enu : array_like, shape (..., 3)
        Velocity (east, north, up) in m/s.
    rot_nb : array_like, shape (..., 3, 3)
        Body (FRD) to NED rotation matrix, e.g. from
        :func:`vgrav.factors.earth.rotations.rot_nb_from_euler`.
    speed_tol : float, keyword-only
        Length (m/s) at or below which a velocity or a velocity component that defines a
        direction is treated as zero (the angle is then NaN).
    gimbal_tol : float, keyword-only
        Passed to :func:`vgrav.factors.earth.rotations.euler_from_rot_nb` for the heading in the
        drift angle. At pitch = +-90 deg heading follows its roll = 0 convention, and the drift
        angle with it.

    Returns
    -------
    BodyVelocityAngles
        ``attack``, ``sideslip``, ``speed_roll``, ``drift`` in degrees.

    Notes
    -----
    The source's (46) writes alpha = -arctg(l_U . y / l_U . x) and beta = arcsin(l_U . z) in
    its body axes (x forward, y up, z starboard); in FRD y_src = -z and z_src = y. Here atan2
    is used, so alpha covers (-180, 180] for backward motion. (47):
    l_Ur = U x r / |U x r|, l_Uy = U x y_src / |U x y_src|, and gamma_a is the signed angle
    from l_Ur to l_Uy about the velocity, atan2((l_Ur x l_Uy) . l_U, l_Ur . l_Uy).
    """
    vel = _as_vectors(vel_enu, "vel_enu")
    rot_nb = np.asarray(rot_nb, dtype=float)
    if rot_nb.shape[-2:] != (3, 3):
        raise ValueError(f"rot_nb must have shape (..., 3, 3), got {rot_nb.shape}")
    vel_n = np.stack([vel[..., 1], vel[..., 0], -vel[..., 2]], axis=-1)
    vel_b = np.einsum("...ji,...j->...i", rot_nb, vel_n)
    u, v, w = vel_b[..., 0], vel_b[..., 1], vel_b[..., 2]
    speed = np.linalg.norm(vel_b, axis=-1)
    at_rest = speed <= speed_tol
    uw = np.hypot(u, w)
    attack = np.where(uw <= speed_tol, np.nan, np.degrees(np.arctan2(w, u)))
    sideslip = np.where(at_rest, np.nan, np.degrees(np.arctan2(v, uw)))

    # (47) in NED coordinates: r = -e_down, body "up" y_src = -z_b.
    up_n = np.array([0.0, 0.0, -1.0])
    minus_z_b = -rot_nb[..., :, 2]
    l_u, _, _ = _safe_unit(vel_n, speed_tol)
    l_ur, _, _ = _safe_unit(np.cross(vel_n, up_n), speed_tol)
    l_uy, _, _ = _safe_unit(np.cross(vel_n, minus_z_b), speed_tol)
    speed_roll = np.degrees(np.arctan2(_dot(np.cross(l_ur, l_uy), l_u), _dot(l_ur, l_uy)))

    course = track_angles(vel, speed_tol=speed_tol).course
    _, _, heading = euler_from_rot_nb(rot_nb, gimbal_tol=gimbal_tol)
    drift = _signed_range(course - heading)
    return BodyVelocityAngles(attack, sideslip, speed_roll, drift)


class Guidance(NamedTuple):
    """Guidance to a target point on the sphere (arrays)."""

    #: Turn angle Phi into the plane of shortest travel, degrees in [-180, 180) (49):
    #: the velocity's direction minus the target's direction, positive when the velocity points
    #: clockwise (to starboard) of the target, i.e. the vehicle must turn Phi to port.
    #: NaN when the target is at the vehicle's point or its antipode, or the velocity has no
    #: component in the local (geocentric) horizontal plane.
    turn: np.ndarray
    #: Initial great-circle bearing of the target in degrees, [0, 360), clockwise from the
    #: geocentric north at the vehicle (not in the source; NaN where ``turn`` is undefined for
    #: the target's position).
    bearing: np.ndarray
    #: Spherical range s = R3 * central angle in metres, [0, pi R3] (50).
    range: np.ndarray


def guidance_to_target(
    pos_e,
    vel_e,
    target_lat,
    target_lon,
    target_h=0.0,
    *,
    a,
    f,
    radius=None,
    speed_tol=DEFAULT_SPEED_TOL,
    angle_tol=DEFAULT_ANGLE_TOL,
):
    """Turn angle into the plane of shortest travel and spherical range, (48)-(53).

    Parameters
    ----------
    pos_e : array_like, shape (..., 3)
        Vehicle ECEF position in metres.
    vel_e : array_like, shape (..., 3)
        Vehicle ECEF velocity in m/s.
    target_lat, target_lon, target_h : array_like
        Target geodetic latitude, longitude (degrees) and ellipsoidal height (m).
    a, f : float, keyword-only
        Semi-major axis (m) and flattening of the ellipsoid of the target's coordinates.
    radius : float, optional, keyword-only
        The source's R3, the radius of the spherical Earth. The source gives no value; the
        default is the mean radius R1 = (2a + b) / 3 of the ellipsoid.
    speed_tol : float, keyword-only
        m/s: a horizontal velocity component at or below it gives ``turn`` = NaN.
    angle_tol : float, keyword-only
        rad: |l_R x l_Rt| at or below it means the target is at the vehicle's point or its
        antipode, where the plane of travel is undefined (``turn``, ``bearing`` NaN).

    Returns
    -------
    Guidance
        ``turn`` and ``bearing`` (degrees) and ``range`` (m).

    Notes
    -----
    l_R = R_E / |R_E| and l_Rt the target's geocentric unit vector; (48):
    l_npp = l_Rt x l_R / |l_Rt x l_R| (normal of the plane of flight) and
    l_np = l_R x l_npp (horizontal direction to the target); (49) Phi = atan2(U . l_npp, U . l_np);
    (50) s = R3 atan2(|l_R x l_Rt|, l_R . l_Rt). The source's arctg(l_np . l_Rt / l_R . l_Rt)
    has the same value up to 90 deg of central angle; atan2 is right up to the antipode.
    (51)-(52) give l_Rt from a first-order geocentric latitude of the target; here it is the
    exact direction of the target's ECEF position (the difference is tens of metres, see
    docs/navigation.md). (53) is the identity in ECEF.
    """
    pos_e = _as_vectors(pos_e, "pos_e")
    vel_e = _as_vectors(vel_e, "vel_e")
    r3 = _mean_radius(a, f) if radius is None else float(radius)
    e2 = f * (2.0 - f)

    # Target ECEF position: (N + h) n - N e^2 sin(lat) Z, with n the ellipsoid normal.
    rot_t = rot_e_ned(target_lat, target_lon)
    normal_t = -rot_t[..., :, 2]
    sin_lat_t = normal_t[..., 2]
    n_t = a / np.sqrt(1.0 - e2 * sin_lat_t**2)
    h_t = np.asarray(target_h, dtype=float)
    pos_t = (n_t + h_t)[..., None] * normal_t
    pos_t = pos_t - (n_t * e2 * sin_lat_t)[..., None] * _POLAR_AXIS_E

    l_r = pos_e / np.linalg.norm(pos_e, axis=-1, keepdims=True)
    l_rt = pos_t / np.linalg.norm(pos_t, axis=-1, keepdims=True)
    l_r, l_rt = np.broadcast_arrays(l_r, l_rt)
    cross = np.cross(l_rt, l_r)
    l_npp, sin_central, degenerate = _safe_unit(cross, angle_tol)
    central = np.arctan2(sin_central, _dot(l_r, l_rt))
    l_np = np.cross(l_r, l_npp)

    along, across = _dot(vel_e, l_np), _dot(vel_e, l_npp)
    turn = np.degrees(np.arctan2(across, along))
    # The velocity's component in the geocentric horizontal plane (spanned by l_np, l_npp).
    turn = np.where(np.hypot(along, across) <= speed_tol, np.nan, _signed_range(turn))

    # Geocentric east and north at the vehicle for the bearing of l_np.
    axes = enu_axes_from_up(l_r)
    bearing = np.degrees(np.arctan2(_dot(l_np, axes[..., 0]), _dot(l_np, axes[..., 1])))
    bearing = _heading_range(bearing)
    return Guidance(turn, np.where(degenerate, np.nan, bearing), r3 * central)
