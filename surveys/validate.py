"""Plausibility (units) checks, time gaps and the check summary of a loaded survey.

The structural checks (columns, types, NaN, ordering) live with the tables; here are the checks
of values that are well-formed but probably wrong: increments given as rates, lat/lon in
radians, depth with the wrong sign, absolute instead of sea pressure, velocities in cm/s,
absolute time stamps instead of seconds since the time origin. Each threshold is a field of
:class:`CheckOptions` with a documented default. The reader reports these problems as errors in
strict mode and as warnings otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

if TYPE_CHECKING:
    from vgrav.surveys.calibration_file import Calibration
    from vgrav.surveys.reader import Survey
    from vgrav.surveys.tables import DepthTable, DvlTable, GnssTable, ImuTable, SeaSurfaceTable

__all__ = ["CheckOptions", "Finding", "summarize"]

#: Standard gravity (m/s^2): the scale of the specific force an AUV's accelerometers see.
G0 = 9.80665


@dataclass(frozen=True)
class CheckOptions:
    """Thresholds of the plausibility checks and of gap detection.

    Attributes
    ----------
    gap_factor : float
        A step ``t[i] - t[i-1]`` longer than ``gap_factor`` times the table's nominal interval
        (the median step) is a gap. Default 1.5.
    gnss_span_gap : float
        s: GNSS fixes further apart than this belong to separate spans (surfacings). Default 30.
    increment_ratio : float
        IMU units check: the median |specific force| (rates) or |dvel| / dt (increments)
        must be within a factor ``increment_ratio`` of g = 9.80665 m/s^2. Default 3: a vehicle
        in water cannot sustain 2 g; rates given as increments (or the reverse) are off by a
        factor 1/dt (10 to 1000 for 10 to 1000 Hz).
    max_median_turn_rate : float
        rad/s: a larger median |angular rate| is not an AUV (degrees instead of radians?).
        Default 1.0.
    depth_negative_tolerance : float
        m (dbar): values below ``-depth_negative_tolerance`` count as negative (waves and
        sensor offset at the surface give small negative depths). Default 1.0.
    depth_negative_fraction : float
        Depth is "mostly negative" (wrong sign) above this fraction of rows. Default 0.5.
    max_depth : float
        m (or dbar): deeper than any ocean means wrong units. Default 11500.
    surface_depth_max : float
        m (dbar): the median depth (pressure) at the GNSS fix times, when the vehicle is at the
        surface, must not exceed this. Catches absolute pressure (about 10.13 dbar at the
        surface) given as sea pressure. Default 5.
    max_dvl_speed : float
        m/s: a larger median speed over ground (valid DVL rows) means cm/s or mm/s. Default 10.
    max_gnss_abs_h : float
        m: the antenna is near the sea surface; a larger median |h| means wrong units or depth
        given as height. Default 500 (geoid heights reach about 110 m).
    check_radians : bool
        Flag lat/lon tables whose values all lie within +-pi/2 and +-pi (radians given as
        degrees). A survey within 1.6 deg of (0 N, 0 E) is flagged too: turn this off (or
        load with ``strict=False``) for one. Default True.
    max_start_time : float
        s: a table starting later than this after ``time_origin`` looks like absolute time
        stamps (Unix seconds). Default 1e7 (116 days).
    water_density_range : (float, float)
        kg/m^3. Default (950, 1100).
    max_lever_arm : float
        m: larger lever-arm components mean millimetres. Default 30.
    max_abs_ssh : float
        m: sea surface height above the ellipsoid. Default 200.
    gravity_range_mgal : (float, float)
        mGal: absolute gravity of a tie (m/s^2 given as mGal is 1e5 times too small).
        Default (970000, 990000).
    max_reported : int
        Rows listed per file and problem before the rest are counted. Default 5.
    units_sample_rows : int
        The IMU units checks use medians over an evenly strided sample of about this many
        rows (a median does not need every row). Default 200000.
    """

    gap_factor: float = 1.5
    gnss_span_gap: float = 30.0
    increment_ratio: float = 3.0
    max_median_turn_rate: float = 1.0
    depth_negative_tolerance: float = 1.0
    depth_negative_fraction: float = 0.5
    max_depth: float = 11500.0
    surface_depth_max: float = 5.0
    max_dvl_speed: float = 10.0
    max_gnss_abs_h: float = 500.0
    check_radians: bool = True
    max_start_time: float = 1e7
    water_density_range: tuple[float, float] = (950.0, 1100.0)
    max_lever_arm: float = 30.0
    max_abs_ssh: float = 200.0
    gravity_range_mgal: tuple[float, float] = (970000.0, 990000.0)
    max_reported: int = 5
    units_sample_rows: int = 200_000


@dataclass(frozen=True)
class Finding:
    """A remark about a survey that loaded: a gap, a coverage note, or (when loaded with
    ``strict=False``) a plausibility problem.

    ``level`` is "warning" or "info"; ``code`` is "gap", "coverage" or "plausibility";
    ``t_start``/``t_end`` (s) locate gaps.
    """

    level: Literal["warning", "info"]
    code: str
    file: str
    message: str
    t_start: float | None = None
    t_end: float | None = None

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"


# --------------------------------------------------------------------------------------------
# time


def nominal_interval(t: np.ndarray) -> float:
    """The median step of ``t`` (s); NaN with fewer than two rows."""
    return float(np.median(np.diff(t))) if len(t) > 1 else math.nan


def gap_findings(t: np.ndarray, file: str, opts: CheckOptions) -> list[Finding]:
    """One "gap" finding per step longer than ``opts.gap_factor`` x the nominal interval."""
    if len(t) < 3:
        return []
    dt = np.diff(t)
    nominal = float(np.median(dt))
    idx = np.flatnonzero(dt > opts.gap_factor * nominal)
    return [Finding("info", "gap", file,
                    f"gap of {dt[i]:.6g} s from t = {t[i]:.6f} to {t[i + 1]:.6f} s "
                    f"(nominal interval {nominal:.6g} s)", float(t[i]), float(t[i + 1]))
            for i in idx]


def time_scale_problems(t: np.ndarray, file: str, opts: CheckOptions) -> list[str]:
    if len(t) and t[0] > opts.max_start_time:
        return [f"{file}: t starts at {t[0]:.10g} s after [survey].time_origin: looks like "
                "absolute time stamps (e.g. Unix seconds); t is seconds since time_origin"]
    return []


def coverage_findings(t: np.ndarray, file: str, t0: float, t1: float) -> list[Finding]:
    """Warn about rows outside the IMU span [t0, t1] (they cannot be used)."""
    if not len(t):
        return []
    before, after = int(np.sum(t < t0)), int(np.sum(t > t1))
    out = []
    if before == len(t) or after == len(t):
        out.append(Finding("warning", "coverage", file, f"all {len(t)} rows ({t[0]:.6g} .. "
                           f"{t[-1]:.6g} s) lie outside the IMU time span ({t0:.6g} .. "
                           f"{t1:.6g} s)"))
    elif before or after:
        out.append(Finding("warning", "coverage", file, f"{before} rows before and {after} rows "
                           f"after the IMU time span ({t0:.6g} .. {t1:.6g} s)"))
    return out


# --------------------------------------------------------------------------------------------
# plausibility of values


def _median_norm(v: np.ndarray) -> float:
    """Median of the row norms of an (N, 3) array."""
    return float(np.median(np.sqrt(np.einsum("ij,ij->i", v, v))))


def imu_problems(imu: ImuTable, calibration: Calibration | None,
                 opts: CheckOptions) -> list[str]:
    """Increments that look like rates (or the reverse), angles that look like degrees."""
    if len(imu.t) < 3:
        return []
    # medians of an evenly strided sample: the same verdict at a fraction of the cost
    rows = np.arange(1, len(imu.t), max(1, len(imu.t) // opts.units_sample_rows))
    dt = float(np.median(imu.t[rows] - imu.t[rows - 1]))
    r = opts.increment_ratio
    out: list[str] = []
    if imu.kind == "rates":
        f_mag = _median_norm(imu.accel_b[rows])
        w_mag = _median_norm(imu.gyro_b[rows])
        if f_mag < G0 / r:
            out.append(f"{imu.file}: median |accel| = {f_mag:.4g} m/s^2, expected about "
                       f"{G0:g} m/s^2 for specific force: these look like velocity increments "
                       f'(about g*dt = {G0 * dt:.3g} m/s per row); [imu].kind = "increments"?')
        elif f_mag > G0 * r:
            out.append(f"{imu.file}: median |accel| = {f_mag:.4g} m/s^2, expected about "
                       f"{G0:g} m/s^2: wrong units (cm/s^2, mGal?)")
    else:
        if imu.kind == "increments":
            dvel, dtheta = imu.dvel_b[rows], imu.dtheta_b[rows]
        else:
            if calibration is None:
                return out
            # sensor outputs along their own axes -> body vector by least squares
            dvel = imu.accel[rows] @ np.linalg.pinv(calibration.accel.axes).T
            dtheta = imu.gyro[rows] @ np.linalg.pinv(calibration.gyro.axes).T
        dv_mag = _median_norm(dvel)
        w_mag = _median_norm(dtheta) / dt
        expected = G0 * dt
        if dv_mag > expected * r:
            out.append(f"{imu.file}: median |dvel| = {dv_mag:.4g} m/s per row, expected about "
                       f"g*dt = {expected:.3g} m/s at a {dt:.4g} s interval: these look like "
                       f'specific force in m/s^2 (rates); [imu].kind = "rates"?')
        elif dv_mag < expected / r:
            out.append(f"{imu.file}: median |dvel| = {dv_mag:.4g} m/s per row, expected about "
                       f"g*dt = {expected:.3g} m/s at a {dt:.4g} s interval: wrong units?")
    if w_mag > opts.max_median_turn_rate:
        out.append(f"{imu.file}: median angular rate {w_mag:.4g} rad/s is implausible for an "
                   f"AUV (above {opts.max_median_turn_rate:g} rad/s): degrees instead of "
                   "radians?")
    return out


def depth_problems(depth: DepthTable, gnss: GnssTable | None, opts: CheckOptions) -> list[str]:
    """Wrong sign, impossible depth, absolute pressure (or an offset) at the surface."""
    v = depth.values
    name, unit = (("depth", "m") if depth.quantity == "depth" else ("pressure", "dbar"))
    out: list[str] = []
    neg = float(np.mean(v < -opts.depth_negative_tolerance))
    if neg > opts.depth_negative_fraction:
        out.append(f"{depth.file}: {100 * neg:.0f}% of the {name} values are below "
                   f"-{opts.depth_negative_tolerance:g} {unit} (min {np.min(v):.6g}): "
                   f"{name} is positive down")
    vmax = float(np.max(np.abs(v)))
    if vmax > opts.max_depth:
        hint = "Pa, hPa or mbar instead of dbar?" if name == "pressure" else "cm or mm?"
        out.append(f"{depth.file}: |{name}| up to {vmax:.6g} {unit} is beyond the deepest ocean "
                   f"({hint})")
    if gnss is not None and len(gnss.t):
        inside = (gnss.t >= depth.t[0]) & (gnss.t <= depth.t[-1])
        if np.any(inside):
            at_fix = float(np.median(np.interp(gnss.t[inside], depth.t, v)))
            if at_fix > opts.surface_depth_max:
                hint = ("looks like absolute pressure; give sea pressure (absolute minus "
                        "atmosphere, about 10.13 dbar)" if name == "pressure" else
                        "expected about 0 (an offset, or pressure given as depth?)")
                out.append(f"{depth.file}: median {name} at the GNSS fix times (vehicle at the "
                           f"surface) is {at_fix:.4g} {unit}: {hint}")
    return out


def dvl_problems(dvl: DvlTable, opts: CheckOptions) -> list[str]:
    if not np.any(dvl.valid):
        return []
    speed = float(np.median(np.linalg.norm(dvl.vel_d[dvl.valid], axis=1)))
    if speed > opts.max_dvl_speed:
        return [f"{dvl.file}: median speed over ground {speed:.4g} m/s (valid rows) is "
                f"implausible for an AUV (above {opts.max_dvl_speed:g} m/s): cm/s or mm/s "
                "instead of m/s?"]
    return []


def _radians(lat: np.ndarray, lon: np.ndarray, file: str, opts: CheckOptions) -> list[str]:
    if opts.check_radians and len(lat) and np.all(np.abs(lat) <= math.pi / 2) and \
            np.all(np.abs(lon) <= math.pi):
        return [f"{file}: every lat is within +-pi/2 and every lon within +-pi (lat "
                f"{np.min(lat):.6g} .. {np.max(lat):.6g}, lon {np.min(lon):.6g} .. "
                f"{np.max(lon):.6g}): they look like radians; give decimal degrees"]
    return []


def gnss_problems(gnss: GnssTable, opts: CheckOptions) -> list[str]:
    if not len(gnss.t):
        return []
    out = _radians(gnss.lat, gnss.lon, gnss.file, opts)
    h = float(np.median(np.abs(gnss.h)))
    if h > opts.max_gnss_abs_h:
        out.append(f"{gnss.file}: median |h| = {h:.6g} m: the antenna is near the sea surface "
                   f"(|h| within {opts.max_gnss_abs_h:g} m): wrong units, or depth given as h?")
    return out


def sea_surface_problems(ssh: SeaSurfaceTable, opts: CheckOptions) -> list[str]:
    out = _radians(ssh.lat, ssh.lon, ssh.file, opts)
    big = float(np.max(np.abs(ssh.ssh)))
    if big > opts.max_abs_ssh:
        out.append(f"{ssh.file}: |ssh| up to {big:.6g} m is implausible (above "
                   f"{opts.max_abs_ssh:g} m above the ellipsoid)")
    return out


# --------------------------------------------------------------------------------------------
# summary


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
    ellipsoid, imu/depth/dvl (file, rows, t_start, t_end, rate_hz, gaps), dvl.valid_fraction,
    gnss (fixes, spans), gravity_ties, lines (count, by_kind) or None, calibration (sensor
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
        {"file": ssh.file, "points": len(ssh)},
        "reference_depth": cfg.survey.reference_depth,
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
