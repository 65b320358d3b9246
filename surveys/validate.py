"""Plausibility (units) checks and time gaps of a loaded survey.

The structural checks (columns, types, NaN, ordering) live with the tables; here are the checks
of values that are well-formed but probably wrong: increments given as rates, lat/lon in
radians, depth with the wrong sign, absolute instead of sea pressure, velocities in cm/s,
absolute time stamps instead of seconds since the time origin. Each threshold is a field of
:class:`~vgrav.surveys.check_options.CheckOptions` with a documented default. The reader
reports these problems as errors in strict mode and as warnings otherwise. The summary that
``vgrav check`` prints is :func:`vgrav.surveys.summary.summarize`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from vgrav.surveys.check_options import CheckOptions, Finding

if TYPE_CHECKING:
    from vgrav.surveys.calibration_file import Calibration
    from vgrav.surveys.tables import (
        DepthTable,
        DvlTable,
        GnssTable,
        ImuTable,
        ReferenceFieldTable,
        SeaSurfaceSeries,
        SeaSurfaceTable,
    )

__all__ = ["coverage_findings", "gap_findings", "nominal_interval", "time_scale_problems",
           "imu_problems", "depth_problems", "dvl_problems", "gnss_problems",
           "sea_surface_problems", "sea_series_problems", "sea_series_coverage",
           "reference_field_problems"]

#: Standard gravity (m/s^2): the scale of the specific force an AUV's accelerometers see.
G0 = 9.80665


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


def sea_series_problems(series: SeaSurfaceSeries, opts: CheckOptions) -> list[str]:
    """A ``t, ssh`` sea-level series: absolute time stamps, implausible heights or rates."""
    out = time_scale_problems(series.t, series.file, opts)
    big = float(np.max(np.abs(series.ssh)))
    if big > opts.max_abs_ssh:
        out.append(f"{series.file}: |ssh| up to {big:.6g} m is implausible (above "
                   f"{opts.max_abs_ssh:g} m above the ellipsoid)")
    rate = np.abs(np.diff(series.ssh)) / np.diff(series.t) * 3600.0
    if len(rate) and float(np.max(rate)) > opts.max_ssh_rate:
        i = int(np.argmax(rate))
        out.append(f"{series.file} row {i + 2}: ssh changes by {rate[i]:.4g} m/h from row "
                   f"{i + 1} (t {series.t[i]:.6g} .. {series.t[i + 1]:.6g} s): above "
                   f"{opts.max_ssh_rate:g} m/h is implausible for a sea level (ssh in m? "
                   "t in s?)")
    return out


def sea_series_coverage(series: SeaSurfaceSeries, t0: float, t1: float) -> list[Finding]:
    """Warn about the parts of the IMU span [t0, t1] the series does not cover (there the
    sea level is unknown)."""
    a, b = float(series.t[0]), float(series.t[-1])
    gaps = []
    if a > t0:
        gaps.append(f"{t0:.6g} .. {min(a, t1):.6g} s")
    if b < t1:
        gaps.append(f"{max(b, t0):.6g} .. {t1:.6g} s")
    if not gaps:
        return []
    return [Finding("warning", "coverage", series.file,
                    f"the series (t {a:.6g} .. {b:.6g} s) does not cover the IMU time span "
                    f"({t0:.6g} .. {t1:.6g} s): no sea level for {' and '.join(gaps)}")]


def reference_field_problems(ref: ReferenceFieldTable, opts: CheckOptions) -> list[str]:
    """Radians for degrees, and values far beyond any real field (wrong units)."""
    out = _radians(ref.lat, ref.lon, ref.file, opts)
    for name, limit, unit in (("dg", opts.max_abs_reference_dg, "mGal"),
                              ("xi", opts.max_abs_reference_deflection, "arcsec"),
                              ("eta", opts.max_abs_reference_deflection, "arcsec")):
        v = getattr(ref, name)
        if np.any(np.isfinite(v)) and float(np.nanmax(np.abs(v))) > limit:
            i = int(np.nanargmax(np.abs(v)))
            out.append(f"{ref.file} row {i + 1}: {name} = {v[i]:.6g}: |{name}| above {limit:g} "
                       f"{unit} is implausible (units? {name} is in {unit})")
    return out
