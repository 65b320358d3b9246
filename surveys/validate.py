"""Plausibility (units) checks and time gaps of a loaded survey.

The structural checks (columns, types, NaN, ordering) live with the tables; here are the checks
of values that are well-formed but probably wrong: increments given as rates, lat/lon in
radians, depth with the wrong sign, absolute instead of sea pressure, velocities in cm/s,
absolute time stamps instead of seconds since the time origin. Each threshold is a field of
:class:`~vgrav.surveys.check_options.CheckOptions` with a documented default. The reader
reports these problems as errors in strict mode and as warnings otherwise. Also here: the row
limits of every table column (:func:`imu_row_problems` and the table functions) and the
plausible ranges of the survey.toml numbers (:func:`key_range_problems`). The summary that
``vgrav check`` prints is :func:`vgrav.surveys.summary.summarize`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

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
           "imu_problems", "imu_row_problems", "depth_problems", "dvl_problems", "gnss_problems",
           "sea_surface_problems", "sea_series_problems", "sea_series_coverage",
           "reference_field_problems", "key_range_problems"]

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
    """Increments that look like rates (or the reverse), angles that look like degrees, and
    rows beyond what a navigation accelerometer or gyro can read (:func:`imu_row_problems`)."""
    if len(imu.t) < 3:
        return []
    # medians of an evenly strided sample: the same verdict at a fraction of the cost
    rows = np.arange(1, len(imu.t), max(1, len(imu.t) // opts.units_sample_rows))
    dt = float(np.median(imu.t[rows] - imu.t[rows - 1]))
    r = opts.increment_ratio
    accel_units: list[str] = []
    gyro_units: list[str] = []
    if imu.kind == "rates":
        f_mag = _median_norm(imu.accel_b[rows])
        w_mag = _median_norm(imu.gyro_b[rows])
        if f_mag < G0 / r:
            accel_units.append(f"{imu.file}: median |accel| = {f_mag:.4g} m/s^2, expected about "
                               f"{G0:g} m/s^2 for specific force: these look like velocity "
                               f"increments (about g*dt = {G0 * dt:.3g} m/s per row); "
                               '[imu].kind = "increments"?')
        elif f_mag > G0 * r:
            accel_units.append(f"{imu.file}: median |accel| = {f_mag:.4g} m/s^2, expected about "
                               f"{G0:g} m/s^2: wrong units (cm/s^2, mGal?)")
    else:
        if imu.kind == "increments":
            dvel, dtheta = imu.dvel_b[rows], imu.dtheta_b[rows]
        else:
            if calibration is None:
                return imu_row_problems(imu, dt, opts)
            # sensor outputs along their own axes -> body vector by least squares
            dvel = imu.accel[rows] @ np.linalg.pinv(calibration.accel.axes).T
            dtheta = imu.gyro[rows] @ np.linalg.pinv(calibration.gyro.axes).T
        dv_mag = _median_norm(dvel)
        w_mag = _median_norm(dtheta) / dt
        expected = G0 * dt
        if dv_mag > expected * r:
            accel_units.append(f"{imu.file}: median |dvel| = {dv_mag:.4g} m/s per row, expected "
                               f"about g*dt = {expected:.3g} m/s at a {dt:.4g} s interval: these "
                               'look like specific force in m/s^2 (rates); [imu].kind = "rates"?')
        elif dv_mag < expected / r:
            accel_units.append(f"{imu.file}: median |dvel| = {dv_mag:.4g} m/s per row, expected "
                               f"about g*dt = {expected:.3g} m/s at a {dt:.4g} s interval: wrong "
                               "units?")
    if w_mag > opts.max_median_turn_rate:
        gyro_units.append(f"{imu.file}: median angular rate {w_mag:.4g} rad/s is implausible for "
                          f"an AUV (above {opts.max_median_turn_rate:g} rad/s): degrees instead "
                          "of radians?")
    return accel_units + gyro_units + imu_row_problems(
        imu, dt, opts, accel=not accel_units, gyro=not gyro_units)


def imu_row_problems(imu: ImuTable, dt: float, opts: CheckOptions, *, accel: bool = True,
                     gyro: bool = True) -> list[str]:
    """Rows beyond what an AUV's motion gives its IMU, column by column.

    A specific force above ``opts.max_specific_force`` (m/s^2) or an angular rate above
    ``opts.max_angular_rate`` (rad/s) is no reading. Increments are divided by the nominal
    interval ``dt`` (s; after a gap an increment still covers only its own nominal interval).
    Data row 1 (the start marker) is not checked. ``accel``/``gyro`` False skips a block whose
    units are already in doubt (one problem, one message).
    """
    out: list[str] = []
    if imu.kind == "increments":
        blocks = [("dvel", imu.dvel_b, "xyz", True), ("dtheta", imu.dtheta_b, "xyz", False)]
    elif imu.kind == "rates":
        blocks = [("accel", imu.accel_b, "xyz", True), ("gyro", imu.gyro_b, "xyz", False)]
    else:
        blocks = [("accel", imu.accel, None, True), ("gyro", imu.gyro, None, False)]
    for prefix, data, axes, is_accel in blocks:
        if not (accel if is_accel else gyro):
            continue
        limit = opts.max_specific_force if is_accel else opts.max_angular_rate
        unit = "m/s^2" if is_accel else "rad/s"
        what = "an accelerometer" if is_accel else "a gyro"
        per_row = imu.kind != "rates"  # increments: value per row, over the interval dt
        bound = limit * dt if per_row else limit
        a = np.asarray(data)
        if len(a) < 2:
            continue
        # the block's extremes first (two flat reductions, 15 ms for an 8-hour 200 Hz table;
        # no copy of it); the columns and rows only when one is beyond the bound
        if max(float(a[1:].max()), -float(a[1:].min())) <= bound:
            continue
        for k in range(a.shape[1]):
            name = f"{prefix}_{axes[k] if axes else k + 1}"
            bad = np.flatnonzero(np.abs(a[1:, k]) > bound) + 1
            for i in bad[:opts.max_reported]:
                v = float(a[i, k])
                value = (f"{name} = {v:.6g} {'m/s' if is_accel else 'rad'} over the {dt:.3g} s "
                         f"interval is {abs(v) / dt:.4g} {unit}" if per_row else
                         f"{name} = {v:.6g} {unit}")
                out.append(f"{imu.file} {_where(imu, int(i))}: {value}, beyond {limit:g} "
                           f"{unit}, more than an AUV's motion gives {what}: not a reading")
            if len(bad) > opts.max_reported:
                out.append(f"{imu.file}: ... and {len(bad) - opts.max_reported} more rows with "
                           f"|{name}| beyond {limit:g} {unit}")
    return out


def _where(table, i: int) -> str:
    """'row N (line L)' of the table's file, or 'row N' for a table built in code."""
    locate = getattr(table, "locate", None)
    return locate(i) if locate is not None else f"row {i + 1}"


