"""The two-axis calibration fixture and the readings of a redundant sensor block on it.

The source's sections 1.2-1.3 (seed/DIGEST.md section 3; equation numbers below are the source's).
A block of M single-axis sensors (accelerometers or gyros) is mounted in the adaptor of a
dividing head whose spindle is tilted by ``alpha`` above the plane perpendicular to the reference
vector (the horizon for accelerometers, the equatorial plane for gyros) and is turned about the
spindle to ``beta_j = 360 deg (j - 1) / N`` (8). The program is run twice: block mounted normally
(orientation 0) and turned by 180 deg in the adaptor (orientation 180, ``e* = [-e1, -e2, e3]``,
(11)). Each sensor obeys (1), (12), (13)::

    u = K (e . n + a0 + a1 + a3 (e . n)^2) + Delta

with ``n`` the reference input in the fixture frame P (specific force ``g_T`` times the local up
direction for accelerometers, the Earth-rate vector for gyros), ``K`` the scale factor (output per
input unit; the scale error ``a2`` is absorbed in ``K``), ``e`` the unit axis in P, ``a1`` the bias
and ``a3`` the non-linearity (per input unit), ``a0`` the zero-signal variation (random, per
reading).

This module is the model: the fixture geometry (:class:`FixtureDesign`, :func:`reference_inputs`),
its errors (:class:`FixtureErrors`), the block's parameters (:class:`BlockParameters`) and the
simulated readings (:func:`simulate_readings`). The fixture simulator
(:mod:`vgrav.surveys.fixture`) writes them to files; the estimator that inverts them is
:mod:`vgrav.pipeline.calibration`.

Angles are radians throughout this module; the file formats and the CLI use degrees/arcsec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ARCSEC",
    "BLOCK_TO_FIXTURE",
    "EARTH_RATE",
    "KINDS",
    "REVERSAL",
    "SOURCE_HEIGHT_M",
    "SOURCE_LATITUDE_DEG",
    "BlockParameters",
    "FixtureDesign",
    "FixtureErrors",
    "cone_axes",
    "reference_inputs",
    "simulate_readings",
    "source_errors",
    "turn_angles",
]

#: One arcsecond in radians.
ARCSEC = math.pi / (180.0 * 3600.0)
#: Earth rotation rate, rad/s (PZ-90.11, WGS84, GRS80).
EARTH_RATE = 7.292115e-5
KINDS = ("accel", "gyro")
#: A_{o/P} of (10): block frame O to fixture frame P, ``e_P = A e_O``.
BLOCK_TO_FIXTURE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: The 180 deg turn in the adaptor (11): ``e*_P = REVERSAL @ e_P``.
REVERSAL = np.diag([-1.0, -1.0, 1.0])


# --------------------------------------------------------------------------------------------
# Design and errors
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FixtureDesign:
    """Geometry of one fixture program.

    Parameters
    ----------
    kind : {"accel", "gyro"}
    alpha : float
        Spindle tilt, rad, above the horizon (accel) or the equatorial plane (gyro).
    beta : ndarray, shape (N,)
        Turn angles, rad; the same set is used in both block orientations.
    magnitude : float
        ``|n|``: local gravity g_T of (9) in m/s^2, or the Earth rate in rad/s.
    latitude : float
        Geodetic latitude of the site, rad (sets the gyro fixture's polar alignment and (29)).
    duration : float
        Duration of one reading, s.
    block_to_fixture : ndarray, shape (3, 3)
        A_{o/P} of (10) in the normal orientation.
    """

    kind: str
    alpha: float
    beta: np.ndarray
    magnitude: float
    latitude: float = 0.0
    duration: float = 1.0
    block_to_fixture: np.ndarray = field(default_factory=lambda: BLOCK_TO_FIXTURE.copy())

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        object.__setattr__(self, "beta", np.atleast_1d(np.asarray(self.beta, dtype=float)))

    @property
    def n_turns(self) -> int:
        return int(self.beta.size)

    @classmethod
    def uniform(cls, kind: str, alpha: float, n_turns: int, magnitude: float, **kw):
        """The source's design (8): ``beta_j = 2 pi (j - 1) / N``."""
        return cls(kind=kind, alpha=alpha, beta=turn_angles(n_turns), magnitude=magnitude, **kw)


@dataclass(frozen=True)
class FixtureErrors:
    """One-sigma errors of the fixture and of the sensor readings.

    Angles in rad. ``delta_alpha`` is the error of the spindle tilt (``delta_chi`` of (29) for
    gyros); ``delta_beta`` the error of each turn-angle setting, independent between settings and
    between the two orientation programs; ``delta_psi`` (meridian alignment) and ``delta_phi``
    (latitude) apply to gyros only. ``zero_signal`` is the zero-signal variation a0 per reading
    (input units), ``readout`` a white readout error per reading (output units), ``quantum`` the
    output pulse weight (output units times s; a reading's count error has variance 1/6 pulse^2),
    ``timing`` the error of a reading's duration (s). ``magnitude`` is the relative error of the
    assumed reference magnitude ``|n|``: for accelerometers the site gravity (normal gravity of
    (9) differs from the actual gravity by the local anomaly, tens of mGal, i.e. tens of ppm;
    a measured ``[site].gravity`` is good to about 0.1 mGal); every scale factor takes it whole
    (``dK/K = d|n|/|n|``). Zero for gyros (the Earth rate is known).
    """

    theta_x: float = 0.0
    theta_y: float = 0.0
    delta_alpha: float = 0.0
    delta_beta: float = 0.0
    delta_psi: float = 0.0
    delta_phi: float = 0.0
    zero_signal: float = 0.0
    readout: float = 0.0
    quantum: float = 0.0
    timing: float = 0.0
    magnitude: float = 0.0

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"FixtureErrors.{name} must be a finite sigma >= 0, got {value!r}")

    def equivalent(self, kind: str, latitude: float) -> tuple[float, float, float]:
        """Variances (D_thx, D_da, D_thy) in the accelerometer form; (29) maps the gyro errors."""
        d_thx, d_da, d_thy = self.theta_x**2, self.delta_alpha**2, self.theta_y**2
        if kind == "gyro":
            d_da = d_da + self.delta_phi**2
            d_thy = d_thy * math.sin(latitude) ** 2 + self.delta_psi**2 * math.cos(latitude) ** 2
        return d_thx, d_da, d_thy

    def reading_variance(self, scale: float | np.ndarray, duration: float) -> np.ndarray:
        """Variance of the white part of one reading, output units squared."""
        return (self.readout**2 + (np.asarray(scale) * self.zero_signal) ** 2
                + self.quantum**2 / (6.0 * duration**2))


