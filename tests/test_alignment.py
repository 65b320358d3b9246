"""Tests of vgrav.pipeline.preprocess.alignment: levelling, gyrocompassing, errors, stationary
periods."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.factors.earth.rotations import rot_nb_from_euler
from vgrav.pipeline.preprocess.alignment import (
    EARTH_RATE,
    StationaryOptions,
    align_increments,
    detect_stationary,
    static_alignment,
)

G = 9.81


def _static_measurements(roll, pitch, heading, lat, g=G):
    rot_nb = rot_nb_from_euler(roll, pitch, heading)
    phi = np.radians(lat)
    f_b = rot_nb.T @ np.array([0.0, 0.0, -g])
    w_b = rot_nb.T @ (EARTH_RATE * np.array([np.cos(phi), 0.0, -np.sin(phi)]))
    return rot_nb, f_b, w_b


def _angle_diff(a, b):
    return (a - b + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize("lat", [-70.0, -30.0, 0.0, 45.0, 60.0, 80.0])
@pytest.mark.parametrize("att", [(0.0, 0.0, 0.0), (3.0, -2.0, 123.4), (-25.0, 40.0, 359.9),
                                 (170.0, 10.0, 271.0)])
def test_noise_free_alignment_is_exact(lat, att):
    rot_nb, f_b, w_b = _static_measurements(*att, lat)
    a = static_alignment(f_b, w_b, lat)
    assert np.abs(a.rot_nb - rot_nb).max() < 1e-12
    assert np.abs(a.earth_rate_residual(lat)).max() < 1e-18
    assert a.gravity == pytest.approx(G)


@pytest.mark.parametrize("lat", [0.0, 45.0, 60.0, 75.0])
def test_monte_carlo_consistency_with_error_model(lat):
    """Bias + white noise: the errors follow the propagated sigmas (rms(err/sigma) ~ 1)."""
    rng = np.random.default_rng(42 + int(lat))
    ab, gb = 1e-3, np.radians(0.01) / 3600  # 100 mGal, 0.01 deg/h
    vrw, arw = 0.5e-5, np.radians(0.002) / 60  # 0.5 mGal/sqrt(Hz), 0.002 deg/sqrt(h)
    duration = 600.0
    n = 400
    z = {"roll": [], "pitch": [], "heading": []}
    for _ in range(n):
        att = (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(0, 360))
        _, f_b, w_b = _static_measurements(*att, lat)
        f_meas = f_b + rng.normal(0, ab, 3) + rng.normal(0, vrw / np.sqrt(duration), 3)
        w_meas = w_b + rng.normal(0, gb, 3) + rng.normal(0, arw / np.sqrt(duration), 3)
        a = static_alignment(f_meas, w_meas, lat, duration=duration, accel_bias_sigma=ab,
                             gyro_bias_sigma=gb, accel_vrw=vrw, gyro_arw=arw)
        z["roll"].append(_angle_diff(a.roll, att[0]) / a.sigma_roll)
        z["pitch"].append(_angle_diff(a.pitch, att[1]) / a.sigma_pitch)
        z["heading"].append(_angle_diff(a.heading, att[2]) / a.sigma_heading)
    for name, values in z.items():
        rms = np.sqrt(np.mean(np.square(values)))
        # Roll/pitch: one of the two horizontal accelerometer errors each -> rms ~ 1.
        # Heading: the model adds both terms in quadrature; expect rms ~ 1 too.
        assert 0.8 < rms < 1.2, (name, rms)
    # Scale of the result: heading sigma = gyro / (Omega cos lat) (plus the tilt term).
    expected = np.hypot(np.hypot(gb, arw / np.sqrt(duration)) / (EARTH_RATE * np.cos(
        np.radians(lat))), np.hypot(ab, vrw / np.sqrt(duration)) / G * np.tan(np.radians(lat)))
    assert a.sigma_heading == pytest.approx(np.degrees(expected), rel=1e-3)


def test_align_increments_sums_the_period():
    rot_nb, f_b, w_b = _static_measurements(1.0, 2.0, 33.0, 59.9)
    t = np.arange(0.0, 700.0, 0.1)
    t_start, t_end = t[:-1], t[1:]
    dvel = np.tile(f_b * 0.1, (len(t_start), 1))
    dth = np.tile(w_b * 0.1, (len(t_start), 1))
    # Outside the period the vehicle moves: corrupt those increments.
    dvel[t_start >= 600.0] += 1.0
    valid = np.ones(len(t_start), bool)
    valid[100] = False
    dvel[100] = np.nan
    a = align_increments(t_start, t_end, dth, dvel, 59.9, period=(0.0, 600.0), valid=valid)
    assert np.abs(a.rot_nb - rot_nb).max() < 1e-9
    assert a.duration == pytest.approx(599.9)
    with pytest.raises(ValueError, match="no valid IMU interval"):
        align_increments(t_start, t_end, dth, dvel, 59.9, period=(800.0, 900.0))


def test_not_stationary_is_rejected():
    with pytest.raises(ValueError, match="not gravity"):
        static_alignment([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], 10.0)
    with pytest.raises(ValueError, match="pole"):
        static_alignment([0.0, 0.0, -G], [0.0, 0.0, 0.0], 89.5)


def _activity(rng, t, lat=59.9):
    """10 Hz increments: rest 0-200 s, motion 200-500 s, rest 500-650 s, waves 650-800 s."""
    _, f_b, w_b = _static_measurements(0.5, -1.0, 40.0, lat)
    dt = np.diff(t)
    n = len(dt)
    f = np.tile(f_b, (n, 1)) + rng.normal(0, 2e-5, (n, 3))
    w = np.tile(w_b, (n, 1)) + rng.normal(0, 1e-5, (n, 3))
    tm = 0.5 * (t[1:] + t[:-1])
    moving = (tm >= 200) & (tm < 500)
    f[moving] += 0.05 * np.sin(2 * np.pi * tm[moving] / 7.0)[:, None]
    w[moving, 2] += 0.01 * np.sin(2 * np.pi * tm[moving] / 30.0)
    waves = tm >= 650
    f[waves, 2] += 0.5 * np.sin(2 * np.pi * tm[waves] / 6.0)
    w[waves, 0] += 0.02 * np.sin(2 * np.pi * tm[waves] / 6.0)
    return f * dt[:, None], w * dt[:, None]


def test_detect_stationary_from_imu():
    rng = np.random.default_rng(7)
    t = np.round(np.arange(0.0, 800.0 + 1e-9, 0.1), 10)
    dvel, dth = _activity(rng, t)
    periods = detect_stationary(t[:-1], t[1:], dth, dvel)
    np.testing.assert_allclose(periods, [[0.0, 200.0], [500.0, 650.0]], atol=1e-9)
    # A stricter minimum duration drops the second period.
    opt = StationaryOptions(min_duration=180.0)
    np.testing.assert_allclose(detect_stationary(t[:-1], t[1:], dth, dvel, options=opt),
                               [[0.0, 200.0]])
    # A gap inside the first period splits it at window resolution.
    valid = np.ones(len(t) - 1, bool)
    valid[1005] = False  # t = 100.5 s
    periods = detect_stationary(t[:-1], t[1:], dth, dvel, valid=valid)
    np.testing.assert_allclose(periods, [[0.0, 100.0], [110.0, 200.0], [500.0, 650.0]])


def test_detect_stationary_uses_speed():
    rng = np.random.default_rng(8)
    t = np.round(np.arange(0.0, 800.0 + 1e-9, 0.1), 10)
    dvel, dth = _activity(rng, t)
    # The DVL says the vehicle glides at 1.3 m/s from 520 s on: a quiet but moving vehicle.
    t_speed = np.arange(0.0, 800.0, 1.0)
    speed = np.where(t_speed >= 520.0, 1.3, 0.001)
    periods = detect_stationary(t[:-1], t[1:], dth, dvel, t_speed=t_speed, speed=speed,
                                options=StationaryOptions(min_duration=10.0))
    np.testing.assert_allclose(periods, [[0.0, 200.0], [500.0, 520.0]])


def test_detect_stationary_uses_the_depth_rate():
    """A steady 0.5 m/s dive without DVL bottom lock is quiet to the IMU and to the (missing)
    DVL: the depth sensor's rate must rule it out."""
    rng = np.random.default_rng(9)
    t = np.round(np.arange(0.0, 800.0 + 1e-9, 0.1), 10)
    dvel, dth = _activity(rng, t)
    t_depth = np.arange(0.0, 800.0, 1.0)
    # at rest until 120 s, then descending at 0.5 m/s; 1 cm white noise
    depth = np.where(t_depth < 120.0, 0.3, 0.3 + 0.5 * (t_depth - 120.0))
    depth = depth + rng.normal(0.0, 0.01, t_depth.size)
    periods = detect_stationary(t[:-1], t[1:], dth, dvel, t_depth=t_depth, depth=depth,
                                options=StationaryOptions(min_duration=10.0))
    np.testing.assert_allclose(periods, [[0.0, 120.0]])


def test_start_referred_increments_are_undone():
    """Resampled (start-referred) increments at rest: the Earth-rate rotation compensation
    would tilt a naive sum by 0.5 Omega dt; with ``start_referred`` the result is exact."""
    from vgrav.pipeline.preprocess.imu_resample import resample_increments

    rot_nb, f_b, w_b = _static_measurements(2.0, -1.0, 75.0, 20.0)
    t = np.arange(0.0, 300.0 + 1e-9, 0.005)
    dth = np.tile(w_b * 0.005, (len(t), 1))
    dv = np.tile(f_b * 0.005, (len(t), 1))
    r = resample_increments(t, dth, dv, factor=20)
    period = (0.0, 300.0)
    good = align_increments(r.t_start, r.t_end, r.dtheta_b, r.dvel_b, 20.0, period=period,
                            start_referred=True)
    naive = align_increments(r.t_start, r.t_end, r.dtheta_b, r.dvel_b, 20.0, period=period)
    assert np.abs(good.rot_nb - rot_nb).max() < 1e-12
    tilt = np.radians(np.hypot(naive.roll - 2.0, naive.pitch + 1.0))
    assert tilt == pytest.approx(0.5 * EARTH_RATE * 0.1, rel=0.2)
