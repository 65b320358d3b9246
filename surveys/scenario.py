"""Simulation scenarios: the TOML schema of ``vgrav simulate``, every key typed, with units.

A scenario describes one survey to simulate: where (area, ellipsoid), the line pattern, how the
vehicle moves, where it surfaces and where it is tied to known gravity, the sensors with their
error models, and the buried bodies that make the gravity field. Every key has a default that
follows the source's carrier (the TSL AUV: 2.5 knots, 300 m, the sensor figures of its redundant
IMU), so a scenario file only states what differs.

Units are those of the key's documentation (degrees, metres, seconds, mGal, arcsec, ppm, deg/h);
they are converted to SI where the models need them. Unknown keys, wrong types and values out of
range raise :class:`~vgrav.surveys.errors.InputError`, one line per problem, each naming the file,
the ``[section] key`` and the value.
"""

# ruff: noqa: RUF009  (the schema helper _key returns a dataclasses.field with metadata)
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from vgrav.surveys.errors import ErrorCollector, InputError

__all__ = [
    "Scenario", "ScenarioInfo", "OutputOptions", "Area", "Lines", "Motion", "Waves", "Surfacing",
    "GravityTies", "ImuFault", "ImuSpec", "DepthSpec", "DvlSpec", "GnssSpec", "Products",
    "Prism", "PointMass", "RandomBodies", "FieldSpec", "load_scenario", "parse_scenario",
    "bundled_scenarios", "resolve_scenario", "schema_markdown", "KNOTS",
]

#: One knot in m/s (international nautical mile per hour).
KNOTS = 1852.0 / 3600.0


def _key(default: Any, unit: str, doc: str, *, choices: tuple | None = None,
         minimum: float | None = None, maximum: float | None = None,
         positive: bool = False, factory: Any = None) -> Any:
    """A documented scenario key: the dataclass field and its schema metadata in one place."""
    meta = {"unit": unit, "doc": doc, "choices": choices, "minimum": minimum,
            "maximum": maximum, "positive": positive}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ScenarioInfo:
    """``[scenario]``: identity and the earth model."""

    name: str = _key("", "", "survey name written to survey.toml (default: the file's stem)")
    description: str = _key("", "", "free text")
    seed: int = _key(0, "", "random seed of every random draw (noise, biases, phases); "
                     "`--seed` overrides it", minimum=0)
    time_origin: str = _key("2026-06-01T00:00:00Z", "ISO 8601 UTC",
                            "instant of t = 0 (written to survey.toml)")
    ellipsoid: str = _key("PZ-90.11", "", "reference ellipsoid",
                          choices=("PZ-90.11", "WGS84", "GRS80"))
    water_density: float = _key(1027.0, "kg/m^3", "sea-water density of the water-layer term",
                                minimum=900.0, maximum=1100.0)
    sea_surface_height: float = _key(0.0, "m", "mean sea surface above the ellipsoid (constant)")
    reference_depth: float | str = _key("mean", "m or \"mean\"",
                                        "depth of truth/map.csv; \"mean\" = mean IMU depth over "
                                        "the tack and tie lines (the number is written to "
                                        "survey.toml)")


@dataclass(frozen=True)
class OutputOptions:
    """``[output]``: formats and sampling of the written tables."""

    imu_format: str = _key("parquet", "", "format of the IMU table", choices=("parquet", "csv"))
    truth_rate: float = _key(10.0, "Hz", "rate of truth/trajectory.csv and truth/track_field.csv "
                             "(must divide the IMU rate)", positive=True)
    sensors_rate: float = _key(1.0, "Hz", "rate of truth/sensors.csv (must divide the IMU rate)",
                               positive=True)
    map_spacing: float = _key(50.0, "m", "node spacing of truth/map.csv", positive=True)
    map_margin: float = _key(500.0, "m", "margin of truth/map.csv around the line pattern",
                             minimum=0.0)
    field_step: float = _key(0.5, "s", "time step at which the buried bodies' field is evaluated "
                             "exactly along the track (a cubic spline in between feeds the IMU "
                             "synthesis)", positive=True)


@dataclass(frozen=True)
class Area:
    """``[area]``: where the survey is."""

    lat: float = _key(43.5, "deg", "geodetic latitude of the pattern centre",
                      minimum=-89.0, maximum=89.0)
    lon: float = _key(39.5, "deg", "longitude of the pattern centre", minimum=-180.0,
                      maximum=360.0)
    water_depth: float = _key(400.0, "m", "depth of the flat sea floor below the mean sea surface",
                              positive=True)


