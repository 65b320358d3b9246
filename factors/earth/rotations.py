"""Attitude and local-frame rotations shared by the whole project.

Conventions (SURVEY_FORMAT.md): body frame FRD (x forward, y starboard, z down); attitude
``roll, pitch, heading`` in degrees, Z-Y-X rotation from local north-east-down (NED) to body;
heading clockwise from true north in [0, 360), pitch positive bow up, roll positive starboard
down. Angles are degrees at the API; arrays broadcast, matrices are stacked as ``(..., 3, 3)``.

Matrix names say which way they map: ``rot_nb`` maps body coordinates to NED coordinates
(``v_n = rot_nb @ v_b``; its columns are the body axes in NED); ``rot_e_ned`` maps NED to ECEF
(its columns are the north, east and down unit vectors in ECEF).
"""

from __future__ import annotations

import numpy as np

__all__ = ["euler_from_rot_nb", "rot_e_ned", "rot_nb_from_euler"]

#: Below this value of cos(pitch) the Z-Y-X angles are treated as gimbal-locked (see
#: :func:`euler_from_rot_nb`). 1e-10 keeps the re-built matrix within about 1e-10 of the input.
DEFAULT_GIMBAL_TOL = 1e-10


def _sincosd(angle_deg):
    """Sine and cosine of an angle in degrees, exact at multiples of 90 degrees.

    The angle is reduced to [-45, 45] degrees before the conversion to radians (as in
    GeographicLib's ``sincosd``), so that e.g. ``cos(90 deg)`` is exactly 0 and the pole and the
    equator give exact unit vectors.
    """
    x = np.asarray(angle_deg, dtype=float)
    r = np.fmod(x, 360.0)
    q = np.rint(r / 90.0)
    r = np.radians(r - 90.0 * q)
    s, c = np.sin(r), np.cos(r)
    quadrant = np.mod(q, 4.0)
    sin_out = np.select([quadrant == 0, quadrant == 1, quadrant == 2], [s, c, -s], -c)
    cos_out = np.select([quadrant == 0, quadrant == 1, quadrant == 2], [c, -s, -c], s)
    # fmod keeps the sign of zero; 0 + 0.0 turns -0.0 into +0.0 for the exact cases.
    return sin_out + 0.0, cos_out + 0.0


def _stack_matrix(rows):
    """Build a ``(..., 3, 3)`` array from nine broadcastable arrays given row by row."""
    arrays = np.broadcast_arrays(*[np.asarray(v, dtype=float) for row in rows for v in row])
    return np.stack(arrays, axis=-1).reshape((*arrays[0].shape, 3, 3))


def rot_nb_from_euler(roll, pitch, heading):
    """Body-to-NED rotation matrix from Z-Y-X Euler angles.

    Parameters
    ----------
    roll, pitch, heading : array_like
        Degrees; broadcast against each other. Roll positive starboard down, pitch positive bow
        up, heading clockwise from true north.

    Returns
    -------
    rot_nb : ndarray, shape (..., 3, 3)
        ``Rz(heading) @ Ry(pitch) @ Rx(roll)``; maps body (FRD) coordinates to NED coordinates.
        Its columns are the body x, y, z axes expressed in NED.
    """
    s_r, c_r = _sincosd(roll)
    s_p, c_p = _sincosd(pitch)
    s_h, c_h = _sincosd(heading)
    return _stack_matrix(
        [
            [c_p * c_h, s_r * s_p * c_h - c_r * s_h, c_r * s_p * c_h + s_r * s_h],
            [c_p * s_h, s_r * s_p * s_h + c_r * c_h, c_r * s_p * s_h - s_r * c_h],
            [-s_p, s_r * c_p, c_r * c_p],
        ]
    )


def _dot(u, v):
    return np.einsum("...i,...i->...", u, v)


