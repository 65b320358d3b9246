"""Fixture calibration (source sections 1.2-1.3): estimator, conditioning, accuracy, design."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgrav.pipeline.calibration.accuracy import closed_form_accuracy, quantile_95
from vgrav.pipeline.calibration.covariance import predicted_covariance
from vgrav.pipeline.calibration.estimator import estimate_block
from vgrav.pipeline.calibration.monte_carlo import monte_carlo
from vgrav.pipeline.calibration.planning import optimal_alpha
from vgrav.pipeline.calibration.systems import ConditioningError, recover_parameters, solve_ls
from vgrav.surveys.fixture_model import (
    ARCSEC,
    EARTH_RATE,
    REVERSAL,
    BlockParameters,
    FixtureDesign,
    FixtureErrors,
    cone_axes,
    reference_inputs,
    simulate_readings,
    source_errors,
    turn_angles,
)

G = 9.8156


def _truth(rng, kind="accel", m=6):
    axes = cone_axes(m) + rng.normal(0.0, 2e-3, (m, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    if kind == "accel":
        return BlockParameters(axes=axes, scale=1 + rng.normal(0, 1e-3, m),
                               bias=rng.normal(0, 1e-3, m),
                               nonlinearity=rng.normal(0, 1e-5, m))
    return BlockParameters(axes=axes, scale=1 + rng.normal(0, 1e-3, m),
                           bias=rng.normal(0, 1e-7, m), nonlinearity=rng.normal(0, 5.0, m))


def _design(kind="accel", n=12, alpha_deg=40.0):
    mag = G if kind == "accel" else EARTH_RATE
    return FixtureDesign.uniform(kind, math.radians(alpha_deg), n, mag,
                                 latitude=math.radians(55.75),
                                 duration=10.0 if kind == "accel" else 100.0)


def test_reference_inputs_nominal_is_formula_8():
    d = _design(n=7, alpha_deg=33.0)
    a, b = d.alpha, turn_angles(7)
    expected = G * np.column_stack([-np.cos(a) * np.sin(b), np.full(7, np.sin(a)),
                                    np.cos(a) * np.cos(b)])
    np.testing.assert_allclose(reference_inputs(d), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.degrees(b), 360.0 * np.arange(7) / 7)
    # Gyro fixture: the polar-aligned base gives the same geometry with |n| = Earth rate.
    dg = _design("gyro", n=7, alpha_deg=33.0)
    np.testing.assert_allclose(reference_inputs(dg), expected / G * EARTH_RATE,
                               rtol=0, atol=1e-19)


def test_gyro_errors_map_as_equation_29():
    """Small meridian/latitude/levelling errors rotate the reference as (29) says."""
    d = _design("gyro", n=5)
    lat = d.latitude
    eps = 1e-6
    n0 = reference_inputs(d)
    # A latitude error acts like a spindle tilt error (about x), to first order.
    def deriv(**kw):
        return (reference_inputs(d, **{k: v for k, v in kw.items()})
                - reference_inputs(d, **{k: -v for k, v in kw.items()})) / (2 * eps)
    np.testing.assert_allclose(deriv(d_phi=eps), deriv(d_alpha=eps), rtol=0,
                               atol=1e-9 * EARTH_RATE)
    # Meridian and levelling-about-north errors act about base y, scaled cos(phi), sin(phi).
    dy_psi = reference_inputs(d, d_psi=eps) - n0
    dy_thy = reference_inputs(d, theta_y=eps) - n0
    assert np.linalg.norm(dy_psi) / np.linalg.norm(dy_thy) == pytest.approx(
        math.cos(lat) / math.sin(lat), rel=1e-5)
    e = FixtureErrors(theta_x=1.0, theta_y=2.0, delta_alpha=3.0, delta_psi=4.0,
                      delta_phi=5.0)
    d_thx, d_da, d_thy = e.equivalent("gyro", lat)
    assert (d_thx, d_da) == (1.0, 9.0 + 25.0)
    assert d_thy == pytest.approx(4.0 * math.sin(lat) ** 2 + 16.0 * math.cos(lat) ** 2)
    assert e.equivalent("accel", lat) == (1.0, 9.0, 4.0)


@pytest.mark.parametrize("kind", ["accel", "gyro"])
@pytest.mark.parametrize("weighting", ["ls", "wls"])
def test_noise_free_recovers_truth(kind, weighting, rng):
    truth = _truth(rng, kind)
    d = _design(kind, n=12, alpha_deg=40.0)
    u0, u180, _ = simulate_readings(d, truth, FixtureErrors(), rng)
    errors = source_errors(kind)
    est = estimate_block(d, u0, u180, weighting=weighting, errors=errors)
    p = est.params
    np.testing.assert_allclose(p.axes, truth.axes, rtol=0, atol=1e-13)
    np.testing.assert_allclose(p.scale, truth.scale, rtol=1e-13)
    bias_tol = 1e-13 * (G if kind == "accel" else EARTH_RATE)
    np.testing.assert_allclose(p.bias, truth.bias, rtol=0, atol=bias_tol)
    # a3 multiplies |n|^2: for gyros (|n| = 7e-5 rad/s) its round-off is larger.
    a3_tol = 1e-9 if kind == "accel" else 1e-2
    np.testing.assert_allclose(p.nonlinearity, truth.nonlinearity, rtol=0, atol=a3_tol)
    assert np.max(est.rms_residual) < 1e-12 * (G if kind == "accel" else EARTH_RATE)


def test_recovery_reduces_to_source_24_25_when_e3_is_zero():
    """With e3 = 0 our generalised a1, a3 are the printed (24), (25)."""
    d = _design(n=9)
    k, e, a1, a3 = 1.01, np.array([0.6, 0.8, 0.0]), 2e-3, 3e-6
    n2 = G * math.sin(d.alpha)
    q11, q14 = k * (a1 + a3 * e[1] ** 2 * n2**2), k * a3 * e[0] ** 2
    q21, q22 = k * e[1] * n2, k * e[0]
    q1 = np.array([q11, 2 * k * a3 * e[0] * e[1] * n2, k * e[2], q14])   # q15 = K a3 e3^2 = 0
    q2 = np.array([q21, q22, 0.0, 0.0])
    rec = recover_parameters(q1, q2, d)
    k_src = math.sqrt(q21**2 / (G**2 * math.sin(d.alpha) ** 2) + q22**2 + q1[2] ** 2)   # (22)
    assert rec["scale"] == pytest.approx(k_src, rel=1e-15)
    assert rec["bias"] == pytest.approx((q11 - q14 * q21**2 / q22**2) / k_src, rel=1e-12)   # (24)
    assert rec["nonlinearity"] == pytest.approx(q14 * k_src / q22**2, rel=1e-12)          # (25)


def test_printed_half_sum_system_is_rejected_as_singular(rng):
    truth = _truth(rng)
    d = _design(n=24)
    u0, u180, _ = simulate_readings(d, truth, FixtureErrors(), rng)
    with pytest.raises(ConditioningError) as exc:
        estimate_block(d, u0, u180, form="source")
    msg = str(exc.value)
    assert "half-sum system (18)" in msg and "rank 4 of 5" in msg
    assert "n1^2 + n3^2" in msg


@pytest.mark.parametrize(("n", "alpha_deg", "needle"), [
    (3, 40.0, "rank"), (4, 40.0, r"half-difference system \(20\)"), (12, 1e-4, "condition number"),
    (12, 90.0 - 1e-4, "condition number"),
])
def test_ill_conditioned_designs_are_rejected(n, alpha_deg, needle, rng):
    truth = _truth(rng)
    d = _design(n=n, alpha_deg=alpha_deg)
    u0, u180, _ = simulate_readings(d, truth, FixtureErrors(), rng)
    with pytest.raises(ConditioningError, match=needle) as exc:
        estimate_block(d, u0, u180)
    assert f"N = {n} turn angles" in str(exc.value)


def test_axis_along_spindle_rejects_nonlinearity(rng):
    # The block x axis maps to the spindle (fixture axis 2) by (10).
    truth = BlockParameters(axes=np.vstack([cone_axes(5), [1.0, 0.0, 0.0]]),
                            scale=1.0, bias=0.0, nonlinearity=0.0)
    d = _design(n=12)
    u0, u180, _ = simulate_readings(d, truth, FixtureErrors(), rng)
    with pytest.raises(ConditioningError, match=r"sensor\(s\) 6"):
        estimate_block(d, u0, u180)
    est = estimate_block(d, u0, u180, nonlinearity=False)
    np.testing.assert_allclose(est.params.axes[5], [1.0, 0.0, 0.0], atol=1e-14)


def test_reversal_cancels_rotation_about_spindle(rng):
    """theta_y (about base y = a turn-angle zero offset) cancels to first order in K, e."""
    truth = _truth(rng)
    d = _design(n=12)
    n_rot = reference_inputs(d, theta_y=10 * ARCSEC)
    axis_p = truth.axes @ d.block_to_fixture.T
    u = [truth.scale * (n_rot @ e.T + truth.bias + truth.nonlinearity * (n_rot @ e.T) ** 2)
         for e in (axis_p, axis_p @ REVERSAL.T)]
    est = estimate_block(d, u[0], u[1])
    ang = np.linalg.norm(np.cross(est.params.axes, truth.axes), axis=1)
    assert np.max(ang) < 1e-3 * 10 * ARCSEC          # second order only
    # theta^2 / 2 = 1.2e-9 is the second-order term.
    assert np.max(np.abs(est.params.scale / truth.scale - 1)) < 3e-9


@pytest.mark.parametrize(("kind", "weighting", "nonlinearity"), [
    ("accel", "ls", True), ("accel", "wls", False), ("gyro", "ls", False)])
def test_errors_over_seeds_match_predicted_covariance(kind, weighting, nonlinearity):
    """Statistical consistency: Monte Carlo errors vs the estimator's own covariance."""
    rng = np.random.default_rng(77)
    truth = _truth(rng, kind)
    if not nonlinearity:
        truth = BlockParameters(axes=truth.axes, scale=truth.scale, bias=truth.bias,
                                nonlinearity=0.0)
    d = _design(kind, n=12, alpha_deg=40.0)
    errors = source_errors(kind)
    n_trials = 300
    mc = monte_carlo(d, truth, errors, n_trials=n_trials, rng=rng,
                     nonlinearity=nonlinearity, weighting=weighting)
    cov = predicted_covariance(d, truth, errors, nonlinearity=nonlinearity,
                               weighting=weighting)
    true = np.column_stack([truth.scale, truth.axes @ d.block_to_fixture.T, truth.bias,
                            truth.nonlinearity])
    dev = mc.params - true[None]
    n_par = 6 if nonlinearity else 5
    z = dev[:, :, :n_par] / np.sqrt(np.diagonal(cov, axis1=1, axis2=2))[None, :, :n_par]
    # rms(error / sigma) near 1 per parameter and sensor: sd of the variance ratio is
    # sqrt(2 / 300) = 0.08, so 0.65..1.4 is a 4-5 sigma band.
    ratio = np.mean(z**2, axis=0)
    assert np.all(ratio > 0.65) and np.all(ratio < 1.4), ratio
    assert np.mean(z, axis=0) == pytest.approx(0.0, abs=4.5 / math.sqrt(n_trials))
    # The covariance's correlations too: whitened errors have identity covariance.
    for i in range(truth.n_sensors):
        c = cov[i][np.ix_([0, 4], [0, 4])]
        w = np.linalg.solve(np.linalg.cholesky(c), dev[:, i, [0, 4]].T)
        np.testing.assert_allclose(w @ w.T / n_trials, np.eye(2), atol=0.3)


