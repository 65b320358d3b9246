"""Plausibility checks of a fixture session: the header's numbers and the readings' magnitudes.

A fixture folder (:mod:`vgrav.surveys.fixture`) can be well-formed and still wrong: a tilt given
in radians, readings in g where m/s^2 are declared, a dead or clipped sensor, a site gravity
that is not the fixture's. The estimator absorbs most of these without a trace (a wrong tilt or
unit becomes a wrong scale factor, the fit stays perfect), so they are caught here, before the
estimation, each with a message naming the file, the key or column, the value and the likely
mistake. :class:`FixtureChecks` holds every threshold (the command ``vgrav calibrate`` sets
some of them from its options); the checks after the estimation (scale factors against the
unit, the non-linearity test, residuals against the turn angles) are in
:mod:`vgrav.pipeline.calibration.checks` and use the same options.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.folder_files import inspect

__all__ = [
    "MGAL",
    "OUTPUT_UNITS",
    "FixtureChecks",
    "check_readings",
    "check_site_gravity",
    "fixture_file",
    "unit_factor",
]

MGAL = 1e-5
G0 = 9.80665
_RAD = 180.0 / math.pi

#: Output units vgrav knows, per kind: output per input unit (m/s^2 for accel, rad/s for gyro).
OUTPUT_UNITS: dict[str, dict[str, float]] = {
    "accel": {"m/s^2": 1.0, "m/s2": 1.0, "ms-2": 1.0, "m/s/s": 1.0, "g": 1.0 / G0,
              "mg": 1e3 / G0, "ug": 1e6 / G0, "µg": 1e6 / G0, "μg": 1e6 / G0, "gal": 100.0,
              "cm/s^2": 100.0, "mm/s^2": 1e3, "mgal": 1e5},
    "gyro": {"rad/s": 1.0, "mrad/s": 1e3, "urad/s": 1e6, "µrad/s": 1e6, "deg/s": _RAD,
             "deg/h": _RAD * 3600.0, "arcsec/s": _RAD * 3600.0, "deg/hr": _RAD * 3600.0},
}


def unit_factor(kind: str, unit: str) -> float | None:
    """Output per input unit of a named output unit, or None when vgrav does not know it."""
    return OUTPUT_UNITS.get(kind, {}).get(unit.strip().lower().replace(" ", ""))


@dataclass(frozen=True)
class FixtureChecks:
    """Thresholds of the fixture plausibility checks (defaults in brackets).

    Attributes
    ----------
    gravity_warn_mgal : float
        mGal: a measured ``[site].gravity`` further than this from normal gravity (GRS80) at the
        site's latitude and height is reported with what it does to the scale factors [5].
    gravity_error_mgal : float
        mGal: further than this is an error (no gravity anomaly on Earth reaches 1000 mGal: a
        wrong latitude, height or unit) [1000].
    normal_gravity_sigma_mgal : float
        mGal, one sigma: the error of formula (9) as the fixture's gravity when ``[site].gravity``
        is not given (the local anomaly; free-air anomalies are tens of mGal) [30].
    measured_gravity_sigma_mgal : float
        mGal, one sigma: the error of a measured ``[site].gravity`` when ``[errors]`` does not give
        ``gravity_mgal`` [0.1].
    min_alpha_deg : float
        deg: a smaller spindle tilt is an error (below pi/2 it is most likely radians) [2].
    magnitude_ratio : float
        The largest reading of each sensor must lie between ``min(sin a, cos a) / ratio`` and
        ``ratio`` times ``K |n|`` for the declared output unit (K its output per input unit):
        readings in g where m/s^2 are declared are 9.8 times too small, deg/h for rad/s 2e5
        times too large [3].
    dead_fraction : float
        A sensor whose readings span less than this fraction of ``K |n|`` (or of the median span
        of the block when the unit is unknown) is dead [1e-3].
    saturation_fraction : float
        A sensor with at least ``max(3, saturation_fraction * 2N)`` readings at exactly its
        largest (or smallest) value is clipped [0.1].
    scale_tolerance : float
        After the estimation: a scale factor further than this (relative) from the declared
        unit's output per input unit is an error (a wrong alpha, unit or turn angles) [0.05].
    alpha_warn_scale, alpha_warn_ratio : float
        When the scale factors depart from the unit (or, for an unknown unit, from their
        median) by more than ``alpha_warn_scale`` (relative), the tilt at which they would fit
        is searched; if they fit ``alpha_warn_ratio`` times better there, a warning names it (a
        wrong tilt of 1 deg moves the scale factors by about 1 % and the axes by 1 deg)
        [0.005, 5].
    a3_p : float
        With the non-linearity fixed at 0: probability that a sensor block with a3 = 0 is
        rejected. A non-linearity estimated from the same readings beyond the two-sided
        ``a3_p / M`` quantile of its sigma (3.8 sigma for six sensors) is an error: the fixed
        model would shift the biases [1e-3].
    residual_p : float
        False-alarm probability of the per-test residual test (a turn angle or test label that
        disagrees with the readings), over all tests of a session [1e-6].
    residual_ratio : float
        The rms residual may exceed its prediction from ``[errors]`` by this factor before a
        warning [2].
    spindle_rotation_warn_deg, max_spindle_rotation_deg : float
        deg: a rotation of the block about the spindle implied by the readings (between the two
        orientation programs or against the turn-angle zero) above the first is reported, above
        the second an error (a shifted test numbering; the method cancels it to first order
        only) [0.1, 1].
    axis_change_warn_deg : float
        deg: an axis moved further than this from the same block of an existing calibration.toml
        is reported (mirrored turn angles, a block mounted differently) [1].
    scale_change_warn : float
        Relative: a scale factor changed more than this from the existing calibration [0.01].
    max_header_bytes, max_readings_bytes : int
        Largest fixture.toml / readings.csv read [1 MiB, 16 MiB].
    """

    gravity_warn_mgal: float = 5.0
    gravity_error_mgal: float = 1000.0
    normal_gravity_sigma_mgal: float = 30.0
    measured_gravity_sigma_mgal: float = 0.1
    min_alpha_deg: float = 2.0
    magnitude_ratio: float = 3.0
    dead_fraction: float = 1e-3
    saturation_fraction: float = 0.1
    scale_tolerance: float = 0.05
    alpha_warn_scale: float = 0.005
    alpha_warn_ratio: float = 5.0
    a3_p: float = 1e-3
    residual_p: float = 1e-6
    residual_ratio: float = 2.0
    spindle_rotation_warn_deg: float = 0.1
    max_spindle_rotation_deg: float = 1.0
    axis_change_warn_deg: float = 1.0
    scale_change_warn: float = 0.01
    max_header_bytes: int = 1 << 20
    max_readings_bytes: int = 16 << 20


# --------------------------------------------------------------------------------------------
# Folder boundary: the survey folder's rules (vgrav.surveys.folder_files)
# --------------------------------------------------------------------------------------------
def fixture_file(root: Path, name: str, limit: int, errors: ErrorCollector) -> Path | None:
    """``root / name`` if it is a regular file inside ``root`` of at most ``limit`` bytes.

    A link pointing outside the folder, a special file (fifo, device, directory) or a file
    larger than ``limit`` is an error recorded in ``errors``; a missing file returns None with no
    error (the caller says what it is for).
    """
    path = root / name
    entry = inspect(root, name)
    if entry.state == "absent":
        return None
    if entry.outside is not None:
        errors.add(f"{path}: a link pointing outside the fixture folder (to {entry.outside}); "
                   "copy the file into the folder")
        return None
    if entry.state == "problem":
        errors.add(f"{path}: {entry.problem}")
        return None
    if entry.size > limit:
        errors.add(f"{path}: {entry.size} bytes, more than the {limit} bytes a fixture file "
                   "may have")
        return None
    return entry.path


# --------------------------------------------------------------------------------------------
# Site gravity
# --------------------------------------------------------------------------------------------
def check_site_gravity(display: str, gravity: float | None, lat_deg: float, h_m: float | None,
                       checks: FixtureChecks, errors: ErrorCollector, warnings: list[str],
                       formula9: float, sigma_note: str) -> None:
    """Compare ``[site].gravity`` with normal gravity; say what a wrong value does to K.

    ``formula9`` is the source's g_T of (9) at the site (used when ``gravity`` is None);
    ``sigma_note`` says which gravity error the predicted accuracy counts.
    """
    from vgrav.factors.earth.normal_gravity import normal_gravity_magnitude

    h = 0.0 if h_m is None else h_m
    gamma = float(normal_gravity_magnitude(lat_deg, h, "GRS80"))
    where = f"latitude {lat_deg:g} deg, height {h:g} m"
    if gravity is None:
        height_note = " and [site].height_m is not given (0 m assumed: 0.31 mGal per metre)" \
            if h_m is None else ""
        warnings.append(
            f"{display}: [site].gravity not given{height_note}: the reference is formula (9) "
            f"at {where} (g_T = {formula9:.7f} m/s^2; GRS80 normal gravity {gamma:.7f}); the "
            "actual gravity differs from it by the local anomaly, typically tens of mGal, and "
            "every scale factor takes that error whole (1 mGal = "
            f"{MGAL / formula9 * 1e6:.3f} ppm); the predicted accuracy counts {sigma_note}; "
            "give the measured [site].gravity")
        return
    diff = (gravity - gamma) / MGAL
    ppm = diff * MGAL / gravity * 1e6
    if abs(diff) > checks.gravity_error_mgal:
        errors.add(f"{display}: [site].gravity = {gravity!r} m/s^2 differs from normal gravity "
                   f"at {where} ({gamma:.6f} m/s^2) by {diff:+.0f} mGal, more than "
                   f"{checks.gravity_error_mgal:g} mGal (no anomaly on Earth is that large): "
                   "check the value, its unit (m/s^2), [site].latitude_deg and height_m")
    elif abs(diff) > checks.gravity_warn_mgal:
        warnings.append(
            f"{display}: [site].gravity = {gravity!r} m/s^2 differs from normal gravity at "
            f"{where} ({gamma:.7f} m/s^2) by {diff:+.1f} mGal (limit "
            f"{checks.gravity_warn_mgal:g}): right for a site with that anomaly, but if the "
            "value is not the fixture's (another point, height or epoch), every scale factor "
            f"is off by the same relative amount ({ppm:+.1f} ppm for {diff:+.1f} mGal)")


# --------------------------------------------------------------------------------------------
# Readings
# --------------------------------------------------------------------------------------------
def _unit_guess(kind: str, amplitude: float, magnitude: float, lo: float) -> str:
    """Known units in which the readings' amplitude would be plausible."""
    fits = [u for u, f in OUTPUT_UNITS[kind].items()
            if lo * 0.8 <= amplitude / (f * magnitude) <= 1.2]
    seen, out = set(), []
    for u in fits:
        key = OUTPUT_UNITS[kind][u]
        if key not in seen:
            seen.add(key)
            out.append(u)
    return f"; the values fit {' or '.join(repr(u) for u in out)}" if out else ""


