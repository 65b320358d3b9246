"""What the preprocessing stage takes and gives: its options (:class:`PreprocessConfig`), the
prepared survey on keyframes (:class:`Prepared`, :class:`AidingRows`) and the count of rejected
aiding rows that both methods report (:func:`rejection_summary`). The stage itself is
:func:`vgrav.pipeline.preprocess.prepare.prepare`.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.pipeline.preprocess.aiding import DEFAULT_THRESHOLD, GnssScreen
from vgrav.pipeline.preprocess.alignment import Alignment, StationaryOptions
from vgrav.pipeline.preprocess.dead_reckoning import DeadReckoningOptions, Trajectory
from vgrav.pipeline.preprocess.fdi import FdiConfig
from vgrav.pipeline.preprocess.imu_resample import DEFAULT_GAP_FACTOR, Resampled
from vgrav.pipeline.preprocess.segmentation import SegmentationOptions

__all__ = ["AidingRows", "PreprocessConfig", "Prepared", "rejection_summary"]


@dataclass(frozen=True)
class PreprocessConfig:
    """Options of the preprocessing stage (defaults in brackets).

    Attributes
    ----------
    keyframe_interval : float
        s between graph keyframes [1.0]. Measured on the demo: with 2 s the velocity inside a
        keyframe interval is represented too coarsely for 3 mm/s DVL data (DVL scale 0.16 %
        off at 5.5 sigma, horizontal position 0.66 m at 2.3 sigma); with 1 s both are
        consistent (scale 0.016 %, 0.6 sigma; position 0.16 m, 0.7 sigma).
    resample_rate : float
        Target rate of the combined IMU intervals, Hz [10.0]; the combination factor is the
        nearest integer to ``imu_rate / resample_rate`` (20 for a 200 Hz IMU).
    gap_factor : float
        An IMU step longer than this many nominal intervals is a gap [1.5].
    spike_threshold : float
        Spike rejection threshold of the depth and DVL bins, robust sigmas [5.0].
    depth_wave_sigma : float
        m, rms vertical wave motion at the surface that the pressure sensor does not see (the
        vehicle rides the wave particles, whose pressure is that of their mean depth, while the
        IMU follows the motion); added to each depth row's sigma as
        ``depth_wave_sigma * exp(-depth_wave_decay * depth)`` (0: off) [0.15]. Measured on the
        demo at 30 m: the depth residuals of the joint graph were 1.9 sigma rms with the 7-9 s
        period of the waves; with the term 1.16.
    depth_wave_decay : float
        1/m, decay of the wave motion with depth (deep-water wave number; 0.08 for 7 s waves)
        [0.08].
    dvl_min_depth : float
        m: DVL rows shallower than this (dead-reckoned depth at the ping) are not passed on to
        the processing: wave orbital motion there (accelerations of about 1 m/s^2) is faster
        than the keyframes can follow and would bias the DVL scale and alignment [5.0]. The
        dead reckoning still uses them.
    dvl_max_gap : float
        s without usable DVL pings that count as a dropout (bridged by the IMU) [3.0].
    gnss_threshold : float
        Gross-outlier threshold of the GNSS screening, robust sigmas [5.0].
    gnss_cluster_gap : float
        s between fixes that start a new surfacing [60.0].
    gnss_track_sigma : float
        m: uncertainty of the unaided dead-reckoned track at its anchor, for screening fixes of
        small surfacings [50.0] ...
    gnss_track_drift : float
        ... growing by this many m per s away from the anchor [0.05].
    redundant_detect : bool
        Run the fault detection of a redundant IMU [True].
    fdi : FdiConfig
        Its options (``[preprocess.fdi]``, :class:`~vgrav.pipeline.preprocess.fdi.FdiConfig`).
    tide : bool
        Compute the Longman tide [True].
    stationary, segmentation, dead_reckoning
        Options of those steps (:class:`~vgrav.pipeline.preprocess.alignment.StationaryOptions`,
        :class:`~vgrav.pipeline.preprocess.segmentation.SegmentationOptions`,
        :class:`~vgrav.pipeline.preprocess.dead_reckoning.DeadReckoningOptions`).
    """

    keyframe_interval: float = 1.0
    resample_rate: float = 10.0
    gap_factor: float = DEFAULT_GAP_FACTOR
    spike_threshold: float = DEFAULT_THRESHOLD
    depth_wave_sigma: float = 0.15
    depth_wave_decay: float = 0.08
    dvl_min_depth: float = 5.0
    dvl_max_gap: float = 3.0
    gnss_threshold: float = DEFAULT_THRESHOLD
    gnss_cluster_gap: float = 60.0
    gnss_track_sigma: float = 50.0
    gnss_track_drift: float = 0.05
    redundant_detect: bool = True
    fdi: FdiConfig = field(default_factory=FdiConfig)
    tide: bool = True
    stationary: StationaryOptions = field(default_factory=StationaryOptions)
    segmentation: SegmentationOptions = field(default_factory=SegmentationOptions)
    dead_reckoning: DeadReckoningOptions = field(default_factory=DeadReckoningOptions)


@dataclass(frozen=True, eq=False)
class AidingRows:
    """Binned or screened aiding measurements attached to keyframes.

    ``key_index`` (m,) keyframe of each row; ``dt`` (m,) s, the measurement time minus the
    keyframe time; ``t`` (m,) the measurement (mean) time; ``data`` the per-row arrays (names
    documented where :func:`prepare` fills them); ``n_rejected`` samples rejected in screening,
    ``rejected_t`` their times (s).
    """

    key_index: np.ndarray
    dt: np.ndarray
    t: np.ndarray
    data: dict
    n_rejected: int = 0
    rejected_t: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, eq=False)
class Prepared:
    """Everything the graph needs, on the survey time scale.

    Attributes
    ----------
    ellipsoid : Ellipsoid
    time_origin : datetime.datetime
    imu : Resampled
        Calibrated, combined body-frame increments at about ``resample_rate`` Hz (``dvel_b`` and
        ``dpos_b`` referred to each interval's start).
    imu_factor : int
        Input samples per resampled interval.
    imu_gaps : ndarray (g, 2)
        IMU gaps, s.
    t_key : ndarray (n,)
        Keyframe times (resampled interval boundaries), s.
    sample_interval : ndarray (len(imu),) int
        Keyframe interval ``k`` (``t_key[k] <= t_start < t_key[k+1]``) of each resampled
        interval.
    trajectory : Trajectory
        Dead-reckoned initial values at ``t_key`` (pos_e, vel_e, rot_eb).
    alignment : Alignment
        Static alignment used for the initial attitude; ``alignment_period`` (start, end) s.
    stationary : pandas.DataFrame
        ``t_start, t_end, source`` ("gravity_tie" or "imu") of every stationary period.
    depth : AidingRows
        ``data``: ``depth`` (m), ``h_measured`` (ssh - depth, m: the pressure port's
        ellipsoidal height), ``sigma`` (m), ``n_used``, ``lever_arm_b`` (3,).
    dvl : AidingRows
        ``data``: ``vel_d`` (m, 3) m/s, ``sigma`` (m, 3), ``rate_eb_b`` (m, 3) rad/s at the row
        time, ``n_used``, ``rot_bd`` (3, 3), ``lever_arm_b`` (3,); ``dvl_dropouts`` (d, 2) s.
    gnss : AidingRows
        Accepted fixes, nearest keyframe each: ``pos_e`` (antenna, ECEF m), ``lat``, ``lon``,
        ``h``, ``sigma_enu`` (m, 3), ``lever_arm_b``; ``gnss_screen`` the screening of all fixes.
    lines : pandas.DataFrame
        ``line_id, t_start, t_end, kind``; ``lines_source`` "lines.csv" or "detected".
    key_line : ndarray (n,) of str
        line_id of each keyframe ("" outside every line).
    tide_up_key, tide_up_interval : ndarray (n,), (n-1,)
        Longman vertical tidal acceleration, m/s^2 positive up, at the keyframes and at the
        keyframe-interval midpoints (zeros when disabled).
    redundant : dict or None
        For kind redundant: ``{"gyro": RedundantResult, "accel": RedundantResult}``.
    log : list of str
        One line per decision.
    """

    ellipsoid: Ellipsoid
    time_origin: _dt.datetime
    imu: Resampled
    imu_factor: int
    imu_gaps: np.ndarray
    t_key: np.ndarray
    sample_interval: np.ndarray
    trajectory: Trajectory
    alignment: Alignment
    alignment_period: tuple[float, float]
    stationary: pd.DataFrame
    depth: AidingRows
    dvl: AidingRows
    dvl_dropouts: np.ndarray
    gnss: AidingRows
    gnss_screen: GnssScreen
    lines: pd.DataFrame
    lines_source: str
    key_line: np.ndarray
    tide_up_key: np.ndarray
    tide_up_interval: np.ndarray
    redundant: dict | None
    log: list[str]


def rejection_summary(prep: Prepared, sensor: str, rows: int, rejected: np.ndarray,
                      line: np.ndarray) -> dict:
    """summary.json's ``rejected`` entry of one aiding sensor (``depth``, ``dvl``, ``gnss``).

    Two stages reject: the preprocessing's screening (spikes within a keyframe bin, gross
    GNSS outliers against their surfacing; :attr:`AidingRows.rejected_t`) before the solve,
    and the solve's robust loss or gate afterwards (``rejected``, one flag per solved row on
    line ``line``).

    Returns
    -------
    dict
        ``rows`` (rows solved + samples screened out), ``rejected`` (both stages),
        ``screened`` and ``robust`` (each stage), ``by_line`` (both stages, lines with any).
    """
    aiding = getattr(prep, sensor, None)
    t_scr = (np.asarray(aiding.rejected_t, float) if isinstance(aiding, AidingRows)
             else np.zeros(0))
    k = np.clip(np.searchsorted(prep.t_key, t_scr, side="right") - 1, 0, len(prep.t_key) - 1)
    rejected = np.asarray(rejected, bool)
    counts = pd.Series(np.concatenate([np.asarray(line, str)[rejected],
                                       np.asarray(prep.key_line, str)[k]])).value_counts()
    return {"rows": int(rows) + t_scr.size, "rejected": int(rejected.sum()) + t_scr.size,
            "screened": int(t_scr.size), "robust": int(rejected.sum()),
            "by_line": {str(key): int(v) for key, v in sorted(counts.items())}}
