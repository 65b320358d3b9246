"""The thresholds of the survey checks (:class:`CheckOptions`) and what the checks report
(:class:`Finding`).

Used by the schema (:mod:`vgrav.surveys.schema`), the value checks
(:mod:`vgrav.surveys.validate`) and the reader (:mod:`vgrav.surveys.reader`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["CheckOptions", "Finding"]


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
    max_ssh_rate : float
        m/h: a sea-level series (``t, ssh``) changing faster than this between rows is
        implausible (the largest tides, 16 m in the Bay of Fundy, rise by about 4 m/h; a
        series in mm or cm, or with t in hours, is far beyond). Default 10.
    max_abs_reference_dg : float
        mGal: |dg| of a reference field above this is implausible (the largest free-air
        anomalies are about 400 mGal; m/s^2 or um/s^2 are far off). Default 1000.
    max_abs_reference_deflection : float
        arcsec: |xi|, |eta| of a reference field above this is implausible (the largest
        deflections are about 100"; radians or degrees are far off). Default 300.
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
    max_ssh_rate: float = 10.0
    max_abs_reference_dg: float = 1000.0
    max_abs_reference_deflection: float = 300.0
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
