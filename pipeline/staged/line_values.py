"""Per-line along-track values for the joint method's crossover QA: ``raw`` and ``line``.

A joint solution has one map, so its track values (the map at the vehicle) agree at every
crossing by construction, and their crossover errors say nothing. Crossover QA compares what
each *line* measured. Two such values are written next to the map values in track.csv:

``dg_raw, xi_raw, eta_raw`` (+ ``_sigma``)
    The conventional along-track result
    (:func:`vgrav.pipeline.staged.along_track.along_track_gravity`): EKF + RTS navigation of the
    whole survey with depth, DVL, GNSS and the ties, then smoothed kinematic acceleration minus
    specific force, low-passed along each line. No crossover coupling: the crossover errors of these
    values are the survey's raw misclosures.
``dg_line, xi_line, eta_line``
    The same along-track computation with the joint solution's calibration: the graph's
    accelerometer and gyro biases (one per bias epoch) and its attitude (the platform tilt is
    what separates the deflections from the horizontal accelerometer errors) replace the
    filter's. The velocities stay the filter's (aiding-driven, each line its own), so the
    crossover errors of these values are the misclosures left once the joint graph's sensor and
    attitude errors are removed: the "adjusted" stage of the QA report. Like levelled crossover
    errors they measure internal consistency, not accuracy.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from vgrav.pipeline.staged.config import StagedConfig

__all__ = ["LINE_VALUE_COLUMNS", "line_values"]

log = logging.getLogger(__name__)

#: track.csv columns added by :func:`line_values`
LINE_VALUE_COLUMNS = ("dg_raw", "xi_raw", "eta_raw", "dg_raw_sigma", "xi_raw_sigma",
                      "eta_raw_sigma", "dg_line", "xi_line", "eta_line")


def line_values(prep, survey, config: StagedConfig, *, bias_e: np.ndarray,
                bias_index: np.ndarray, rot_eb: np.ndarray | None = None) -> pd.DataFrame:
    """Raw and joint-calibrated along-track values at ``prep.t_key``.

    Parameters
    ----------
    prep : Prepared
    survey : Survey
    config : StagedConfig
        ``[staged]``: the navigation filter's and the along-track stage's settings.
    bias_e : array (n_bias, 6)
        The joint solution's [accel (m/s^2), gyro (rad/s)] body biases per bias epoch
        (GTSAM's convention: corrected = measured - bias, as the filter's).
    bias_index : int array (K-1,)
        Bias epoch of every keyframe interval.
    rot_eb : array (K, 3, 3), optional
        The joint solution's attitude at the keyframes; when given it replaces the filter's
        too (the platform tilt is the deflections' share of the calibration).

    Returns
    -------
    pandas.DataFrame
        :data:`LINE_VALUE_COLUMNS` (mGal, arcsec), one row per keyframe; ``attrs["seconds"]``.
    """
    from vgrav.pipeline.preprocess.ekf.run import run_ekf
    from vgrav.pipeline.staged.along_track import along_track_gravity

    t0 = time.perf_counter()
    nav = run_ekf(prep, survey, config.ekf)
    t_nav = time.perf_counter() - t0
    raw = along_track_gravity(prep, survey, config.along_track, navigation=nav)
    # the graph's bias of each keyframe: that of the interval it starts (the last keyframe
    # takes the last interval's)
    idx = np.asarray(bias_index, int)
    key_epoch = np.concatenate([idx, idx[-1:]]) if idx.size else np.zeros(len(prep.t_key), int)
    joint_nav = dataclasses.replace(
        nav, accel_bias=np.ascontiguousarray(bias_e[key_epoch, :3]),
        gyro_bias=np.ascontiguousarray(bias_e[key_epoch, 3:]),
        rot_eb=nav.rot_eb if rot_eb is None else np.ascontiguousarray(rot_eb))
    line = along_track_gravity(prep, survey, config.along_track, navigation=joint_nav)
    out = pd.DataFrame({
        "dg_raw": raw["dg"].to_numpy(), "xi_raw": raw["xi"].to_numpy(),
        "eta_raw": raw["eta"].to_numpy(), "dg_raw_sigma": raw["dg_sigma"].to_numpy(),
        "xi_raw_sigma": raw["xi_sigma"].to_numpy(), "eta_raw_sigma": raw["eta_sigma"].to_numpy(),
        "dg_line": line["dg"].to_numpy(), "xi_line": line["xi"].to_numpy(),
        "eta_line": line["eta"].to_numpy()})
    out.attrs["seconds"] = time.perf_counter() - t0
    log.info("along-track line values (raw and joint-calibrated): navigation %.1f s, total %.1f s",
             t_nav, out.attrs["seconds"])
    return out
