"""What the fault detection of a redundant IMU reports: parity.csv, the ``fdi`` block of
summary.json and the log lines.

parity.csv (docs/products.md) has one row per FDI window and block: ``t`` the window's end (s),
``block`` (gyro | accel), ``parity_1 .. parity_<M-3>`` the full block's whitened parity mean
over the window (dimensionless: per component standard normal per second of data without a
fault, apart from the healthy offset), ``statistic`` the largest GLR statistic of the sensors
tested there (up to a detection, those of the detecting test) and ``threshold`` its threshold
(empty where not tested), ``hypothesis`` (step | ramp) and ``sensor`` (e.g. accel_3) of that
statistic, ``lag`` its onset lag (s), ``n_active`` the sensors in the combination, ``excluded``
those left out by then (``;``-separated names). The columns' units are in summary.json
``units["parity.csv"]`` with every other CSV's (:mod:`vgrav.pipeline.products.units`).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from vgrav.pipeline.preprocess.fdi import HYPOTHESES
from vgrav.pipeline.products.files import PARITY_CSV

__all__ = ["PARITY_CSV", "describe_event", "event_record", "fdi_summary", "parity_frame"]

_DEG_H = math.pi / 180.0 / 3600.0
_MGAL = 1e-5


def _size(block: str, event) -> tuple[float, str]:
    """The fault size in the survey's units: deg/h or mGal (ramps per hour)."""
    unit = _DEG_H if block == "gyro" else _MGAL
    label = "deg/h" if block == "gyro" else "mGal"
    if event.hypothesis == "ramp":
        return event.magnitude * 3600.0 / unit, f"{label}/h"
    return event.magnitude / unit, label


def describe_event(block: str, event) -> str:
    """One line for the preprocessing log."""
    name = f"{block}_{event.sensor + 1}" if event.sensor is not None else f"a {block} sensor"
    size, unit = _size(block, event)
    excl = (f", excluded from {event.t_exclude:.1f} s" if event.sensor is not None
            else " (not isolated: fewer than 5 sensors)")
    return (f"{name} {event.kind}: {event.hypothesis} of {size:+.3g} {unit} from about "
            f"{event.t_onset:.1f} s, detected at {event.t_detect:.1f} s{excl}")


def event_record(block: str, event) -> dict:
    """An event as a summary.json record (SI and the survey's units)."""
    size, unit = _size(block, event)
    return {"block": block,
            "sensor": f"{block}_{event.sensor + 1}" if event.sensor is not None else None,
            "kind": event.kind, "hypothesis": event.hypothesis,
            "t_onset": event.t_onset, "t_exclude": event.t_exclude,
            "t_detect": event.t_detect, "statistic": event.statistic,
            "magnitude": size, "magnitude_unit": unit,
            "magnitude_si": event.magnitude,
            "magnitude_si_unit": ("rad/s" if block == "gyro" else "m/s^2")
            + ("/s" if event.hypothesis == "ramp" else "")}


def parity_frame(redundant: dict) -> pd.DataFrame:
    """parity.csv from ``{"gyro": RedundantResult, "accel": RedundantResult}``."""
    frames = []
    dof = max(r.window_parity.shape[1] for r in redundant.values())
    for block, r in redundant.items():
        n = r.window_t.size
        excluded = [""] * n
        names = []
        for e in sorted((e for e in r.events if e.sensor is not None), key=lambda e: e.t_exclude):
            names.append(f"{block}_{e.sensor + 1}")
            after = r.window_t > e.t_exclude
            for i in np.flatnonzero(after):
                excluded[i] = ";".join(names)
        cols = {"t": r.window_t, "block": block}
        for j in range(dof):
            cols[f"parity_{j + 1}"] = (r.window_parity[:, j] if j < r.window_parity.shape[1]
                                       else np.full(n, np.nan))
        tested = np.isfinite(r.threshold) & np.isfinite(r.window_statistic)
        cols["statistic"] = np.where(tested, r.window_statistic, np.nan)
        cols["threshold"] = r.threshold
        cols["hypothesis"] = [HYPOTHESES[h] if h >= 0 and ok else ""
                              for h, ok in zip(r.window_hypothesis, tested, strict=True)]
        cols["sensor"] = [f"{block}_{s + 1}" if s >= 0 and ok else ""
                          for s, ok in zip(r.window_sensor, tested, strict=True)]
        cols["lag"] = np.where(tested, r.window_lag, np.nan)
        cols["n_active"] = r.window_active
        cols["excluded"] = excluded
        frames.append(pd.DataFrame(cols))
    out = pd.concat(frames, ignore_index=True)
    return out.sort_values(["t", "block"], kind="stable").reset_index(drop=True)


def fdi_summary(redundant: dict, config) -> dict:
    """The ``fdi`` block of summary.json: settings, noise, windows tested, events."""
    blocks = {}
    for block, r in redundant.items():
        tested = np.isfinite(r.threshold) & np.isfinite(r.window_statistic)
        healthy = tested & (r.window_t <= min([e.t_exclude for e in r.events
                                                if e.sensor is not None] or [np.inf]))
        if any(e.sensor is None for e in r.events):
            healthy &= r.window_t <= min(e.t_onset for e in r.events if e.sensor is None)
        stat = r.window_statistic[healthy]
        blocks[block] = {
            "sensors": int(r.active.shape[1]),
            "noise_density": float(np.median(r.noise_density)),
            "noise_density_unit": "rad/s/sqrt(Hz)" if block == "gyro" else "m/s^2/sqrt(Hz)",
            "noise_declared": bool(r.noise_declared),
            "noise_scale": [float(v) for v in (r.noise_scale if r.noise_scale is not None
                                               else [])],
            "windows_tested": int(tested.sum()),
            "threshold": float(np.nanmax(r.threshold)) if tested.any() else None,
            "max_statistic_healthy": float(np.max(stat)) if stat.size else None,
            "events": [event_record(block, e) for e in r.events],
        }
    return {"method": "GLR of a step or ramp per sensor over growing windows, Kalman-filtered "
                      "healthy parity (docs/calibration.md section 8)",
            "window_s": config.window, "false_alarm_rate_per_h": config.false_alarm_rate,
            "confirm": config.confirm, "max_lag_s": config.max_lag,
            "blocks": blocks}
