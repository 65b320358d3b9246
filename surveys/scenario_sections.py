"""The sections of a simulation scenario (:mod:`vgrav.surveys.scenario`): one frozen dataclass
per ``[section]`` table, every key with its default, unit and documentation (the schema that
:func:`vgrav.surveys.scenario.parse_scenario` checks and
:func:`~vgrav.surveys.scenario.schema_markdown` documents).
"""

# ruff: noqa: RUF009  (the schema helper _key returns a dataclasses.field with metadata)
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ScenarioInfo", "OutputOptions", "Area", "Lines", "Motion", "Waves", "Sea", "Surfacing",
    "GravityTies", "ImuFault", "ImuSpec", "DepthSpec", "DvlSpec", "GnssSpec", "Products",
    "Prism", "PointMass", "RandomBodies", "FieldSpec", "ReferenceFieldSpec", "KNOTS",
    "REFERENCE_COMPONENTS",
]

#: One knot in m/s (international nautical mile per hour).
KNOTS = 1852.0 / 3600.0
#: The field components a reference field (reference.csv) may give.
REFERENCE_COMPONENTS = ("dg", "xi", "eta")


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
    sea_surface_height: float = _key(0.0, "m", "mean sea surface above the ellipsoid (the tides "
                                     "and surge of [sea] move the surface about it)")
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
    tack_depths: tuple[float, ...] = _key(None, "m", "IMU depth of the tacks, cycled over them "
                                          "(T01 the first value, T02 the second, ...); empty: "
                                          "[motion] depth for every tack", factory=tuple,
                                          positive=True)
    tie_depths: tuple[float, ...] = _key(None, "m", "IMU depth of the tie lines, cycled over "
                                         "them (X01, X02, ...); empty: [motion] depth",
                                         factory=tuple, positive=True)
    offset_east: float = _key(0.0, "m", "east offset of the line pattern's centre from the area "
                              "centre (the field stays with the area: several surveys of one "
                              "field, docs/campaign.md)")
    offset_north: float = _key(0.0, "m", "north offset of the line pattern's centre from the "
                               "area centre")