def _beyond(table, name: str, values: np.ndarray, bad: np.ndarray, limit_text: str,
            unit: str, opts: CheckOptions) -> list[str]:
    """One message per row in ``bad`` (at most ``opts.max_reported``, then a count)."""
    out = [f"{table.file} {_where(table, int(i))}: {name} = {float(values[i]):.6g} {unit} "
           f"{limit_text}" for i in bad[:opts.max_reported]]
    if len(bad) > opts.max_reported:
        out.append(f"{table.file}: ... and {len(bad) - opts.max_reported} more rows with {name} "
                   "beyond its limit")
    return out


def _sigma_rows(table, name: str, sigma: np.ndarray | None, limit: float, unit: str,
                opts: CheckOptions) -> list[str]:
    if sigma is None:
        return []
    bad = np.flatnonzero(np.asarray(sigma) > limit)  # NaN (use the toml sigma) passes
    return _beyond(table, name, sigma, bad, f"is beyond {limit:g} {unit}: no 1-sigma of this "
                   "sensor", unit, opts)


def depth_problems(depth: DepthTable, gnss: GnssTable | None, opts: CheckOptions) -> list[str]:
    """Wrong sign, impossible depth, absolute pressure (or an offset) at the surface, and rows
    below a vacuum at the sensor or beyond the deepest ocean."""
    v = depth.values
    name, unit = (("depth", "m") if depth.quantity == "depth" else ("pressure", "dbar"))
    out: list[str] = []
    neg = float(np.mean(v < -opts.depth_negative_tolerance))
    if neg > opts.depth_negative_fraction:
        out.append(f"{depth.file}: {100 * neg:.0f}% of the {name} values are below "
                   f"-{opts.depth_negative_tolerance:g} {unit} (min {np.min(v):.6g}): "
                   f"{name} is positive down")
    else:
        below = np.flatnonzero(v < opts.min_sea_pressure)
        out += _beyond(depth, name, v, below, f"is below {opts.min_sea_pressure:g} {unit}: "
                       "sea pressure cannot be below a vacuum at the sensor (about -10.13 dbar)",
                       unit, opts)
    deep = np.flatnonzero(np.abs(v) > opts.max_depth)
    if len(deep) > opts.max_reported:  # many rows: a unit
        hint = "Pa, hPa or mbar instead of dbar?" if name == "pressure" else "cm or mm?"
        out.append(f"{depth.file}: |{name}| up to {float(np.max(np.abs(v))):.6g} {unit} is "
                   f"beyond the deepest ocean ({hint})")
    else:  # a few rows: name them
        out += _beyond(depth, name, v, deep, f"is beyond the deepest ocean ({opts.max_depth:g} "
                       f"{unit})", unit, opts)
    out += _sigma_rows(depth, "sigma", depth.sigma, opts.max_depth_sigma, unit, opts)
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
    """Velocities in cm/s or mm/s (the median speed), and rows beyond any DVL's range."""
    out: list[str] = []
    if np.any(dvl.valid):
        speed = float(np.median(np.linalg.norm(dvl.vel_d[dvl.valid], axis=1)))
        if speed > opts.max_dvl_speed:
            out.append(f"{dvl.file}: median speed over ground {speed:.4g} m/s (valid rows) is "
                       f"implausible for an AUV (above {opts.max_dvl_speed:g} m/s): cm/s or "
                       "mm/s instead of m/s?")
    if not out:
        vel = np.asarray(dvl.vel_d)
        for k, name in enumerate(("vx", "vy", "vz")):
            bad = np.flatnonzero(np.abs(vel[:, k]) > opts.max_velocity)
            out += _beyond(dvl, name, vel[:, k], bad, f"is beyond {opts.max_velocity:g} m/s: "
                           "faster than any DVL reads or any AUV moves", "m/s", opts)
    out += _sigma_rows(dvl, "sigma", dvl.sigma, opts.max_velocity_sigma, "m/s", opts)
    return out


