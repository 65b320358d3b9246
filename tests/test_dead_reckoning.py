"""Tests of vgrav.pipeline.preprocess.dead_reckoning on synthetic motion with exact IMU and DVL
data."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.ellipsoids import get_ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.earth.rotations import rot_e_ned, rot_nb_from_euler
from vgrav.pipeline.preprocess.dead_reckoning import (
    DepthInput,
    DvlInput,
    FixInput,
    _prefix_product,
    dead_reckon,
    propagate_attitude,
)
from vgrav.pipeline.preprocess.imu_resample import resample_increments

ELL = get_ellipsoid("WGS84")
W_IE = np.array([0.0, 0.0, ELL.omega])


@dataclass
class Truth:
    """A straight constant-velocity run in ECEF (tangent-plane line) with a weaving heading."""

    lat0: float = 59.9
    lon0: float = 30.2
    h0: float = -100.0
    speed: float = 1.5
    course: float = 45.0  # deg
    weave: float = 3.0  # deg amplitude of the heading oscillation
    period: float = 120.0  # s

    def __post_init__(self):
        self.r0 = geodetic_to_ecef(self.lat0, self.lon0, self.h0, ELL)
        c = np.radians(self.course)
        v_enu = self.speed * np.array([np.sin(c), np.cos(c), 0.0])
        self.v_e = enu_to_ecef_matrix(self.lat0, self.lon0) @ v_enu

    def pos(self, t):
        return self.r0 + np.outer(t, self.v_e)

    def rot_eb(self, t):
        lat, lon, _ = ecef_to_geodetic(self.pos(t), ELL)
        heading = self.course + self.weave * np.sin(2 * np.pi * t / self.period)
        return rot_e_ned(lat, lon) @ rot_nb_from_euler(1.0, -2.0, heading)

    def rot_ib(self, t):
        return Rotation.from_rotvec(np.outer(ELL.omega * t, [0, 0, 1.0])) * Rotation.from_matrix(
            self.rot_eb(t))

    def specific_force_b(self, t, rot=None):
        # a_e = 0: f_e = 2 w x v - g (gravity incl. centrifugal).
        f_e = 2 * np.cross(W_IE, self.v_e) - normal_gravity_ecef(self.pos(t), ELL)
        return np.einsum("nji,nj->ni", self.rot_eb(t) if rot is None else rot, f_e)

    def imu(self, t):
        """Increments over (t[i-1], t[i]]: rotation vectors and Simpson-integrated dv."""
        rot = self.rot_eb(t)
        r = Rotation.from_rotvec(np.outer(ELL.omega * t, [0, 0, 1.0])) * Rotation.from_matrix(rot)
        dth = (r[:-1].inv() * r[1:]).as_rotvec()
        f = self.specific_force_b(t, rot)
        fm = self.specific_force_b(0.5 * (t[1:] + t[:-1]))
        dv = (f[:-1] + 4 * fm + f[1:]) * (np.diff(t) / 6)[:, None]
        return np.vstack([np.zeros(3), dth]), np.vstack([np.zeros(3), dv])

    def rate_eb_b(self, t, d=0.01):
        r = self.rot_ib(np.concatenate([t - d, t + d]))
        n = len(t)
        w_ib = (r[:n].inv() * r[n:]).as_rotvec() / (2 * d)
        return w_ib - np.einsum("nji,j->ni", self.rot_eb(t), W_IE)


def _dvl(truth, t, rot_bd, lever, rng, sigma=0.003):
    rot = truth.rot_eb(t)
    v_b = np.einsum("nji,j->ni", rot, truth.v_e) + np.cross(truth.rate_eb_b(t), lever)
    return v_b @ rot_bd + rng.normal(0, sigma, (len(t), 3))  # rot_db = rot_bd^T


def test_prefix_product_matches_sequential_composition():
    rng = np.random.default_rng(1)
    steps = Rotation.from_rotvec(rng.normal(0, 0.3, (37, 3)))
    scan = Rotation.from_quat(_prefix_product(steps.as_quat()))
    acc = Rotation.identity()
    for k in range(37):
        acc = acc * steps[k]
        assert (scan[k].inv() * acc).magnitude() < 1e-13


def test_attitude_at_rest_and_turning_in_place():
    lat, lon = 45.0, 10.0
    t = np.arange(0.0, 600.0 + 1e-9, 0.1)
    rot_en = rot_e_ned(lat, lon)
    heading_rate = 0.5  # deg/s, a slow turn on the spot
    heading = 30.0 + heading_rate * t
    rot_eb = rot_en @ rot_nb_from_euler(2.0, -1.0, heading)
    r_ib = Rotation.from_rotvec(np.outer(ELL.omega * t, [0, 0, 1.0])) * Rotation.from_matrix(
        rot_eb)
    dth = (r_ib[:-1].inv() * r_ib[1:]).as_rotvec()
    valid = np.ones(len(dth), bool)
    # Reference in the middle: propagation runs both ways.
    _, rot = propagate_attitude(t[:-1], t[1:], dth, valid, rot_eb_ref=rot_eb[3000],
                                  t_ref=300.0, omega=ELL.omega)
    err = (Rotation.from_matrix(rot).inv() * Rotation.from_matrix(rot_eb)).magnitude()
    assert err.max() < 1e-11  # rad after 300 s each way
    # A 2 s gap bridged with the mean rate of 60 s on either side: the turn is kept exactly.
    valid[2000:2020] = False
    dth_gap = dth.copy()
    dth_gap[~valid] = np.nan
    _, rot = propagate_attitude(t[:-1], t[1:], dth_gap, valid, rot_eb_ref=rot_eb[0],
                                t_ref=0.0, omega=ELL.omega)
    err = (Rotation.from_matrix(rot).inv() * Rotation.from_matrix(rot_eb)).magnitude()
    # The Earth rate turns with the heading in body axes: over the +-60 s window (60 deg of
    # heading) its mean differs from its value at the gap by about Omega (1 - sinc) = 3e-6
    # rad/s, 5e-6 rad (1 arcsec) after 2 s.
    assert err[:2001].max() < 1e-13
    assert err[2001:].max() < 1e-5
    with pytest.raises(ValueError, match="outside"):
        propagate_attitude(t[:-1], t[1:], dth, valid, rot_eb_ref=rot_eb[0], t_ref=-1.0,
                           omega=ELL.omega)


def test_a_gap_in_oscillating_attitude_is_bridged_by_the_mean_rate():
    # roll and pitch oscillate (0.4 deg, 20 s) on a straight line; a 20 s IMU gap starting at
    # a peak rate. The nearest sample's rate would carry 0.13 deg/s for 20 s (2.5 deg).
    lat, lon = 45.0, 10.0
    t = np.arange(0.0, 400.0 + 1e-9, 0.1)
    w = 2 * np.pi / 20.0
    rot_eb = rot_e_ned(lat, lon) @ rot_nb_from_euler(0.4 * np.sin(w * t), 0.4 * np.cos(w * t),
                                                     np.full(t.shape, 70.0))
    r_ib = Rotation.from_rotvec(np.outer(ELL.omega * t, [0, 0, 1.0])) * Rotation.from_matrix(
        rot_eb)
    dth = (r_ib[:-1].inv() * r_ib[1:]).as_rotvec()
    valid = np.ones(len(dth), bool)
    valid[2000:2200] = False
    _, rot = propagate_attitude(t[:-1], t[1:], np.where(valid[:, None], dth, np.nan), valid,
                                rot_eb_ref=rot_eb[0], t_ref=0.0, omega=ELL.omega)
    err = np.degrees((Rotation.from_matrix(rot).inv() * Rotation.from_matrix(rot_eb)).magnitude())
    # after the gap: the oscillation's own excursion over the gap (it is not known), well
    # under the peak-rate extrapolation
    assert err[2201:].max() < 0.6
    assert err[:2001].max() < 1e-9


@functools.lru_cache(maxsize=1)
def _sensors(seed=5, duration=1200.0):
    """Exact 100 Hz IMU (resampled to 10 Hz), 5 Hz DVL (3 mm/s), 10 Hz depth (1 cm), fixes."""
    rng = np.random.default_rng(seed)
    truth = Truth()
    t = np.arange(0.0, duration + 1e-9, 0.01)
    dth, dv = truth.imu(t)
    r = resample_increments(t, dth, dv, factor=10)
    rot_bd = rot_nb_from_euler(0.0, 0.0, 45.0)
    lever_dvl = np.array([1.0, 0.0, 0.3])
    t_dvl = np.arange(0.0, duration, 0.2)
    v_d = _dvl(truth, t_dvl, rot_bd, lever_dvl, rng)
    lever_depth = np.array([0.5, 0.0, 0.1])
    t_dep = np.arange(0.0, duration, 0.1)
    port = truth.pos(t_dep) + np.einsum("nij,j->ni", truth.rot_eb(t_dep), lever_depth)
    depth = -ecef_to_geodetic(port, ELL)[2] + rng.normal(0, 0.01, len(t_dep))
    lever_gnss = np.array([-0.5, 0.0, -0.6])
    t_fix = np.concatenate([np.arange(0.0, 30.0), np.arange(1170.0, 1200.0)])
    ant = truth.pos(t_fix) + np.einsum("nij,j->ni", truth.rot_eb(t_fix), lever_gnss)
    lat_f, lon_f, _ = ecef_to_geodetic(ant, ELL)
    noise = rng.normal(0, 2.0, (len(t_fix), 2))
    rot_en = enu_to_ecef_matrix(lat_f, lon_f)
    ant_noisy = ant + np.einsum("nij,nj->ni", rot_en[..., :2], noise)
    fixes = FixInput(t_fix, *ecef_to_geodetic(ant_noisy, ELL), lever_gnss)
    return (truth, r, DvlInput(t_dvl, v_d, np.ones(len(t_dvl), bool), rot_bd, lever_dvl),
            DepthInput(t_dep, depth, lever_depth, ssh=0.0), fixes)


def _run_case(*, heading_error_deg=0.0, with_fixes=True, dropout=(400.0, 460.0),
              depth_gap=None):
    truth, r, dvl, depth, fixes = _sensors()
    if depth_gap is not None:
        keep = ~((depth.t > depth_gap[0]) & (depth.t < depth_gap[1]))
        depth = DepthInput(depth.t[keep], depth.depth[keep], depth.lever_arm_b, depth.ssh)
    duration = 1200.0
    usable = ~((dvl.t > dropout[0]) & (dvl.t < dropout[1]))
    dvl = DvlInput(dvl.t, dvl.vel_d, usable, dvl.rot_bd, dvl.lever_arm_b)
    rot_ref = truth.rot_eb(np.array([0.0]))[0]
    if heading_error_deg:
        up = truth.pos(np.array([0.0]))[0] / np.linalg.norm(truth.r0)
        rot_ref = Rotation.from_rotvec(-np.radians(heading_error_deg) * up).as_matrix() @ rot_ref
    t_key = np.arange(0.0, duration, 2.0)
    traj = dead_reckon(t_key, r.t_start, r.t_end, r.dtheta_b, r.dvel_b, r.valid,
                       rot_eb_ref=rot_ref, t_ref=0.0, r_anchor_e=truth.pos(np.array([0.0]))[0],
                       t_anchor=0.0, ellipsoid=ELL,
                       dvl=dvl, depth=depth, fixes=fixes if with_fixes else None)
    pos_err = traj.pos_e - truth.pos(t_key)
    enu_err = np.einsum("nji,nj->ni", enu_to_ecef_matrix(*ecef_to_geodetic(traj.pos_e, ELL)[:2]),
                        pos_err)
    vel_err = traj.vel_e - truth.v_e
    att_err = (Rotation.from_matrix(traj.rot_eb).inv()
               * Rotation.from_matrix(truth.rot_eb(t_key))).magnitude()
    return traj, enu_err, vel_err, att_err, t_key


def test_dead_reckoning_exact_sensors_with_dropout():
    traj, enu_err, vel_err, att_err, t_key = _run_case(with_fixes=False)
    assert att_err.max() < 1e-8  # rad: gyro integration over 20 min
    in_drop = (t_key > 400) & (t_key < 460)
    assert set(traj.vel_source[in_drop]) == {"imu"}
    assert set(traj.vel_source[~in_drop]) == {"dvl"}
    np.testing.assert_allclose(traj.dropouts, [[400.0, 460.0]], atol=0.11)
    # DVL noise 3 mm/s per ping, averaged over 2 s (10 pings): ~1 mm/s; the inertial bridge
    # over 60 s with exact sensors adds only the noise of its end anchors.
    assert np.sqrt(np.mean(vel_err[~in_drop] ** 2)) < 0.0015
    assert np.abs(vel_err[in_drop]).max() < 0.004
    # Horizontal error: a random walk of ~1 mm/s over 1200 s, about 0.1 m.
    assert np.abs(enu_err[:, :2]).max() < 0.25
    # Height from the depth sensor (1 cm noise).
    assert np.abs(enu_err[:, 2]).max() < 0.05


def test_dead_reckoning_heading_error_is_removed_by_fixes():
    # 0.1 deg heading error: 1.8 km of track drift 3.1 m cross-track without fixes.
    _, enu_free, *_ = _run_case(heading_error_deg=0.1, with_fixes=False)
    drift = np.hypot(enu_free[-1, 0], enu_free[-1, 1])
    assert drift == pytest.approx(1.5 * 1198 * np.radians(0.1), rel=0.1)
    traj, enu_err, *_ = _run_case(heading_error_deg=0.1, with_fixes=True)
    # Fixes of 2 m noise, 30 per surfacing: mean offsets good to ~0.4 m; the linear pull
    # leaves the curvature-free residual of the (linear) drift.
    assert np.abs(enu_err[:, :2]).max() < 1.5
    assert len(traj.fix_offsets) == 2


def test_height_bridges_depth_gaps():
    # No depth for 100 s and none in the last 100 s: the dead-reckoned height carries on from
    # the depth-derived one (offset held), instead of jumping to the free vertical solution.
    _, enu_err, *_ = _run_case(with_fixes=False, depth_gap=(600.0, 700.0))
    assert np.abs(enu_err[:, 2]).max() < 0.05
    _, enu_err, *_ = _run_case(with_fixes=False, depth_gap=(1100.0, 1300.0))
    assert np.abs(enu_err[:, 2]).max() < 0.05