@dataclass(frozen=True)
class Motion:
    """``[motion]``: how the vehicle moves (defaults: the source's TSL)."""

    speed: float = _key(2.5 * KNOTS, "m/s", "cruise speed through the water (2.5 knots)",
                        positive=True)
    depth: float = _key(300.0, "m", "survey depth of the IMU below the sea surface (of every "
                        "line unless [lines] tack_depths / tie_depths say otherwise)",
                        positive=True)
    vertical_speed: float = _key(0.5, "m/s", "largest vertical speed of the hover ascents and "
                                 "descents, and of the depth changes between lines at different "
                                 "depths (made during the connection, at cruise speed)",
                                 positive=True)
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
class Sea:
    """``[sea]``: a moving sea surface (tides and surge) and what survey.toml says about it."""

    tides: tuple[tuple[float, float, float], ...] = _key(
        None, "[m, h, deg]", "tidal constituents [[amplitude, period, phase], ...]: each adds "
        "amplitude x cos(2 pi t / period + phase) to the sea surface (t in s since time_origin; "
        "M2 12.4206 h, S2 12.0 h, K1 23.9345 h, O1 25.8193 h)", factory=tuple)
    surge_sigma: float = _key(0.0, "m", "rms of the surge: a smooth random process "
                              "(autocorrelation exp(-s^2 / (2 surge_time^2)))", minimum=0.0)
    surge_time: float = _key(21600.0, "s", "correlation time of the surge", positive=True)
    ssh_file: str = _key("none", "", "what survey.toml gives: none = only the constant "
                         "sea_surface_height (the tide is left to the processor); series = "
                         "ssh.csv with t, ssh and sea_surface_height = \"ssh.csv\"",
                         choices=("none", "series"))
    ssh_file_step: float = _key(60.0, "s", "time step of ssh.csv (it covers the whole survey)",
                                positive=True)
    ssh_file_sigma: float = _key(0.0, "m", "rms error of the series in ssh.csv (a tide model's "
                                 "error: smooth, correlation time ssh_file_error_time)",
                                 minimum=0.0)
    ssh_file_error_time: float = _key(7200.0, "s", "correlation time of the ssh.csv error",
                                      positive=True)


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
    at_surfacings: bool = _key(False, "", "a tie at every surfacing in between too (after its "
                               "GNSS fixes): more ties for long surveys")
    duration: float = _key(600.0, "s", "length of each stationary tie", positive=True)
    sigma: float = _key(0.05, "mGal", "1-sigma error of the tie value (drawn and added)",
                        minimum=0.0)
    deflection_sigma: float = _key(1.0, "arcsec", "1-sigma error of the deflection of the "
                                   "vertical given at each tie point (drawn and added; the "
                                   "accuracy of a global geoid model such as EGM2008); 0: the "
                                   "ties give no deflection", minimum=0.0)
    deflection: bool = _key(True, "", "write each tie's deflection of the vertical (xi, eta: "
                            "truth + N(0, deflection_sigma)) and deflection_sigma into "
                            "survey.toml's [[gravity_tie]]; false: the ties give no deflection")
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
    bias_sigma: float = _key(0.0, "m", "constant offset of the measured depth, 1 sigma (drawn "
                             "once)", minimum=0.0)
    drift_sigma: float = _key(0.0, "m/h", "linear drift rate of the measured depth from the "
                              "first sample, 1 sigma (drawn once)", minimum=0.0)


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
    """``[field]``: the gravity field model (normal field + bodies + water layer + background,
    and the solid-Earth tide)."""

    background_dg: float = _key(0.0, "mGal", "constant gravity disturbance added everywhere")
    background_xi: float = _key(0.0, "arcsec", "constant north-south deflection added")
    background_eta: float = _key(0.0, "arcsec", "constant east-west deflection added")
    prism: tuple = _key(None, "", "list of [[field.prism]] tables", factory=tuple)
    point_mass: tuple = _key(None, "", "list of [[field.point_mass]] tables", factory=tuple)
    random: RandomBodies = _key(None, "", "[field.random] table", factory=RandomBodies)
    earth_tide: str = _key("none", "", "solid-Earth tide in the true gravity (vertical, "
                           "gravimetric factor 1.16): none; longman = Longman (1959), the "
                           "processor's own model; de421 = the Newtonian tide of the Moon and "
                           "the Sun from the JPL DE421 ephemeris (needs skyfield and "
                           "skyfield-data), independent of the processor's",
                           choices=("none", "longman", "de421"))


@dataclass(frozen=True)
class ReferenceFieldSpec:
    """``[reference_field]``: prior knowledge of the field for the processor (reference.csv)."""

    kind: str = _key("none", "", "none, or truth-plus-error: reference.csv holds the true field "
                     "at the reference depth plus a correlated random error, and survey.toml "
                     "names it (reference_field, reference_field_length)",
                     choices=("none", "truth-plus-error"))
    length: float = _key(10000.0, "m", "correlation length of the errors (written as "
                         "reference_field_length)", positive=True)
    covariance: str = _key("gaussian", "", "covariance of the errors of each component: "
                           "gaussian = sigma^2 exp(-d^2 / (2 length^2)), exponential = "
                           "sigma^2 exp(-d / length); the components' errors are independent",
                           choices=("gaussian", "exponential"))
    sigma_dg: float = _key(3.0, "mGal", "1-sigma error of dg (written as dg_sigma)",
                           positive=True)
    sigma_defl: float = _key(1.0, "arcsec", "1-sigma error of xi and of eta (written as "
                             "xi_sigma, eta_sigma)", positive=True)
    components: tuple[str, ...] = _key(None, "", "which of dg, xi, eta reference.csv gives (the "
                                       "others are left empty)",
                                       factory=lambda: REFERENCE_COMPONENTS)
    spacing: float = _key(1000.0, "m", "node spacing of the reference.csv grid (product CRS)",
                          positive=True)
    margin: float = _key(3000.0, "m", "margin of the grid around the line pattern",
                         minimum=0.0)
