"""The EKF's settings (:class:`EkfConfig`), its error-state layout (:data:`STATE_SLICES` and the
index constants the kernels use) and its result (:class:`NavigationSolution`).

The error state's 25 components and their dynamics are in
:mod:`vgrav.pipeline.preprocess.ekf.models`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["EkfConfig", "N_STATES", "NavigationSolution", "STATE_SLICES"]

# error-state layout
POS, VEL, ATT, BA, BG, SCALE, MIS, GRAV, DRIFT = 0, 3, 6, 9, 12, 15, 16, 19, 22
N_STATES = 25
#: Slices of the error state by name.
STATE_SLICES = {"position": slice(POS, POS + 3), "velocity": slice(VEL, VEL + 3),
                "attitude": slice(ATT, ATT + 3), "accel_bias": slice(BA, BA + 3),
                "gyro_bias": slice(BG, BG + 3), "dvl_scale": slice(SCALE, SCALE + 1),
                "dvl_misalignment": slice(MIS, MIS + 3), "gravity": slice(GRAV, GRAV + 3),
                "accel_drift": slice(DRIFT, DRIFT + 3)}


@dataclass(frozen=True)
class EkfConfig:
    """Filter settings of the staged method (configuration ``[staged.ekf]``).

    The sensor noise figures (IMU random walks and bias models, DVL, depth and GNSS sigmas, DVL
    scale prior) come from survey.toml; these are the filter's own choices.

    Attributes
    ----------
    initial_position_sigma : float
        m, per axis, at the first keyframe [10.0].
    initial_velocity_sigma : float
        m/s, per axis [0.5].
    initial_tilt_sigma : float
        arcsec, roll and pitch of the static alignment [30.0]: the alignment levels the
        accelerometers, so its tilt carries the horizontal bias and deflection (10 mGal is 2").
    initial_heading_sigma : float
        deg, the floor of the heading sigma; the alignment's own sigma times three is used when
        larger [0.2].
    dvl_misalignment_sigma : float
        deg per axis, prior of the DVL mounting misalignment on top of survey.toml's rotation [1.0].
    zupt_sigma : float
        m/s per axis, zero-velocity updates in the stationary periods [0.002].
    tie_zupt_sigma : float
        m/s per axis, zero-velocity updates during a gravity tie, where the vehicle rests on a
        fixed support (as the joint method's tie rows) [1e-4].
    zupt_max_depth_rate : float
        m/s: a stationary period found from the IMU alone (not a gravity tie) is used for
        zero-velocity updates only if the depth sensor's rate over it is below this [0.02]. A
        steady descent without bottom lock is as quiet to the IMU as rest.
    tie_position_sigma : float
        m per axis, the gravity tie's position [1.0].
    gravity_states : bool
        Estimate the gravity disturbance as Gauss-Markov states [True]. Without them the
        disturbance is left to the accelerometer bias states and to the along-track stage.
    gravity_sigma_dg : float
        mGal, prior sigma of the vertical disturbance state [30.0].
    gravity_sigma_deflection : float
        arcsec, prior sigma of each horizontal component (times |gamma|) [10.0].
    gravity_correlation_length : float
        m of travelled distance, correlation length of the Gauss-Markov disturbance [2000.0].
    gap_velocity_sigma : float
        m/s per sqrt(s): velocity random walk while the IMU has a gap [0.5].
    gap_attitude_sigma : float
        rad per sqrt(s): attitude random walk while the IMU has a gap [1e-3].
    gate : float
        Innovation gate in sigmas for depth, DVL and GNSS rows (0: off) [5.0].
    gate_max_run : int
        After this many consecutive rejected rows of one sensor the next row is used whatever
        its innovation, so that a filter that has drifted cannot lock itself out [10].
    accel_drift_sigma : float
        mGal/h, prior of the linear accelerometer bias drift rate when survey.toml does not
        declare ``accel_bias_drift`` (the source's 1e-4 m/s^2 per hour) [10.0]. The gyro drift
        rate is not a state (navigation-grade gyros: its effect is below the random walk).
    """

    initial_position_sigma: float = 10.0
    initial_velocity_sigma: float = 0.5
    initial_tilt_sigma: float = 30.0
    initial_heading_sigma: float = 0.2
    dvl_misalignment_sigma: float = 1.0
    zupt_sigma: float = 0.002
    tie_zupt_sigma: float = 1e-4
    zupt_max_depth_rate: float = 0.02
    tie_position_sigma: float = 1.0
    gravity_states: bool = True
    gravity_sigma_dg: float = 30.0
    gravity_sigma_deflection: float = 10.0
    gravity_correlation_length: float = 2000.0
    gap_velocity_sigma: float = 0.5
    gap_attitude_sigma: float = 1e-3
    gate: float = 5.0
    gate_max_run: int = 10
    accel_drift_sigma: float = 10.0


@dataclass(frozen=True, eq=False)
class NavigationSolution:
    """Smoothed (and filtered) navigation at the keyframes.

    Attributes
    ----------
    t : (K,) s
    pos_e, vel_e : (K, 3) smoothed ECEF position (m) and velocity (m/s)
    rot_eb : (K, 3, 3) smoothed body-to-ECEF attitude
    accel_bias, gyro_bias : (K, 3) m/s^2, rad/s (body)
    dvl_scale : (K,) relative scale error s (measured = (1 + s) true)
    dvl_misalignment : (K, 3) rad
    gravity_enu : (K, 3) m/s^2, the disturbance state at the reference depth
    accel_drift : (K, 3) m/s^3, accelerometer bias drift rate (body)
    cov : (K, 25, 25) smoothed error covariance (layout :data:`STATE_SLICES`)
    var_filtered : (K, 22) diagonal of the filtered covariance
    filtered : dict
        The filtered (forward-only) ``pos_e, vel_e, rot_eb, accel_bias, gravity_enu``.
    innovations : dict of str to dict
        Per sensor (``depth``, ``dvl``, ``gnss``): ``t``, ``key``, ``innovation`` (sensor units:
        m, m/s, m), ``sigma`` (sqrt of the innovation variance) and ``rejected``.
    reference_depth_m, h_ref : float
        Depth of the map surface (m, positive down) that ``gravity_enu`` refers to, and its
        ellipsoidal height.
    seconds : dict
        Wall time of the filter and the smoother.
    """

    t: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    rot_eb: np.ndarray
    accel_bias: np.ndarray
    gyro_bias: np.ndarray
    dvl_scale: np.ndarray
    dvl_misalignment: np.ndarray
    gravity_enu: np.ndarray
    accel_drift: np.ndarray
    cov: np.ndarray
    var_filtered: np.ndarray
    filtered: dict
    innovations: dict
    reference_depth_m: float
    h_ref: float
    seconds: dict = field(default_factory=dict)
