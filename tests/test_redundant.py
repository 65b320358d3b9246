"""Redundant block: LS combination, parity residual and fault detection/isolation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgrav.pipeline.preprocess import redundant as red
from vgrav.pipeline.preprocess.fdi import FdiConfig
from vgrav.surveys.fixture_model import ARCSEC, cone_axes

DEG_H = math.radians(1.0) / 3600.0
ARW = math.radians(0.002) / 60.0          # 0.002 deg/sqrt(h) in rad/sqrt(s)
FS = 100.0


def _gyro_hour(rng, *, seconds=3600.0, axes=None, calib=None):
    """An hour of 6-gyro increments: slow body motion plus Earth rate, white noise (ARW)."""
    t = np.arange(int(seconds * FS) + 1) / FS
    axes = cone_axes() if axes is None else axes
    w_b = np.column_stack([0.01 * np.sin(2 * np.pi * t / 30.0),
                           0.02 * np.cos(2 * np.pi * t / 47.0),
                           7.29e-5 + 0.005 * np.sin(2 * np.pi * t / 113.0)])
    dtheta = np.vstack([np.zeros((1, 3)), w_b[1:] / FS])
    x = dtheta @ axes.T
    if calib is not None:
        k, b, a3 = calib
        x = k * (x + b / FS + a3 * x * x * FS)
        x[0] = 0.0
    noise = ARW * math.sqrt(1.0 / FS) * rng.standard_normal(x.shape)
    noise[0] = 0.0
    return t, dtheta, x + noise


def test_parity_matrix_is_orthonormal_null_space(rng):
    axes = cone_axes() + rng.normal(0, 1e-2, (6, 3))
    w = rng.uniform(0.5, 2.0, 6)
    v = red.parity_matrix(axes, w)
    assert v.shape == (3, 6)
    np.testing.assert_allclose(v @ v.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(v @ (axes * np.sqrt(w)[:, None]), 0.0, atol=1e-14)
    with pytest.raises(ValueError, match="M >= 4"):
        red.parity_matrix(axes[:3])


def test_noise_free_combination_inverts_the_calibration(rng):
    axes = cone_axes() + rng.normal(0, 1e-2, (6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    calib = (1 + rng.normal(0, 1e-3, 6), rng.normal(0, 1e-5, 6), rng.normal(0, 1e-2, 6))
    t, dtheta, _ = _gyro_hour(rng, seconds=20.0, axes=axes)
    x = dtheta @ axes.T
    k, b, a3 = calib
    raw = k * (x + b / FS + a3 * x * x * FS)         # the model of calibration.toml, no noise
    raw[0] = 0.0
    r = red.combine_redundant(t, raw, axes, scale=k, bias=b, nonlinearity=a3, detect=False,
                              noise_density=ARW)
    # The fixed-point inversion of a3 leaves O(a3^3 x^3) terms: rates here are 0.02 rad/s.
    np.testing.assert_allclose(r.combined[1:], dtheta[1:], rtol=0, atol=1e-15)
    assert np.max(np.abs(r.parity[1:])) < 1e-6
    assert r.events == []


def test_clean_hour_has_no_false_alarm(rng):
    t, _, inc = _gyro_hour(rng)
    for density in (ARW, None):                 # given, and estimated from the parity
        r = red.combine_redundant(t, inc, cone_axes(), noise_density=density)
        assert r.events == []
        tested = np.isfinite(r.window_statistic)
        assert tested.sum() > 3500
        assert np.max(r.window_statistic[tested]) < np.nanmin(r.threshold)
        # the measured parity noise against the declared (or estimated) density
        assert r.noise_scale[0] == pytest.approx(1.0, abs=0.02)
    assert r.noise_density[0] == pytest.approx(ARW, rel=0.02)
    # The parity residual is standard normal per component.
    assert np.std(r.parity[1:]) == pytest.approx(1.0, rel=0.02)


def test_noise_estimate_is_right_whatever_the_parity_mean(rng):
    """Healthy bias errors put a mean into the parity; the estimate must not take it for noise
    (the median of parity^2 did: 3 times too large with these biases)."""
    t, _, inc = _gyro_hour(rng, seconds=600.0)
    bias = rng.normal(0.0, 30.0 * ARW, 6)          # 30 sigma of a second's noise, per sensor
    x = inc + np.r_[0.0, np.diff(t)][:, None] * bias
    r = red.combine_redundant(t, x, cone_axes(), noise_density=None, detect=False)
    assert r.noise_density[0] == pytest.approx(ARW, rel=0.03)
    v = red.parity_matrix(cone_axes())
    p = (x[1:] @ v.T) / np.sqrt(1 / FS)
    median_estimate = np.sqrt(np.median(p * p) / 0.45493642311957283)
    assert median_estimate > 1.5 * ARW          # the old estimate: the test can fail


@pytest.mark.parametrize(("kind", "size", "latency"), [
    ("step", 0.36 * DEG_H, 30.0),         # 3 sigma of a sensor's noise in a 1 s window
    ("step", 2.0 * DEG_H, 3.0),           # 17 sigma
    ("ramp", 0.5 * DEG_H, 6.0),           # drifting at 0.5 deg/h per second
    ("ramp", 1.0 * DEG_H / 3600, 900.0),  # 1 deg/h per hour (was never detected below 18)
])
def test_faults_detected_isolated_and_excluded(kind, size, latency, rng):
    t, dtheta, inc = _gyro_hour(rng, seconds=2400.0)
    t0 = 1500.37
    ref = red.combine_redundant(t, inc, cone_axes(), noise_density=ARW, detect=False)
    for sensor in (0, 4):
        bad = red.inject_fault(t, inc, sensor, kind=kind, t0=t0, size=size)
        r = red.combine_redundant(t, bad, cone_axes(), noise_density=ARW)
        assert len(r.events) == 1, r.events
        ev = r.events[0]
        assert ev.sensor == sensor and ev.kind == "isolated"
        assert ev.hypothesis == kind
        assert t0 < ev.t_detect < t0 + latency
        # excluded from before the true onset: no faulty sample enters the combination
        assert ev.t_exclude <= t0
        assert ev.t_onset == pytest.approx(t0, abs=3.0 if kind == "step" else 0.5 * latency)
        assert not r.active[-1, sensor] and r.active[-1].sum() == 5
        assert ev.magnitude == pytest.approx(size, rel=0.35)
        # After the exclusion the remaining five give the body increment without the fault.
        after = t > ev.t_exclude
        err = r.combined[after] - dtheta[after]
        assert np.sqrt(np.mean(err**2)) < 1.2 * ARW * math.sqrt(1 / FS)
        # Before it nothing changed.
        before = (t <= ev.t_exclude) & (t > 0)
        assert before.sum() > 100
        np.testing.assert_allclose(r.combined[before], ref.combined[before], atol=1e-18)


def test_gap_rows_hold_one_nominal_interval(rng):
    """After a gap the row has only its nominal interval: the bias is removed for that only."""
    bias = np.array([1e-5, -2e-5, 3e-5, 0.0, 5e-6, -1e-5])
    t, dtheta, _ = _gyro_hour(rng, seconds=120.0)
    x = dtheta @ cone_axes().T + bias / FS
    x[0] = 0.0
    keep = (t < 50.0) | (t > 60.0)              # 10 s lost; the row after it: 0.01 s of data
    r = red.combine_redundant(t[keep], x[keep], cone_axes(), bias=bias, detect=True,
                              noise_density=ARW)
    np.testing.assert_allclose(r.combined[1:], dtheta[keep][1:], atol=1e-16)
    assert r.events == []


def test_injected_fault_integrates_per_interval():
    t = np.array([0.0, 0.5, 1.5, 2.0])
    inc = np.zeros((4, 2))
    step = red.inject_fault(t, inc, 1, kind="step", t0=1.0, size=2.0)
    np.testing.assert_allclose(step[:, 1], [0.0, 0.0, 1.0, 1.0])
    ramp = red.inject_fault(t, inc, 0, kind="ramp", t0=1.0, size=2.0)
    np.testing.assert_allclose(ramp[:, 0], [0.0, 0.0, 0.25, 1.0 - 0.25])
    assert np.all(inc == 0)                       # input not modified
    with pytest.raises(ValueError, match="step"):
        red.inject_fault(t, inc, 0, kind="spike", t0=1.0, size=1.0)


def test_four_sensors_detect_but_cannot_isolate(rng):
    axes = cone_axes(4, half_angle=math.radians(60.0))
    t, _, inc = _gyro_hour(rng, seconds=300.0, axes=axes)
    bad = red.inject_fault(t, inc, 2, kind="step", t0=150.0, size=3.0 * DEG_H)
    r = red.combine_redundant(t, bad, axes, noise_density=ARW)
    assert len(r.events) == 1 and r.events[0].sensor is None
    assert r.events[0].kind == "detected"
    assert r.active.all()


def test_bad_arguments():
    t = np.arange(10.0)
    inc = np.zeros((10, 6))
    with pytest.raises(ValueError, match="axes"):
        red.combine_redundant(t, inc, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="increasing"):
        red.combine_redundant(t[::-1], inc, cone_axes())
    with pytest.raises(ValueError, match="window"):
        FdiConfig(window=0.0)
    with pytest.raises(ValueError, match="confirm"):
        FdiConfig(confirm=0)


def test_miscalibrated_axes_in_turns_are_learned_not_alarmed(rng):
    """Parity offsets that follow the motion (axis errors in a turn) are not faults."""
    t = np.arange(int(1200 * FS) + 1) / FS
    w_z = np.where((t % 600.0) > 540.0, math.pi / 60.0, 0.0)          # 180 deg turns in 60 s
    w_b = np.column_stack([0.002 * np.sin(2 * np.pi * t / 8.0),
                           0.002 * np.cos(2 * np.pi * t / 11.0), 6e-5 + w_z])
    dtheta = np.vstack([np.zeros((1, 3)), w_b[1:] / FS])
    axes_true = cone_axes()
    axes_cal = axes_true + rng.normal(0.0, 100 * ARCSEC, axes_true.shape)
    axes_cal /= np.linalg.norm(axes_cal, axis=1, keepdims=True)
    x = dtheta @ axes_true.T + ARW * math.sqrt(1 / FS) * rng.standard_normal((t.size, 6))
    x[0] = 0.0
    assert red.combine_redundant(t, x, axes_cal, noise_density=ARW).events == []
    # A constant baseline cannot follow the turns: it alarms (the test above can fail).
    assert red.combine_redundant(t, x, axes_cal, noise_density=ARW,
                                 config=FdiConfig(model_error=0.0)).events
    # And a fault inside a turn is still caught.
    bad = red.inject_fault(t, x, 1, kind="step", t0=560.3, size=2.0 * DEG_H)
    ev = red.combine_redundant(t, bad, axes_cal, noise_density=ARW).events
    assert len(ev) == 1 and ev[0].sensor == 1 and ev[0].t_detect < 560.3 + 3.0
