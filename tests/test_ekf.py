"""Error-state EKF and RTS smoother (pipeline/preprocess/ekf/).

Static cases with exact synthetic increments of a body at rest on the rotating Earth (the
accelerometer bias must come back from the zero-velocity updates with the least-squares
precision of a velocity ramp), the smoother against a batch least-squares solution of a linear
Gaussian system, and the covariance consistency on a short simulated survey.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from vgrav.factors.earth.ellipsoids import MGAL, get_ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_enu, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.earth.rotations import rot_e_ned, rot_nb_from_euler
from vgrav.pipeline.preprocess.ekf.config import STATE_SLICES, EkfConfig
from vgrav.pipeline.preprocess.ekf.linalg import _exp_so3, _matmul_into, _matmul_t_into, _solve_into
from vgrav.pipeline.preprocess.ekf.models import _scalar_update, _taylor_phi_q
from vgrav.pipeline.preprocess.ekf.run import run_ekf
from vgrav.pipeline.preprocess.ekf.smoother import _smoother_kernel
from vgrav.pipeline.preprocess.imu_resample import Resampled

LAT, LON, H = 45.0, 10.0, -30.0
DT = 0.1


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _aiding(n_fields=None, **data):
    return SimpleNamespace(key_index=np.zeros(0, int), dt=np.zeros(0), t=np.zeros(0),
                           data=data, n_rejected=0)


def _static_case(rng, *, duration=600.0, accel_bias=(3e-4, -2e-4, 5e-4), depth=True,
                 instability=1e-3):
    """A body at rest at (LAT, LON, H) with exact increments plus a constant accelerometer bias.

    Returns (prep, survey) namespaces with what :func:`run_ekf` reads.
    """
    ell = get_ellipsoid("WGS84")
    r_e = geodetic_to_ecef(np.array([LAT]), np.array([LON]), np.array([H]), ell)[0]
    rot_eb = rot_e_ned(np.array([LAT]), np.array([LON]))[0] @ rot_nb_from_euler(1.0, -2.0, 60.0)
    w_b = rot_eb.T @ np.array([0.0, 0.0, ell.omega])
    f_b = rot_eb.T @ -normal_gravity_ecef(r_e, ell, centrifugal=True) + np.asarray(accel_bias)
    x = w_b * DT
    a = np.linalg.norm(x)
    k = _skew(x)
    jac = np.eye(3) + (1 - math.cos(a)) / a**2 * k + (a - math.sin(a)) / a**3 * k @ k
    n = round(duration / DT)
    t_b = np.arange(n + 1) * DT
    imu = Resampled(t_start=t_b[:-1], t_end=t_b[1:], dtheta_b=np.tile(x, (n, 1)),
                    dvel_b=np.tile(jac @ f_b * DT, (n, 1)),
                    dpos_b=np.tile((0.5 * np.eye(3) + k / 6.0) @ f_b * DT**2, (n, 1)),
                    valid=np.ones(n, bool), n_sub=np.ones(n, int), nominal_dt=DT)
    t_key = t_b[::10]
    n_key = t_key.size
    sample_interval = np.minimum(np.arange(n) // 10, n_key - 2)
    traj = SimpleNamespace(pos_e=np.tile(r_e, (n_key, 1)), vel_e=np.zeros((n_key, 3)),
                           rot_eb=np.tile(rot_eb, (n_key, 1, 1)))
    if depth:
        h_meas = H + rng.normal(0.0, 0.01, n_key)
        dep = SimpleNamespace(key_index=np.arange(n_key), dt=np.zeros(n_key), t=t_key.copy(),
                              data={"h_measured": h_meas, "depth": -h_meas,
                                    "sigma": np.full(n_key, 0.01), "lever_arm_b": np.zeros(3)})
    else:
        dep = _aiding(h_measured=np.zeros(0), depth=np.zeros(0), sigma=np.zeros(0),
                      lever_arm_b=np.zeros(3))
    dvl = _aiding(vel_d=np.zeros((0, 3)), sigma=np.zeros((0, 3)), rate_eb_b=np.zeros((0, 3)),
                  rot_bd=np.eye(3), lever_arm_b=np.zeros(3))
    gnss = _aiding(pos_e=np.zeros((0, 3)), lat=np.zeros(0), lon=np.zeros(0),
                   sigma_enu=np.zeros((0, 3)), lever_arm_b=np.zeros(3))
    prep = SimpleNamespace(
        ellipsoid=ell, t_key=t_key, trajectory=traj, imu=imu, sample_interval=sample_interval,
        tide_up_interval=np.zeros(n_key - 1), depth=dep, dvl=dvl, gnss=gnss,
        stationary=pd.DataFrame({"t_start": [0.0], "t_end": [t_key[-1]], "source": ["imu"]}),
        alignment=SimpleNamespace(sigma_heading=0.1),
        lines=pd.DataFrame({"line_id": ["S"], "t_start": [0.0], "t_end": [t_key[-1]],
                            "kind": ["tack"]}),
        key_line=np.full(n_key, "S"))
    imu_cfg = SimpleNamespace(accel_vrw=1.0, gyro_arw=0.002, accel_bias_sigma=100.0,
                              accel_bias_instability=instability, accel_bias_time=3600.0,
                              accel_bias_random_walk=0.0, gyro_bias_sigma=0.01,
                              gyro_bias_instability=1e-6, gyro_bias_time=3600.0,
                              gyro_bias_random_walk=0.0)
    survey = SimpleNamespace(config=SimpleNamespace(
        survey=SimpleNamespace(sea_surface_height=0.0, water_density=1027.0,
                               reference_depth=30.0),
        imu=imu_cfg, dvl=SimpleNamespace(scale_sigma=0.001), gravity_ties=()))
    return prep, survey, rot_eb


def _up_body(prep, rot_eb):
    up_e = geodetic_to_ecef(np.array([LAT]), np.array([LON]), np.array([1.0]), prep.ellipsoid)[0] \
        - geodetic_to_ecef(np.array([LAT]), np.array([LON]), np.array([0.0]), prep.ellipsoid)[0]
    return rot_eb.T @ up_e


def test_static_zupt_and_depth_recover_vertical_accel_bias(rng):
    bias = np.array([3e-4, -2e-4, 5e-4])
    prep, survey, rot_eb = _static_case(rng, accel_bias=bias, depth=True)
    nav = run_ekf(prep, survey, EkfConfig(gravity_states=False))
    sl = STATE_SLICES["accel_bias"]
    # at rest the vertical specific-force error is observable; horizontally the bias and the
    # tilt are one (a single orientation): compare the component along the vertical
    up_b = _up_body(prep, rot_eb)
    err = nav.accel_bias[0] @ up_b - bias @ up_b
    sigma_up = math.sqrt(up_b @ nav.cov[0][sl, sl] @ up_b)
    # Cramer-Rao floor: the mean of T seconds of white accelerometer noise (VRW 1 mGal/sqrt(Hz))
    floor = 1.0 * MGAL / math.sqrt(prep.t_key[-1])
    assert floor * 0.99 < sigma_up < 3.0 * floor, (sigma_up, floor)
    assert abs(err) < 4.0 * sigma_up, (err, sigma_up)
    assert abs(err) < 0.2 * MGAL
    # the navigation stays put: height within millimetres, velocity within the ZUPT noise
    up = ecef_to_enu(nav.pos_e - prep.trajectory.pos_e, np.full(prep.t_key.size, LAT),
                     np.full(prep.t_key.size, LON))[:, 2]
    assert np.sqrt(np.mean(up**2)) < 0.01
    assert np.max(np.abs(nav.vel_e)) < 3e-3


def test_static_without_depth_bias_trades_with_height_through_the_gradient(rng):
    """Without a height sensor an accelerometer bias and a height error are one: the filter's
    estimate must satisfy b_up_error = dgamma_up/dh * h_error (about 3.1e-6 s^-2)."""
    bias = np.array([3e-4, -2e-4, 5e-4])
    prep, survey, rot_eb = _static_case(rng, accel_bias=bias, depth=False)
    nav = run_ekf(prep, survey, EkfConfig(gravity_states=False))
    up_b = _up_body(prep, rot_eb)
    err_b = nav.accel_bias[-1] @ up_b - bias @ up_b
    dh = ecef_to_enu(nav.pos_e[-1:] - prep.trajectory.pos_e[-1:], np.array([LAT]),
                     np.array([LON]))[0, 2]
    from vgrav.factors.earth.normal_gravity import normal_gravity_enu

    g1 = normal_gravity_enu(LAT, LON, H + 1.0, prep.ellipsoid)[2]
    g0 = normal_gravity_enu(LAT, LON, H - 1.0, prep.ellipsoid)[2]
    gzz = (g1 - g0) / 2.0
    assert 3.0e-6 < gzz < 3.2e-6
    assert abs(err_b - gzz * dh) < 0.05 * MGAL, (err_b, gzz * dh)


def test_smoother_reduces_variance(rng):
    prep, survey, _ = _static_case(rng, depth=True)
    nav = run_ekf(prep, survey, EkfConfig(gravity_states=False))
    var_s = np.diagonal(nav.cov, axis1=1, axis2=2)
    var_f = nav.var_filtered
    # the smoother never increases a variance and equals the filter at the end ...
    assert np.all(var_s <= var_f * (1 + 1e-6) + 1e-30)
    np.testing.assert_allclose(var_s[-1], var_f[-1], rtol=1e-9)
    # ... and at the start knows the constant vertical bias about as well as the filter at the
    # end (the random walk of the bias is small over 10 minutes)
    sl = STATE_SLICES["accel_bias"]
    assert var_s[0, sl.start + 2] < 0.01 * var_f[0, sl.start + 2]
    assert var_s[0, sl.start + 2] < 2.0 * var_f[-1, sl.start + 2]


def test_loop_linear_algebra_matches_numpy(rng):
    """The explicit-loop helpers of the kernels against numpy/scipy on random sparse matrices."""
    from scipy.spatial.transform import Rotation

    n = 25
    a = rng.normal(size=(n, n)) * (rng.random((n, n)) < 0.3)  # sparse, as the transitions
    b = rng.normal(size=(n, n))
    out = np.empty((n, n))
    _matmul_into(a, b, out)
    np.testing.assert_allclose(out, a @ b, rtol=1e-13, atol=1e-13)
    _matmul_t_into(b, a, out)
    np.testing.assert_allclose(out, b @ a.T, rtol=1e-13, atol=1e-13)
    # LU with partial pivoting: a zero leading pivot must be swapped away
    m = rng.normal(size=(n, n)) + n * np.eye(n)
    m[0, 0] = 0.0
    x = np.empty((n, 7))
    rhs = rng.normal(size=(n, 7))
    _solve_into(m, rhs, x)
    np.testing.assert_allclose(x, np.linalg.solve(m, rhs), rtol=1e-11, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        _solve_into(np.zeros((n, n)), rhs, x)
    for phi in (np.array([0.3, -1.2, 0.7]), np.array([1e-9, 2e-9, -1e-9])):
        np.testing.assert_allclose(_exp_so3(phi), Rotation.from_rotvec(phi).as_matrix(),
                                   rtol=0, atol=1e-15)
    # transition series and Van Loan noise against their matrix formulas
    F = a * 0.01
    qc = rng.random(n)
    dt = 0.7
    phi, q = _taylor_phi_q(F, qc, dt)
    Fd = F * dt
    np.testing.assert_allclose(phi, np.eye(n) + Fd + Fd @ Fd / 2 + Fd @ Fd @ Fd / 6,
                               rtol=1e-13, atol=1e-15)
    FQ = F @ np.diag(qc)
    np.testing.assert_allclose(
        q, np.diag(qc) * dt + (FQ + FQ.T) * dt ** 2 / 2 + FQ @ F.T * dt ** 3 / 3,
        rtol=1e-13, atol=1e-15)
    # scalar Kalman update against the textbook gain form
    P = b @ b.T + np.eye(n)
    h = np.zeros(n)
    h[[1, 4, 9]] = rng.normal(size=3)
    dx = rng.normal(size=n)
    P1, dx1 = P.copy(), dx.copy()
    s = _scalar_update(P1, dx1, h, 0.3, 2.0)
    k = P @ h / (h @ P @ h + 2.0)
    np.testing.assert_allclose(s, h @ P @ h + 2.0, rtol=1e-13)
    np.testing.assert_allclose(dx1, dx + 0.3 * k, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(P1, P - np.outer(k, h @ P), rtol=1e-12, atol=1e-12)


def test_rts_smoother_matches_batch_least_squares(rng):
    """Closed-loop RTS (corrections u_k relative to the filtered nominal) equals the batch
    posterior of a linear Gaussian constant-velocity model with noisy position rows."""
    n, q, r_var = 40, 0.05, 0.3**2
    phi = np.array([[1.0, 1.0], [0.0, 1.0]])
    Q = q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    P0 = np.diag([4.0, 1.0])
    truth = [rng.multivariate_normal(np.zeros(2), P0)]
    for _ in range(n - 1):
        truth.append(phi @ truth[-1] + rng.multivariate_normal(np.zeros(2), Q))
    z = np.array(truth)[:, 0] + rng.normal(0, math.sqrt(r_var), n)
    H = np.array([1.0, 0.0])
    # forward filter, storing what the EKF stores
    x = np.zeros(2)
    P = P0.copy()
    P_f, P_p, Phi, U, X = (np.zeros((n, 2, 2)), np.zeros((n, 2, 2)), np.zeros((n, 2, 2)),
                           np.zeros((n, 2)), np.zeros((n, 2)))
    for k in range(n):
        if k:
            x = phi @ x
            P = phi @ P @ phi.T + Q
            Phi[k] = phi
        else:
            Phi[k] = np.eye(2)
        P_p[k] = P
        S = H @ P @ H + r_var
        K = P @ H / S
        u = K * (z[k] - H @ x)
        x = x + u
        P = P - np.outer(K, H @ P)
        P_f[k], U[k], X[k] = P, u, x
    xs = _smoother_kernel(P_f, P_p, Phi, U)
    smoothed = X + xs
    # batch: minimise |x0|_P0 + sum |x_k+1 - phi x_k|_Q + sum |z - H x|_R
    m = 2 * n
    rows, rhs, w = [], [], []
    Li0 = np.linalg.cholesky(np.linalg.inv(P0)).T
    Liq = np.linalg.cholesky(np.linalg.inv(Q)).T
    A = np.zeros((2 + 2 * (n - 1) + n, m))
    b = np.zeros(A.shape[0])
    A[0:2, 0:2] = Li0
    row = 2
    for k in range(n - 1):
        A[row:row + 2, 2 * k:2 * k + 2] = -Liq @ phi
        A[row:row + 2, 2 * k + 2:2 * k + 4] = Liq
        row += 2
    for k in range(n):
        A[row, 2 * k] = 1.0 / math.sqrt(r_var)
        b[row] = z[k] / math.sqrt(r_var)
        row += 1
    del rows, rhs, w
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cov = np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(smoothed.ravel(), sol, atol=1e-9)
    np.testing.assert_allclose(P_f[:, 0, 0], np.diag(cov)[0::2], rtol=1e-8)
    np.testing.assert_allclose(P_f[:, 1, 1], np.diag(cov)[1::2], rtol=1e-8)


@pytest.fixture(scope="module")
def short_survey(tmp_path_factory):
    from vgrav.pipeline.preprocess.prepare import prepare
    from vgrav.surveys.reader import load_survey
    from vgrav.surveys.scenario import resolve_scenario
    from vgrav.surveys.simulate import simulate

    sc = resolve_scenario("demo").scaled(0.4).replace(lines={"tie_length": 330.0})
    out = tmp_path_factory.mktemp("ekf") / "survey"
    simulate(sc, out)
    survey = load_survey(out)
    return out, survey, prepare(survey)


def test_covariance_consistent_on_simulated_survey(short_survey):
    folder, survey, prep = short_survey
    nav = run_ekf(prep, survey)
    tr = pd.read_csv(folder / "truth" / "trajectory.csv")
    lat = np.interp(nav.t, tr.t, tr.lat)
    lon = np.interp(nav.t, tr.t, tr.lon)
    h = np.interp(nav.t, tr.t, tr.h)
    d_enu = ecef_to_enu(nav.pos_e - geodetic_to_ecef(lat, lon, h, prep.ellipsoid), lat, lon)
    sl = STATE_SLICES["position"]
    from vgrav.factors.earth.geodesy import enu_to_ecef_matrix

    rot = enu_to_ecef_matrix(lat, lon)
    cov_enu = np.einsum("nji,njk,nkl->nil", rot, nav.cov[:, sl, sl], rot)
    z = d_enu / np.sqrt(np.diagonal(cov_enu, axis1=1, axis2=2))
    z_h = np.sqrt(np.mean(z[:, :2] ** 2))
    # measured: horizontal 0.3 m rms at rms(z) 0.7; the up channel a few mm
    assert np.sqrt(np.mean(np.sum(d_enu[:, :2] ** 2, axis=1))) < 1.0
    assert 0.3 < z_h < 2.0, z_h
    assert np.sqrt(np.mean(d_enu[:, 2] ** 2)) < 0.05
    # DVL scale within 3 sigma of the truth
    ts = pd.read_csv(folder / "truth" / "sensors.csv")
    i_s = STATE_SLICES["dvl_scale"].start
    s_sig = math.sqrt(nav.cov[-1, i_s, i_s])
    assert abs(1.0 + nav.dvl_scale[-1] - ts.dvl_scale.iloc[0]) < 3.0 * s_sig
    # innovations are white-ish at their predicted level
    for name in ("dvl", "gnss"):
        inn = nav.innovations[name]
        zz = (inn["innovation"] / inn["sigma"])[~inn["rejected"]]
        assert 0.7 < np.sqrt(np.nanmean(zz**2)) < 1.5, name
