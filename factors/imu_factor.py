"""Preintegrated IMU factors in ECEF with Earth rotation and the gravitation as a variable.

GTSAM's ``ImuFactorWithGravityVector`` predicts keyframe k+1 from keyframe k with exact
constant-rate rotating-frame dynamics when ``omegaCoriolis`` is the Earth rate in the navigation
frame (ECEF: ``[0, 0, omega]``); the centrifugal term comes from the position itself, so the
gravity the factor needs is *gravitation* (normal gravitation + disturbance + tide), taken from
the interval's variable ``g k`` rather than from the parameters.

Inputs are resampled increments (about 10 Hz) whose velocity increment is referred to the body
frame at the start of each sample interval (see ``vgrav.pipeline.preprocess.imu_resample``): GTSAM
applies each sample's specific force with the attitude at the sample start, which is then exact for
constant body rates (measured: a body fixed to the rotating Earth stays put to 3e-9 m over 100 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from vgrav.factors.state import B, G, V, X

__all__ = ["ImuNoise", "imu_factors", "preintegration_params", "split_samples"]


@dataclass(frozen=True)
class ImuNoise:
    """White-noise densities of the IMU.

    Parameters
    ----------
    gyro_arw : float
        Angle random walk, rad/sqrt(s).
    accel_vrw : float
        Velocity random walk, (m/s)/sqrt(s) = (m/s^2)/sqrt(Hz).
    integration_sigma : float
        Position integration noise density (m/sqrt(s)^3... as in GTSAM), covering the
        discretisation of the resampled increments.
    """

    gyro_arw: float
    accel_vrw: float
    integration_sigma: float = 1e-7


def preintegration_params(omega: float, noise: ImuNoise) -> gtsam.PreintegrationParams:
    """GTSAM preintegration parameters for the ECEF navigation frame."""
    # n_gravity is a placeholder: the WithGravityVector factors use the g variable instead.
    params = gtsam.PreintegrationParams(np.array([0.0, 0.0, -9.8]))
    params.setOmegaCoriolis(np.array([0.0, 0.0, omega]))
    params.setGyroscopeCovariance(np.eye(3) * noise.gyro_arw**2)
    params.setAccelerometerCovariance(np.eye(3) * noise.accel_vrw**2)
    params.setIntegrationCovariance(np.eye(3) * noise.integration_sigma**2)
    return params


def split_samples(sample_dt: np.ndarray, dtheta_b: np.ndarray, dvel_b: np.ndarray,
                  dpos_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two GTSAM half-steps per sample that reproduce its velocity *and* position increment.

    GTSAM integrates a constant specific force per step, so one step per sample matches the
    start-referred velocity increment but not the double integral ``dpos_b`` (error of order
    ``omega dt^3 f / 12``: 0.03 mGal of apparent horizontal gravity at 10 Hz for a body turning
    with the Earth). With halves of constant (start-frame) specific force a1 and a2::

        dvel = (a1 + a2) T / 2,   dpos = T^2 (3 a1 + a2) / 8
        a1 = 4 dpos / T^2 - dvel / T,   a2 = 3 dvel / T - 4 dpos / T^2

    and a2 is handed to GTSAM in the body frame at mid-sample (rotated by half the sample's
    rotation), the frame GTSAM applies it in.

    Returns
    -------
    acc_b, omega_b : arrays (2n, 3)
        Specific force and rate of each half-step.
    dt : array (2n,)
    """
    t = sample_dt[:, None]
    a1 = 4.0 * dpos_b / t**2 - dvel_b / t
    a2 = 3.0 * dvel_b / t - 4.0 * dpos_b / t**2
    half = Rotation.from_rotvec(0.5 * dtheta_b)
    a2_mid = half.inv().apply(a2)
    n = sample_dt.size
    acc = np.empty((2 * n, 3))
    acc[0::2], acc[1::2] = a1, a2_mid
    omega = np.repeat(dtheta_b / t, 2, axis=0)
    return acc, omega, np.repeat(0.5 * sample_dt, 2)


def imu_factors(params: gtsam.PreintegrationParams, sample_dt: np.ndarray,
                dtheta_b: np.ndarray, dvel_b: np.ndarray, sample_interval: np.ndarray,
                intervals: np.ndarray, bias_hat: np.ndarray | None = None,
                dpos_b: np.ndarray | None = None, bias_index: np.ndarray | None = None
                ) -> list[gtsam.ImuFactorWithGravityVector]:
    """One preintegrated factor per keyframe interval.

    Parameters
    ----------
    sample_dt : array (n,)
        Duration of each resampled sample (s).
    dtheta_b, dvel_b : arrays (n, 3)
        Resampled increments (rad, m/s), velocity referred to the sample's start frame.
    sample_interval : int array (n,)
        Keyframe interval each sample belongs to (samples sorted by time).
    intervals : int array (m,)
        The intervals that get a factor (those with complete IMU data).
    bias_hat : array (n_bias, 6), optional
        Bias linearisation point [accel, gyro] per bias variable (zero if None).
    dpos_b : arrays (n, 3), optional
        Start-referred double integral of specific force per sample (m); when given, each sample
        is integrated as two half-steps that reproduce it (:func:`split_samples`).
    bias_index : int array (m,), optional
        Bias variable ``b j`` used by each interval (default: ``b k`` for interval k). Bias
        *epochs* longer than a keyframe interval keep the bias chain well conditioned.
    """
    if dpos_b is not None:
        acc, omega, sample_dt = split_samples(sample_dt, dtheta_b, dvel_b, dpos_b)
        sample_interval = np.repeat(sample_interval, 2)
    else:
        acc = dvel_b / sample_dt[:, None]
        omega = dtheta_b / sample_dt[:, None]
    bounds = np.searchsorted(sample_interval, np.stack([intervals, intervals + 1]), side="left")
    factors = []
    bias_index = intervals if bias_index is None else np.asarray(bias_index, int)
    for k, j, lo, hi in zip(intervals, bias_index, bounds[0], bounds[1], strict=True):
        b = np.zeros(6) if bias_hat is None else bias_hat[j]
        pim = gtsam.PreintegratedImuMeasurements(
            params, gtsam.imuBias.ConstantBias(b[:3], b[3:]))
        for i in range(lo, hi):
            pim.integrateMeasurement(acc[i], omega[i], sample_dt[i])
        factors.append(gtsam.ImuFactorWithGravityVector(X(k), V(k), X(k + 1), V(k + 1), B(j),
                                                        G(k), pim))
    return factors