@dataclass(frozen=True)
class Lines:
    """``[lines]``: the line pattern (boustrophedon tacks and perpendicular tie lines)."""

    tack_heading: float = _key(0.0, "deg", "true heading of the first tack (clockwise from north)")
    tack_length: float = _key(3000.0, "m", "length of each tack", positive=True)
    tack_spacing: float = _key(500.0, "m", "distance between neighbouring tacks", positive=True)
    tack_count: int = _key(5, "", "number of tacks", minimum=1)
    tie_length: float = _key(3000.0, "m", "length of each tie line", positive=True)
    tie_spacing: float = _key(1000.0, "m", "distance between neighbouring tie lines",
                              positive=True)
    tie_count: int = _key(2, "", "number of tie lines (perpendicular to the tacks)", minimum=0)
    order: str = _key("tacks-first", "", "which family of lines is run first",
                      choices=("tacks-first", "ties-first"))
    run_in: float = _key(50.0, "m", "straight lead-in before each line (not part of the line)",
                         minimum=0.0)
    run_out: float = _key(50.0, "m", "straight run-out after each line (not part of the line)",
                          minimum=0.0)


@dataclass(frozen=True)
class Motion:
    """``[motion]``: how the vehicle moves (defaults: the source's TSL)."""

    speed: float = _key(2.5 * KNOTS, "m/s", "cruise speed through the water (2.5 knots)",
                        positive=True)
    depth: float = _key(300.0, "m", "survey depth of the IMU below the sea surface",
                        positive=True)
    vertical_speed: float = _key(0.5, "m/s", "largest vertical speed of the hover ascents and "
                                 "descents", positive=True)
    acceleration_time: float = _key(30.0, "s", "time from rest to cruise speed", positive=True)
    max_turn_rate: float = _key(3.0, "deg/s", "largest yaw rate in turns", positive=True)
    turn_ramp_time: float = _key(10.0, "s", "time for the yaw rate to build up to its maximum",
                                 positive=True)
    turn_roll_gain: float = _key(0.5, "s", "roll per yaw rate in turns (roll outward, "
                                 "-gain x yaw rate)", minimum=0.0)
    trim_pitch: float = _key(0.0, "deg", "constant pitch trim")
    float_depth: float = _key(0.3, "m", "IMU depth when surfaced and during surface ties",
                              minimum=0.0)
    depth_oscillation: float = _key(0.2, "m", "rms of the depth-keeping oscillation", minimum=0.0)
    depth_oscillation_period: float = _key(60.0, "s", "period of the depth-keeping oscillation",
                                           positive=True)
    roll_oscillation: float = _key(0.3, "deg", "rms of the roll oscillation under water",
                                   minimum=0.0)
    pitch_oscillation: float = _key(0.3, "deg", "rms of the pitch oscillation under water",
                                    minimum=0.0)
    heading_oscillation: float = _key(0.3, "deg", "rms of the heading oscillation under water",
                                      minimum=0.0)
    attitude_oscillation_period: float = _key(20.0, "s", "period of the attitude oscillations",
                                              positive=True)


@dataclass(frozen=True)
class Waves:
    """``[waves]``: surface waves (deep-water linear waves; felt only near the surface)."""

    height: float = _key(0.5, "m", "significant wave height (4 x rms elevation)", minimum=0.0)
    period: float = _key(7.0, "s", "peak wave period", positive=True)
    direction: float = _key(45.0, "deg", "direction the waves travel to (clockwise from north)")
    components: int = _key(3, "", "number of sinusoidal components (periods spread around the "
                           "peak)", minimum=1)
    tilt_factor: float = _key(1.0, "", "fraction of the surface slope the vehicle follows in "
                              "roll and pitch", minimum=0.0)


@dataclass(frozen=True)
class Surfacing:
    """``[surfacing]``: surfacing for GNSS fixes (hover ascent, fixes, hover descent)."""

    every_tacks: int = _key(3, "", "surface after every N tacks (0: only at the end)", minimum=0)
    duration: float = _key(300.0, "s", "time at the surface (GNSS fixes)", positive=True)


@dataclass(frozen=True)
class GravityTies:
    """``[gravity_ties]``: stationary periods at points of known gravity."""

    start: bool = _key(True, "", "tie at the start (before the first descent)")
    end: bool = _key(True, "", "tie at the end (after the last ascent)")
    duration: float = _key(600.0, "s", "length of each stationary tie", positive=True)
    sigma: float = _key(0.05, "mGal", "1-sigma error of the tie value (drawn and added)",
                        minimum=0.0)
    deflection_sigma: float = _key(1.0, "arcsec", "1-sigma error of the deflection of the "
                                   "vertical given at each tie point (drawn and added; the "
                                   "accuracy of a global geoid model such as EGM2008); 0: the "
                                   "ties give no deflection", minimum=0.0)
    depth: float | None = _key(None, "m", "IMU depth during the ties (default: "
                               "motion.float_depth); the vehicle is at rest, waves calm",
                               minimum=0.0)