def _euler_from_axes(x_b, y_b, z_b, east, north, up, *, gimbal_tol=DEFAULT_GIMBAL_TOL):
    """Roll, pitch, heading (degrees) from body and local axes in any common frame.

    This is the source's algorithm (44)-(45): with r the unit vertical and x the body's
    longitudinal axis, the auxiliary unit vector Z1 = (x cross r) / |x cross r| is horizontal and
    normal to the plane of the vertical and the longitudinal axis (|x cross r| = cos(pitch)).
    Then

    - heading = atan2(-N . Z1, E . Z1)   (Z1 = cos(heading) E - sin(heading) N),
    - pitch   = atan2(x . r, |x cross r|),
    - roll    = atan2(-z . Z1, y . Z1)   (FRD axes; the source writes y up, z starboard).

    Only dot and cross products appear, so the result does not depend on the frame the seven
    vectors are expressed in. When cos(pitch) <= ``gimbal_tol`` heading and roll are not
    separable: roll is set to 0 and heading is taken from the body y axis (which is then
    horizontal, y = cos(heading) E - sin(heading) N).
    """
    cross_xr = np.cross(x_b, up)
    cos_pitch = np.linalg.norm(cross_xr, axis=-1)
    pitch = np.degrees(np.arctan2(_dot(x_b, up), cos_pitch))
    locked = cos_pitch <= gimbal_tol
    # Z1 is left unnormalised: atan2 only needs the ratio, and it stays finite at the lock.
    z1 = np.where(locked[..., None], y_b, cross_xr)
    heading = np.degrees(np.arctan2(-_dot(north, z1), _dot(east, z1)))
    roll = np.where(locked, 0.0, np.degrees(np.arctan2(-_dot(z_b, z1), _dot(y_b, z1))))
    heading = np.mod(heading, 360.0)
    # mod of a tiny negative number rounds to 360.0, which is outside [0, 360).
    heading = np.where(heading >= 360.0, 0.0, heading)
    return roll + 0.0, pitch, heading + 0.0


def euler_from_rot_nb(rot_nb, *, gimbal_tol=DEFAULT_GIMBAL_TOL):
    """Z-Y-X Euler angles from a body-to-NED rotation matrix.

    Parameters
    ----------
    rot_nb : array_like, shape (..., 3, 3)
        Body (FRD) to NED rotation matrix (columns: body axes in NED).
    gimbal_tol : float, keyword-only
        Threshold on cos(pitch) below which the attitude is treated as gimbal-locked
        (pitch = +-90 deg). There the rotation fixes only heading -/+ roll; the returned angles
        follow the convention roll = 0 and the whole rotation about the vertical in heading.

    Returns
    -------
    roll : ndarray
        Degrees in [-180, 180], positive starboard down.
    pitch : ndarray
        Degrees in [-90, 90], positive bow up.
    heading : ndarray
        Degrees in [0, 360), clockwise from north.

    Notes
    -----
    Computed by the source's equations (44)-(45) (see :func:`vgrav.factors.earth.navigation.
    euler_from_rot_be` and docs/navigation.md) with the NED unit vectors as the local triad.
    """
    rot_nb = np.asarray(rot_nb, dtype=float)
    if rot_nb.shape[-2:] != (3, 3):
        raise ValueError(f"rot_nb must have shape (..., 3, 3), got {rot_nb.shape}")
    north = np.array([1.0, 0.0, 0.0])
    east = np.array([0.0, 1.0, 0.0])
    up = np.array([0.0, 0.0, -1.0])
    return _euler_from_axes(
        rot_nb[..., :, 0],
        rot_nb[..., :, 1],
        rot_nb[..., :, 2],
        east,
        north,
        up,
        gimbal_tol=gimbal_tol,
    )


def rot_e_ned(lat, lon):
    """NED-to-ECEF rotation matrix at geodetic latitude and longitude.

    Parameters
    ----------
    lat, lon : array_like
        Geodetic latitude and longitude in degrees; broadcast against each other.

    Returns
    -------
    rot_e_ned : ndarray, shape (..., 3, 3)
        Columns: the north, east and down unit vectors in ECEF (down is minus the ellipsoid
        normal). ``v_e = rot_e_ned @ v_n``. At a pole the axes are those of the meridian ``lon``
        (north points along that meridian towards the pole's far side, east is 90 deg clockwise).
    """
    s_lat, c_lat = _sincosd(lat)
    s_lon, c_lon = _sincosd(lon)
    zero = np.zeros_like(s_lat * s_lon)
    return _stack_matrix(
        [
            [-s_lat * c_lon, -s_lon, -c_lat * c_lon],
            [-s_lat * s_lon, c_lon, -c_lat * s_lon],
            [c_lat, zero, -s_lat],
        ]
    )
