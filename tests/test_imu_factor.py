"""The ECEF preintegration against exact motion: a body fixed to the rotating Earth."""

from __future__ import annotations

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.ellipsoids import get_ellipsoid
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.imu_factor import ImuNoise, imu_factors, preintegration_params
from vgrav.factors.state import B, G, V, X

ELL = get_ellipsoid("PZ-90.11")


def _earth_fixed_samples(dt, n):
    p = geodetic_to_ecef(np.array([48.3]), np.array([-5.2]), np.array([-800.0]), ELL)[0]
    om = np.array([0.0, 0.0, ELL.omega])
    grav = normal_gravity_ecef(p[None], ELL, centrifugal=False)[0]
    rot = gtsam.Rot3.Ypr(-2.1, 0.05, 0.3)
    r_be = rot.matrix().T
    f_b = -r_be @ (grav - np.cross(om, np.cross(om, p)))
    w_b = r_be @ om
    # exact start-referred increments for constant body rate and body-fixed specific force
    taus = np.linspace(0, dt, 2001)
    rv = Rotation.from_rotvec(np.outer(taus, w_b)).apply(f_b)
    dvel = np.trapezoid(rv, taus, axis=0)
    steps = 0.5 * (rv[1:] + rv[:-1]) * np.diff(taus)[:, None]
    inner = np.concatenate([[np.zeros(3)], np.cumsum(steps, axis=0)])
    dpos = np.trapezoid(inner, taus, axis=0)
    tile = lambda v: np.tile(v, (n, 1))  # noqa: E731
    return p, rot, grav, np.full(n, dt), tile(w_b * dt), tile(dvel), tile(dpos)


def _position_error(use_dpos, dt=0.5, n=120):
    p, rot, grav, sdt, dth, dv, dp = _earth_fixed_samples(dt, n)
    params = preintegration_params(ELL.omega, ImuNoise(1e-6, 1e-5))
    fac = imu_factors(params, sdt, dth, dv, np.zeros(n, int), np.array([0]),
                      dpos_b=dp if use_dpos else None)[0]
    values = gtsam.Values()
    for k in (0, 1):
        values.insert(X(k), gtsam.Pose3(rot, p))
        values.insert(V(k), np.zeros(3))
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    values.insert(G(0), grav)
    err = fac.unwhitenedError(values)
    # GTSAM's residual order: rotation, position, velocity
    return np.linalg.norm(err[3:6]), np.linalg.norm(err[6:9]), np.linalg.norm(err[:3])


def test_half_steps_remove_position_integration_error():
    pos_plain, vel_plain, _ = _position_error(False)
    pos_split, vel_split, rot_split = _position_error(True)
    # 60 s at 2 Hz: one constant step per sample leaves 0.6 mm of position error (measured),
    # the two half-steps leave rounding (5e-10 m)
    assert pos_plain > 1e-4
    assert pos_split < 1e-8
    assert vel_split < 1e-10 and vel_plain < 1e-6
    assert rot_split < 1e-12
