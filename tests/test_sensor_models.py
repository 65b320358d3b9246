"""Sensor error models: statistics within sampling error, deterministic parts exact."""

from __future__ import annotations

import math
from types import SimpleNamespace

import gsw
import numpy as np
import pytest

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.rotations import rot_e_ned, rot_nb_from_euler
from vgrav.factors.earth.water import pressure_to_depth
from vgrav.surveys.scenario import parse_scenario
from vgrav.surveys.sensor_models import (
    ARCSEC,
    DEG_PER_HOUR,
    bias_process,
    burst_mask,
    cone_axes,
    depth_readings,
    dvl_readings,
    gnss_readings,
    imu_block,
    measure_block,
    perturbed_axes,
)
from vgrav.surveys.trajectory import TrajectorySample


def allan_deviation(rate: np.ndarray, dt: float, m: int) -> float:
    """Non-overlapping Allan deviation of a rate series at tau = m dt."""
    k = len(rate) // m
    means = rate[: k * m].reshape(k, m).mean(axis=1)
    return math.sqrt(0.5 * np.mean(np.diff(means) ** 2))


def test_cone_is_isotropic_at_the_magic_angle():
    axes = cone_axes(math.degrees(math.atan(math.sqrt(2.0))))
    assert np.allclose(np.linalg.norm(axes, axis=1), 1.0)
    assert np.allclose(axes.T @ axes, 2.0 * np.eye(3), atol=1e-12)
    assert np.allclose(np.degrees(np.arccos(axes[:, 2])), 54.7356, atol=1e-4)


def test_perturbed_axes_statistics(rng):
    nominal = np.tile(cone_axes(54.7356), (200, 1))
    sigma = 10 * ARCSEC
    axes = perturbed_axes(nominal, sigma, rng)
    assert np.allclose(np.linalg.norm(axes, axis=1), 1.0)
    ang = np.arccos(np.clip(np.sum(axes * nominal, axis=1), -1, 1))
    # two perpendicular N(0, sigma) tilts: the angle is Rayleigh, rms sqrt(2) sigma
    rms = math.sqrt(np.mean(ang ** 2))
    assert rms == pytest.approx(math.sqrt(2) * sigma, rel=4 / math.sqrt(2 * len(ang)))
    assert np.array_equal(perturbed_axes(nominal, 0.0, rng), nominal)


def test_white_noise_allan_deviation(rng):
    """ARW and VRW: the Allan deviation of the rate is ARW / sqrt(tau) at every tau."""
    spec = parse_scenario({"imu": {"rate": 100.0}}).ideal().imu
    spec = SimpleNamespace(**{**vars(spec), "gyro_arw": 0.002, "accel_vrw": 1.0})
    dt = 0.01
    n = 400_000
    for kind, density in (("gyro", 0.002 * math.pi / 180 / 60), ("accel", 1.0 * MGAL)):
        block = imu_block(spec, kind, False, n + 1, dt, rng)
        out = measure_block(block, np.zeros((n, 3)), None, rng)
        rate = out[:, 0] / dt
        for m in (10, 100, 1000):
            k = n // m
            rel = 1.0 / math.sqrt(2 * (k - 1))               # sampling error of the estimate
            adev = allan_deviation(rate, dt, m)
            assert adev == pytest.approx(density / math.sqrt(m * dt), rel=4 * rel), (kind, m)
    # the source's figure: 1 mGal/sqrt(Hz) -> 0.13 mGal over 60 s averages
    assert 1.0 / math.sqrt(60.0) == pytest.approx(0.13, abs=0.005)


def test_gauss_markov_random_walk_and_drift(rng):
    dt, tau, sigma = 0.1, 10.0, 2.0
    b = bias_process(200_000, dt, 2, rng, gm_sigma=sigma, gm_time=tau)
    t_total = 200_000 * dt
    rel = 4 * math.sqrt(tau / t_total)
    assert np.std(b, axis=0) == pytest.approx([sigma, sigma], rel=rel)
    lag = int(tau / dt)
    r = np.mean([np.corrcoef(b[:-lag, i], b[lag:, i])[0, 1] for i in range(2)])
    assert r == pytest.approx(math.exp(-1.0), abs=0.08)
    # random walk: variance grows as q^2 t
    q = 0.3
    w = bias_process(101, 1.0, 4000, rng, random_walk=q)
    assert w[0].max() == 0.0
    assert np.var(w[-1]) == pytest.approx(q ** 2 * 100.0, rel=4 * math.sqrt(2 / 4000))
    # linear drift and initial constant
    d = bias_process(11, 1.0, 5000, rng, drift=0.5, initial=3.0)
    slope = (d[-1] - d[0]) / 10.0
    assert np.std(slope) == pytest.approx(0.5, rel=0.1)
    assert np.std(d[0]) == pytest.approx(3.0, rel=0.1)
    assert np.allclose(np.diff(d, 2, axis=0), 0.0, atol=1e-12)