@dataclass(frozen=True)
class ImuFault:
    """``[[imu.fault]]``: one injected fault."""

    kind: str = _key("step", "", "step or ramp of one sensor's bias, or gap (samples lost)",
                     choices=("step", "ramp", "gap"))
    sensor: str = _key("", "", "sensor of a step/ramp: gyro_x|y|z, accel_x|y|z (triad) or "
                       "gyro_1.., accel_1.. (redundant)")
    t_start: float = _key(0.0, "s", "start of the fault", minimum=0.0)
    magnitude: float = _key(0.0, "deg/h or mGal (ramp: per hour)", "size of a step, rate of a "
                            "ramp")
    duration: float = _key(1.0, "s", "length of a gap", positive=True)


@dataclass(frozen=True)
class ImuSpec:
    """``[imu]``: the inertial unit and its error model (defaults: the source's figures)."""

    kind: str = _key("increments", "", "table layout (SURVEY_FORMAT.md)",
                     choices=("increments", "rates", "redundant"))
    rate: float = _key(200.0, "Hz", "sample rate", positive=True)
    gyro_arw: float = _key(0.002, "deg/sqrt(h)", "angle random walk", minimum=0.0)
    gyro_bias_sigma: float = _key(0.01, "deg/h", "initial (turn-on) bias, 1 sigma", minimum=0.0)
    gyro_bias_instability: float = _key(0.003, "deg/h", "Gauss-Markov bias, 1 sigma",
                                        minimum=0.0)
    gyro_bias_time: float = _key(3600.0, "s", "Gauss-Markov correlation time", positive=True)
    gyro_bias_random_walk: float = _key(0.0, "deg/h/sqrt(h)", "bias random walk", minimum=0.0)
    gyro_bias_drift: float = _key(0.0, "deg/h/h", "linear bias drift rate, 1 sigma", minimum=0.0)
    gyro_scale_sigma: float = _key(0.0, "ppm", "scale-factor error, 1 sigma", minimum=0.0)
    gyro_misalignment_sigma: float = _key(0.0, "arcsec", "axis misalignment (triad) or axis "
                                          "error of each sensor (redundant), 1 sigma per angle",
                                          minimum=0.0)
    accel_vrw: float = _key(1.0, "mGal/sqrt(Hz)", "velocity random walk (white noise density)",
                            minimum=0.0)
    accel_bias_sigma: float = _key(10.0, "mGal", "initial (turn-on) bias, 1 sigma", minimum=0.0)
    accel_bias_instability: float = _key(0.0, "mGal", "Gauss-Markov bias, 1 sigma", minimum=0.0)
    accel_bias_time: float = _key(3600.0, "s", "Gauss-Markov correlation time", positive=True)
    accel_bias_random_walk: float = _key(2.0, "mGal/sqrt(h)", "bias random walk", minimum=0.0)
    accel_bias_drift: float = _key(10.0, "mGal/h", "linear bias drift rate, 1 sigma "
                                   "(10 mGal/h = 1e-4 (m/s^2)/h)", minimum=0.0)
    accel_scale_sigma: float = _key(20.0, "ppm", "scale-factor error, 1 sigma", minimum=0.0)
    accel_misalignment_sigma: float = _key(0.0, "arcsec", "axis misalignment (triad) or axis "
                                           "error of each sensor (redundant), 1 sigma per angle",
                                           minimum=0.0)
    accel_nonlinearity_sigma: float = _key(0.0, "ug/g^2", "second-order (a3) coefficient, "
                                           "1 sigma", minimum=0.0)
    cone_half_angle: float = _key(54.7356, "deg", "half-angle of the six-sensor cone (redundant)",
                                  minimum=1.0, maximum=89.0)
    calibration: str = _key("nominal", "", "what calibration.toml states for a redundant IMU: "
                            "the nominal axes, or the true (simulated) parameters",
                            choices=("nominal", "true"))
    quadrature_points: int = _key(8, "", "samples of the continuous motion per increment "
                                  "integral (composite rule of this order)", choices=(4, 6, 8))
    declared: dict = _key(None, "", "table of survey.toml [imu] values to write instead of the "
                          "derived ones (e.g. declared.accel_bias_instability = 5.0)",
                          factory=dict)
    fault: tuple = _key(None, "", "list of [[imu.fault]] tables", factory=tuple)


@dataclass(frozen=True)
class DepthSpec:
    """``[depth]``: the pressure depth sensor."""

    rate: float = _key(1.0, "Hz", "sample rate (must divide the IMU rate)", positive=True)
    quantity: str = _key("depth", "", "what depth.csv holds", choices=("depth", "pressure"))
    lever_arm: tuple = _key(None, "m", "pressure port from the IMU, body frame FRD",
                            factory=lambda: (0.5, 0.0, 0.1))
    sigma: float = _key(0.01, "m", "white noise, 1 sigma", minimum=0.0)
    spike_probability: float = _key(0.0, "", "probability that a sample is a spike",
                                    minimum=0.0, maximum=1.0)
    spike_size: float = _key(1.0, "m", "spike size, 1 sigma", minimum=0.0)


