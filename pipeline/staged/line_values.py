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
import pickle
import time
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from vgrav.pipeline.staged.config import StagedConfig

__all__ = ["LINE_VALUE_COLUMNS", "RawStage", "line_values"]

log = logging.getLogger(__name__)

#: track.csv columns added by :func:`line_values`
LINE_VALUE_COLUMNS = ("dg_raw", "xi_raw", "eta_raw", "dg_raw_sigma", "xi_raw_sigma",
                      "eta_raw_sigma", "dg_line", "xi_line", "eta_line")


def _raw_stage(prep, survey, config: StagedConfig):
    """The filter's navigation and the raw along-track values (nav, raw, seconds)."""
    from vgrav.pipeline.preprocess.ekf.run import run_ekf
    from vgrav.pipeline.staged import kernel_warmup
    from vgrav.pipeline.staged.along_track import along_track_gravity

    # its compiled kernels, not a second compilation here (nor a third process compiling
    # beside the warm-up and the solve)
    kernel_warmup.before_first_use("line values")
    t0 = time.perf_counter()
    nav = run_ekf(prep, survey, config.ekf)
    t_nav = time.perf_counter() - t0
    raw = along_track_gravity(prep, survey, config.along_track, navigation=nav)
    return nav, raw, t_nav


class _Collector(logging.Handler):
    """Log records of the child, sent to the parent to be logged there."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.records: list[tuple[str, int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append((record.name, record.levelno, record.getMessage()))


def _child(conn, prep, survey, config) -> None:
    root, vlog = logging.getLogger(), logging.getLogger("vgrav")
    for lg in (root, vlog):  # the parent's terminal and log file are not the child's
        for h in list(lg.handlers):
            lg.removeHandler(h)
    collector = _Collector()
    vlog.addHandler(collector)
    vlog.setLevel(logging.INFO)
    try:
        nav, raw, t_nav = _raw_stage(prep, survey, config)
        _send(conn, ("ok", (nav, raw, t_nav), collector.records))
    except BaseException as exc:  # reported to the parent, which falls back
        _send(conn, ("error", f"{type(exc).__name__}: {exc}", collector.records))
    finally:
        conn.close()


def _send(conn, message) -> None:
    """``message`` through the pipe with its arrays' data out of band (pickle protocol 5):
    the receiver reads each array's bytes into the buffer the array is then built on, instead
    of one bytes object of the whole message and a copy of every array out of it (the
    navigation's covariances of an 8 h survey are 0.15 GB)."""
    buffers = []
    head = pickle.dumps(message, protocol=5, buffer_callback=buffers.append)
    views = [b.raw() for b in buffers]
    conn.send((head, [v.nbytes for v in views]))
    for view in views:
        conn.send_bytes(view)


def _receive(conn):
    """The message :func:`_send` sent."""
    head, sizes = conn.recv()
    buffers = []
    for size in sizes:
        buf = bytearray(size)
        if size:
            conn.recv_bytes_into(buf)
        else:
            conn.recv_bytes()
        buffers.append(buf)
    return pickle.loads(head, buffers=buffers)


class RawStage:
    """The raw stage (the filter's navigation and the raw along-track values) in a forked
    child process, started before the joint solve so that the two use both cores; on a
    machine without fork, with one core, or inside a daemonic process (a dask worker) it runs
    here when asked for. The child also compiles the filter's kernels into numba's cache on a
    first run, while the parent solves.
    """

    def __init__(self, prep, survey, config: StagedConfig, *, parallel: bool = True) -> None:
        import os

        from vgrav.pipeline.forking import flush_standard_streams, fork_context

        self._args = (prep, survey, config)
        self._proc = self._conn = None
        self._t0 = time.perf_counter()
        ctx = fork_context() if parallel and (os.cpu_count() or 1) > 1 else None
        if ctx is None:
            return
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(send, prep, survey, config), daemon=True)
        flush_standard_streams()
        try:
            proc.start()
        except OSError as exc:  # no memory for the fork, a process limit: run it here
            log.info("line values: no child process (%s); the raw stage runs after the solve",
                     exc)
            recv.close()
            send.close()
            return
        send.close()
        self._proc, self._conn = proc, recv
        log.info("line values: the raw stage (filter, smoother, along-track) runs in process "
                 "%d beside the solve", proc.pid)

    def result(self):
        """(nav, raw, filter seconds); waits for the child (re-logging its records), or
        computes here if there is none or it failed."""
        if self._proc is not None:
            from vgrav.pipeline.staged import kernel_warmup

            # a first run: the child may still wait for the warm-up's kernels, and this
            # process has nothing else to do; the child is done when its pipe is readable
            kernel_warmup.assist(stop=lambda: self._conn.poll(0))
            try:
                status, payload, records = _receive(self._conn)
            except (EOFError, OSError) as exc:
                status, payload, records = "error", f"no result ({exc})", []
            finally:
                self._conn.close()
                self._proc.join()
                self._proc = None
            for name, level, msg in records:
                logging.getLogger(name).log(level, "%s", msg)
            if status == "ok":
                log.info("line values: raw stage from the child, %.1f s after it started",
                         time.perf_counter() - self._t0)
                return payload
            log.warning("line values: the child process failed (%s); computing here", payload)
        return _raw_stage(*self._args)

    def close(self) -> None:
        """Stop a child whose result is no longer wanted (a failed solve)."""
        if self._proc is not None:
            self._proc.terminate()
            self._proc.join()
            self._conn.close()
            self._proc = None


def line_values(prep, survey, config: StagedConfig, *, bias_e: np.ndarray,
                bias_index: np.ndarray, rot_eb: np.ndarray | None = None,
                raw_stage: RawStage | None = None) -> pd.DataFrame:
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
    raw_stage : RawStage, optional
        The raw stage started earlier (in a child process); default: computed here.

    Returns
    -------
    pandas.DataFrame
        :data:`LINE_VALUE_COLUMNS` (mGal, arcsec), one row per keyframe; ``attrs["seconds"]``.
    """
    from vgrav.pipeline.staged.along_track import along_track_gravity

    t0 = time.perf_counter()
    stage = raw_stage or RawStage(prep, survey, config, parallel=False)
    nav, raw, t_nav = stage.result()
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
