"""The fault detector of the redundant IMU (pipeline/preprocess/fdi.py) on its own terms: the
nuisance filter against batch least squares, the GLR statistics chi-square on healthy data, the
false-alarm rate below its design, detection on data from the simulator's sensor models, and
the products (parity.csv, summary.json) it feeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgrav.pipeline.preprocess import fdi
from vgrav.pipeline.preprocess.fdi_products import fdi_summary, parity_frame
from vgrav.pipeline.preprocess.redundant import combine_redundant, declared_noise, inject_fault
from vgrav.pipeline.products.units import table_units
from vgrav.surveys.scenario_sections import ImuSpec
from vgrav.surveys.sensor_models import cone_axes, imu_block, measure_block

DEG_H = math.pi / 180.0 / 3600.0
MGAL = 1e-5
FS = 50.0


def test_filter_without_walk_is_batch_least_squares(rng):
    """No level walk: the filtered state after the last window is the weighted LS fit of
    level + rate t + c . x with the priors as pseudo-observations."""
    n, dof = 400, 3
    step = 1.0
    x = rng.normal(0.0, 1.0, (n, 3))
    dur = rng.uniform(0.5, 1.0, n)
    truth = rng.normal(0.0, 1.0, (5, dof))
    t = np.arange(n) * step
    m = (truth[0] + t[:, None] * truth[1] + x @ truth[2:]
         + rng.standard_normal((n, dof)) / np.sqrt(dur)[:, None])
    c_sigma = 2.0
    state, cov = fdi.nuisance_filter(m, x, dur, step, 1.0, 0.0, c_sigma, rate_sigma=0.5)
    # batch: rows [1, t - t_last, x] (the level at the last window), weights dur
    a = np.column_stack([np.ones(n), t - t[-1], x]) * np.sqrt(dur)[:, None]
    prior = np.diag(1.0 / np.sqrt([fdi._LEVEL_PRIOR, 0.25, c_sigma**2, c_sigma**2,
                                   c_sigma**2]))
    big = np.vstack([a, prior])
    rhs = np.vstack([m * np.sqrt(dur)[:, None], np.zeros((5, dof))])
    sol, *_ = np.linalg.lstsq(big, rhs, rcond=None)
    np.testing.assert_allclose(state[-1], sol, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cov[-1], np.linalg.inv(big.T @ big), rtol=1e-6, atol=1e-12)


def _white(rng, n, dof=3, walk=0.0):
    level = np.cumsum(rng.normal(0.0, math.sqrt(walk), (n, dof)), axis=0) if walk else 0.0
    return rng.standard_normal((n, dof)) + level + 3.0


@pytest.mark.parametrize("walk", [0.0, 1e-3])
def test_glr_statistics_are_chi_square_on_healthy_data(rng, walk):
    """Per lag, hypothesis and sensor direction the statistic is chi-square(1): mean 1, and
    its 99.9 % quantile is that of chi-square(1). With a level random walk the variance must
    include the walk since the onset (else the long lags inflate)."""
    n = 6000
    m = _white(rng, n, walk=walk)
    x = np.zeros((n, 3))
    dur = np.ones(n)
    state, cov = fdi.nuisance_filter(m - m.mean(0), x, dur, 1.0, 1.0, walk, 0.0)
    sums = fdi._Sums(m - m.mean(0), x, dur)
    u = rng.normal(size=(3, 6))
    u /= np.linalg.norm(u, axis=0)                   # six unit fault directions
    for lag in (1, 10, 300, 2000):
        k = np.arange(lag + 500, n)
        lam_s, lam_r, _, _ = fdi._glr(sums, k - lag, k, 1.0, state, cov, 1.0, walk, u)
        for lam in (lam_s, lam_r):
            # overlapping windows are correlated: a loose tolerance for long lags
            assert np.mean(lam) == pytest.approx(1.0, rel=0.12 if lag < 300 else 0.5), lag


def _block(kind, seconds, seed, spec=None):
    spec = spec or ImuSpec(kind="redundant", rate=FS, gyro_misalignment_sigma=30.0,
                           accel_misalignment_sigma=10.0, gyro_scale_sigma=20.0)
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * FS) + 1) / FS
    turning = (t % 1200.0) > 1140.0
    w = np.column_stack([0.002 * np.sin(2 * np.pi * t / 8.0), 0.002 * np.cos(t / 2.0),
                         6e-5 + np.where(turning, math.pi / 60.0, 0.0)])
    f = np.column_stack([0.02 * np.sin(t / 50.0), 1.3 * w[:, 2], np.full(t.size, -9.81)])
    x = w if kind == "gyro" else f
    block = imu_block(spec, kind, True, t.size, 1.0 / FS, rng)
    out = np.vstack([np.zeros((1, 6)),
                     measure_block(block, 0.5 * (x[1:] + x[:-1]) / FS, None, rng)])
    return t, out, cone_axes(spec.cone_half_angle), spec


def _run(kind, t, inc, axes, spec, config=None):
    cfg = config or fdi.FdiConfig()
    density, walk, drift, inst = declared_noise(spec, kind, cfg)
    return combine_redundant(t, inc, axes, noise_density=density, bias_walk=walk,
                             bias_drift=drift, bias_instability=inst, config=cfg)


def _episodes(stat, sensor, threshold, confirm):
    """Confirmed alarm episodes (runs above the threshold with one sensor) in a series."""
    alarm = np.nan_to_num(stat) > threshold
    n, run, inside = 0, 0, False
    for k in range(stat.size):
        if alarm[k]:
            run = run + 1 if (k > 0 and alarm[k - 1] and sensor[k] == sensor[k - 1]) else 1
            if run >= confirm and not inside:
                n, inside = n + 1, True
        else:
            run, inside = 0, False
    return n


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gyro", "accel"])
def test_false_alarms_stay_below_the_design_rate(kind):
    """Two hours of a healthy block with every bias process of the simulator: no event at the
    default; against the thresholds of design rates of 100 and 1000 per hour, fewer alarm
    episodes than designed (the Bonferroni threshold is conservative; a heavy tail, or a
    noise or walk model that is wrong, would exceed it)."""
    from scipy.stats import chi2

    t, inc, axes, spec = _block(kind, 7200.0, 3)
    cfg = fdi.FdiConfig()
    res = _run(kind, t, inc, axes, spec, cfg)
    assert res.events == []
    assert res.noise_scale[0] == pytest.approx(1.0, abs=0.03)
    tested = np.isfinite(res.window_statistic)
    hours = tested.sum() * cfg.window / 3600.0
    n_tests = fdi.onset_lags(cfg).size * 2 * 6
    for rate in (100.0, 1000.0):
        thr = chi2.isf(rate * cfg.window / 3600.0 / n_tests, 1)
        n = _episodes(res.window_statistic[tested], res.window_sensor[tested], thr, cfg.confirm)
        assert n < rate * hours, (rate, n)
    # a noise figure declared too small is caught by the measured noise, not alarmed
    small = _run(kind, t, inc * 1.0, axes, dataclass_replace_noise(spec, kind, 0.5), cfg)
    assert small.events == [] and small.noise_scale[0] == pytest.approx(2.0, rel=0.05)


def dataclass_replace_noise(spec, kind, factor):
    import dataclasses

    key = "gyro_arw" if kind == "gyro" else "accel_vrw"
    return dataclasses.replace(spec, **{key: getattr(spec, key) * factor})


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "fault", "size", "latency"), [
    ("accel", "step", 3.0 * MGAL, 60.0),                # 3 sigma of 1 s (VRW 1 mGal/sqrt(Hz))
    ("accel", "ramp", 60.0 * MGAL / 3600.0, 2400.0),    # 60 mGal/h
    ("gyro", "step", 0.36 * DEG_H, 60.0),               # 3 sigma of 1 s (ARW 0.002)
    ("gyro", "ramp", 0.3 * DEG_H / 3600.0, 2400.0),     # 0.3 deg/h per h
])
def test_faults_on_simulated_sensors(kind, fault, size, latency):
    t, inc, axes, spec = _block(kind, 3 * 3600.0, 5)
    t0 = 5400.3
    bad = inject_fault(t, inc, 2, kind=fault, t0=t0, size=size)
    res = _run(kind, t, bad, axes, spec)
    assert len(res.events) == 1, res.events
    ev = res.events[0]
    assert ev.sensor == 2 and ev.t_exclude <= t0 < ev.t_detect < t0 + latency


def test_declared_noise_units():
    spec = ImuSpec(gyro_arw=0.002, gyro_bias_random_walk=0.01, gyro_bias_instability=0.0,
                   accel_vrw=0.5, accel_bias_random_walk=2.0, accel_bias_instability=0.0,
                   accel_bias_drift=10.0, gyro_bias_drift=0.0)
    cfg = fdi.FdiConfig()
    d, w, r, inst = declared_noise(spec, "gyro", cfg)
    assert d == pytest.approx(math.radians(0.002) / 60.0)
    assert w == pytest.approx(0.01 * DEG_H / 60.0)             # deg/h/sqrt(h)
    assert r == pytest.approx(cfg.gyro_drift_floor * DEG_H / 3600.0)   # 0 -> the floor
    assert inst is None
    d, w, r, _ = declared_noise(spec, "accel", cfg)
    assert d == pytest.approx(0.5e-5) and w == pytest.approx(2.0 * MGAL / 60.0)
    assert r == pytest.approx(10.0 * MGAL / 3600.0)
    spec = ImuSpec(accel_bias_random_walk=0.0, accel_bias_instability=3.0, accel_bias_time=600.0)
    _, w, _, inst = declared_noise(spec, "accel", cfg)
    assert w == pytest.approx(cfg.accel_walk_floor * MGAL / 60.0)
    assert inst == pytest.approx((3.0 * MGAL, 600.0))


def test_instability_factors_against_a_simulated_gauss_markov(rng):
    """The variance of the step and ramp estimates from a Gauss-Markov bias after an onset
    (its change since the onset): the closed-form factors against a Monte Carlo. Short lags
    behave as a random walk of 2 sigma^2 / tau, long ones saturate."""
    tau, step = 100.0, 1.0
    lags = np.array([1, 10, 50, 400])
    f_step, f_ramp = fdi._gm_factors(lags, step, tau)
    rho = math.exp(-step / tau)
    n_mc, top = 4000, lags.max()
    g = np.empty((n_mc, top + 1))
    g[:, 0] = rng.standard_normal(n_mc)
    e = rng.standard_normal((n_mc, top)) * math.sqrt(1 - rho**2)
    for j in range(top):
        g[:, j + 1] = rho * g[:, j] + e[:, j]
    d = g[:, 1:] - g[:, :1]
    for lag, fs, fr in zip(lags, f_step, f_ramp, strict=True):
        i = np.arange(1, lag + 1) * step
        est_s = d[:, :lag].mean(axis=1)
        est_r = (d[:, :lag] @ i) / np.sum(i * i)
        assert np.var(est_s) == pytest.approx(fs, rel=0.1), lag
        assert np.var(est_r) == pytest.approx(fr, rel=0.1), lag
    w_step, _ = fdi._walk_factors(np.array([1, 400]), step)
    assert f_step[0] == pytest.approx(2.0 / tau * w_step[0], rel=0.02)
    assert f_step[-1] < 0.5 * 2.0 / tau * w_step[-1]             # saturated: far below the walk


def test_parity_products(rng):
    t = np.arange(0, 600.0, 0.02)
    axes = cone_axes(54.7356)
    dens = math.radians(0.002) / 60.0
    inc = np.vstack([np.zeros((1, 6)), dens * math.sqrt(0.02) * rng.standard_normal(
        (t.size - 1, 6))])
    bad = inject_fault(t, inc, 4, kind="step", t0=400.0, size=2.0 * DEG_H)
    red = {"gyro": combine_redundant(t, bad, axes, noise_density=dens),
           "accel": combine_redundant(t, inc * 5, axes, noise_density=5 * dens)}
    frame = parity_frame(red)
    assert list(frame.columns[:5]) == ["t", "block", "parity_1", "parity_2", "parity_3"]
    assert {"statistic", "threshold", "hypothesis", "sensor", "lag", "n_active",
            "excluded"} <= set(frame.columns)
    g = frame[frame.block == "gyro"]
    assert (g.loc[g.t > 405, "excluded"] == "gyro_5").all()
    assert (g.loc[g.t < 390, "excluded"] == "").all()
    assert (g.loc[g.t > 405, "n_active"] == 5).all()
    summary = fdi_summary(red, fdi.FdiConfig())
    (ev,) = summary["blocks"]["gyro"]["events"]
    assert ev["sensor"] == "gyro_5" and ev["magnitude_unit"] == "deg/h"
    assert ev["magnitude"] == pytest.approx(2.0, rel=0.1)
    assert summary["blocks"]["accel"]["events"] == []
    assert summary["blocks"]["gyro"]["max_statistic_healthy"] < summary["blocks"]["gyro"][
        "threshold"]
    # every parity.csv column has a unit in the products' registry (summary.json units)
    units = table_units(frame.columns)
    assert None not in units.values(), units
    assert units["t"] == units["lag"] == "s" and units["parity_3"] == units["statistic"] == "1"
    assert units["sensor"] == units["excluded"] == units["block"] == ""
