"""Settings of the staged method (configuration ``[staged]``): :class:`StagedConfig`, with the
navigation filter's and the along-track stage's own settings as sub-tables."""

from __future__ import annotations

from dataclasses import dataclass, field

from vgrav.pipeline.preprocess.ekf.config import EkfConfig
from vgrav.pipeline.staged.along_track import AlongTrackConfig

__all__ = ["StagedConfig"]


@dataclass(frozen=True)
class StagedConfig:
    """Settings of the staged method (configuration ``[staged]``).

    Attributes
    ----------
    ekf : EkfConfig
        ``[staged.ekf]``, the navigation filter
        (:class:`vgrav.pipeline.preprocess.ekf.config.EkfConfig`).
    along_track : AlongTrackConfig
        ``[staged.along_track]`` (:class:`vgrav.pipeline.staged.along_track.AlongTrackConfig`).
    levelling_mode : str
        ``c``, ``t``, ``d`` (GMT x2sys_solve -E modes) or ``none`` ["t"].
    levelling_datum : str
        ``mean`` (the offsets of each connected group of lines sum to zero, which keeps the
        gravity ties' absolute level) or the id of a line held fixed ["mean"].
    min_angle : float
        deg, crossings at a smaller angle are not used [10.0].
    min_dt : float
        s, crossings whose two passes are closer in time are not crossovers [60.0].
    depth_tolerance : float
        Along-track values whose depth differs from the reference depth by more than this (m)
        are not gridded (the staged chain has no vertical continuation).
    block_spacing : float
        m, block size of the block means before the spline; 0 chooses a quarter of the product
        grid spacing [0.0].
    spline_damping : float
        Damping (Tikhonov) of verde's biharmonic spline; 0 for none [1e-4].
    max_distance : float
        m, grid nodes farther than this from every data block are not constrained (NaN in
        map.tif, absent from map.csv); 0 chooses one grid spacing [0.0].
    cv_splits : int
        Folds of the spline's block cross-validation whose rms residual enters the node sigma
        (0: none) [5].
    sensors_interval : float
        s between the rows of sensors.csv [10.0].
    """

    ekf: EkfConfig = field(default_factory=EkfConfig)
    along_track: AlongTrackConfig = field(default_factory=AlongTrackConfig)
    depth_tolerance: float = 20.0
    levelling_mode: str = "t"
    levelling_datum: str = "mean"
    min_angle: float = 10.0
    min_dt: float = 60.0
    block_spacing: float = 0.0
    spline_damping: float = 1e-4
    max_distance: float = 0.0
    cv_splits: int = 5
    sensors_interval: float = 10.0
