"""DVL factor: body-frame velocity over the sea floor, in the DVL's rotated, offset frame.

Row i belongs to keyframe k and a (binned) DVL velocity at ``t_k + dt``::

    R   = R_k dR_i                         (dR_i: gyro-integrated rotation from t_k, fixed)
    v   = v_k + a_i dt                     (a_i: kinematic acceleration, fixed, small)
    v_d = (1 + s) Exp(a)^T R_db (R^T v + w_eb x l)
    r   = (v_d - v_measured) / sigma

with ``s`` the DVL scale error and ``a`` the mounting misalignment (a small rotation of the DVL
frame about its own axes, on top of the nominal mounting of survey.toml), both variables, and
``l`` the lever arm.

``w_eb`` is the body rate relative to the Earth (measured rate minus Earth rate), ``R_db`` the
rotation from body to the DVL frame (the transpose of the mounting rotation sensor -> body).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, skew, stack_keys
from vgrav.factors.state import A, S, V, X

__all__ = ["dvl_family", "right_jacobian_so3"]


def right_jacobian_so3(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3): ``Exp(phi + d) ~ Exp(phi) Exp(J_r(phi) d)``."""
    phi = np.asarray(phi, float)
    theta = float(np.linalg.norm(phi))
    k = skew(phi)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * k + k @ k / 6.0
    return (np.eye(3) - (1 - np.cos(theta)) / theta**2 * k
            + (theta - np.sin(theta)) / theta**3 * k @ k)


def dvl_family(key_index: np.ndarray, dt: np.ndarray, vel_measured_d: np.ndarray,
               sigma: np.ndarray, rot_bd: np.ndarray, lever_arm_b: np.ndarray,
               rate_eb_b: np.ndarray, *, rot_delta: np.ndarray | None = None,
               accel_e: np.ndarray | None = None, loss: RobustLoss | None = None,
               times: np.ndarray | None = None, labels: np.ndarray | None = None
               ) -> FactorFamily:
    """DVL rows on keyframes ``key_index``.

    Parameters
    ----------
    vel_measured_d : array (n, 3)
        Measured velocity in the DVL frame (m/s).
    sigma : array (n,) or (n, 3)
        1-sigma per axis (m/s).
    rot_bd : array (3, 3)
        DVL frame -> body (the mounting rotation of survey.toml).
    rate_eb_b : array (n, 3)
        Body rate relative to the Earth at the measurement time (rad/s).
    rot_delta : array (n, 3, 3), optional
        Body rotation from t_k to the measurement time (identity if None).
    accel_e : array (n, 3), optional
        Kinematic acceleration used to move the keyframe velocity to the measurement time.
    """
    k = np.asarray(key_index, int)
    n = k.size
    dt = np.asarray(dt, float)
    v_meas = np.asarray(vel_measured_d, float)
    inv_sigma = 1.0 / np.broadcast_to(np.asarray(sigma, float).reshape(n, -1), (n, 3))
    rot_db = np.asarray(rot_bd, float).T
    lever = np.asarray(lever_arm_b, float)
    lever_term = np.cross(np.asarray(rate_eb_b, float), lever)  # (n, 3) body
    d_rot = np.broadcast_to(np.eye(3), (n, 3, 3)) if rot_delta is None else rot_delta
    d_rot_t = np.transpose(d_rot, (0, 2, 1))
    acc = np.zeros((n, 3)) if accel_e is None else np.asarray(accel_e, float)

    def evaluate(est) -> Linearization:
        rot_k = est.rot_eb[k]
        vel = est.vel_e[k] + acc * dt[:, None]
        u = np.einsum("nji,nj->ni", rot_k, vel)  # R_k^T v
        body = np.einsum("nij,nj->ni", d_rot_t, u) + lever_term  # R^T v + w x l
        mis = est.dvl_misalignment
        rot_mis_t = Rotation.from_rotvec(mis).as_matrix().T
        rot = rot_mis_t @ rot_db  # body -> (misaligned) DVL frame
        scale = 1.0 + est.dvl_scale
        in_dvl = body @ rot.T
        pred = scale * in_dvl
        r = (pred - v_meas) * inv_sigma
        a = scale * rot[None] @ d_rot_t  # d pred / d u
        j_pose = np.zeros((n, 3, 6))
        j_pose[:, :, :3] = a @ skew(u)
        j_vel = a @ np.transpose(rot_k, (0, 2, 1))
        j_scale = in_dvl[:, :, None]
        j_mis = scale * skew(in_dvl) @ right_jacobian_so3(mis)
        s = inv_sigma[:, :, None]
        return Linearization(residual=r, jacobians=[s * j_pose, s * j_vel, s * j_scale,
                                                    s * j_mis])

    keys = stack_keys(X(k), V(k), np.full(n, S(0), dtype=np.uint64),
                      np.full(n, A(0), dtype=np.uint64))
    return FactorFamily(name="dvl", keys=keys, evaluate=evaluate,
                        loss=loss or RobustLoss("huber"), times=times, labels=labels,
                        sigma=1.0 / inv_sigma)
