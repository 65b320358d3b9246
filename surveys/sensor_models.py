"""Sensor error models of the simulator (all seeded, all documented in docs/scenarios.md).

IMU (each single-axis sensor i of a block: a triad's x, y, z or the six sensors of a redundant
cone), per sample interval (t_k, t_(k+1)]:

    u_i = K_i [integral(e_i . x + a3_i (e_i . x)^2) dt + dt (b_i(t_k) + b_i(t_(k+1))) / 2] + n_i

(the source's model u = K (e . n + dU), eqs. (1), (12), (13): bias and non-linearity in input
units, as calibration.toml states them)

- ``e_i``: the true sensitive axis, the nominal one turned by a random small rotation
  (``*_misalignment_sigma`` per angle); ``K_i = 1 + N(0, scale_sigma)`` (ppm);
  ``a3_i = N(0, accel_nonlinearity_sigma)`` (ug/g^2, converted to s^2/m) for accelerometers,
  the calibration model of the source's eq. (13).
- ``b_i(t)``: bias = initial constant N(0, bias_sigma) + stationary first-order Gauss-Markov
  (sigma ``bias_instability``, time ``bias_time``; exact discretisation) + random walk
  (``bias_random_walk``) + linear drift (rate N(0, ``bias_drift``)), sampled at the IMU epochs
  and piecewise linear between them; optional faults add a step or a ramp to one sensor's bias.
- ``n_i``: white noise of the increment, sigma = ARW sqrt(dt) (gyros) or VRW sqrt(dt)
  (accelerometers): angle and velocity random walk.

DVL: the velocity of the DVL point relative to the (fixed) sea floor, ``v_b = R_be v_e +
w_eb x l``, in the DVL's true frame (declared mounting turned by N(0, misalignment_sigma) per
angle), times (1 + N(0, scale_sigma)), plus white noise; bottom lock needs an altitude within
[min_altitude, max_altitude] and is lost in bursts (a two-state renewal process with
geometric run lengths).

Depth: the pressure port's depth below the instantaneous sea surface, ``ssh(t) + heave -
h_port`` (ssh(t) the tide and surge, the vehicle rides the wave particles, whose pressure is the
hydrostatic one at their mean depth), plus white noise and optional spikes, plus a systematic
error of its own stream (:func:`depth_errors`: a constant offset and a linear drift from the
first sample); as sea pressure through TEOS-10 when asked.

GNSS: antenna fixes at the fix rate while the antenna is at least ``min_antenna_height`` above
the instantaneous surface and has been so for ``acquisition_time``; white noise per axis
(and optional outliers), optional antenna velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.rotations import rot_nb_from_euler

__all__ = ["DEG_PER_HOUR", "ARCSEC", "G0", "SensorBlock", "cone_axes", "perturbed_axes",
           "bias_process", "burst_mask", "imu_block", "measure_block", "depth_readings",
           "depth_errors", "dvl_readings", "gnss_readings"]

#: deg/h in rad/s.
DEG_PER_HOUR = math.pi / 180.0 / 3600.0
ARCSEC = math.pi / 648000.0
#: Standard gravity (for ug/g^2 non-linearity coefficients).
G0 = 9.80665


@dataclass
class SensorBlock:
    """True parameters of a block of single-axis sensors (gyros or accelerometers).

    Attributes
    ----------
    kind : str
        "gyro" or "accel".
    labels : list of str
        Sensor names: x, y, z (triad) or 1..6 (redundant).
    nominal_axes, axes : ndarray, shape (M, 3)
        Nominal and true sensitive axes, body frame.
    scale : ndarray (M,)
        True scale factors K (output per input unit).
    nonlinearity : ndarray (M,)
        a3, per input unit (s^2/m for accelerometers; zero for gyros).
    bias : ndarray, shape (N + 1, M)
        Bias at the IMU epochs, rad/s or m/s^2.
    noise_sigma : float
        White noise of one increment, rad or m/s.
    dt : float
        Sample interval, s.
    """

    kind: str
    labels: list[str]
    nominal_axes: np.ndarray
    axes: np.ndarray
    scale: np.ndarray
    nonlinearity: np.ndarray
    bias: np.ndarray
    noise_sigma: float
    dt: float
    faults: list = field(default_factory=list)


def cone_axes(half_angle_deg: float, n: int = 6) -> np.ndarray:
    """Nominal axes of ``n`` sensors on a cone about the body z axis, azimuths 360/n apart.

    At the half-angle atan(sqrt(2)) = 54.7356 deg six axes give an isotropic block
    (H^T H = 2 I).
    """
    a = math.radians(half_angle_deg)
    beta = np.radians(np.arange(n) * 360.0 / n)
    return np.column_stack([math.sin(a) * np.cos(beta), math.sin(a) * np.sin(beta),
                            np.full(n, math.cos(a))])


def perturbed_axes(nominal: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Unit axes turned from ``nominal`` by N(0, sigma) (rad) about two perpendicular axes."""
    nominal = np.asarray(nominal, float)
    out = nominal.copy()
    if sigma == 0.0:
        return out
    for i, e in enumerate(nominal):
        helper = np.array([1.0, 0.0, 0.0]) if abs(e[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        p1 = np.cross(e, helper)
        p1 /= np.linalg.norm(p1)
        p2 = np.cross(e, p1)
        d1, d2 = rng.normal(0.0, sigma, 2)
        v = e + d1 * p1 + d2 * p2
        out[i] = v / np.linalg.norm(v)
    return out


@numba.njit(cache=True)
def _ar1(e, phi):  # pragma: no cover - compiled
    """x_0 = e_0, x_k = phi x_(k-1) + e_k along axis 0 (in place)."""
    for k in range(1, e.shape[0]):
        for j in range(e.shape[1]):
            e[k, j] += phi * e[k - 1, j]
    return e


def bias_process(n: int, dt: float, m: int, rng: np.random.Generator, *, initial: float = 0.0,
                 gm_sigma: float = 0.0, gm_time: float = 3600.0, random_walk: float = 0.0,
                 drift: float = 0.0) -> np.ndarray:
    """Bias samples at n epochs (spacing dt) for m sensors.

    Parameters
    ----------
    initial : float
        1 sigma of the constant turn-on bias.
    gm_sigma, gm_time : float
        Stationary first-order Gauss-Markov part: sigma and correlation time (s); exact
        discretisation x_k = phi x_(k-1) + sigma sqrt(1 - phi^2) w_k, phi = exp(-dt/tau).
    random_walk : float
        Bias random walk, sigma per sqrt(s).
    drift : float
        1 sigma of the linear drift rate, per s.
    """
    b = np.zeros((n, m))
    if initial:
        b += rng.normal(0.0, initial, m)
    if gm_sigma:
        phi = math.exp(-dt / gm_time)
        e = rng.standard_normal((n, m)) * (gm_sigma * math.sqrt(1.0 - phi * phi))
        e[0] = rng.normal(0.0, gm_sigma, m)
        b += _ar1(e, phi)
    if random_walk:
        steps = rng.standard_normal((n, m)) * (random_walk * math.sqrt(dt))
        steps[0] = 0.0
        b += np.cumsum(steps, axis=0)
    if drift:
        b += np.arange(n)[:, None] * dt * rng.normal(0.0, drift, m)
    return b


def burst_mask(n: int, fraction: float, mean_length: float, rng: np.random.Generator) -> np.ndarray:
    """True where a sample is lost: alternating good and bad runs with geometric lengths.

    ``mean_length`` (samples) is the mean bad run; good runs have mean
    mean_length (1 - fraction) / fraction, so that ``fraction`` of the samples is lost in the
    long run.
    """
    if fraction <= 0.0 or n == 0:
        return np.zeros(n, bool)
    mean_bad = max(mean_length, 1.0)
    mean_good = mean_bad * (1.0 - fraction) / fraction
    mask = np.zeros(n, bool)
    pos = 0
    while pos < n:
        k = 4 + int(2 * n / (mean_bad + mean_good))
        good = rng.geometric(min(1.0, 1.0 / max(mean_good, 1.0)), k)
        bad = rng.geometric(1.0 / mean_bad, k)
        edges = np.cumsum(np.column_stack([good, bad]).ravel()) + pos
        for a, b in zip(edges[0::2], edges[1::2], strict=True):
            if a >= n:
                break
            mask[a:min(b, n)] = True
        pos = int(edges[-1])
    return mask


def imu_block(spec, kind: str, redundant: bool, n_epochs: int, dt: float,
              rng: np.random.Generator) -> SensorBlock:
    """Draw the true parameters and the bias history of the gyro or accelerometer block."""
    if redundant:
        nominal = cone_axes(spec.cone_half_angle)
        labels = [str(i + 1) for i in range(6)]
    else:
        nominal = np.eye(3)
        labels = ["x", "y", "z"]
    m = len(labels)
    if kind == "gyro":
        axes = perturbed_axes(nominal, spec.gyro_misalignment_sigma * ARCSEC, rng)
        scale = 1.0 + rng.normal(0.0, spec.gyro_scale_sigma * 1e-6, m)
        nonlin = np.zeros(m)
        bias = bias_process(n_epochs, dt, m, rng,
                            initial=spec.gyro_bias_sigma * DEG_PER_HOUR,
                            gm_sigma=spec.gyro_bias_instability * DEG_PER_HOUR,
                            gm_time=spec.gyro_bias_time,
                            random_walk=spec.gyro_bias_random_walk * DEG_PER_HOUR / 60.0,
                            drift=spec.gyro_bias_drift * DEG_PER_HOUR / 3600.0)
        noise = spec.gyro_arw * (math.pi / 180.0 / 60.0) * math.sqrt(dt)
    else:
        axes = perturbed_axes(nominal, spec.accel_misalignment_sigma * ARCSEC, rng)
        scale = 1.0 + rng.normal(0.0, spec.accel_scale_sigma * 1e-6, m)
        nonlin = rng.normal(0.0, spec.accel_nonlinearity_sigma * 1e-6 / G0, m)
        bias = bias_process(n_epochs, dt, m, rng,
                            initial=spec.accel_bias_sigma * MGAL,
                            gm_sigma=spec.accel_bias_instability * MGAL,
                            gm_time=spec.accel_bias_time,
                            random_walk=spec.accel_bias_random_walk * MGAL / 60.0,
                            drift=spec.accel_bias_drift * MGAL / 3600.0)
        noise = spec.accel_vrw * MGAL * math.sqrt(dt)
    block = SensorBlock(kind, labels, nominal, axes, scale, nonlin, bias, noise, dt)
    t = np.arange(n_epochs) * dt
    unit = DEG_PER_HOUR if kind == "gyro" else MGAL
    for fault in spec.fault:
        if fault.kind == "gap" or not fault.sensor.startswith(kind + "_"):
            continue
        i = labels.index(fault.sensor.split("_", 1)[1])
        after = np.maximum(t - fault.t_start, 0.0)
        if fault.kind == "step":
            block.bias[:, i] += np.where(t >= fault.t_start, fault.magnitude * unit, 0.0)
        else:  # ramp: magnitude per hour
            block.bias[:, i] += after * (fault.magnitude * unit / 3600.0)
        block.faults.append(fault)
    return block


def measure_block(block: SensorBlock, true_incr: np.ndarray, true_sq: np.ndarray | None,
                  rng: np.random.Generator) -> np.ndarray:
    """Sensor outputs (N, M) over N intervals from the true body increments (N, 3).

    ``true_sq`` holds the integrals of (e_i . f)^2 dt along the *true* axes (N, M), needed
    only when a non-linearity is simulated.
    """
    out = np.einsum("ij,nj->ni", block.axes, true_incr)
    if true_sq is not None and np.any(block.nonlinearity):
        out += true_sq * block.nonlinearity
    n = len(true_incr)
    b = block.bias
    # bias integral over the interval: trapezoid of the piecewise-linear bias history
    out += (0.5 * block.dt) * (b[:n] + b[1:n + 1])
    out *= block.scale
    if block.noise_sigma:
        out += rng.standard_normal(out.shape) * block.noise_sigma
    return out


def _lever_points(sample, lever) -> np.ndarray:
    """ECEF position of a point at body lever arm ``lever`` (m)."""
    return sample.r_e + np.einsum("nij,j->ni", sample.rot_eb, np.asarray(lever, float))


def depth_readings(sample, spec, *, ssh, ellipsoid, rng: np.random.Generator):
    """True and measured depth of the pressure port (m), and the port latitude (deg).

    ``ssh`` is the sea surface height (m) at the sample times: a number or an array (tides)."""
    r_port = _lever_points(sample, spec.lever_arm)
    lat, _, h = ecef_to_geodetic(r_port, ellipsoid)
    true_depth = ssh + sample.heave - h
    meas = true_depth.copy()
    if spec.sigma:
        meas = meas + rng.normal(0.0, spec.sigma, meas.shape)
    if spec.spike_probability:
        spikes = rng.random(meas.shape) < spec.spike_probability
        meas = meas + np.where(spikes, rng.normal(0.0, spec.spike_size, meas.shape), 0.0)
    return true_depth, meas, lat


def depth_errors(t: np.ndarray, spec, rng: np.random.Generator) -> tuple[float, float,
                                                                         np.ndarray]:
    """The depth sensor's systematic error: offset N(0, ``bias_sigma``) m plus a drift of rate
    N(0, ``drift_sigma``) m/h from the first sample ``t[0]``.

    Returns
    -------
    offset : float
        m.
    rate : float
        m/h.
    error : ndarray
        m at ``t``, added to the measured depth (positive: reads deeper).
    """
    offset = float(rng.normal(0.0, spec.bias_sigma)) if spec.bias_sigma else 0.0
    rate = float(rng.normal(0.0, spec.drift_sigma)) if spec.drift_sigma else 0.0
    t = np.asarray(t, float)
    return offset, rate, offset + rate * (t - t[0]) / 3600.0 if t.size else np.zeros(0)


def dvl_readings(sample, spec, *, ssh: float, water_depth: float, ellipsoid, rate: float,
                 rng: np.random.Generator):
    """DVL velocities in the true DVL frame with scale error and noise, and validity.

    Returns
    -------
    v_meas : ndarray (N, 3), valid : ndarray (N,) bool, truth : dict
        ``truth`` holds the true scale factor and mounting angles (deg).
    """
    lever = np.asarray(spec.lever_arm, float)
    declared = np.asarray(spec.rotation, float)
    mount = declared + rng.normal(0.0, spec.misalignment_sigma, 3)
    scale = 1.0 + rng.normal(0.0, spec.scale_sigma)
    rot_bs = rot_nb_from_euler(*mount)
    v_b = np.einsum("nji,nj->ni", sample.rot_eb, sample.v_e) + np.cross(sample.w_eb_b, lever)
    v_s = np.einsum("ji,nj->ni", rot_bs, v_b)
    v_meas = scale * v_s
    if spec.sigma:
        v_meas = v_meas + rng.normal(0.0, spec.sigma, v_meas.shape)
    _, _, h = ecef_to_geodetic(_lever_points(sample, lever), ellipsoid)
    altitude = water_depth - (ssh - h)
    valid = (altitude >= spec.min_altitude) & (altitude <= spec.max_altitude)
    lost = burst_mask(len(valid), spec.dropout_fraction, spec.dropout_length * rate, rng)
    valid &= ~lost
    return v_meas, valid, {"dvl_scale": scale, "dvl_roll": mount[0], "dvl_pitch": mount[1],
                           "dvl_yaw": mount[2]}


def gnss_readings(sample, spec, *, ssh, ellipsoid, rate: float,
                  rng: np.random.Generator):
    """GNSS antenna fixes while the antenna is out of the water (``ssh``: the sea surface
    height at the sample times, m, a number or an array).

    Returns
    -------
    index : ndarray of int
        Which samples have a fix.
    lat, lon, h : ndarray
        Measured antenna position (deg, m) at those samples.
    v_enu : ndarray (K, 3)
        Measured antenna velocity (m/s).
    """
    lever = np.asarray(spec.lever_arm, float)
    r_a = _lever_points(sample, lever)
    _, _, h_true = ecef_to_geodetic(r_a, ellipsoid)
    above = h_true - (ssh + sample.surface) >= spec.min_antenna_height
    # continuous time above water before a fix (run lengths of ``above``)
    need = round(spec.acquisition_time * rate)
    run = np.zeros(len(above), int)
    if len(above):
        idx = np.arange(len(above))
        starts = np.where(above & ~np.concatenate([[False], above[:-1]]), idx, 0)
        run = idx - np.maximum.accumulate(starts)
    ok = above & (run >= need)
    index = np.nonzero(ok)[0]
    r = r_a[index]
    lat0, lon0, _ = ecef_to_geodetic(r, ellipsoid)
    rot_en = enu_to_ecef_matrix(lat0, lon0)
    k = len(index)
    noise = np.column_stack([rng.normal(0.0, spec.sigma_horizontal, k),
                             rng.normal(0.0, spec.sigma_horizontal, k),
                             rng.normal(0.0, spec.sigma_vertical, k)])
    if spec.outlier_probability:
        out = rng.random(k) < spec.outlier_probability
        noise[out] += rng.normal(0.0, spec.outlier_size, (int(out.sum()), 3))
    lat, lon, h = ecef_to_geodetic(r + np.einsum("nij,nj->ni", rot_en, noise), ellipsoid)
    v_a = sample.v_e[index] + np.einsum("nij,nj->ni", sample.rot_eb[index],
                                        np.cross(sample.w_eb_b[index], lever))
    v_enu = np.einsum("nji,nj->ni", rot_en, v_a)
    if spec.sigma_velocity:
        v_enu = v_enu + rng.normal(0.0, spec.sigma_velocity, v_enu.shape)
    return index, lat, lon, h, v_enu
