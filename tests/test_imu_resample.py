"""Tests of vgrav.pipeline.preprocess.imu_resample against closed forms, quadrature and GTSAM."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from vgrav.pipeline.preprocess.imu_resample import (
    increments_to_gtsam_rates,
    rates_to_increments,
    resample_increments,
    so3_left_jacobian_coefficients,
)

H = 0.005  # 200 Hz


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _constant_rate_closed_form(w, f, T):
    """Exact start-frame rotation, velocity and position increments for constant w, f."""
    a = np.linalg.norm(w)
    K = _skew(w)
    rot = Rotation.from_rotvec(w * T).as_matrix()
    J = T * np.eye(3) + (1 - np.cos(a * T)) / a**2 * K + (a * T - np.sin(a * T)) / a**3 * K @ K
    P = (T**2 / 2 * np.eye(3) + (T - np.sin(a * T) / a) / a**2 * K
         + (a * T**2 / 2 - (1 - np.cos(a * T)) / a) / a**3 * K @ K)
    return rot, J @ f, P @ f


def _constant_increments(w, f, n, h=H, t0=0.0):
    t = t0 + np.arange(n + 1) * h
    th = np.tile(w * h, (n + 1, 1))
    dv = np.tile(f * h, (n + 1, 1))
    th[0] = dv[0] = 0.0
    return t, th, dv


def test_constant_rate_and_force_match_closed_form():
    # Large rates (21 deg/s) so that every neglected term would show.
    w = np.array([0.1, -0.2, 0.3])
    f = np.array([1.0, 2.0, -9.8])
    t, th, dv = _constant_increments(w, f, 400)
    r = resample_increments(t, th, dv, factor=20)
    assert len(r) == 20 and r.valid.all() and np.all(r.n_sub == 20)
    np.testing.assert_allclose(r.t_start, t[:-1:20], atol=1e-12)
    np.testing.assert_allclose(r.dt, 0.1, atol=1e-12)
    rot, dvel, dpos = _constant_rate_closed_form(w, f, 0.1)
    err_rot = (Rotation.from_rotvec(r.dtheta_b) * Rotation.from_matrix(rot).inv()).magnitude()
    assert err_rot.max() < 1e-14
    assert np.abs(r.dvel_b - dvel).max() < 1e-13  # m/s, against |dvel| ~ 1
    assert np.abs(r.dpos_b - dpos).max() < 1e-14  # m


def test_gtsam_preintegration_is_exact_with_start_referred_increments():
    """GTSAM integrating the 10 Hz intervals over 2 s reproduces the closed form."""
    w = np.array([0.05, 0.02, -0.1])
    f = np.array([0.3, -0.1, -9.81])
    t, th, dv = _constant_increments(w, f, 400)
    r = resample_increments(t, th, dv, factor=20)
    params = gtsam.PreintegrationParams(np.zeros(3))
    params.setAccelerometerCovariance(np.eye(3) * 1e-8)
    params.setGyroscopeCovariance(np.eye(3) * 1e-8)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    acc, omega = increments_to_gtsam_rates(r.dtheta_b, r.dvel_b, r.dt, start_referred=True)
    for a_k, w_k, dt_k in zip(acc, omega, r.dt, strict=True):
        pim.integrateMeasurement(a_k, w_k, dt_k)
    rot, dvel, _ = _constant_rate_closed_form(w, f, 2.0)
    assert np.abs(pim.deltaRij().matrix() - rot).max() < 1e-12
    assert np.abs(pim.deltaVij() - dvel).max() < 1e-11

    # The same with raw 200 Hz increments through the single-interval conversion.
    pim.resetIntegration()
    acc, omega = increments_to_gtsam_rates(th[1:], dv[1:], np.diff(t))
    for a_k, w_k in zip(acc, omega, strict=True):
        pim.integrateMeasurement(a_k, w_k, H)
    assert np.abs(pim.deltaVij() - dvel).max() < 1e-11
    # Without the rotation compensation the error is 0.5 w x f dt per step: clearly visible.
    pim.resetIntegration()
    for a_k, w_k in zip(dv[1:] / H, th[1:] / H, strict=True):
        pim.integrateMeasurement(a_k, w_k, H)
    assert np.abs(pim.deltaVij() - dvel).max() > 1e-4


def _coning_attitude(t, omega_c, alpha):
    """R_rb(t) = Rz(W t) Rx(alpha) Rz(-W t): the body axis cones about the reference z axis."""
    return (Rotation.from_euler("z", omega_c * t) * Rotation.from_euler("x", alpha)
            * Rotation.from_euler("z", -omega_c * t))


def _coning_increments(t, omega_c, alpha, f_ref):
    """Exact IMU increments of the coning motion with a constant specific force f_ref = [0,0,fz].

    Body rate omega_b = W (R^T e_z - e_z) = W [-sin a sin Wt, sin a cos Wt, cos a - 1];
    f_b = R^T f_ref = fz R^T e_z, both integrated analytically over each sample interval.
    """
    s, c = np.sin(alpha), np.cos(alpha)
    t0, t1 = t[:-1], t[1:]
    int_rtez = np.column_stack([s * (np.cos(omega_c * t1) - np.cos(omega_c * t0)) / omega_c,
                                s * (np.sin(omega_c * t1) - np.sin(omega_c * t0)) / omega_c,
                                c * (t1 - t0)])
    th = omega_c * (int_rtez - np.column_stack([0 * t0, 0 * t0, t1 - t0]))
    dv = f_ref[2] * int_rtez
    return (np.vstack([np.zeros(3), th]), np.vstack([np.zeros(3), dv]))


@pytest.mark.parametrize("second_order", [True, False])
def test_coning_motion(second_order):
    omega_c, alpha = 2 * np.pi * 1.0, np.radians(1.0)  # 1 Hz coning of 1 deg half-angle
    f_ref = np.array([0.0, 0.0, -9.81])
    t = np.arange(2001) * H  # 10 s
    th, dv = _coning_increments(t, omega_c, alpha, f_ref)
    r = resample_increments(t, th, dv, factor=20, second_order=second_order)
    # Accumulate the 10 Hz intervals (as a consumer would) and compare with the truth.
    att = _coning_attitude(t[0], omega_c, alpha)
    vel_ref = np.zeros(3)
    rot_err = []
    vel_err = []
    for k in range(len(r)):
        vel_ref = vel_ref + att.apply(r.dvel_b[k])
        att = att * Rotation.from_rotvec(r.dtheta_b[k])
        truth = _coning_attitude(r.t_end[k], omega_c, alpha)
        rot_err.append((truth.inv() * att).magnitude())
        vel_err.append(np.linalg.norm(vel_ref - f_ref * (r.t_end[k] - t[0])))
    drift = rot_err[-1]
    # Classical coning drift of the uncorrected algorithm: W a^2/2 (1 - sin(Wh)/(Wh)) per second.
    classic = omega_c * alpha**2 / 2 * (1 - np.sin(omega_c * H) / (omega_c * H)) * 10.0
    if second_order:
        # Corrected: 4th-order residual, at least 1000 times below the classical drift.
        assert drift < 1e-3 * classic
        # Velocity: a bounded third-order oscillation (6e-8 m/s), no rectified drift.
        assert max(vel_err) < 1.5e-7  # m/s over 10 s
    else:
        assert drift == pytest.approx(classic, rel=0.05)
        assert max(vel_err) > 1e-6


def test_sculling_motion():
    """Angular oscillation about x in phase with linear oscillation along y (sculling)."""
    omega_s, amp = 2 * np.pi * 2.0, np.radians(2.0)  # 2 Hz, 2 deg roll oscillation
    b = 1.0  # m/s^2 specific-force amplitude along body y
    T = 5.0
    t = np.arange(int(T / H) + 1) * H
    # theta_x(t) = amp sin(W t); f_b = [0, b sin(W t), 0].
    th = np.zeros((len(t), 3))
    dv = np.zeros((len(t), 3))
    th[1:, 0] = amp * (np.sin(omega_s * t[1:]) - np.sin(omega_s * t[:-1]))
    dv[1:, 1] = b * (np.cos(omega_s * t[:-1]) - np.cos(omega_s * t[1:])) / omega_s

    def f_ref(tt, axis):  # reference-frame specific force: Rx(theta) [0, b sin Wt, 0]
        ang = amp * np.sin(omega_s * tt)
        fy = b * np.sin(omega_s * tt)
        return fy * (np.cos(ang) if axis == 1 else np.sin(ang))

    truth = np.array([0.0] + [quad(f_ref, 0.0, T, args=(ax,), limit=400, epsabs=1e-12,
                                   epsrel=1e-12)[0] for ax in (1, 2)])
    # The rectified sculling velocity along z: b amp / 2 * T to first order.
    assert truth[2] == pytest.approx(b * amp / 2 * T, rel=1e-3)

    def accumulate(res):
        att = Rotation.identity()
        v = np.zeros(3)
        for k in range(len(res)):
            v = v + att.apply(res.dvel_b[k])
            att = att * Rotation.from_rotvec(res.dtheta_b[k])
        return v

    err2 = np.abs(accumulate(resample_increments(t, th, dv, factor=20)) - truth).max()
    err1 = np.abs(accumulate(resample_increments(t, th, dv, factor=20, second_order=False))
                  - truth).max()
    # Measured: 1.0e-7 m/s with the corrections, 5.7e-5 without, after 5 s (rectified 0.087).
    assert err2 < 2e-7
    assert err2 < err1 / 100


def test_gap_is_never_combined():
    w = np.array([0.01, 0.02, 0.03])
    f = np.array([0.0, 0.0, -9.8])
    t, th, dv = _constant_increments(w, f, 100)
    # Remove samples 45..54: the row at t[55] still holds one nominal increment.
    keep = np.ones(len(t), bool)
    keep[45:55] = False
    t, th, dv = t[keep], th[keep], dv[keep]
    r = resample_increments(t, th, dv, factor=20)
    assert not r.valid.all()
    np.testing.assert_allclose(r.gaps, [[t[44], t[45]]])
    # Tiling without overlap.
    np.testing.assert_allclose(r.t_start[1:], r.t_end[:-1])
    assert r.t_start[0] == t[0] and r.t_end[-1] == t[-1]
    # Valid intervals contain only nominal sub-intervals: 20, 20, 4 (partial), gap, 20, 20, 5
    assert list(r.n_sub) == [20, 20, 4, 0, 20, 20, 5]
    assert np.all(np.isnan(r.dvel_b[~r.valid]))
    # The partial interval is still exact.
    _, dvel, _ = _constant_rate_closed_form(w, f, 4 * H)
    np.testing.assert_allclose(r.dvel_b[2], dvel, atol=1e-14)
    np.testing.assert_allclose(r.dtheta_b[2], w * 4 * H, atol=1e-16)


def test_rates_to_increments_roundtrip():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.004, 0.006, 50))
    gyro = rng.normal(size=(50, 3))
    accel = rng.normal(size=(50, 3))
    th, dv = rates_to_increments(t, gyro, accel)
    assert np.all(th[0] == 0) and np.all(dv[0] == 0)
    np.testing.assert_allclose(th[1:], gyro[1:] * np.diff(t)[:, None])
    np.testing.assert_allclose(dv[1:], accel[1:] * np.diff(t)[:, None])


def test_jacobian_coefficients_against_quadrature():
    """c1, c2, d2 as integrals of the rotation's matrix coefficients, across the series switch."""
    a = np.array([1e-6, 0.01, 0.0499999, 0.0500001, 0.3, 2.0])
    c1, c2, d1, d2 = so3_left_jacobian_coefficients(a)
    np.testing.assert_array_equal(c2, d1)
    for k, ak in enumerate(a):
        def one_minus_cos(s, ak=ak):  # (1 - cos(s a)) / a^2 without cancellation
            return 2.0 * np.sin(0.5 * s * ak) ** 2 / ak**2
        q1 = quad(lambda s, ak=ak: np.sin(s * ak) / ak, 0, 1, epsabs=0, epsrel=1e-13)[0]
        q2 = quad(one_minus_cos, 0, 1, epsabs=0, epsrel=1e-13)[0]
        q3 = quad(lambda s: (1 - s) * one_minus_cos(s), 0, 1, epsabs=0, epsrel=1e-13)[0]
        assert c1[k] == pytest.approx(q1, rel=1e-13)
        assert c2[k] == pytest.approx(q2, rel=1e-12)
        assert d2[k] == pytest.approx(q3, rel=1e-11)


def test_bad_input_is_rejected():
    t = np.array([0.0, 0.01, 0.01, 0.02])
    z = np.zeros((4, 3))
    with pytest.raises(ValueError, match="strictly increasing"):
        resample_increments(t, z, z, factor=2)
    with pytest.raises(ValueError, match="factor"):
        resample_increments(np.arange(4.0), z, z, factor=0)
    with pytest.raises(ValueError, match="shape"):
        resample_increments(np.arange(4.0), z[:, :2], z, factor=2)
