"""Numerical-Jacobian tests of every vgrav factor family at a generic point.

Generic: non-trivial rotations, non-zero biases, velocities, knots, sources, sea levels and
scale errors, positions at an arbitrary latitude and below the sea surface. Each analytic
Jacobian block is compared with central differences taken through GTSAM's own ``retract`` of
the variable.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pyproj
import pytest

from vgrav.factors.batch import RobustLoss
from vgrav.factors.bias_model import bias_chain_family, bias_initial_family
from vgrav.factors.depth_factor import depth_family
from vgrav.factors.dvl_factor import dvl_family
from vgrav.factors.earth.ellipsoids import ARCSEC, get_ellipsoid
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.field_sources import N_LEVEL, SourceLayer, level_basis, source_kernel
from vgrav.factors.gap_factor import gap_position_family
from vgrav.factors.gnss_factor import gnss_family
from vgrav.factors.grid import MapGrid
from vgrav.factors.knot_factor import knot_gravitation_family, knot_source_families, place_knots
from vgrav.factors.sea_level import SeaLevelModel, sea_level_families
from vgrav.factors.state import A, B, C, Estimate, F, G, L, M, Q, S, V, W, X
from vgrav.factors.state import K as KS
from vgrav.factors.tie_factor import deflection_tie_family, gravity_tie_family
from vgrav.pipeline.joint.field_prior import bias_covariance

ELL = get_ellipsoid("PZ-90.11")
K = 4
LAT0, LON0 = 59.7, 29.3


def _grid():
    crs = pyproj.CRS.from_epsg(32635)
    tr = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    x, y = tr.transform(LON0, LAT0)
    return MapGrid(crs, x0=x - 600.0, y0=y - 500.0, spacing=250.0, nx=6, ny=5)


@pytest.fixture
def problem():
    rng = np.random.default_rng(7)
    grid = _grid()
    lat = LAT0 + rng.uniform(-0.002, 0.002, K)
    lon = LON0 + rng.uniform(-0.004, 0.004, K)
    h = -300.0 + rng.uniform(-5, 5, K)
    pos = geodetic_to_ecef(lat, lon, h, ELL)
    values = gtsam.Values()
    for k in range(K):
        rot = gtsam.Rot3.Expmap(rng.normal(size=3))
        values.insert(X(k), gtsam.Pose3(rot, pos[k]))
        values.insert(V(k), rng.normal(size=3))
        values.insert(B(k), gtsam.imuBias.ConstantBias(rng.normal(size=3) * 1e-3,
                                                       rng.normal(size=3) * 1e-5))
    gam = normal_gravity_ecef(0.5 * (pos[:-1] + pos[1:]), ELL, centrifugal=False)
    for k in range(K - 1):
        values.insert(G(k), gam[k] + rng.normal(size=3) * 3e-4)
    for i in range(K):
        values.insert(F(i), rng.normal(size=3) * 20.0)
    values.insert(Q(0), rng.normal(size=_layer().n) * 5.0)
    values.insert(L(0), rng.normal(size=N_LEVEL) * 10.0)
    for i in range(3):
        values.insert(W(i), np.array([0.3, 2e-5]) * rng.normal(size=2))
    values.insert(KS(0), rng.normal(size=9) * 3e-5)  # accel scale errors, misalignments
    values.insert(M(0), rng.normal(size=9) * 1e-4)  # gyro scale errors and misalignments
    values.insert(S(0), np.array([0.003]))
    values.insert(A(0), np.array([0.004, -0.006, 0.009]))
    values.insert(C(0), rng.normal(size=12) * 1e-4)
    return grid, values, rng


def _estimate(values, grid):
    return Estimate.from_values(values, n_key=K, grav_index=np.arange(K - 1))


def _check(family, values, grid, *, rtol=1e-5, atol=1e-7):
    est = _estimate(values, grid)
    lin = family.evaluate(est)
    for slot in range(family.keys.shape[1]):
        for i in range(family.size):
            key = int(family.keys[i, slot])
            dim = values.dim() and _dim_of(values, key)
            num = np.zeros((lin.residual.shape[1], dim))
            for j in range(dim):
                eps = _step(key, dim)
                d = np.zeros(dim)
                d[j] = eps
                rp = _residual_at(family, values, grid, key, d)[i]
                rm = _residual_at(family, values, grid, key, -d)[i]
                num[:, j] = (rp - rm) / (2 * eps)
            np.testing.assert_allclose(lin.jacobians[slot][i], num, rtol=rtol, atol=atol,
                                       err_msg=f"{family.name} slot {slot} row {i}")


def _dim_of(values, key):
    delta = values.zeroVectors()
    return delta.at(key).size


def _step(key, dim):
    char = chr(gtsam.Symbol(key).chr())
    # ECEF coordinates are ~6.4e6 m: steps must be large enough for the rounding of p + dp
    return {"x": 1e-3, "v": 1e-3, "b": 1e-6, "g": 1e-6, "f": 1e-2, "q": 1e-2, "l": 1e-2,
            "w": 1e-4, "k": 1e-7, "m": 1e-7, "s": 1e-5, "c": 1e-6, "a": 1e-5}[char]


def _residual_at(family, values, grid, key, d):
    delta = gtsam.VectorValues()
    delta.insert(key, d)
    moved = values.retract(delta)
    return family.evaluate(_estimate(moved, grid)).residual


def _layer():
    grid = _grid()
    x, y = grid.to_xy(np.array([LON0]), np.array([LAT0]))
    return SourceLayer.build(grid, np.r_[x, x + 250.0], np.r_[y, y], -300.0,
                             [(250.0, 250.0), (500.0, 600.0)], margin_factor=0.2,
                             origin_lonlat=(LON0, LAT0), origin_h=-300.0, ellipsoid=ELL)


def test_knot_source_factor(problem):
    grid, values, rng = problem
    est = _estimate(values, grid)
    knots = place_knots(np.arange(K) * 10.0, est.pos_e, 120.0)
    layer = _layer()
    kernel = source_kernel(knots.pos_e[:K], layer)
    sigma = np.abs(rng.normal(size=(K, 3))) + 0.5
    knots = dataclasses.replace(knots, s=knots.s[:K], pos_e=knots.pos_e[:K])
    basis = level_basis(knots.pos_e[:K], layer)
    for fam in knot_source_families(knots, kernel, basis, sigma, 150.0):
        _check(fam, values, grid, rtol=1e-6, atol=1e-6)


def test_knot_gravitation_factor(problem):
    grid, values, rng = problem
    est = _estimate(values, grid)
    t_key = np.arange(K) * 10.0
    knots = place_knots(t_key, est.pos_e, 900.0)
    knots = dataclasses.replace(knots, s=np.arange(K) * 900.0,
                                pos_e=np.repeat(est.pos_e[:1], K, axis=0),
                                interval_knot=np.array([0, 1, 2]),
                                interval_u=np.array([0.2, 0.7, 0.4]))
    sea = SeaLevelModel(t_knot=np.array([0.0, 15.0, 30.0]), sigma=0.5, period=44714.0,
                        quality=1.0)
    rot_eo = gtsam.Rot3.Expmap(np.array([0.3, -0.2, 0.5])).matrix()
    mid = 0.5 * (t_key[:-1] + t_key[1:])
    for sea_level in (None, sea):
        fam = knot_gravitation_family(ELL, knots, rot_eo, np.arange(K - 1), mid,
                                      np.full(K - 1, 10.0), rng.normal(size=K - 1) * 1e-6,
                                      np.array([2.0, 1.5, 0.8]), 4.3e-6, 1e-6,
                                      sea_level=sea_level)
        _check(fam, values, grid, rtol=1e-4, atol=1e-4)


def test_reference_field_factor(problem):
    from vgrav.factors.reference_factor import reference_field_families

    grid, values, rng = problem
    layer = _layer()
    n = 5
    pts = geodetic_to_ecef(LAT0 + rng.uniform(-0.002, 0.002, n),
                           LON0 + rng.uniform(-0.003, 0.003, n), np.full(n, -300.0), ELL)
    observed = rng.normal(size=(n, 3)) * 10
    observed[1, 0] = np.nan  # a component not given at a point
    sigma = np.abs(rng.normal(size=(n, 3))) + 1.0
    fams = reference_field_families(source_kernel(pts, layer), level_basis(pts, layer),
                                    rng.normal(size=(n, 3)), observed, sigma,
                                    rng.uniform(0, 2000, size=(n, 2)), 800.0)
    assert [f.name for f in fams] == ["reference_up", "reference_north", "reference_east"]
    assert fams[2].evaluate(_estimate(values, grid)).residual.shape == (1, n - 1)
    for fam in fams:
        _check(fam, values, grid, rtol=1e-6, atol=1e-6)


def test_sea_level_factor(problem):
    grid, values, _rng = problem
    sea = SeaLevelModel(t_knot=np.array([0.0, 600.0, 1200.0]), sigma=0.5, period=44714.0,
                        quality=1.0)
    for fam in sea_level_families(sea):
        _check(fam, values, grid, rtol=1e-6, atol=1e-6)


def test_sea_level_rows_are_white_under_the_prior():
    """Samples of the oscillator drawn from its exact discretisation whiten to unit variance."""
    rng = np.random.default_rng(3)
    sea = SeaLevelModel.covering(0.0, 6.0e4, step=600.0, sigma=0.7, period=44714.0,
                                 quality=1.5)
    phi, qd = sea.transition()
    x = np.zeros((sea.n, 2))
    x[0] = np.linalg.cholesky(sea.stationary()) @ rng.normal(size=2)
    for i in range(1, sea.n):
        x[i] = phi @ x[i - 1] + np.linalg.cholesky(qd) @ rng.normal(size=2)
    est = Estimate(rot_eb=np.zeros((0, 3, 3)), pos_e=np.zeros((0, 3)), vel_e=np.zeros((0, 3)),
                   bias=np.zeros((0, 6)), grav_e=np.zeros((0, 3)), sea_level=x)
    r = np.concatenate([f.evaluate(est).residual.ravel() for f in sea_level_families(sea)])
    assert abs(np.mean(r**2) - 1.0) < 0.15, np.mean(r**2)
    # the Hermite interpolant reproduces the knots and a linear level exactly
    i, wa, wb = sea.weights(np.array([0.0, 600.0, 900.0]))
    lin = np.column_stack([1.0 + 1e-4 * sea.t_knot, np.full(sea.n, 1e-4)])
    val = np.einsum("nk,nk->n", wa, lin[i]) + np.einsum("nk,nk->n", wb, lin[i + 1])
    np.testing.assert_allclose(val, 1.0 + 1e-4 * np.array([0.0, 600.0, 900.0]), atol=1e-12)


def test_depth_factor(problem):
    grid, values, _rng = problem
    sea = SeaLevelModel(t_knot=np.array([0.0, 15.0, 30.0]), sigma=0.5, period=44714.0,
                        quality=1.0)
    for sea_level in (None, sea):
        fam = depth_family(ELL, np.array([0, 1, 3]), np.array([0.3, -0.2, 0.1]),
                           np.array([-299.0, -301.0, -300.5]), np.array([0.01, 0.02, 0.01]),
                           np.array([0.5, -0.1, 0.2]), times=np.array([1.0, 14.0, 29.0]),
                           sea_level=sea_level)
        _check(fam, values, grid, rtol=1e-5, atol=1e-3)


def test_dvl_factor(problem):
    grid, values, rng = problem
    n = 3
    rot_bd = gtsam.Rot3.Ypr(0.7, 0.01, -0.02).matrix()
    rot_delta = np.array([gtsam.Rot3.Expmap(rng.normal(size=3) * 0.01).matrix()
                          for _ in range(n)])
    fam = dvl_family(np.array([0, 2, 3]), np.array([0.2, -0.4, 0.1]), rng.normal(size=(n, 3)),
                     np.full(n, 0.003), rot_bd, np.array([1.0, 0.1, 0.3]),
                     rng.normal(size=(n, 3)) * 0.01, rot_delta=rot_delta,
                     accel_e=rng.normal(size=(n, 3)) * 0.01)
    _check(fam, values, grid, rtol=1e-5, atol=1e-3)


def test_gnss_factor(problem):
    grid, values, rng = problem
    est = _estimate(values, grid)
    fix = est.pos_e[[1, 2]] + rng.normal(size=(2, 3)) * 3
    fam = gnss_family(np.array([1, 2]), np.array([0.4, -0.3]), fix, np.array([LAT0, LAT0]),
                      np.array([LON0, LON0]), np.array([[3.0, 3.0, 5.0], [2.0, 4.0, 6.0]]),
                      np.array([-0.5, 0.0, -0.6]))
    _check(fam, values, grid, rtol=1e-5, atol=1e-5)


def test_imu_gap_factor(problem):
    grid, values, _ = problem
    fam = gap_position_family(np.array([0, 2]), np.array([20.0, 7.5]), np.array([2.0, 0.75]))
    _check(fam, values, grid, rtol=1e-5, atol=1e-5)


def test_imu_gap_factor_is_zero_for_constant_acceleration():
    # the trapezoid is exact when the acceleration is constant across the gap
    a, v0, p0, span = np.array([0.1, -0.2, 0.05]), np.array([1.2, 0.3, -0.1]), np.zeros(3), 20.0
    v1 = v0 + a * span
    p1 = p0 + v0 * span + 0.5 * a * span ** 2
    est = Estimate(rot_eb=np.stack([np.eye(3)] * 2), pos_e=np.stack([p0, p1]),
                   vel_e=np.stack([v0, v1]), bias=np.zeros((1, 6)), grav_e=np.zeros((1, 3)))
    fam = gap_position_family(np.array([0]), np.array([span]), np.array([1.0]))
    np.testing.assert_allclose(fam.evaluate(est).residual, 0.0, atol=1e-12)


def test_gravity_tie_factor(problem):
    grid, values, rng = problem
    tide = rng.normal(size=(2, 3)) * 1e-6
    fam = gravity_tie_family(np.array([0, 1]), 9.8185, 5e-7, ELL.omega, tide)
    _check(fam, values, grid, rtol=1e-4, atol=1e-4)


def test_deflection_tie_factor(problem):
    grid, values, rng = problem
    tide = rng.normal(size=(2, 3)) * 1e-6
    fam = deflection_tie_family(np.array([0, 1]), 2.1e-5, -1.4e-5, 2.4e-6, ELL, tide)
    _check(fam, values, grid, rtol=1e-4, atol=1e-4)


def test_deflection_tie_residual_is_zero_for_the_tie_deflection():
    """Independent check of the sign convention: a gravitation vector built from (dg, xi, eta)
    by components_to_disturbance gives a zero residual."""
    from vgrav.factors.earth.disturbance import components_to_disturbance
    from vgrav.factors.earth.geodesy import enu_to_ecef_matrix
    from vgrav.factors.earth.normal_gravity import normal_gravity_enu

    pos = geodetic_to_ecef(np.array([LAT0]), np.array([LON0]), np.array([-1.0]), ELL)
    xi, eta = 3.0e-5, -2.0e-5  # rad
    gam_enu = normal_gravity_enu(np.array([LAT0]), np.array([LON0]), np.array([-1.0]), ELL)
    dgv = components_to_disturbance(np.array([12.0]), np.array([xi / ARCSEC]),
                                    np.array([eta / ARCSEC]), gam_enu)
    rot_en = enu_to_ecef_matrix(np.array([LAT0]), np.array([LON0]))
    grav = normal_gravity_ecef(pos, ELL, centrifugal=False) + np.einsum("nij,nj->ni", rot_en, dgv)
    est = Estimate(rot_eb=np.eye(3)[None], pos_e=pos, vel_e=np.zeros((1, 3)),
                   bias=np.zeros((1, 6)), grav_e=grav)
    fam = deflection_tie_family(np.array([0]), xi, eta, 1e-6, ELL, np.zeros((1, 3)))
    lin = fam.evaluate(est)
    np.testing.assert_allclose(lin.residual, 0.0, atol=1e-6)
    bad = deflection_tie_family(np.array([0]), xi + 1e-6, eta, 1e-6, ELL, np.zeros((1, 3)))
    assert abs(bad.evaluate(est).residual[0, 1] - 1.0) < 1e-3  # one sigma off in xi


def test_bias_model_factors(problem):
    grid, values, _rng = problem
    t_key = np.array([0.0, 2.0, 4.0, 7.0])
    tau = np.array([3600.0] * 3 + [1800.0] * 3)
    sigma = np.array([1e-4] * 3 + [1.5e-8] * 3)
    rw = np.array([2e-5] * 3 + [1e-9] * 3)
    force = np.array([[0.01, -0.02, -9.81], [0.03, 0.01, -9.80], [-0.2, 0.05, -9.79],
                      [0.0, 0.0, -9.81]])
    # mean angular rates of the epochs: level, in a turn, pitching (rad/s)
    rate = np.array([[1e-4, -2e-4, 3e-5], [2e-3, 1e-3, 1.05e-2], [-3e-3, 4e-3, -1e-2],
                     [5e-4, 2e-3, 1e-4]])
    for f, w in ((None, None), (force, None), (None, rate), (force, rate)):
        chain = bias_chain_family(t_key + 1e4, np.array([[0, 1], [1, 2], [2, 3]]), tau, sigma,
                                  rw, t0=1e4 - 3.0, force_b=f, rate_b=w)
        _check(chain, values, grid, rtol=1e-5, atol=1e-2)
        init = bias_initial_family(1e4 + 1.0, sigma, t0=1e4 - 3.0,
                                   force_b=None if f is None else f[0],
                                   rate_b=None if w is None else w[0])
        _check(init, values, grid, rtol=1e-5, atol=1e-2)


def test_bias_model_drift_is_referenced_to_the_first_sample():
    """Shifting every time and the reference by one constant leaves the rows unchanged."""
    tau = np.array([3600.0] * 3 + [1800.0] * 3)
    sigma = np.array([1e-4] * 3 + [1.5e-8] * 3)
    t = np.array([0.0, 60.0, 120.0, 180.0])
    pairs = np.array([[0, 1], [1, 2], [2, 3]])
    rng = np.random.default_rng(5)
    est = Estimate(rot_eb=np.zeros((0, 3, 3)), pos_e=np.zeros((0, 3)), vel_e=np.zeros((0, 3)),
                   bias=rng.normal(size=(4, 6)) * 1e-4, grav_e=np.zeros((0, 3)),
                   bias_model=rng.normal(size=12) * 1e-5)
    r0 = bias_chain_family(t, pairs, tau, sigma, t0=0.0).evaluate(est).residual
    r1 = bias_chain_family(t + 21600.0, pairs, tau, sigma, t0=21600.0).evaluate(est).residual
    np.testing.assert_allclose(r1, r0, rtol=1e-12, atol=1e-12)


def _chain_variance(t, tau, sigma, rw):
    """Prior variance of each epoch's bias (every axis) given the first, under the chain rows
    alone (c and d held at zero)."""
    n = t.size
    pairs = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    est = Estimate(rot_eb=np.zeros((0, 3, 3)), pos_e=np.zeros((0, 3)), vel_e=np.zeros((0, 3)),
                   bias=np.zeros((n, 6)), grav_e=np.zeros((0, 3)), bias_model=np.zeros(12))
    jac = bias_chain_family(t, pairs, tau, sigma, rw).evaluate(est).jacobians
    out = np.empty((n, 6))
    for a in range(6):  # one axis at a time: the rows are diagonal in the axes
        h = np.zeros((n, n))
        for k, (i, j) in enumerate(pairs):
            row = np.zeros(n)
            row[i], row[j] = jac[0][k, a, a], jac[1][k, a, a]
            h += np.outer(row, row)
        cov = np.linalg.inv(h[1:, 1:])        # the first epoch given
        out[0, a], out[1:, a] = 0.0, np.diag(cov)
    return out


def _declared_variance(t, sigma, rw, tau):
    """The declared process's variance of b(t) - b(0), and of b(t) given b(0), at times ``t``
    (from 0), from the knot fit's exact covariance of it (field_prior.bias_covariance: the walk
    from 0, the Gauss-Markov term stationary; no constant, no drift)."""
    c = bias_covariance(t, 0.0, 0.0, rw, sigma, tau)
    increment = np.diag(c) + c[0, 0] - 2.0 * c[0]
    given = np.diag(c) - (c[0] ** 2 / c[0, 0] if c[0, 0] > 0 else 0.0)
    return increment, given


def test_bias_chain_prior_is_the_declared_process():
    """The chain's prior of b(T) - b(0) is the declared process's (as the knot fit takes it),
    over 8 h of 60 s epochs: a random walk wanders as w^2 T (not within w sqrt(tau / 2) of
    c + d t), a Gauss-Markov term alone as its exact variance given b(0), and both together at
    least as the exact sum, by one epoch exactly."""
    t = np.arange(0.0, 8 * 3600.0 + 1.0, 60.0)
    tau = np.full(6, 3600.0)
    mgal, per_sqrt_h = 1e-5, 1e-5 / 60.0
    # the default survey: a 2 mGal/sqrt(h) walk and a negligible Gauss-Markov term
    s, w = 1e-3 * mgal, 2.0 * per_sqrt_h
    var = _chain_variance(t, tau, np.full(6, s), np.full(6, w))
    exact, _ = _declared_variance(t, s, w, 3600.0)
    np.testing.assert_allclose(var[-1], exact[-1], rtol=1e-6)
    # a gravimeter: Gauss-Markov only
    s = 0.2 * mgal
    var = _chain_variance(t, tau, np.full(6, s), np.zeros(6))
    _, given = _declared_variance(t, s, 0.0, 3600.0)
    np.testing.assert_allclose(var[:, 2], given, rtol=1e-9, atol=1e-30)
    # both, the walk dominant: one epoch exact, T at least the exact sum and at most the walk
    # with the Gauss-Markov's increments as white ones
    s, w = 0.5 * mgal, 10.0 * per_sqrt_h
    var = _chain_variance(t, tau, np.full(6, s), np.full(6, w))
    exact, _ = _declared_variance(t, s, w, 3600.0)
    np.testing.assert_allclose(var[1], exact[1], rtol=1e-9)
    assert np.all(var[-1] >= exact[-1] * (1 - 1e-9))
    assert np.all(var[-1] <= (w**2 + 2.0 * s**2 / 3600.0) * t[-1] * (1 + 1e-9))


def test_robust_weights_follow_loss_derivative():
    r = np.array([0.1, 1.0, 3.0, 10.0])
    for loss in (RobustLoss("huber"), RobustLoss("cauchy", k=2.5)):
        eps = 1e-6
        drho = (loss.rho(r + eps) - loss.rho(r - eps)) / (2 * eps)
        np.testing.assert_allclose(loss.weights(r), drho / r, rtol=1e-6)


def test_field_information_factor(problem):
    """The other surveys' information as rows: Jacobians, and its cost equals
    ``1/2 x^T H x - eta^T x`` up to a constant for a rank-deficient H."""
    from vgrav.factors.field_information import FieldInformation, field_information_family

    grid, values, rng = problem
    n_src = _layer().n
    n = n_src + N_LEVEL
    a = rng.normal(size=(n - 3, n))  # rank n - 3: directions without information
    info = a.T @ a
    eta = info @ rng.normal(size=n)  # an information vector lies in the range of H
    fi = FieldInformation.from_information(info, eta)
    assert fi.root.shape[0] == n - 3
    fam = field_information_family(fi, n_src)
    _check(fam, values, grid, rtol=1e-6, atol=1e-6)

    def cost_difference(x):
        est = _estimate(values, grid)
        est = dataclasses.replace(est, sources=x[:n_src], level=x[n_src:])
        r = fam.evaluate(est).residual[0]
        return 0.5 * r @ r - (0.5 * x @ info @ x - eta @ x)

    c0 = cost_difference(np.zeros(n))
    for _ in range(3):
        x = rng.normal(size=n) * 3.0
        assert abs(cost_difference(x) - c0) < 1e-8 * (1.0 + abs(x @ info @ x))
    np.testing.assert_allclose(fi.information, info, atol=1e-9 * np.abs(info).max())
    np.testing.assert_allclose(fi.vector, eta, atol=1e-9 * np.abs(eta).max())
