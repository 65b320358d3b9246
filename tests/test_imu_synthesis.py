"""Exact IMU synthesis: weights, signals, and the re-integration of an error-free survey.

The central test re-integrates an error-free simulated survey (one hour at 100 Hz, with turns,
depth and attitude oscillations, a surfacing with waves and hover ascents/descents) with an
independent strapdown integrator written here: inertial frame (not ECEF), quaternion attitude,
classical RK4 on the IMU step, the continuous rates recovered by differentiating the
interpolant of the cumulative increments (8 points), gravity from the truth field evaluated
exactly at the true positions with the normal-gravity gradient for the integrator's own
position offset (so it is a free-inertial solution, Schuler and vertical dynamics included).
It must reproduce the truth to < 1 cm and < 0.01 arcsec after one hour.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pandas as pd
import pytest
from numpy.polynomial import polynomial as P

from vgrav.factors.earth.ellipsoids import ARCSEC
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_gradient_ecef
from vgrav.factors.earth.rotations import rot_e_ned, rot_nb_from_euler
from vgrav.surveys.imu_synthesis import stencil_weights
from vgrav.surveys.reader import load_survey
from vgrav.surveys.scenario import parse_scenario
from vgrav.surveys.simulate import simulate
from vgrav.surveys.truth_field import TruthField

# One hour at 100 Hz: four 400 m tacks with U-turns, a surfacing (waves) after the second,
# a tie line, gravity ties at both ends.
REINTEGRATION_SCENARIO = {
    "scenario": {"name": "reintegration", "seed": 7},
    "area": {"lat": 59.8, "lon": 30.1, "water_depth": 120.0},
    "lines": {"tack_heading": 20.0, "tack_length": 400.0, "tack_spacing": 120.0,
              "tack_count": 4, "tie_length": 380.0, "tie_count": 1, "run_in": 30.0,
              "run_out": 30.0},
    "motion": {"depth": 40.0, "vertical_speed": 0.5},
    "surfacing": {"every_tacks": 2, "duration": 100.0},
    "gravity_ties": {"duration": 60.0},
    "waves": {"height": 0.6, "period": 6.0},
    "imu": {"rate": 100.0},
    "output": {"truth_rate": 100.0, "map_margin": 100.0, "map_spacing": 50.0},
    "field": {"background_xi": 2.0,
              "point_mass": [{"east": 100.0, "north": 50.0, "depth": 400.0, "radius": 200.0,
                              "density": 700.0},
                             {"east": -150.0, "north": -200.0, "depth": 300.0, "radius": 100.0,
                              "density": -500.0}]},
}


def test_stencil_weights_exact_for_polynomials():
    for points in (4, 6, 8):
        offsets, w = stencil_weights(points)
        for deg in range(points):
            # integral over [0, 1] of x^deg from samples at the offsets
            assert abs(np.sum(w * offsets.astype(float) ** deg) - 1.0 / (deg + 1)) < 1e-13
    _, w6 = stencil_weights(6)
    assert np.allclose(w6 * 1440, [11, -93, 802, 802, -93, 11], atol=1e-10)
    with pytest.raises(ValueError):
        stencil_weights(5)


def _lagrange(nodes: np.ndarray, x: float, order: int = 0) -> np.ndarray:
    """Weights of the order-th derivative at x of the interpolant through ``nodes``."""
    w = np.empty(len(nodes))
    for i, xi in enumerate(nodes):
        others = np.delete(nodes, i)
        basis = P.polyfromroots(others) / np.prod(xi - others)
        w[i] = P.polyval(x, P.polyder(basis, order) if order else basis)
    return w


@numba.njit(cache=True)
def _qmul(a, b):
    return np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                     a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                     a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                     a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


@numba.njit(cache=True)
def _qrot(q, v):
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = 1 - 2 * (x * x + y * y)
    return r @ v


@numba.njit(cache=True)
def _rk4(q0, r0, v0, t0, dt, omega, w_nodes, f_nodes, grav_nodes, rtrue_nodes, gamma):
    """RK4 in the inertial frame i (ECEF frozen at t0). Node index 2k, 2k+1, 2k+2: the start,
    middle and end of step k. grav_nodes: true gravitation in ECEF at the true positions
    rtrue_nodes; gamma (per step): gravitation gradient, for the integrator's own offset."""
    n = (w_nodes.shape[0] - 1) // 2
    q = q0.copy()
    r = r0.copy()
    v = v0.copy()
    rs = np.empty((n + 1, 3))
    qs = np.empty((n + 1, 4))
    rs[0] = r
    qs[0] = q

    def deriv(q, r, v, node, time, k):
        # inertial -> ECEF at this time
        a = omega * (time - t0)
        c, s = math.cos(a), math.sin(a)
        r_e = np.array([c * r[0] + s * r[1], -s * r[0] + c * r[1], r[2]])
        d = r_e - rtrue_nodes[node]
        g_e = grav_nodes[node] + gamma[k] @ d
        g_i = np.array([c * g_e[0] - s * g_e[1], s * g_e[0] + c * g_e[1], g_e[2]])
        wq = np.array([0.0, w_nodes[node, 0], w_nodes[node, 1], w_nodes[node, 2]])
        dq = 0.5 * _qmul(q, wq)
        dv = _qrot(q, f_nodes[node]) + g_i
        return dq, v.copy(), dv

    for k in range(n):
        t = t0 + k * dt
        k1q, k1r, k1v = deriv(q, r, v, 2 * k, t, k)
        k2q, k2r, k2v = deriv(q + 0.5 * dt * k1q, r + 0.5 * dt * k1r, v + 0.5 * dt * k1v,
                              2 * k + 1, t + 0.5 * dt, k)
        k3q, k3r, k3v = deriv(q + 0.5 * dt * k2q, r + 0.5 * dt * k2r, v + 0.5 * dt * k2v,
                              2 * k + 1, t + 0.5 * dt, k)
        k4q, k4r, k4v = deriv(q + dt * k3q, r + dt * k3r, v + dt * k3v, 2 * k + 2, t + dt, k)
        q = q + dt / 6.0 * (k1q + 2 * k2q + 2 * k3q + k4q)
        q = q / math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
        r = r + dt / 6.0 * (k1r + 2 * k2r + 2 * k3r + k4r)
        v = v + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        rs[k + 1] = r
        qs[k + 1] = q
    return rs, qs


