"""The check summary of a loaded survey: what ``vgrav check`` prints (:func:`summarize`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vgrav.surveys.check_options import CheckOptions, Finding
from vgrav.surveys.reader import Survey
from vgrav.surveys.validate import nominal_interval

__all__ = ["gnss_spans", "summarize"]


def _iso(survey: Survey, t: float) -> str:
    from datetime import timedelta

    try:
        when = survey.config.survey.time_origin + timedelta(seconds=float(t))
    except (OverflowError, ValueError):  # beyond year 9999 (lenient load of absurd stamps)
        return "out of the calendar range"
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _sensor(survey: Survey, table: Any, gaps: list[Finding]) -> dict[str, Any]:
    t = table.t
    dt = nominal_interval(t)
    return {
        "file": table.file,
        "rows": len(t),
        "t_start": float(t[0]) if len(t) else None,
        "t_end": float(t[-1]) if len(t) else None,
        "rate_hz": (1.0 / dt) if dt > 0 else None,
        "gaps": [{"t_start": g.t_start, "t_end": g.t_end,
                  "duration_s": g.t_end - g.t_start, "utc": _iso(survey, g.t_start)}
                 for g in gaps if g.file == table.file],
    }


def gnss_spans(t: np.ndarray, opts: CheckOptions) -> list[tuple[float, float, int]]:
    """(t_first, t_last, count) of each run of fixes closer together than gnss_span_gap."""
    if not len(t):
        return []
    cut = np.flatnonzero(np.diff(t) > opts.gnss_span_gap) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [len(t)]])
    return [(float(t[a]), float(t[b - 1]), int(b - a)) for a, b in zip(starts, ends,
                                                                        strict=True)]


def summarize(survey: Survey, *, options: CheckOptions | None = None) -> dict[str, Any]:
    """A JSON-ready summary of a loaded survey (what ``vgrav check`` prints).

    Keys: name, path, time_origin (ISO 8601 UTC), t_start/t_end/duration_s (IMU span, s),
    ellipsoid, sea_surface_height (a number, or the file with its points and kind: "surface"
    or "series"), reference_depth, reference_field (None, or its file, points, length_m),
    imu/depth/dvl (file, rows, t_start, t_end, rate_hz, gaps), dvl.valid_fraction, gnss
    (fixes, spans), gravity_ties, lines (count, by_kind) or None, calibration (sensor
    counts) or None, findings (warnings and info lines other than gaps).
    """
    opts = options or CheckOptions()
    cfg = survey.config
    gaps = [f for f in survey.findings if f.code == "gap"]
    imu = _sensor(survey, survey.imu, gaps)
    imu["kind"] = survey.imu.kind
    depth = _sensor(survey, survey.depth, gaps)
    depth["quantity"] = survey.depth.quantity
    dvl = _sensor(survey, survey.dvl, gaps)
    dvl["valid_fraction"] = float(np.mean(survey.dvl.valid)) if len(survey.dvl) else None
    g = survey.gnss
    ssh = cfg.survey.sea_surface_height
    t0, t1 = float(survey.imu.t[0]), float(survey.imu.t[-1])
    out: dict[str, Any] = {
        "name": cfg.survey.name,
        "path": str(survey.path),
        "time_origin": cfg.survey.time_origin.isoformat().replace("+00:00", "Z"),
        "t_start": t0, "t_end": t1, "duration_s": t1 - t0,
        "utc_start": _iso(survey, t0), "utc_end": _iso(survey, t1),
        "ellipsoid": cfg.survey.ellipsoid,
        "water_density": cfg.survey.water_density,
        "sea_surface_height": ssh if isinstance(ssh, float) else
        {"file": ssh.file, "points": len(ssh),
         "kind": "series" if hasattr(ssh, "t") else "surface"},
        "reference_depth": cfg.survey.reference_depth,
        "reference_field": None if cfg.survey.reference_field is None else
        {"file": cfg.survey.reference_field.file, "points": len(cfg.survey.reference_field),
         "length_m": cfg.survey.reference_field_length},
        "imu": imu, "depth": depth, "dvl": dvl,
        "gnss": {"file": g.file, "fixes": len(g), "velocity": g.vel_en is not None,
                 "spans": [{"t_start": a, "t_end": b, "fixes": n, "utc": _iso(survey, a)}
                           for a, b, n in gnss_spans(g.t, opts)]},
        "gravity_ties": [{"t_start": tie.t_start, "t_end": tie.t_end, "gravity_mgal": tie.gravity,
                          "sigma_mgal": tie.sigma, "lat": tie.lat, "lon": tie.lon, "h": tie.h}
                         for tie in cfg.gravity_ties],
        "lines": None if survey.lines is None else {
            "file": survey.lines.file, "count": len(survey.lines),
            "by_kind": {k: int(np.sum(survey.lines.kind == k))
                        for k in sorted(set(survey.lines.kind.tolist()))}},
        "calibration": None if survey.calibration is None else {
            "accel_sensors": len(survey.calibration.accel.scale),
            "gyro_sensors": len(survey.calibration.gyro.scale)},
        "products": {"grid_spacing": cfg.products.grid_spacing, "crs": cfg.products.crs},
        "findings": [{"level": f.level, "code": f.code, "file": f.file, "message": f.message}
                     for f in survey.findings if f.code != "gap"],
    }
    return out