@dataclass(frozen=True)
class DvlSpec:
    """``[dvl]``: the Doppler velocity log (bottom track)."""

    rate: float = _key(1.0, "Hz", "ping rate (must divide the IMU rate)", positive=True)
    lever_arm: tuple = _key(None, "m", "DVL from the IMU, body frame FRD",
                            factory=lambda: (1.0, 0.0, 0.3))
    rotation: tuple = _key(None, "deg", "declared mounting [roll, pitch, yaw], DVL to body",
                           factory=lambda: (0.0, 0.0, 45.0))
    sigma: float = _key(0.003, "m/s", "white noise per axis, 1 sigma", minimum=0.0)
    scale_sigma: float = _key(0.001, "", "relative scale error, 1 sigma", minimum=0.0)
    misalignment_sigma: float = _key(0.5, "deg", "true minus declared mounting, 1 sigma per angle",
                                     minimum=0.0)
    min_altitude: float = _key(0.5, "m", "smallest altitude with bottom lock", minimum=0.0)
    max_altitude: float = _key(200.0, "m", "largest altitude with bottom lock", positive=True)
    dropout_fraction: float = _key(0.02, "", "long-run fraction of pings lost in dropout bursts",
                                   minimum=0.0, maximum=0.99)
    dropout_length: float = _key(10.0, "s", "mean length of a dropout burst", positive=True)


@dataclass(frozen=True)
class GnssSpec:
    """``[gnss]``: the GNSS receiver (fixes only while the antenna is out of the water)."""

    rate: float = _key(1.0, "Hz", "fix rate (must divide the IMU rate)", positive=True)
    lever_arm: tuple = _key(None, "m", "antenna from the IMU, body frame FRD",
                            factory=lambda: (-0.5, 0.0, -0.6))
    sigma_horizontal: float = _key(3.0, "m", "horizontal noise per axis, 1 sigma", minimum=0.0)
    sigma_vertical: float = _key(5.0, "m", "vertical noise, 1 sigma", minimum=0.0)
    velocity: bool = _key(True, "", "write v_east, v_north, sigma_v")
    sigma_velocity: float = _key(0.1, "m/s", "velocity noise per axis, 1 sigma", minimum=0.0)
    outlier_probability: float = _key(0.0, "", "probability that a fix is an outlier",
                                      minimum=0.0, maximum=1.0)
    outlier_size: float = _key(30.0, "m", "outlier size per axis, 1 sigma", minimum=0.0)
    acquisition_time: float = _key(10.0, "s", "time out of the water before the first fix",
                                   minimum=0.0)
    min_antenna_height: float = _key(0.05, "m", "antenna height above the water needed for a fix",
                                     minimum=0.0)


@dataclass(frozen=True)
class Products:
    """``[products]``: copied to survey.toml; the truth map uses the same CRS."""

    grid_spacing: float = _key(250.0, "m", "product grid spacing", positive=True)
    crs: str = _key("auto", "", "\"auto\" (UTM zone of the survey centre) or an EPSG code such "
                    "as \"EPSG:32637\"")


@dataclass(frozen=True)
class Prism:
    """``[[field.prism]]``: a buried rectangular prism (axes of the centre's tangent plane)."""

    east_min: float = _key(0.0, "m", "west face, east of the area centre")
    east_max: float = _key(0.0, "m", "east face")
    north_min: float = _key(0.0, "m", "south face, north of the area centre")
    north_max: float = _key(0.0, "m", "north face")
    top: float = _key(0.0, "m", "depth of the top below the mean sea surface (below the sea "
                      "floor)")
    bottom: float = _key(0.0, "m", "depth of the bottom below the mean sea surface")
    density: float = _key(0.0, "kg/m^3", "density contrast")


@dataclass(frozen=True)
class PointMass:
    """``[[field.point_mass]]``: a buried homogeneous sphere (a point mass outside it)."""

    east: float = _key(0.0, "m", "centre, east of the area centre")
    north: float = _key(0.0, "m", "centre, north of the area centre")
    depth: float = _key(0.0, "m", "centre depth below the mean sea surface")
    radius: float = _key(100.0, "m", "sphere radius (its top must be below the sea floor)",
                         positive=True)
    density: float = _key(0.0, "kg/m^3", "density contrast")


