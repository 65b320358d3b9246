"""Depth factor: the pressure port's ellipsoidal height equals sea-surface height minus depth.

Row i belongs to keyframe k and a (binned) depth measurement at time ``t_k + dt``::

    p_port = p_k + v_k dt + R_k l_port
    r = (h(p_port) - (ssh - depth) - a(t)) / sigma

with ``a(t)`` the sea-level offset process (:mod:`vgrav.factors.sea_level`) where the graph has
one: the surface the depth is measured from moves with the tide.

The position a fraction of a keyframe interval away is predicted with the keyframe velocity
(the acceleration term is below a millimetre for AUV dynamics over half an interval).
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, skew, stack_keys
from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.state import V, W, X

__all__ = ["depth_family"]


def depth_family(ellipsoid: Ellipsoid, key_index: np.ndarray, dt: np.ndarray,
                 h_measured: np.ndarray, sigma: np.ndarray, lever_arm_b: np.ndarray, *,
                 loss: RobustLoss | None = None, times: np.ndarray | None = None,
                 labels: np.ndarray | None = None, sea_level=None) -> FactorFamily:
    """Depth rows on keyframes ``key_index``.

    Parameters
    ----------
    h_measured : array (n,)
        ``ssh - depth`` (m): the measured ellipsoidal height of the pressure port.
    sigma : array (n,)
        1-sigma of each row (m).
    lever_arm_b : array (3,)
        IMU reference point to pressure port, body frame (m).
    times : array (n,), optional
        Measurement times (s); required with ``sea_level``.
    sea_level : SeaLevelModel, optional
        The sea-level offset process.
    """
    k = np.asarray(key_index, int)
    dt = np.asarray(dt, float)
    h_meas = np.asarray(h_measured, float)
    inv_sigma = 1.0 / np.asarray(sigma, float)
    lever = np.asarray(lever_arm_b, float)
    n = k.size
    keys = [X(k), V(k)]
    if sea_level is not None:
        w_i, wa, wb = sea_level.weights(np.asarray(times, float))
        keys += [W(w_i), W(w_i + 1)]
        j_wa = -(inv_sigma[:, None] * wa)[:, None, :]
        j_wb = -(inv_sigma[:, None] * wb)[:, None, :]

    def evaluate(est) -> Linearization:
        rot = est.rot_eb[k]
        p = est.pos_e[k] + est.vel_e[k] * dt[:, None] + rot @ lever
        lat, lon, h = ecef_to_geodetic(p, ellipsoid)
        up = enu_to_ecef_matrix(lat, lon)[:, :, 2]  # dh/dp
        offset = 0.0
        if sea_level is not None:
            x = est.sea_level
            offset = (np.einsum("nk,nk->n", wa, x[w_i])
                      + np.einsum("nk,nk->n", wb, x[w_i + 1]))
        r = ((h - h_meas - offset) * inv_sigma)[:, None]
        j_pose = np.zeros((n, 1, 6))
        j_pose[:, 0, :3] = np.einsum("ni,nij->nj", up, -rot @ skew(lever)[None])
        j_pose[:, 0, 3:] = np.einsum("ni,nij->nj", up, rot)
        j_vel = (up * dt[:, None])[:, None, :]
        s = inv_sigma[:, None, None]
        jacs = [s * j_pose, s * j_vel]
        if sea_level is not None:
            jacs += [j_wa, j_wb]
        return Linearization(residual=r, jacobians=jacs)

    return FactorFamily(name="depth", keys=stack_keys(*keys), evaluate=evaluate,
                        loss=loss or RobustLoss("huber"), times=times, labels=labels,
                        sigma=(1.0 / inv_sigma)[:, None])