def test_burst_mask(rng):
    mask = burst_mask(400_000, 0.05, 20.0, rng)
    assert mask.mean() == pytest.approx(0.05, rel=0.15)
    starts = np.flatnonzero(mask[1:] & ~mask[:-1])
    ends = np.flatnonzero(~mask[1:] & mask[:-1])
    n = min(len(starts), len(ends))
    lengths = ends[-n:] - starts[:n] if ends[0] > starts[0] else ends[1:n] - starts[:n - 1]
    assert np.mean(lengths) == pytest.approx(20.0, rel=0.15)
    assert not burst_mask(1000, 0.0, 5.0, rng).any()


def test_measure_block_model_and_faults(rng):
    sc = parse_scenario({"imu": {"kind": "redundant", "accel_scale_sigma": 100.0,
                                 "accel_nonlinearity_sigma": 50.0, "accel_bias_drift": 0.0,
                                 "accel_bias_random_walk": 0.0, "accel_vrw": 0.0,
                                 "accel_misalignment_sigma": 20.0,
                                 "fault": [{"kind": "step", "sensor": "accel_2", "t_start": 5.0,
                                            "magnitude": 100.0},
                                           {"kind": "ramp", "sensor": "accel_5",
                                            "t_start": 2.0, "magnitude": 3600.0}]}})
    dt, n = 0.5, 20
    block = imu_block(sc.imu, "accel", True, n + 1, dt, rng)
    assert block.axes.shape == (6, 3) and not np.allclose(block.axes, block.nominal_axes)
    t = np.arange(n + 1) * dt
    step = np.where(t >= 5.0, 100.0 * MGAL, 0.0)
    ramp = np.maximum(t - 2.0, 0.0) * MGAL            # 3600 mGal per hour = 1 mGal/s
    b0 = block.bias[0]
    assert np.allclose(block.bias[:, 1] - b0[1], step, atol=1e-15)
    assert np.allclose(block.bias[:, 4] - b0[4], ramp, atol=1e-15)
    incr = rng.normal(0.0, 5.0, (n, 3))
    sq = rng.uniform(0.0, 50.0, (n, 6))
    out = measure_block(block, incr, sq, rng)
    bias_int = 0.5 * dt * (block.bias[:-1] + block.bias[1:])
    expect = block.scale * (incr @ block.axes.T + block.nonlinearity * sq + bias_int)
    assert np.allclose(out, expect, rtol=1e-14, atol=1e-15)
    assert np.std(block.scale - 1.0) > 0 and np.all(np.abs(block.scale - 1.0) < 1e-3)
    # gyro units: deg/h
    g = imu_block(parse_scenario({"imu": {"gyro_bias_sigma": 0.0, "gyro_bias_instability": 0.0,
                                          "fault": [{"kind": "step", "sensor": "gyro_z",
                                                     "magnitude": 2.0}]}}).imu,
                  "gyro", False, 3, 1.0, rng)
    assert np.allclose(g.bias[:, 2], 2.0 * DEG_PER_HOUR)


def _static_sample(lat, lon, h, *, heading=30.0, v_enu=(0.5, 1.0, -0.1), w_b=(0.01, -0.02, 0.03),
                   n=1, heave=0.0, surface=0.0):
    r = np.tile(geodetic_to_ecef(lat, lon, h, "PZ-90.11"), (n, 1))
    rot = np.tile(rot_e_ned(lat, lon) @ rot_nb_from_euler(1.0, -2.0, heading), (n, 1, 1))
    v = np.tile(enu_to_ecef_matrix(lat, lon) @ np.asarray(v_enu), (n, 1))
    return TrajectorySample(np.arange(n, dtype=float), r, v, np.zeros_like(r), rot,
                            np.tile(np.asarray(w_b, float), (n, 1)),
                            np.full(n, heave), np.full(n, surface))


def test_dvl_exact_without_errors_and_bottom_lock(rng):
    spec = parse_scenario({}).ideal().dvl
    smp = _static_sample(43.5, 39.5, -300.0, n=3)
    v, valid, truth = dvl_readings(smp, spec, ssh=0.0, water_depth=400.0, ellipsoid="PZ-90.11",
                                   rate=1.0, rng=rng)
    lever = np.array(spec.lever_arm)
    v_b = smp.rot_eb[0].T @ smp.v_e[0] + np.cross(smp.w_eb_b[0], lever)
    rot_bs = rot_nb_from_euler(*spec.rotation)
    assert np.allclose(v[0], rot_bs.T @ v_b, atol=1e-15)
    assert valid.all() and truth["dvl_scale"] == 1.0
    far = _static_sample(43.5, 39.5, -100.0)      # 300 m above the floor: no lock
    _, valid_far, _ = dvl_readings(far, spec, ssh=0.0, water_depth=400.0,
                                   ellipsoid="PZ-90.11", rate=1.0, rng=rng)
    assert not valid_far.any()