def _radians(lat: np.ndarray, lon: np.ndarray, file: str, opts: CheckOptions) -> list[str]:
    if opts.check_radians and len(lat) and np.all(np.abs(lat) <= math.pi / 2) and \
            np.all(np.abs(lon) <= math.pi):
        return [f"{file}: every lat is within +-pi/2 and every lon within +-pi (lat "
                f"{np.min(lat):.6g} .. {np.max(lat):.6g}, lon {np.min(lon):.6g} .. "
                f"{np.max(lon):.6g}): they look like radians; give decimal degrees"]
    return []


def gnss_problems(gnss: GnssTable, opts: CheckOptions) -> list[str]:
    """Radians, heights in the wrong unit, and rows beyond what a fix at the surface can be."""
    if not len(gnss.t):
        return []
    out = _radians(gnss.lat, gnss.lon, gnss.file, opts)
    h = float(np.median(np.abs(gnss.h)))
    if h > opts.max_gnss_abs_h:
        out.append(f"{gnss.file}: median |h| = {h:.6g} m: the antenna is near the sea surface "
                   f"(|h| within {opts.max_gnss_abs_h:g} m): wrong units, or depth given as h?")
    else:
        bad = np.flatnonzero(np.abs(gnss.h) > opts.max_gnss_height)
        out += _beyond(gnss, "h", gnss.h, bad, f"is beyond +-{opts.max_gnss_height:g} m: no "
                       "antenna at the sea surface", "m", opts)
    sig = np.asarray(gnss.sigma_enu)
    for k, name in enumerate(("sigma_east", "sigma_north", "sigma_up")):
        out += _sigma_rows(gnss, name, sig[:, k], opts.max_position_sigma, "m", opts)
    if gnss.vel_en is not None:
        for k, name in enumerate(("v_east", "v_north")):
            v = np.asarray(gnss.vel_en)[:, k]
            bad = np.flatnonzero(np.abs(v) > opts.max_velocity)
            out += _beyond(gnss, name, v, bad, f"is beyond {opts.max_velocity:g} m/s: faster "
                           "than any AUV moves", "m/s", opts)
        out += _sigma_rows(gnss, "sigma_v", gnss.sigma_v, opts.max_velocity_sigma, "m/s", opts)
    return out