@dataclass(frozen=True, eq=False)
class BlockParameters:
    """Calibration parameters of a block of M sensors.

    ``axes`` (M, 3) unit vectors in the block frame O, ``scale`` K (output per input unit),
    ``bias`` a1 (input units), ``nonlinearity`` a3 (per input unit).
    """

    axes: np.ndarray
    scale: np.ndarray
    bias: np.ndarray
    nonlinearity: np.ndarray

    def __post_init__(self):
        axes = np.atleast_2d(np.asarray(self.axes, dtype=float))
        m = axes.shape[0]
        object.__setattr__(self, "axes", axes)
        for name in ("scale", "bias", "nonlinearity"):
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (m,)).copy()
            object.__setattr__(self, name, v)

    @property
    def n_sensors(self) -> int:
        return self.axes.shape[0]


#: Sites assumed for the source's tables (not stated there): Moscow (MAI), 150 m.
SOURCE_LATITUDE_DEG = 55.75
SOURCE_HEIGHT_M = 150.0


def source_errors(kind: str, *, bounds_are: str = "3sigma") -> FixtureErrors:
    """The source's stated fixture and sensor errors for Tables 1 and 2, as one-sigma values.

    Stated: dividing head ODG-1, delta_alpha = delta_beta = 3 arcsec (3 sigma), levelling
    theta_x = theta_y = 1 arcsec; accelerometer zero-signal variation "not above" 2e-5 g; gyros:
    zero-signal variation 0.04 deg/h, pulse weight 0.6 arcsec, 100 s readings, time-interval
    error 10 us, plus meridian and latitude errors of unstated size.

    Our reading (``bounds_are="3sigma"``): every stated error is a 3-sigma bound. Not stated, so
    assumed: meridian alignment 3 arcsec and latitude 1 arcsec (3 sigma) for gyros, and no
    accelerometer readout error beyond the zero-signal variation. ``bounds_are="1sigma"``
    takes the sensor values (zero-signal variation) as one sigma instead, to show the
    sensitivity of the tables to that convention (the fixture angles stay 3 sigma).
    """
    if bounds_are not in ("3sigma", "1sigma"):
        raise ValueError(f"bounds_are must be '3sigma' or '1sigma', got {bounds_are!r}")
    k = 3.0 if bounds_are == "3sigma" else 1.0
    deg_h = math.radians(1.0) / 3600.0
    angles = {"theta_x": ARCSEC / 3, "theta_y": ARCSEC / 3, "delta_alpha": ARCSEC,
              "delta_beta": ARCSEC}
    if kind == "accel":
        return FixtureErrors(**angles, zero_signal=2e-5 * 9.80665 / k)
    if kind == "gyro":
        return FixtureErrors(**angles, delta_psi=ARCSEC, delta_phi=ARCSEC / 3,
                             zero_signal=0.04 * deg_h / k, quantum=0.6 * ARCSEC,
                             timing=10e-6 / 3)
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def turn_angles(n_turns: int) -> np.ndarray:
    """Turn angles of (8), rad: ``2 pi (j - 1) / N``, j = 1..N."""
    if int(n_turns) != n_turns or n_turns < 1:
        raise ValueError(f"number of turn angles must be a positive integer, got {n_turns!r}")
    return 2.0 * np.pi * np.arange(int(n_turns)) / int(n_turns)