def test_dvl_noise_and_scale(rng):
    spec = parse_scenario({"dvl": {"dropout_fraction": 0.0}}).dvl
    smp = _static_sample(43.5, 39.5, -300.0, n=20000)
    v, _, truth = dvl_readings(smp, spec, ssh=0.0, water_depth=400.0,
                               ellipsoid="PZ-90.11", rate=1.0, rng=rng)
    rot_bs = rot_nb_from_euler(truth["dvl_roll"], truth["dvl_pitch"], truth["dvl_yaw"])
    lever = np.array(spec.lever_arm)
    v_b = smp.rot_eb[0].T @ smp.v_e[0] + np.cross(smp.w_eb_b[0], lever)
    resid = v - truth["dvl_scale"] * (rot_bs.T @ v_b)
    assert np.std(resid, axis=0) == pytest.approx([spec.sigma] * 3, rel=0.05)
    assert abs(np.mean(resid)) < 5 * spec.sigma / math.sqrt(resid.size)


def test_depth_and_pressure(rng):
    spec = parse_scenario({}).depth
    smp = _static_sample(43.5, 39.5, -300.0, n=20000, heave=0.05)
    true_d, meas, lat = depth_readings(smp, spec, ssh=0.0, ellipsoid="PZ-90.11", rng=rng)
    r_port = smp.r_e[0] + smp.rot_eb[0] @ np.array(spec.lever_arm)
    h_port = ecef_to_geodetic(r_port, "PZ-90.11")[2]
    assert true_d[0] == pytest.approx(0.05 - h_port, abs=1e-9)
    assert np.std(meas - true_d) == pytest.approx(spec.sigma, rel=0.05)
    p = gsw.p_from_z(-true_d, lat)
    assert np.allclose(pressure_to_depth(p, lat), true_d, atol=1e-6)


def test_gnss_fixes_only_out_of_the_water(rng):
    spec = parse_scenario({}).gnss
    n = 60
    smp = _static_sample(43.5, 39.5, -0.3, n=n, v_enu=(0.0, 0.0, 0.0), w_b=(0, 0, 0))
    # the surface is 1 m above the antenna for the first 20 s, then 0.5 m below it
    smp.surface[:20] = 1.5
    smp.surface[20:] = -0.3
    idx = gnss_readings(smp, spec, ssh=0.0, ellipsoid="PZ-90.11", rate=1.0, rng=rng)[0]
    assert idx[0] == 20 + round(spec.acquisition_time) and np.all(np.diff(idx) == 1)
    assert len(idx) == n - 30
    ideal = parse_scenario({}).ideal().gnss
    idx2, lat2, lon2, h2, _ = gnss_readings(smp, ideal, ssh=0.0, ellipsoid="PZ-90.11",
                                            rate=1.0, rng=rng)
    assert np.array_equal(idx2, idx)
    r_a = smp.r_e[0] + smp.rot_eb[0] @ np.array(ideal.lever_arm)
    la, lo, ha = ecef_to_geodetic(r_a, "PZ-90.11")
    assert np.allclose(lat2, la, atol=1e-12) and np.allclose(lon2, lo, atol=1e-12)
    assert np.allclose(h2, ha, atol=1e-6)


def test_depth_spikes_and_gnss_outliers(rng):
    spec = parse_scenario({"depth": {"spike_probability": 0.1, "spike_size": 1.0}}).depth
    smp = _static_sample(43.5, 39.5, -300.0, n=20000)
    true_d, meas, _ = depth_readings(smp, spec, ssh=0.0, ellipsoid="PZ-90.11", rng=rng)
    big = np.abs(meas - true_d) > 5 * spec.sigma
    # a spike of N(0, 1 m) exceeds 5 cm with probability 0.96
    assert big.mean() == pytest.approx(0.1 * 0.96, abs=0.01)
    gspec = parse_scenario({"gnss": {"outlier_probability": 0.05, "outlier_size": 50.0,
                                     "acquisition_time": 0.0}}).gnss
    g = _static_sample(43.5, 39.5, -0.3, n=20000, v_enu=(0, 0, 0), w_b=(0, 0, 0),
                       surface=-0.5)
    idx, _, _, h, _ = gnss_readings(g, gspec, ssh=0.0, ellipsoid="PZ-90.11", rate=1.0, rng=rng)
    assert len(idx) == 20000
    r_a = g.r_e[0] + g.rot_eb[0] @ np.array(gspec.lever_arm)
    dh = h - ecef_to_geodetic(r_a, "PZ-90.11")[2]
    # an outlier N(0, 50 m) on top of the 5 m noise exceeds 30 m with probability 0.55
    assert np.mean(np.abs(dh) > 6 * gspec.sigma_vertical) == pytest.approx(0.05 * 0.55, abs=0.006)