def _quat_from_matrix(m):
    tr = np.trace(m)
    w = math.sqrt(max(0.0, 1.0 + tr)) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0,
                      m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0,
                      m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0,
                      m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _quat_matrices(q):
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


@pytest.fixture(scope="module")
def ideal_survey(tmp_path_factory):
    sc = parse_scenario(REINTEGRATION_SCENARIO, source="reintegration").ideal()
    out = tmp_path_factory.mktemp("reint") / "survey"
    res = simulate(sc, out)
    return sc, out, res


def test_reintegration_reproduces_truth(ideal_survey):
    sc, out, res = ideal_survey
    assert res.duration > 3600.0  # one hour at least
    load_survey(out)              # an error-free survey (declared floors) passes the reader
    imu = pd.read_parquet(out / "imu.parquet")
    truth = pd.read_csv(out / "truth" / "trajectory.csv")
    t = imu["t"].to_numpy()
    dt = 1.0 / sc.imu.rate
    assert np.allclose(np.diff(t), dt)
    assert np.array_equal(truth["t"].to_numpy(), t)       # truth at every IMU epoch
    n_hour = round(3600.0 * sc.imu.rate)
    dth = imu[["dtheta_x", "dtheta_y", "dtheta_z"]].to_numpy()[1:]
    dvl = imu[["dvel_x", "dvel_y", "dvel_z"]].to_numpy()[1:]
    # rates at step starts, middles and ends: the derivative of the 8-point interpolant of the
    # cumulative integral, written as weights on the increments themselves (differences of a
    # long cumulative sum would lose digits)
    nodes = np.arange(-3, 5).astype(float)
    k0 = 10                                   # start after the stencil margin
    ks = np.arange(k0, k0 + n_hour)

    def rate_weights(tau):
        wd = _lagrange(nodes, tau, 1) / dt                  # on cumulative values at k + j
        j = nodes.astype(int)
        m = np.arange(-2, 5)                                # increments k+m, (t_(k+m-1), t_(k+m)]
        return m, np.array([wd[j >= mm].sum() if mm >= 1 else -wd[j <= mm - 1].sum()
                            for mm in m])

    w_nodes = np.empty((2 * n_hour + 1, 3))
    f_nodes = np.empty((2 * n_hour + 1, 3))
    for tau, sl, kk in ((0.0, slice(0, -1, 2), ks), (0.5, slice(1, None, 2), ks),
                        (1.0, slice(-1, None), ks[-1:])):
        m, c = rate_weights(tau)
        idx = kk[:, None] + m[None, :] - 1                  # row of increment k+m in dth
        w_nodes[sl] = np.einsum("j,kjc->kc", c, dth[idx])
        f_nodes[sl] = np.einsum("j,kjc->kc", c, dvl[idx])
    # truth positions and gravity (exact field) at the epochs; middles by 8-point interpolation
    ell = sc.scenario.ellipsoid
    r_true = geodetic_to_ecef(truth["lat"].to_numpy(), truth["lon"].to_numpy(),
                              truth["h"].to_numpy(), ell)
    fld = TruthField.from_scenario(sc, np.random.default_rng(0))   # no random bodies here
    seg = slice(k0 - 4, k0 + n_hour + 5)
    r_seg = r_true[seg]
    grav = fld.gravity_ecef(r_seg)
    omega = fld.ellipsoid.omega
    gravitation = grav.copy()
    gravitation[:, 0] -= omega ** 2 * r_seg[:, 0]      # gravity = gravitation + centrifugal
    gravitation[:, 1] -= omega ** 2 * r_seg[:, 1]
    base = ks - (k0 - 4)
    mid = _lagrange(nodes, 0.5)
    grav_nodes = np.empty((2 * n_hour + 1, 3))
    rt_nodes = np.empty((2 * n_hour + 1, 3))
    grav_nodes[0::2] = gravitation[np.append(base, base[-1] + 1)]
    rt_nodes[0::2] = r_seg[np.append(base, base[-1] + 1)]
    ii = base[:, None] + nodes.astype(int)[None, :]
    grav_nodes[1::2] = np.einsum("j,kjc->kc", mid, gravitation[ii])
    rt_nodes[1::2] = np.einsum("j,kjc->kc", mid, r_seg[ii])
    gamma = normal_gravity_gradient_ecef(r_seg[base], ell, centrifugal=False)
    # initial state in the inertial frame frozen at t0
    t0 = t[k0]
    lat, lon = truth["lat"].to_numpy(), truth["lon"].to_numpy()
    rot_eb = rot_e_ned(lat[k0], lon[k0]) @ rot_nb_from_euler(
        truth["roll"][k0], truth["pitch"][k0], truth["heading"][k0])
    rot_en = np.column_stack([rot_e_ned(lat[k0], lon[k0])[:, 1],
                              rot_e_ned(lat[k0], lon[k0])[:, 0],
                              -rot_e_ned(lat[k0], lon[k0])[:, 2]])
    v_e = rot_en @ truth[["v_east", "v_north", "v_up"]].to_numpy()[k0]
    r0 = r_true[k0]
    v0 = v_e + np.cross([0.0, 0.0, omega], r0)
    rs, qs = _rk4(_quat_from_matrix(rot_eb), r0.copy(), v0, t0, dt, omega, w_nodes, f_nodes,
                  grav_nodes, rt_nodes, gamma)
    # back to ECEF and compare with the truth at every epoch of the hour
    tt = t[k0:k0 + n_hour + 1] - t0
    c, s = np.cos(omega * tt), np.sin(omega * tt)
    r_int = np.column_stack([c * rs[:, 0] + s * rs[:, 1], -s * rs[:, 0] + c * rs[:, 1],
                             rs[:, 2]])
    pos_err = np.linalg.norm(r_int - r_true[k0:k0 + n_hour + 1], axis=1)
    rz = np.zeros((len(tt), 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, s, -s, c, 1.0
    r_eb_int = rz @ _quat_matrices(qs)
    sel = slice(k0, k0 + n_hour + 1)
    r_eb_true = rot_e_ned(lat[sel], lon[sel]) @ rot_nb_from_euler(
        truth["roll"].to_numpy()[sel], truth["pitch"].to_numpy()[sel],
        truth["heading"].to_numpy()[sel])
    d = np.einsum("nji,njk->nik", r_eb_true, r_eb_int)
    ang = np.arccos(np.clip((np.trace(d, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    # arccos loses precision near 0: use the skew part instead
    skew = np.stack([d[:, 2, 1] - d[:, 1, 2], d[:, 0, 2] - d[:, 2, 0], d[:, 1, 0] - d[:, 0, 1]],
                    -1)
    att_err = np.where(ang < 1e-3, 0.5 * np.linalg.norm(skew, axis=1), ang) / ARCSEC
    print(f"\nre-integration over {tt[-1]:.0f} s at {sc.imu.rate:g} Hz: max position error "
          f"{pos_err.max() * 1000:.3f} mm, max attitude error {att_err.max():.2e} arcsec")
    assert pos_err.max() < 0.01
    assert att_err.max() < 0.01
    # the vehicle really moved: a kilometre-scale track with a surfacing (depth 40 m -> 0.3 m)
    h = truth["h"].to_numpy()[sel]
    assert h.min() < -39.0 and h.max() > -0.5
    assert np.ptp(r_true[sel], axis=0).max() > 300.0