@dataclass(frozen=True)
class RandomBodies:
    """``[field.random]``: extra prisms drawn at random (seeded) over the area."""

    count: int = _key(0, "", "number of random prisms", minimum=0)
    depth_min: float = _key(100.0, "m", "shallowest top, below the sea floor", minimum=1.0)
    depth_max: float = _key(1500.0, "m", "deepest top, below the sea floor", positive=True)
    size_min: float = _key(200.0, "m", "smallest side", positive=True)
    size_max: float = _key(1500.0, "m", "largest side", positive=True)
    density_sigma: float = _key(300.0, "kg/m^3", "density contrast, 1 sigma", positive=True)
    extent: float = _key(1000.0, "m", "how far beyond the line pattern centres may lie",
                         minimum=0.0)


@dataclass(frozen=True)
class FieldSpec:
    """``[field]``: the gravity field model (normal field + bodies + water layer + background)."""

    background_dg: float = _key(0.0, "mGal", "constant gravity disturbance added everywhere")
    background_xi: float = _key(0.0, "arcsec", "constant north-south deflection added")
    background_eta: float = _key(0.0, "arcsec", "constant east-west deflection added")
    prism: tuple = _key(None, "", "list of [[field.prism]] tables", factory=tuple)
    point_mass: tuple = _key(None, "", "list of [[field.point_mass]] tables", factory=tuple)
    random: RandomBodies = _key(None, "", "[field.random] table", factory=RandomBodies)


