"""The thresholds of the survey checks (:class:`CheckOptions`) and what the checks report
(:class:`Finding`).

Used by the schema (:mod:`vgrav.surveys.schema`), the value checks
(:mod:`vgrav.surveys.validate`) and the reader (:mod:`vgrav.surveys.reader`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

__all__ = ["CheckOptions", "Finding", "KEY_RANGES"]

#: Plausible ranges of the survey.toml numbers that have no option of their own:
#: ``"section.key": (low, high, unit)``, both ends included. Wide on purpose: a value outside
#: is no instrument's (or no survey's) figure but a wrong unit, a typo or a placeholder. Lever
#: arms, the water density, the sea surface height and the tie gravity have their own fields
#: below; ``[dvl].rotation`` applies to each of its three angles.
KEY_RANGES: Mapping[str, tuple[float, float, str]] = {
    "survey.reference_depth": (0.0, 11500.0, "m, positive down"),
    # v1.1: a correlation length from 10 m (finer than any product grid) to 10000 km (the
    # whole Earth)
    "survey.reference_field_length": (10.0, 1e7, "m"),
    # from the best ring-laser and fibre-optic gyros to consumer MEMS
    "imu.gyro_arw": (1e-5, 10.0, "deg/sqrt(h)"),
    "imu.gyro_bias_sigma": (1e-5, 1e4, "deg/h"),
    "imu.gyro_bias_instability": (1e-5, 1e4, "deg/h"),
    "imu.gyro_bias_time": (1.0, 1e8, "s"),
    "imu.accel_vrw": (1e-3, 1e5, "mGal/sqrt(Hz)"),
    "imu.accel_bias_sigma": (1e-3, 1e6, "mGal"),  # 1e6 mGal is about 1 g
    "imu.accel_bias_instability": (1e-3, 1e6, "mGal"),
    "imu.accel_bias_time": (1.0, 1e8, "s"),
    "imu.accel_scale_sigma": (1e-3, 1e5, "ppm"),  # 1e5 ppm = 10 %
    "imu.gyro_bias_random_walk": (0.0, 1e3, "deg/h/sqrt(h)"),
    "imu.gyro_bias_drift": (0.0, 1e3, "deg/h/h"),
    "imu.accel_bias_random_walk": (0.0, 1e6, "mGal/sqrt(h)"),
    "imu.accel_bias_drift": (0.0, 1e6, "mGal/h"),
    "depth.sigma": (1e-5, 100.0, "m (dbar for pressure)"),
    "dvl.rotation": (-360.0, 360.0, "deg"),
    "dvl.sigma": (1e-5, 10.0, "m/s"),
    "dvl.scale_sigma": (1e-6, 0.5, "relative"),
    "gravity_tie.sigma": (1e-4, 1e3, "mGal"),
    "gravity_tie.h": (-11500.0, 9000.0, "m"),
    "gravity_tie.xi": (-300.0, 300.0, "arcsec"),  # the largest deflections are 1-2 arcmin
    "gravity_tie.eta": (-300.0, 300.0, "arcsec"),
    "gravity_tie.deflection_sigma": (1e-4, 300.0, "arcsec"),
    "products.grid_spacing": (1.0, 1e5, "m"),
}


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
    min_reference_dg_sigma, min_reference_deflection_sigma : float
        mGal, arcsec: a reference field's ``dg_sigma`` (``xi_sigma``, ``eta_sigma``) below
        this is implausible (a tie's gravity is known to about 0.01 mGal; a sigma of 1e-30
        made the reference rows 1e30 times the data and the solve fail). Default 1e-4 (the
        lower end of ``[[gravity_tie]]`` sigma and deflection_sigma).
    gravity_range_mgal : (float, float)
        mGal: absolute gravity of a tie (m/s^2 given as mGal is 1e5 times too small).
        Default (970000, 990000).
    key_ranges : mapping
        ``"section.key": (low, high, unit)``: plausible ranges of the other numeric survey.toml
        keys. Default :data:`KEY_RANGES`.

    Value limits of the table columns (checked row by row; the rows outside are named):

    max_specific_force : float
        m/s^2 per axis: a larger specific force (``accel_*``, or ``dvel_*`` over the nominal
        interval) is more than an AUV's motion produces, in the water (where it cannot
        sustain 2 g) or in launch and recovery: not a reading. Default 100 (about 10 g).
    max_angular_rate : float
        rad/s per axis (``gyro_*``, or ``dtheta_*`` over the nominal interval): more than an
        AUV turns, rolls in surface waves or swings on a crane (tens of deg/s). Default 3
        (172 deg/s).
    min_sea_pressure : float
        dbar (for depth: m): sea pressure cannot be below a vacuum at the sensor, about
        -10.13 dbar (10.1 m of water). Default -10.5.
    max_velocity : float
        m/s per component, DVL ``vx, vy, vz`` and GNSS ``v_east, v_north``: beyond the range
        of any DVL and any AUV. Default 50.
    max_gnss_height : float
        m: a fix with a larger |h| is no antenna at the sea surface. Default 10000.
    max_position_sigma : float
        m: GNSS ``sigma_*`` limit. Default 10000.
    max_velocity_sigma : float
        m/s: DVL ``sigma`` and GNSS ``sigma_v`` limit. Default 10.
    max_depth_sigma : float
        m (dbar): depth.csv ``sigma`` limit. Default 100.

    Time plausibility across the tables (errors: the processing cannot use the survey):

    min_imu_rows : int
        Fewer IMU rows give no sample interval, no units check and no alignment. Default 10.
    max_survey_duration : float
        s: the IMU span (first to last row) must not be longer; the processing lays keyframes
        over the whole span. Default 30 days (2592000).
    outlier_max_rows : int
        At most this many rows at either end of the IMU table, separated from the rest by a
        step longer than ``outlier_gap_factor`` times the rest's span, are time-stamp outliers
        (an error naming them). Default 10.
    outlier_gap_factor : float
        See ``outlier_max_rows``. Default 1.
    max_time_outside_imu : float
        s: depth, DVL and GNSS rows, lines and gravity ties further than this before the IMU's
        first or after its last row are wrong time stamps (an error); nearer ones are unused
        (a warning). Default 86400 (a receiver logging the whole day is fine).
    coverage_window : float
        s: the IMU span is cut into windows of this length for the coverage checks; only
        windows that hold IMU rows count. Default 10.
    min_depth_coverage : float
        Fraction of those windows that must hold a depth sample. Default 0.5 (about one sample
        every 20 s at least).
    min_dvl_coverage : float
        Fraction of those windows that must hold a DVL row with bottom lock (``valid = 1``).
        Default 0.25 (long stretches without bottom lock are normal; a survey without any is
        not one the processing can navigate).

    Limits of the reading itself:

    max_toml_bytes : int
        Bytes: a larger survey.toml or calibration.toml is refused unread. Default 1 MiB.
    max_table_bytes : int
        Bytes: a larger table file is refused unread. Default 16 GiB (an 8-hour 200 Hz IMU
        table is 0.85 GB as CSV).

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
    min_reference_dg_sigma: float = 1e-4
    min_reference_deflection_sigma: float = 1e-4
    gravity_range_mgal: tuple[float, float] = (970000.0, 990000.0)
    key_ranges: Mapping[str, tuple[float, float, str]] = field(
        default_factory=lambda: dict(KEY_RANGES), hash=False)
    max_specific_force: float = 100.0
    max_angular_rate: float = 3.0
    min_sea_pressure: float = -10.5
    max_velocity: float = 50.0
    max_gnss_height: float = 10000.0
    max_position_sigma: float = 10000.0
    max_velocity_sigma: float = 10.0
    max_depth_sigma: float = 100.0
    min_imu_rows: int = 10
    max_survey_duration: float = 30 * 86400.0
    outlier_max_rows: int = 10
    outlier_gap_factor: float = 1.0
    max_time_outside_imu: float = 86400.0
    coverage_window: float = 10.0
    min_depth_coverage: float = 0.5
    min_dvl_coverage: float = 0.25
    max_toml_bytes: int = 2**20
    max_table_bytes: int = 16 * 2**30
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