def check_readings(display: str, kind: str, sensors: tuple[str, ...], u0: np.ndarray,
                   u180: np.ndarray, output_unit: str, magnitude: float, alpha: float,
                   checks: FixtureChecks, errors: ErrorCollector, warnings: list[str]) -> None:
    """Dead, clipped and mislabelled sensors, and readings far from the declared unit.

    ``u0, u180`` (N, M) readings in ``output_unit``; ``magnitude`` |n| in input units;
    ``alpha`` the spindle tilt, rad.
    """
    other = "gyro" if kind == "accel" else "acc"
    for name in sensors:
        if name.strip().lower().startswith(other):
            errors.add(f"{display} row 1: column {name!r} in a{'n' if kind == 'accel' else ''} "
                       f"{kind} fixture ([fixture].kind = \"{kind}\"): one fixture folder holds "
                       "one sensor block (calibrate the other block from its own folder)")
    u = np.vstack([u0, u180])
    n_read = u.shape[0]
    factor = unit_factor(kind, output_unit)
    lo = min(math.sin(alpha), math.cos(alpha))
    span = np.max(u, axis=0) - np.min(u, axis=0)
    ref_span = factor * magnitude if factor is not None else float(np.median(span))
    if factor is None:
        warnings.append(f"{display}: [fixture].output_unit = {output_unit!r} is not a unit vgrav "
                        f"knows for {kind} ({', '.join(OUTPUT_UNITS[kind])}): the readings' "
                        "magnitude and the scale factors are not checked against it")
    dead = np.zeros(len(sensors), dtype=bool)
    for i, name in enumerate(sensors):
        col = u[:, i]
        if span[i] == 0.0 or span[i] < checks.dead_fraction * ref_span:
            dead[i] = True
            what = (f"constant output {float(col[0])!r}" if span[i] == 0.0 else
                    f"its readings span only {span[i]:.3g} {output_unit}")
            errors.add(f"{display}, column {name}: dead sensor: {what} in all {n_read} readings "
                       f"(a working sensor spans about {ref_span:.3g} {output_unit} on the "
                       "fixture); remove the column or repair the sensor")
            continue
        need = max(3, math.ceil(checks.saturation_fraction * n_read))
        for label, ext in (("largest", np.max(col)), ("smallest", np.min(col))):
            hits = int(np.sum(col == ext))
            if hits >= need:
                errors.add(f"{display}, column {name}: {hits} of {n_read} readings at exactly "
                           f"{float(ext)!r} {output_unit} (its {label} value): a saturated "
                           "(clipped) output; the fit needs the whole range")
    if factor is None:
        return
    amp = np.max(np.abs(u), axis=0)
    ratio = amp / (factor * magnitude)
    bad = [i for i in range(len(sensors)) if not dead[i]
           and not lo / checks.magnitude_ratio <= ratio[i] <= checks.magnitude_ratio]
    if bad:
        names = ", ".join(sensors[i] for i in bad)
        r = float(np.median(ratio[bad]))
        errors.add(
            f"{display}, column{'s' if len(bad) > 1 else ''} {names}: the largest |reading| is "
            f"{r:.3g} times the {factor * magnitude:.6g} {output_unit} expected on the fixture "
            f"([fixture].output_unit = {output_unit!r}, |n| = {magnitude:.6g} "
            f"{'m/s^2' if kind == 'accel' else 'rad/s'})"
            + _unit_guess(kind, float(np.median(amp[bad])), magnitude, lo)
            + ": fix output_unit or convert the readings")