_SECTIONS: dict[str, type] = {
    "scenario": ScenarioInfo, "output": OutputOptions, "area": Area, "lines": Lines,
    "motion": Motion, "waves": Waves, "surfacing": Surfacing, "gravity_ties": GravityTies,
    "imu": ImuSpec, "depth": DepthSpec, "dvl": DvlSpec, "gnss": GnssSpec,
    "products": Products, "field": FieldSpec,
}
_LISTS: dict[tuple[str, str], type] = {
    ("imu", "fault"): ImuFault, ("field", "prism"): Prism, ("field", "point_mass"): PointMass,
}
_TABLES: dict[tuple[str, str], type] = {("field", "random"): RandomBodies}
#: survey.toml [imu] keys that may be overridden by [imu.declared].
DECLARED_IMU_KEYS = ("gyro_arw", "gyro_bias_sigma", "gyro_bias_instability", "gyro_bias_time",
                     "gyro_bias_random_walk", "gyro_bias_drift",
                     "accel_vrw", "accel_bias_sigma", "accel_bias_instability",
                     "accel_bias_time", "accel_bias_random_walk", "accel_bias_drift",
                     "accel_scale_sigma")


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario (immutable). Sections are the ``[section]`` tables."""

    scenario: ScenarioInfo = field(default_factory=ScenarioInfo)
    output: OutputOptions = field(default_factory=OutputOptions)
    area: Area = field(default_factory=Area)
    lines: Lines = field(default_factory=Lines)
    motion: Motion = field(default_factory=Motion)
    waves: Waves = field(default_factory=Waves)
    surfacing: Surfacing = field(default_factory=Surfacing)
    gravity_ties: GravityTies = field(default_factory=GravityTies)
    imu: ImuSpec = field(default_factory=ImuSpec)
    depth: DepthSpec = field(default_factory=DepthSpec)
    dvl: DvlSpec = field(default_factory=DvlSpec)
    gnss: GnssSpec = field(default_factory=GnssSpec)
    products: Products = field(default_factory=Products)
    field: FieldSpec = field(default_factory=FieldSpec)
    source: str = "<scenario>"

    def replace(self, **sections: Any) -> Scenario:
        """A copy with some sections replaced; ``section={key: value}`` updates keys of one
        (nested tables such as ``field={"random": {"count": 3}}`` likewise)."""
        def update(obj: Any, value: Any) -> Any:
            if isinstance(value, dict) and dataclasses.is_dataclass(obj):
                return dataclasses.replace(obj, **{k: update(getattr(obj, k), v)
                                                   for k, v in value.items()})
            return value
        return dataclasses.replace(self, **{name: update(getattr(self, name), value)
                                            for name, value in sections.items()})

    def ideal(self) -> Scenario:
        """The same survey with perfect sensors: every noise, bias, scale and mounting error,
        dropout, spike, outlier and fault set to zero (the motion and field are unchanged)."""
        imu = {f.name: 0.0 for f in fields(ImuSpec)
               if f.name.startswith(("gyro_", "accel_")) and not f.name.endswith("_time")}
        return self.replace(
            imu={**imu, "fault": ()},
            depth={"sigma": 0.0, "spike_probability": 0.0},
            dvl={"sigma": 0.0, "scale_sigma": 0.0, "misalignment_sigma": 0.0,
                 "dropout_fraction": 0.0},
            gnss={"sigma_horizontal": 0.0, "sigma_vertical": 0.0, "sigma_velocity": 0.0,
                  "outlier_probability": 0.0},
            gravity_ties={"sigma": 0.0},
        )

    def noise_only(self) -> Scenario:
        """The same survey with every systematic sensor error switched off and the white noise
        kept: IMU biases (initial, Gauss-Markov, random walk, drift), scale factors,
        misalignments, nonlinearity and faults, DVL scale and mounting errors, depth spikes and
        GNSS outliers are zero; ARW, VRW and the depth, DVL and GNSS noise are unchanged. This
        is the survey whose result is the noise-only floor of a method."""
        imu = {f.name: 0.0 for f in fields(ImuSpec)
               if f.name.startswith(("gyro_", "accel_")) and not f.name.endswith("_time")
               and f.name not in ("gyro_arw", "accel_vrw")}
        return self.replace(
            imu={**imu, "fault": ()},
            depth={"spike_probability": 0.0},
            dvl={"scale_sigma": 0.0, "misalignment_sigma": 0.0},
            gnss={"outlier_probability": 0.0},
        )

    def scaled(self, duration_scale: float) -> Scenario:
        """Shorten or lengthen the survey: line lengths, tie and surface durations times
        ``duration_scale`` (spacings, depth, speed and sensors unchanged)."""
        if not (duration_scale > 0 and math.isfinite(duration_scale)):
            raise InputError(f"duration scale = {duration_scale!r}: expected a positive number")
        if duration_scale == 1.0:
            return self
        k = duration_scale
        return self.replace(
            lines={"tack_length": self.lines.tack_length * k,
                   "tie_length": self.lines.tie_length * k},
            gravity_ties={"duration": self.gravity_ties.duration * k},
            surfacing={"duration": self.surfacing.duration * k},
        )

    @property
    def tie_depth(self) -> float:
        """IMU depth during the gravity ties (m)."""
        d = self.gravity_ties.depth
        return self.motion.float_depth if d is None else float(d)


# --------------------------------------------------------------------------------------------
# Parsing


def _type_name(ann: Any) -> str:
    return {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
            "tuple": "an array of 3 numbers", "float | str": "a number or \"mean\"",
            "float | None": "a number"}.get(str(ann), str(ann))


def _convert(value: Any, ann: str, where: str, errors: ErrorCollector) -> Any:
    """Convert one TOML value to the annotated type, or record why it cannot be."""
    bad = object()
    out: Any = bad
    if ann in ("float", "float | None"):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out = float(value)
    elif ann == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            out = int(value)
    elif ann == "bool":
        if isinstance(value, bool):
            out = value
    elif ann == "str":
        if isinstance(value, str):
            out = value
    elif ann == "float | str":
        if isinstance(value, str) and value == "mean":
            out = value
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out = float(value)
    elif ann == "tuple":
        if (isinstance(value, list) and len(value) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            out = tuple(float(v) for v in value)
    if out is bad:
        errors.add(f"{where} = {value!r}: expected {_type_name(ann)}")
        return None
    if isinstance(out, float) and not math.isfinite(out):
        errors.add(f"{where} = {value!r}: expected a finite number")
        return None
    return out


def _check_range(value: Any, meta: dict, where: str, errors: ErrorCollector) -> None:
    if meta.get("choices") and value not in meta["choices"]:
        choices = ", ".join(repr(c) for c in meta["choices"])
        errors.add(f"{where} = {value!r}: expected one of {choices}")
        return
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    if meta.get("positive") and not value > 0:
        errors.add(f"{where} = {value!r}: expected a positive number")
    if meta.get("minimum") is not None and value < meta["minimum"]:
        errors.add(f"{where} = {value!r}: expected at least {meta['minimum']}")
    if meta.get("maximum") is not None and value > meta["maximum"]:
        errors.add(f"{where} = {value!r}: expected at most {meta['maximum']}")


def _parse_table(cls: type, table: Any, label: str, src: str, errors: ErrorCollector,
                 section: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, recording every problem."""
    if not isinstance(table, dict):
        errors.add(f"{src}: {label} = {table!r}: expected a table")
        return cls()
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{src}: {label} {key}"
        f = known.get(key)
        if f is None:
            errors.add(f"{src}: {label} unknown key {key!r}")
            continue
        sub = (section, key)
        if sub in _LISTS:
            if not isinstance(value, list):
                errors.add(f"{where} = {value!r}: expected an array of tables [[{section}.{key}]]")
                continue
            kwargs[key] = tuple(_parse_table(_LISTS[sub], item, f"[[{section}.{key}]] #{i + 1}",
                                             src, errors, f"{section}.{key}")
                                for i, item in enumerate(value))
            continue
        if sub in _TABLES:
            kwargs[key] = _parse_table(_TABLES[sub], value, f"[{section}.{key}]", src, errors,
                                       f"{section}.{key}")
            continue
        if (section, key) == ("imu", "declared"):
            kwargs[key] = _parse_declared(value, src, errors)
            continue
        converted = _convert(value, str(f.type), where, errors)
        if converted is None:
            continue
        _check_range(converted, f.metadata, where, errors)
        kwargs[key] = converted
    return cls(**kwargs)