def _ssh_height(table, opts: CheckOptions) -> list[str]:
    i = int(np.argmax(np.abs(table.ssh)))
    big = float(abs(table.ssh[i]))
    if big > opts.max_abs_ssh:
        return [f"{table.file} {_where(table, i)}: |ssh| up to {big:.6g} m is implausible "
                f"(above {opts.max_abs_ssh:g} m above the ellipsoid)"]
    return []


def sea_surface_problems(ssh: SeaSurfaceTable, opts: CheckOptions) -> list[str]:
    return _radians(ssh.lat, ssh.lon, ssh.file, opts) + _ssh_height(ssh, opts)


def sea_series_problems(series: SeaSurfaceSeries, opts: CheckOptions) -> list[str]:
    """A ``t, ssh`` sea-level series: absolute time stamps, implausible heights or rates."""
    out = time_scale_problems(series.t, series.file, opts) + _ssh_height(series, opts)
    rate = np.abs(np.diff(series.ssh)) / np.diff(series.t) * 3600.0
    if len(rate) and float(np.max(rate)) > opts.max_ssh_rate:
        i = int(np.argmax(rate))
        out.append(f"{series.file} {_where(series, i + 1)}: ssh changes by {rate[i]:.4g} m/h "
                   f"from row {i + 1} (t {series.t[i]:.6g} .. {series.t[i + 1]:.6g} s): above "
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
    """Radians for degrees, values far beyond any real field (wrong units), and sigmas below
    what any gravity model or survey knows (a near-infinite weight: the solve breaks down, or
    the field is forced through the reference)."""
    out = _radians(ref.lat, ref.lon, ref.file, opts)
    for name, limit, least, unit in (
            ("dg", opts.max_abs_reference_dg, opts.min_reference_dg_sigma, "mGal"),
            ("xi", opts.max_abs_reference_deflection, opts.min_reference_deflection_sigma,
             "arcsec"),
            ("eta", opts.max_abs_reference_deflection, opts.min_reference_deflection_sigma,
             "arcsec")):
        v = getattr(ref, name)
        if np.any(np.isfinite(v)) and float(np.nanmax(np.abs(v))) > limit:
            i = int(np.nanargmax(np.abs(v)))
            out.append(f"{ref.file} {_where(ref, i)}: {name} = {v[i]:.6g}: |{name}| above "
                       f"{limit:g} {unit} is implausible (units? {name} is in {unit})")
        sigma = getattr(ref, f"{name}_sigma")
        small = np.flatnonzero(sigma < least)  # NaN (component not given) passes
        out += _beyond(ref, f"{name}_sigma", sigma, small, f"is below {least:g} {unit}: no "
                       "reference field is known that well (units?)", unit, opts)
    return out


def key_range_problems(values: Mapping[str, Mapping[str, Any]],
                       ties: Sequence[Mapping[str, Any]], opts: CheckOptions, *,
                       source: str = "survey.toml") -> list[str]:
    """survey.toml numbers outside their plausible range (``opts.key_ranges``).

    Parameters
    ----------
    values : mapping
        Section name -> {key: parsed value or None}, as the schema parsed them.
    ties : sequence of mapping
        The parsed ``[[gravity_tie]]`` tables, numbered from 1 in the messages.

    A vector key (``[dvl].rotation``) is checked component by component; keys that did not
    parse (None) or are not numbers are skipped.
    """
    out = []
    for dotted, (lo, hi, unit) in opts.key_ranges.items():
        section, _, key = dotted.partition(".")
        if section == "gravity_tie":
            bodies = [(f"[[gravity_tie]][{i}]", tie) for i, tie in enumerate(ties, start=1)]
        else:
            bodies = [(f"[{section}]", values.get(section) or {})]
        for label, body in bodies:
            value = body.get(key)
            parts = value if isinstance(value, tuple) else (value,)
            if any(isinstance(v, float) and not lo <= v <= hi for v in parts):
                shown = ("[" + ", ".join(repr(v) for v in value) + "]"
                         if isinstance(value, tuple) else repr(value))
                out.append(f"{source}: {label}.{key} = {shown}: outside the plausible range "
                           f"[{lo:g}, {hi:g}] {unit}")
    return out