def test_closed_form_matches_full_covariance_without_nonlinearity():
    truth = BlockParameters(axes=cone_axes(), scale=1.0, bias=0.0, nonlinearity=0.0)
    for kind, alpha in (("accel", 40.0), ("gyro", 39.0), ("accel", 60.0)):
        d = _design(kind, n=24, alpha_deg=alpha)
        errors = source_errors(kind)
        cov = predicted_covariance(d, truth, errors, nonlinearity=False)
        axis_p = truth.axes @ d.block_to_fixture.T
        cf = closed_form_accuracy(d, errors, axis_p)
        np.testing.assert_allclose(cf["bias"], cov[:, 4, 4], rtol=1e-4)
        np.testing.assert_allclose(cf["scale"], cov[:, 0, 0], rtol=1e-4)
        perp = [np.trace((np.eye(3) - np.outer(e, e)) @ c[1:4, 1:4])
                for c, e in zip(cov, axis_p, strict=True)]
        np.testing.assert_allclose(cf["align"], perp, rtol=1e-4)


def test_bias_variance_of_zero_signal_is_sigma2_over_2n():
    """(26)'s first terms: 2N independent readings average into the bias."""
    truth = BlockParameters(axes=cone_axes(), scale=1.0, bias=0.0, nonlinearity=0.0)
    d = _design(n=18)
    errors = FixtureErrors(zero_signal=1e-4)
    cov = predicted_covariance(d, truth, errors, nonlinearity=False)
    np.testing.assert_allclose(cov[:, 4, 4], 1e-8 / 36, rtol=1e-9)


