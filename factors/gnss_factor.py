"""GNSS fix factor: the antenna position at the fix time, whitened in local east/north/up.

Row i belongs to keyframe k and a fix at ``t_k + dt``::

    p_ant = p_k + v_k dt + R_k l_ant
    r = diag(1/sigma_enu) R_en^T (p_ant - p_fix)
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, skew, stack_keys
from vgrav.factors.earth.geodesy import enu_to_ecef_matrix
from vgrav.factors.state import V, X

__all__ = ["gnss_family"]


def gnss_family(key_index: np.ndarray, dt: np.ndarray, pos_fix_e: np.ndarray,
                lat: np.ndarray, lon: np.ndarray, sigma_enu: np.ndarray,
                lever_arm_b: np.ndarray, *, loss: RobustLoss | None = None,
                times: np.ndarray | None = None, labels: np.ndarray | None = None
                ) -> FactorFamily:
    """GNSS rows.

    Parameters
    ----------
    pos_fix_e : array (n, 3)
        Fixes converted to ECEF (m).
    lat, lon : array (n,)
        Fix latitude and longitude (deg), for the ENU whitening frame.
    sigma_enu : array (n, 3)
        1-sigma east, north, up (m).
    """
    k = np.asarray(key_index, int)
    n = k.size
    dt = np.asarray(dt, float)
    fix = np.asarray(pos_fix_e, float)
    lever = np.asarray(lever_arm_b, float)
    whiten = (1.0 / np.asarray(sigma_enu, float))[:, :, None] * np.transpose(
        enu_to_ecef_matrix(lat, lon), (0, 2, 1))

    def evaluate(est) -> Linearization:
        rot = est.rot_eb[k]
        p = est.pos_e[k] + est.vel_e[k] * dt[:, None] + rot @ lever
        r = np.einsum("nij,nj->ni", whiten, p - fix)
        j_pose = np.zeros((n, 3, 6))
        j_pose[:, :, :3] = -rot @ skew(lever)[None]
        j_pose[:, :, 3:] = rot
        j_vel = np.broadcast_to(np.eye(3), (n, 3, 3)) * dt[:, None, None]
        return Linearization(residual=r, jacobians=[whiten @ j_pose, whiten @ j_vel])

    return FactorFamily(name="gnss", keys=stack_keys(X(k), V(k)), evaluate=evaluate,
                        loss=loss or RobustLoss("cauchy", k=2.5, reject=5.0), times=times,
                        labels=labels, sigma=np.asarray(sigma_enu, float))
