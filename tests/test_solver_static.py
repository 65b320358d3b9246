"""End-to-end check of the graph machinery on an analytic case: a vehicle at rest.

A body fixed to the rotating Earth at 300 m depth senses exactly f_b = -R_be g(p) and
w_b = R_be Omega, with g the normal gravity plus a known disturbance. With the biases known
(tight priors) and the attitude pinned (a near-perfect gyro: a static tilt is otherwise
indistinguishable from a deflection) the solve must recover the disturbance on the map nodes
and keep the vehicle still: this couples the ECEF preintegration, the gravitation variables,
the knots of the field, the equivalent sources and their level through the Python-driven
Gauss-Newton loop.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pyproj

from vgrav.factors.earth.ellipsoids import MGAL, get_ellipsoid
from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.field_sources import N_LEVEL, SourceLayer, level_basis, source_kernel
from vgrav.factors.grid import MapGrid
from vgrav.factors.imu_factor import ImuNoise, imu_factors, preintegration_params
from vgrav.factors.knot_factor import knot_gravitation_family, knot_source_families, place_knots
from vgrav.factors.state import B, C, Estimate, F, G, L, Q, V, X
from vgrav.pipeline.joint.field_setup import FieldConfig, field_setup
from vgrav.pipeline.joint.solver import solve

ELL = get_ellipsoid("WGS84")


def test_static_vehicle_recovers_disturbance():
    lat, lon, h = 60.2, 27.4, -300.0
    dist_enu_mgal = np.array([-12.0, 7.0, 25.0])  # east, north, up
    p = geodetic_to_ecef(np.array([lat]), np.array([lon]), np.array([h]), ELL)[0]
    rot_en = enu_to_ecef_matrix(np.array([lat]), np.array([lon]))[0]
    omega_e = np.array([0.0, 0.0, ELL.omega])
    grav_true = normal_gravity_ecef(p[None], ELL, centrifugal=False)[0] + rot_en @ (
        dist_enu_mgal * MGAL)
    gravity_true = grav_true + np.cross(omega_e, np.cross(omega_e, p)) * -1.0
    rot_eb = gtsam.Rot3.Ypr(0.8, 0.02, -0.01)
    r_be = rot_eb.matrix().T
    f_b = -r_be @ gravity_true
    w_b = r_be @ omega_e

    dt, n_per, n_key = 0.1, 20, 41
    n_samples = n_per * (n_key - 1)
    sample_dt = np.full(n_samples, dt)
    dtheta = np.tile(w_b * dt, (n_samples, 1))
    dvel = np.tile(f_b * dt + 0.5 * np.cross(w_b * dt, f_b * dt), (n_samples, 1))
    sample_interval = np.repeat(np.arange(n_key - 1), n_per)
    intervals = np.arange(n_key - 1)

    params = preintegration_params(ELL.omega, ImuNoise(gyro_arw=1e-9, accel_vrw=1e-5))
    builtin = gtsam.NonlinearFactorGraph()
    for f in imu_factors(params, sample_dt, dtheta, dvel, sample_interval, intervals):
        builtin.add(f)

    crs = pyproj.CRS.from_epsg(32635)
    tr = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    x, y = tr.transform(lon, lat)
    grid = MapGrid(crs, x0=x - 100.0, y0=y - 150.0, spacing=250.0, nx=2, ny=2)

    values = gtsam.Values()
    rng = np.random.default_rng(3)
    for k in range(n_key):
        values.insert(X(k), gtsam.Pose3(rot_eb, p + rng.normal(size=3) * 0.5))
        values.insert(V(k), rng.normal(size=3) * 0.01)
        values.insert(B(k), gtsam.imuBias.ConstantBias())
        builtin.add(gtsam.PriorFactorConstantBias(
            B(k), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)))
        builtin.add(gtsam.PriorFactorVector(V(k), np.zeros(3),
                                            gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    builtin.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(rot_eb, p),
                                       gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    gam = normal_gravity_ecef(np.tile(p, (n_key - 1, 1)), ELL, centrifugal=False)
    for k in intervals:
        values.insert(G(k), gam[k])
    t_key = np.arange(n_key) * n_per * dt
    knots = place_knots(t_key, np.tile(p, (n_key, 1)), 50.0)
    layer = SourceLayer.build(grid, np.array([x]), np.array([y]), h, [(250.0, 250.0)],
                              margin_factor=1.0, origin_lonlat=(lon, lat), origin_h=h,
                              ellipsoid=ELL)
    for i in range(knots.n):
        values.insert(F(i), np.zeros(3))
    values.insert(Q(0), np.zeros(layer.n))
    builtin.add(gtsam.PriorFactorVector(Q(0), np.zeros(layer.n),
                                        gtsam.noiseModel.Isotropic.Sigma(layer.n, 10.0)))
    values.insert(L(0), np.zeros(N_LEVEL))
    builtin.add(gtsam.PriorFactorVector(L(0), np.zeros(N_LEVEL),
                                        gtsam.noiseModel.Isotropic.Sigma(N_LEVEL, 50.0)))
    values.insert(C(0), np.zeros(12))
    builtin.add(gtsam.PriorFactorVector(C(0), np.zeros(12),
                                        gtsam.noiseModel.Isotropic.Sigma(12, 1e-9)))

    def to_est(vals):
        return Estimate.from_values(vals, n_key=n_key, grav_index=intervals)

    kernel = source_kernel(knots.pos_e, layer)
    t_mid = 0.5 * (t_key[:-1] + t_key[1:])
    families = [*knot_source_families(knots, kernel, level_basis(knots.pos_e, layer),
                                      np.ones((knots.n, 3)), 100.0),
                knot_gravitation_family(ELL, knots, layer.rot_eo, intervals, t_mid,
                                        np.full(intervals.size, n_per * dt),
                                        np.zeros(intervals.size), np.zeros(intervals.size),
                                        0.0, 1e-6)]
    result = solve(builtin, families, values, to_est)
    assert result.converged, result.message
    est = to_est(result.values)
    # O is the vehicle's own point, so the O frame is its east, north, up
    np.testing.assert_allclose(est.knots, np.tile(dist_enu_mgal, (knots.n, 1)), atol=0.02)
    assert np.max(np.linalg.norm(est.pos_e - p, axis=1)) < 1e-3
    assert np.max(np.abs(est.vel_e)) < 1e-5


def test_build_graph_static_tie_recovers_vertical_disturbance():
    """The same static case through build_graph: a gravity tie fixes the accelerometer level."""
    from vgrav.pipeline.joint.graph import BiasModel, GraphConfig, GraphInputs, TieRows, build_graph

    lat, lon, h = 60.2, 27.4, -300.0
    dist = np.array([0.0, 0.0, 25.0])
    p = geodetic_to_ecef(np.array([lat]), np.array([lon]), np.array([h]), ELL)[0]
    rot_en = enu_to_ecef_matrix(np.array([lat]), np.array([lon]))[0]
    om = np.array([0.0, 0.0, ELL.omega])
    grav = normal_gravity_ecef(p[None], ELL, centrifugal=False)[0] + rot_en @ (dist * MGAL)
    gravity = grav - np.cross(om, np.cross(om, p))
    rot = gtsam.Rot3.Ypr(0.3, -0.01, 0.02)
    r_be = rot.matrix().T
    f_b, w_b = -r_be @ gravity, r_be @ om
    dt, n_per, n_key = 0.1, 20, 31
    n = n_per * (n_key - 1)
    crs = pyproj.CRS.from_epsg(32635)
    x, y = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True).transform(lon, lat)
    grid = MapGrid(crs, x0=x - 100.0, y0=y - 150.0, spacing=250.0, nx=2, ny=2)
    deg_h = np.radians(1.0) / 3600.0
    # the tsl-reference figures: 10 mGal / 0.01 deg/h initial, 1 mGal / 0.003 deg/h per hour
    bias = BiasModel(sigma_initial=np.r_[np.full(3, 1e-4), np.full(3, 0.01 * deg_h)],
                     sigma_gm=np.r_[np.full(3, 1e-5), np.full(3, 0.003 * deg_h)],
                     tau=np.full(6, 3600.0),
                     sigma_drift=np.r_[np.full(3, 1e-4 / 3600.0**2), np.full(3, 1e-12)])
    inp = GraphInputs(
        ellipsoid=ELL, t_key=np.arange(n_key) * n_per * dt,
        rot_eb=np.tile(rot.matrix(), (n_key, 1, 1)), pos_e=np.tile(p, (n_key, 1)),
        vel_e=np.zeros((n_key, 3)), sample_dt=np.full(n, dt),
        dtheta_b=np.tile(w_b * dt, (n, 1)),
        dvel_b=np.tile(f_b * dt + 0.5 * np.cross(w_b * dt, f_b * dt), (n, 1)), dpos_b=None,
        sample_interval=np.repeat(np.arange(n_key - 1), n_per),
        imu_intervals=np.arange(n_key - 1), imu_noise=ImuNoise(1e-7, 1e-5), bias_model=bias,
        grid=grid, tide_up=np.zeros(n_key - 1),
        field_setup=field_setup(FieldConfig(), ellipsoid=ELL, t_key=np.arange(n_key) * n_per * dt,
                                pos_e=np.tile(p, (n_key, 1)), used_key=np.ones(n_key, bool),
                                line_mask=np.ones(n_key, bool), grid=grid,
                                origin_lonlat=(lon, lat), h_ref=h, reference_depth=300.0,
                                ssh_interval=np.zeros(n_key - 1), water=0.0, sea_level=None),
        ties=[TieRows(intervals=np.arange(n_key - 1), keyframes=np.arange(n_key),
                      gravity=float(np.linalg.norm(gravity)), sigma=5e-8, pos_e=p)])
    graph = build_graph(inp, GraphConfig(bias_epoch=20.0))
    result = solve(graph.builtin, graph.families, graph.values, graph.to_estimate)
    assert result.converged, result.message
    est = graph.to_estimate(result.values)
    # the tie (0.005 mGal) pins the level: the up component is recovered through the
    # accelerometer, the 100 mGal initial bias uncertainty notwithstanding
    np.testing.assert_allclose(est.knots[:, 2], dist[2], atol=0.05)
