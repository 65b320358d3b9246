"""IMU-gap bridge: across a gap in the IMU data the vehicle moves with its mean velocity.

Keyframes ``k`` and ``k + 1`` on either side of a gap of ``span`` seconds have no IMU factor
between them. This row keeps their positions consistent with their velocities (which the DVL
pins on both sides)::

    r = (p_{k+1} - p_k - (v_k + v_{k+1}) span / 2) / sigma

The trapezoid is exact for constant acceleration. ``sigma`` (m) is how far the vehicle may
stray from it; the caller takes it per second of gap. The row uses only the solution's own
states: the dead-reckoned track across a gap may be far off (with a DVL dropout around the gap
it was 4.5 m/s off on the faulty demo), and a link to it would drag a stretch that has no fix
of its own after it.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, stack_keys
from vgrav.factors.state import V, X

__all__ = ["gap_position_family"]


def gap_position_family(key_index: np.ndarray, span: np.ndarray,
                        sigma: np.ndarray) -> FactorFamily:
    """Mean-velocity rows between keyframes ``key_index`` and ``key_index + 1``.

    Parameters
    ----------
    key_index : int array (n,)
        The keyframe before each gap.
    span : array (n,)
        Time between the two keyframes (s).
    sigma : array (n,)
        1-sigma of the position misfit, per axis (m).
    """
    k = np.asarray(key_index, int)
    n = k.size
    span = np.asarray(span, float)
    inv = 1.0 / np.asarray(sigma, float)
    j_vel = np.broadcast_to(np.eye(3), (n, 3, 3)) * (-0.5 * span * inv)[:, None, None]

    def evaluate(est) -> Linearization:
        p0, p1 = est.pos_e[k], est.pos_e[k + 1]
        v0, v1 = est.vel_e[k], est.vel_e[k + 1]
        r = (p1 - p0 - 0.5 * (v0 + v1) * span[:, None]) * inv[:, None]
        # Pose3 tangent [rotation, translation (body)]: the position moves by R delta_t
        j0 = np.zeros((n, 3, 6))
        j0[:, :, 3:] = -est.rot_eb[k] * inv[:, None, None]
        j1 = np.zeros((n, 3, 6))
        j1[:, :, 3:] = est.rot_eb[k + 1] * inv[:, None, None]
        return Linearization(residual=r, jacobians=[j0, j1, j_vel, j_vel])

    return FactorFamily(name="imu_gap", keys=stack_keys(X(k), X(k + 1), V(k), V(k + 1)),
                        evaluate=evaluate, loss=RobustLoss("none"),
                        sigma=np.repeat(np.asarray(sigma, float)[:, None], 3, axis=1))