def _parse_declared(value: Any, src: str, errors: ErrorCollector) -> dict:
    if not isinstance(value, dict):
        errors.add(f"{src}: [imu] declared = {value!r}: expected a table")
        return {}
    out = {}
    for key, v in value.items():
        where = f"{src}: [imu.declared] {key}"
        if key not in DECLARED_IMU_KEYS:
            errors.add(f"{src}: [imu.declared] unknown key {key!r}")
            continue
        conv = _convert(v, "float", where, errors)
        if conv is not None:
            if conv < 0:
                errors.add(f"{where} = {v!r}: expected at least 0")
            out[key] = conv
    return out


def parse_scenario(data: dict, *, source: str = "<scenario>", name: str = "") -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML) and return a :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The TOML document.
    source : str
        File name used in error messages.
    name : str
        Default survey name when ``[scenario] name`` is not given.

    Raises
    ------
    InputError
        Every problem found, one line each (unknown section or key, wrong type, value out of
        range, inconsistent combination).
    """
    errors = ErrorCollector()
    sections: dict[str, Any] = {}
    for key, table in data.items():
        cls = _SECTIONS.get(key)
        if cls is None:
            errors.add(f"{source}: unknown section [{key}]")
            continue
        sections[key] = _parse_table(cls, table, f"[{key}]", source, errors, key)
    sc = Scenario(**sections, source=source)
    if not sc.scenario.name:
        sc = sc.replace(scenario={"name": name or "simulated"})
    _check_consistency(sc, errors)
    errors.raise_if_any()
    return sc


def _divides(rate: float, imu_rate: float) -> bool:
    n = imu_rate / rate
    return abs(n - round(n)) < 1e-9 * n and round(n) >= 1


def _check_consistency(sc: Scenario, errors: ErrorCollector) -> None:
    """Checks that involve more than one key."""
    src = sc.source
    try:
        t0 = _dt.datetime.fromisoformat(sc.scenario.time_origin.replace("Z", "+00:00"))
        if t0.utcoffset() != _dt.timedelta(0):
            errors.add(f"{src}: [scenario] time_origin = {sc.scenario.time_origin!r}: "
                       "expected a UTC instant (ending in Z or +00:00)")
    except ValueError:
        errors.add(f"{src}: [scenario] time_origin = {sc.scenario.time_origin!r}: expected an "
                   "ISO 8601 UTC instant such as 2026-06-01T00:00:00Z")
    imu_rate = sc.imu.rate
    for section, key, rate in (("output", "truth_rate", sc.output.truth_rate),
                               ("output", "sensors_rate", sc.output.sensors_rate),
                               ("depth", "rate", sc.depth.rate), ("dvl", "rate", sc.dvl.rate),
                               ("gnss", "rate", sc.gnss.rate)):
        if rate > 0 and not _divides(rate, imu_rate):
            errors.add(f"{src}: [{section}] {key} = {rate!r}: must divide [imu] rate = "
                       f"{imu_rate!r} (a whole number of IMU samples per sample)")
    if sc.motion.depth >= sc.area.water_depth:
        errors.add(f"{src}: [motion] depth = {sc.motion.depth!r}: must be above the sea floor "
                   f"([area] water_depth = {sc.area.water_depth!r})")
    if sc.tie_depth >= sc.area.water_depth:
        errors.add(f"{src}: [gravity_ties] depth = {sc.tie_depth!r}: below the sea floor")
    rd = sc.scenario.reference_depth
    if isinstance(rd, float) and not 0.0 <= rd < sc.area.water_depth:
        errors.add(f"{src}: [scenario] reference_depth = {rd!r}: expected \"mean\" or a depth "
                   f"between 0 and the sea floor ({sc.area.water_depth!r} m)")
    crs = sc.products.crs
    if crs != "auto" and not (crs.upper().startswith("EPSG:") and crs[5:].isdigit()):
        errors.add(f"{src}: [products] crs = {crs!r}: expected \"auto\" or \"EPSG:<code>\"")
    floor = sc.area.water_depth
    for i, p in enumerate(sc.field.prism):
        where = f"{src}: [[field.prism]] #{i + 1}"
        if not p.east_max > p.east_min:
            errors.add(f"{where} east_max = {p.east_max!r}: must exceed east_min = "
                       f"{p.east_min!r}")
        if not p.north_max > p.north_min:
            errors.add(f"{where} north_max = {p.north_max!r}: must exceed north_min = "
                       f"{p.north_min!r}")
        if not p.bottom > p.top:
            errors.add(f"{where} bottom = {p.bottom!r}: must be deeper than top = {p.top!r}")
        if not p.top > floor:
            errors.add(f"{where} top = {p.top!r}: must be below the sea floor "
                       f"([area] water_depth = {floor!r})")
    for i, m in enumerate(sc.field.point_mass):
        if not m.depth - m.radius > floor:
            errors.add(f"{src}: [[field.point_mass]] #{i + 1} depth = {m.depth!r}: the sphere "
                       f"(radius {m.radius!r}) must lie below the sea floor ({floor!r} m)")
    r = sc.field.random
    if r.depth_max < r.depth_min:
        errors.add(f"{src}: [field.random] depth_max = {r.depth_max!r}: must not be shallower "
                   f"than depth_min = {r.depth_min!r}")
    if r.size_max < r.size_min:
        errors.add(f"{src}: [field.random] size_max = {r.size_max!r}: must not be smaller than "
                   f"size_min = {r.size_min!r}")
    triad = {"gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"}
    redundant = {f"gyro_{i}" for i in range(1, 7)} | {f"accel_{i}" for i in range(1, 7)}
    for i, fault in enumerate(sc.imu.fault):
        where = f"{src}: [[imu.fault]] #{i + 1}"
        if fault.kind == "gap":
            continue
        allowed = redundant if sc.imu.kind == "redundant" else triad
        if fault.sensor not in allowed:
            errors.add(f"{where} sensor = {fault.sensor!r}: expected one of "
                       f"{', '.join(sorted(allowed))} for imu kind {sc.imu.kind!r}")
    if sc.dvl.max_altitude <= sc.dvl.min_altitude:
        errors.add(f"{src}: [dvl] max_altitude = {sc.dvl.max_altitude!r}: must exceed "
                   f"min_altitude = {sc.dvl.min_altitude!r}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (see :func:`parse_scenario`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the scenario ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    return parse_scenario(data, source=str(path), name=path.stem)


def bundled_scenarios() -> dict[str, Path]:
    """The scenarios shipped with vgrav: ``{name: path}``."""
    root = resources.files("vgrav.surveys") / "scenarios"
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def resolve_scenario(spec: str | Path) -> Scenario:
    """Load a scenario given as a path or as the name of a bundled one (``demo``)."""
    path = Path(spec)
    # a folder is never a scenario: ``vgrav simulate demo demo`` leaves a folder ./demo, which
    # must not hide the bundled ``demo`` afterwards
    if path.suffix == ".toml" or path.is_file():
        if not path.exists():
            bundled = bundled_scenarios()
            if path.stem in bundled and path.parent.name in ("surveys", "scenarios"):
                return load_scenario(bundled[path.stem])
        return load_scenario(path)
    bundled = bundled_scenarios()
    if str(spec) in bundled:
        return load_scenario(bundled[str(spec)])
    raise InputError(f"scenario {str(spec)!r}: no such file, and not a bundled scenario "
                     f"(bundled: {', '.join(sorted(bundled))})")


def schema_markdown() -> str:
    """Markdown tables of every scenario key: name, default, unit, meaning (for the docs)."""
    def fmt_default(f: dataclasses.Field) -> str:
        if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            value = f.default_factory()  # type: ignore[misc]
            if isinstance(value, (dict, tuple)) and not value:
                return "(none)"
            if dataclasses.is_dataclass(value):
                return "(table)"
        else:
            value = f.default
        if value is None:
            return "(see meaning)"
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return f'"{value}"'
        if isinstance(value, tuple):
            return "[" + ", ".join(f"{v:g}" for v in value) + "]"
        if isinstance(value, float):
            return f"{value:.6g}"
        return str(value)

    def table(title: str, cls: type) -> list[str]:
        out = [f"### `{title}`", "", (cls.__doc__ or "").split(":", 1)[-1].strip(), "",
               "| key | default | unit | meaning |", "| --- | --- | --- | --- |"]
        for f in fields(cls):
            meaning = f.metadata.get("doc", "")
            if f.metadata.get("choices"):
                meaning += " (" + " \\| ".join(f"`{c}`" for c in f.metadata["choices"]) + ")"
            out.append(f"| `{f.name}` | {fmt_default(f)} | {f.metadata.get('unit', '')} "
                       f"| {meaning} |")
        return [*out, ""]

    lines: list[str] = []
    for name, cls in _SECTIONS.items():
        lines += table(f"[{name}]", cls)
        for (sec, key), sub in {**_LISTS, **_TABLES}.items():
            if sec == name:
                bracket = f"[[{sec}.{key}]]" if (sec, key) in _LISTS else f"[{sec}.{key}]"
                lines += table(bracket, sub)
    return "\n".join(lines)