def cone_axes(n_sensors: int = 6, half_angle: float = math.acos(1.0 / math.sqrt(3.0)),
              *, clock: float = 0.0) -> np.ndarray:
    """Unit axes of sensors equally spaced on a cone about the block z axis (block frame O).

    The default half-angle arccos(1/sqrt 3) = 54.7356 deg makes sensors 120 deg apart mutually
    orthogonal (the source's "54.7 deg" cone).
    """
    psi = clock + 2.0 * np.pi * np.arange(n_sensors) / n_sensors
    s, c = math.sin(half_angle), math.cos(half_angle)
    return np.column_stack([s * np.cos(psi), s * np.sin(psi), np.full(n_sensors, c)])


def _rot(axis: int, angle) -> np.ndarray:
    """Active right-handed rotation about a coordinate axis (0 = x, 1 = y, 2 = z)."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i] = c
    r[j, j] = c
    r[i, j] = -s
    r[j, i] = s
    return r


def _base_direction(design: FixtureDesign, theta_x, theta_y, d_psi, d_phi) -> np.ndarray:
    """Unit reference direction in the fixture base frame (nominally its z axis).

    Accelerometers: the base is levelled with errors theta_x (about x) and theta_y (about y).
    Gyros: the base is polar-aligned, x east, z along the Earth's axis set from the assumed
    latitude ``latitude + d_phi``; theta_x, theta_y are levelling errors about east and north,
    d_psi the meridian (azimuth) error about the vertical. The direction is the true polar axis.
    """
    if design.kind == "accel":
        return _rot(0, theta_x) @ _rot(1, theta_y) @ np.array([0.0, 0.0, 1.0])
    lat = design.latitude
    phi = lat + d_phi
    # Columns: base x (east), y (= z cross x), z (polar axis at the assumed latitude), in ENU.
    base_enu = np.array([[1.0, 0.0, 0.0],
                         [0.0, math.sin(phi), math.cos(phi)],
                         [0.0, -math.cos(phi), math.sin(phi)]])
    rot_enu = _rot(2, d_psi) @ _rot(1, theta_y) @ _rot(0, theta_x) @ base_enu
    polar_enu = np.array([0.0, math.cos(lat), math.sin(lat)])
    return rot_enu.T @ polar_enu


def reference_inputs(design: FixtureDesign, *, theta_x: float = 0.0, theta_y: float = 0.0,
                     d_alpha: float = 0.0, d_beta=0.0, d_psi: float = 0.0,
                     d_phi: float = 0.0, d_mag: float = 0.0) -> np.ndarray:
    """Reference inputs n_jP in the fixture frame, shape (N, 3), exact in the errors.

    With all errors zero this is (8): ``n_jP = G [-cos a sin b_j, sin a, cos a cos b_j]``.
    ``d_beta`` is a scalar or one error per turn angle; ``d_mag`` the relative error of the
    assumed magnitude (the true ``|n|`` is ``G (1 + d_mag)``).
    """
    b = _base_direction(design, theta_x, theta_y, d_psi, d_phi)
    a = design.alpha + d_alpha
    ca, sa = math.cos(a), math.sin(a)
    # Tilt about x: base z -> [0, sin a, cos a].
    bx, by, bz = b[0], ca * b[1] + sa * b[2], -sa * b[1] + ca * b[2]
    beta = design.beta + np.asarray(d_beta, dtype=float)
    cb, sb = np.cos(beta), np.sin(beta)
    n = np.column_stack([cb * bx - sb * bz, np.full_like(beta, by), sb * bx + cb * bz])
    return design.magnitude * (1.0 + d_mag) * n


# --------------------------------------------------------------------------------------------
# Simulation of the fixture readings
# --------------------------------------------------------------------------------------------
def simulate_readings(design: FixtureDesign, truth: BlockParameters, errors: FixtureErrors,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Readings of both fixture programs for a block with the given true parameters.

    One realisation of every error of :class:`FixtureErrors`: common fixture angles, one turn
    angle error per setting, zero-signal variation and readout noise per reading and sensor,
    duration error per reading (shared by the sensors), and pulse quantisation with a random
    initial phase. Returns ``(u0, u180, realised_errors)``, readings (N, M) in output units.
    """
    n_turns, m = design.n_turns, truth.n_sensors
    common = {
        "theta_x": rng.normal(0.0, errors.theta_x) if errors.theta_x else 0.0,
        "theta_y": rng.normal(0.0, errors.theta_y) if errors.theta_y else 0.0,
        "d_alpha": rng.normal(0.0, errors.delta_alpha) if errors.delta_alpha else 0.0,
        "d_mag": rng.normal(0.0, errors.magnitude) if errors.magnitude else 0.0,
    }
    if design.kind == "gyro":
        common["d_psi"] = rng.normal(0.0, errors.delta_psi) if errors.delta_psi else 0.0
        common["d_phi"] = rng.normal(0.0, errors.delta_phi) if errors.delta_phi else 0.0
    axis_p = truth.axes @ design.block_to_fixture.T
    out = []
    realised = dict(common)
    for o, e in enumerate((axis_p, axis_p @ REVERSAL.T)):
        d_beta = rng.normal(0.0, errors.delta_beta, n_turns) if errors.delta_beta else 0.0
        realised[f"d_beta_{(0, 180)[o]}"] = d_beta
        n = reference_inputs(design, d_beta=d_beta, **common)
        x = n @ e.T
        a0 = rng.normal(0.0, errors.zero_signal, (n_turns, m)) if errors.zero_signal else 0.0
        rate = truth.scale * (x + truth.bias + a0 + truth.nonlinearity * x * x)
        dur = design.duration
        actual = dur + (rng.normal(0.0, errors.timing, (n_turns, 1)) if errors.timing else 0.0)
        acc = rate * actual
        if errors.quantum > 0:
            phase = rng.random((n_turns, m))
            acc = (np.floor(phase + acc / errors.quantum) - np.floor(phase)) * errors.quantum
        u = acc / dur
        if errors.readout:
            u = u + rng.normal(0.0, errors.readout, (n_turns, m))
        out.append(u)
    return out[0], out[1], realised