def test_optimal_alpha_for_the_source_conditions():
    a_acc = [math.degrees(optimal_alpha(source_errors("accel"), n)) for n in (12, 24, 36)]
    a_gyr = [math.degrees(optimal_alpha(source_errors("gyro"), n, kind="gyro",
                                        latitude=math.radians(55.75))) for n in (12, 24, 36)]
    assert all(abs(a - 40.0) < 0.5 for a in a_acc), a_acc
    assert all(abs(a - 39.0) < 0.7 for a in a_gyr), a_gyr
    # Limits of (7): pure tilt errors -> tan^4 = 1/2; pure theta_y -> alpha -> 0.
    e = FixtureErrors(delta_alpha=1.0)
    assert math.tan(optimal_alpha(e, 10)) ** 4 == pytest.approx(0.5)
    with pytest.raises(ValueError, match="non-zero"):
        optimal_alpha(FixtureErrors(), 10)


def test_quantile_95():
    assert quantile_95("scalar", [4.0]) == pytest.approx(2.0 * 1.959964, rel=1e-6)
    assert quantile_95("angle", [[1.0, 1.0]]) == pytest.approx(math.sqrt(-2 * math.log(0.05)),
                                                               rel=1e-6)
    # A 2-D error with one zero eigenvalue is a scalar Gaussian.
    assert quantile_95("angle", [[0.0, 9.0]]) == pytest.approx(3 * 1.959964, rel=1e-4)


def test_solve_ls_weighted_matches_scaled_rows(rng):
    b = rng.normal(size=(20, 3))
    u = rng.normal(size=20)
    w = rng.uniform(0.5, 2.0, 20)
    s = solve_ls(b, u, weights=w)
    ref = np.linalg.lstsq(b * np.sqrt(w)[:, None], u * np.sqrt(w), rcond=None)[0]
    np.testing.assert_allclose(s.coef, ref, rtol=1e-12)
    np.testing.assert_allclose(s.normal_inverse, np.linalg.inv(b.T @ (w[:, None] * b)),
                               rtol=1e-10)
    with pytest.raises(ValueError, match="positive"):
        solve_ls(b, u, weights=-w)
