"""The analytic trajectory: consistency of position, velocity, acceleration, attitude, rates."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.polynomial import chebyshev as C
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.geodesy import ecef_to_geodetic
from vgrav.surveys.jets import StepProfile, s7, s7_integral
from vgrav.surveys.path_plan import Path, plan_connection
from vgrav.surveys.scenario import parse_scenario
from vgrav.surveys.trajectory import build_trajectory

SCENARIO = {
    "area": {"lat": 60.0, "lon": 25.0, "water_depth": 150.0},
    "lines": {"tack_heading": 35.0, "tack_length": 500.0, "tack_spacing": 100.0,
              "tack_count": 3, "tie_length": 400.0, "tie_count": 1},
    "motion": {"depth": 60.0},
    "surfacing": {"every_tacks": 2, "duration": 60.0},
    "gravity_ties": {"duration": 60.0},
    "waves": {"height": 1.0, "period": 6.0},
}


@pytest.fixture(scope="module")
def traj():
    return build_trajectory(parse_scenario(SCENARIO), np.random.default_rng(11))


def test_smooth_step():
    x = np.linspace(0, 1, 101)
    assert s7(0.0) == 0.0 and s7(1.0) == 1.0 and s7(-1.0) == 0.0 and s7(2.0) == 1.0
    assert np.all(np.diff(s7(x)) >= 0)
    assert s7_integral(1.0) == pytest.approx(0.5)
    assert s7_integral(0.3) == pytest.approx(quad(lambda u: float(s7(u)), 0, 0.3)[0], rel=1e-12)


def test_step_profile_integral_and_derivatives():
    prof = StepProfile(1.0, [(2.0, 3.0, 2.0), (10.0, 4.0, -1.5)])
    t = np.linspace(0.0, 20.0, 2001)
    j = prof.jet(t)
    F = prof.integral_jet(t)
    for ti, fi in zip(t[::97], F.v[::97], strict=True):
        assert fi == pytest.approx(quad(lambda u: float(prof.jet(np.array(u)).v), 0, ti,
                                        points=[2, 5, 10, 14])[0], rel=1e-10, abs=1e-10)
    h = 1e-4
    jp, jm = prof.jet(t + h), prof.jet(t - h)
    assert np.allclose((jp.v - jm.v) / (2 * h), j.d1, atol=1e-6)
    assert np.allclose((jp.d1 - jm.d1) / (2 * h), j.d2, atol=1e-5)
    assert np.array_equal(F.d1, j.v)
    assert prof.value_at_end() == pytest.approx(1.5)
    with pytest.raises(ValueError):
        StepProfile(0.0, [(0.0, 2.0, 1.0), (1.0, 1.0, 1.0)])


def test_turn_pieces_chebyshev_converged_and_heading():
    path = Path(0.0, 0.0, 0.3)
    path.straight(50.0)
    path.turn(math.pi * 0.9, 1.0 / 25.0, 12.0)
    path.straight(20.0)
    for p in path.pieces:
        if p.kind == "curve":
            ce = p.cheb[0]
            assert np.max(np.abs(ce[-4:])) < 1e-13 * max(1.0, abs(ce[0]))
            # the Chebyshev velocity is the unit tangent of the analytic heading
            u = np.linspace(0, p.length, 50)
            x = 2 * u / p.length - 1
            th = p.theta0 + np.polynomial.polynomial.polyval(u, p.theta_poly)
            assert np.allclose(C.chebval(x, p.cheb[1]), np.sin(th), atol=1e-14)
            assert np.allclose(C.chebval(x, p.cheb[4]), np.cos(th), atol=1e-14)
    s, _, _, th = path.end
    assert th == pytest.approx(0.3 + 0.9 * math.pi, abs=1e-14)
    ev = path.evaluate(np.linspace(0, s, 4001))
    assert np.allclose(np.hypot(ev["e_s"], ev["n_s"]), 1.0, atol=1e-13)
    # curvature never exceeds the bound
    assert np.max(np.abs(ev["th_s"])) <= 1.0 / 25.0 + 1e-15


def test_connection_reaches_target():
    kappa, ramp = 1.0 / 30.0, 15.0
    for target, heading_b in (((150.0, 0.0), math.pi), ((40.0, 10.0), math.pi),
                              ((-300.0, 500.0), 1.2), ((0.0, 400.0), 0.0)):
        d1, straight, d2 = plan_connection((0.0, 0.0), 0.0, target, heading_b, kappa, ramp)
        path = Path(0.0, 0.0, 0.0)
        path.turn(d1, kappa, ramp)
        path.straight(straight)
        path.turn(d2, kappa, ramp)
        _, e, n, th = path.end
        assert (e, n) == pytest.approx(target, abs=1e-6)
        assert math.remainder(th - heading_b, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_position_velocity_acceleration_consistent(traj):
    """Central differences of the ECEF position and velocity reproduce the analytic velocity
    and acceleration; error bound h^2/6 times the largest third derivative of the motion."""
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0.0, traj.duration, 400))
    h = 1e-3
    s0, sp, sm = traj.evaluate(t), traj.evaluate(t + h), traj.evaluate(t - h)
    # third derivative: waves dominate, a w^3 with a ~ 0.4 m, w ~ 1.3 rad/s -> ~1 m/s^3
    bound_v = h ** 2 / 6 * 2.0 + 1e-9 / h      # + rounding of ECEF coordinates (~1e-9 m)
    bound_a = h ** 2 / 6 * 5.0 + 1e-12 / h
    assert np.max(np.abs((sp.r_e - sm.r_e) / (2 * h) - s0.v_e)) < bound_v
    assert np.max(np.abs((sp.v_e - sm.v_e) / (2 * h) - s0.a_e)) < bound_a
    # and the rates of the attitude: R(t-h)^T R(t+h) = exp(2h [w]) to O(h^3)
    rel = np.einsum("nji,njk->nik", sm.rot_eb, sp.rot_eb)
    w_fd = Rotation.from_matrix(rel).as_rotvec() / (2 * h)
    assert np.max(np.abs(w_fd - s0.w_eb_b)) < 1e-7
    assert np.max(np.abs(s0.w_eb_b)) > 1e-3         # the check is not trivial


def test_turn_rates_depth_and_stationary_ties(traj):
    sc = parse_scenario(SCENARIO)
    t = np.arange(0.0, traj.duration, 0.05)
    smp = traj.evaluate(t)
    # body yaw rate: the path's rate is bounded; the oscillation adds its own small rate
    osc = 2 * math.radians(sc.motion.heading_oscillation) * 2 * math.pi / (
        sc.motion.attitude_oscillation_period * 1.7)
    assert np.max(np.abs(smp.w_eb_b[:, 2])) < math.radians(sc.motion.max_turn_rate) * 1.05 + osc
    truth = traj.truth(t)
    depth = sc.scenario.sea_surface_height - truth["h"]
    on_line = np.zeros(len(t), bool)
    for p in traj.phases:
        if p.kind in ("tack", "tie"):
            on_line |= (t > p.t_start) & (t < p.t_end)
    # depth keeping: the nominal depth plus the oscillation (2 sinusoids of amplitude rms),
    # plus the heave of 1 m waves felt at 60 m (exp(-k d) ~ 0.014: a few mm)
    assert np.all(np.abs(depth[on_line] - sc.motion.depth)
                  < 2.0 * sc.motion.depth_oscillation + 0.01)
    assert abs(np.mean(depth[on_line]) - sc.motion.depth) < 0.1
    # the curvature correction keeps the depth to millimetres over the area: compare the
    # exact geodetic depth with the model's nominal depth + oscillation
    nominal = traj.depth.jet(t).v
    env = traj.osc_env.jet(t).v
    osc_d = traj._osc("depth", t).v * env
    assert np.max(np.abs(depth - nominal - osc_d + smp.heave)) < 2e-3
    # gravity ties: at rest, level attitude
    for t0, t1 in traj.ties:
        m = (t > t0 + 1) & (t < t1 - 1)
        assert np.max(np.abs(smp.v_e[m])) < 1e-12
        assert np.max(np.abs(smp.w_eb_b[m])) < 1e-12
        assert np.ptp(truth["heading"][m]) < 1e-9
    # waves at the surface: the vehicle heaves
    surf = [p for p in traj.phases if p.kind == "surface" and p.line_id.startswith("surface")]
    m = (t > surf[0].t_start) & (t < surf[0].t_end)
    assert np.ptp(truth["h"][m]) > 0.3
    lat, _, _ = ecef_to_geodetic(smp.r_e[:1], traj.ellipsoid)
    assert abs(lat[0] - 60.0) < 0.02


def test_phases_cover_the_mission(traj):
    ph = traj.phases
    assert ph[0].t_start == 0.0 and ph[-1].t_end == pytest.approx(traj.duration)
    assert all(a.t_end == b.t_start for a, b in itertools.pairwise(ph))
    kinds = [p.kind for p in ph]
    assert kinds.count("tack") == 3 and kinds.count("tie") == 1
    assert {p.line_id for p in ph if p.kind == "tack"} == {"T01", "T02", "T03"}
    assert ph[0].line_id == "gravity-tie-start" and ph[-1].line_id == "gravity-tie-end"
    # every tack is straight, at cruise speed, along its planned heading
    sc = parse_scenario(SCENARIO)
    for p, line in zip([p for p in ph if p.kind == "tack"], traj.lines[:3], strict=True):
        tt = np.linspace(p.t_start + 1, p.t_end - 1, 50)
        v = traj.evaluate(tt).v_e
        # cruise speed, plus the depth-keeping oscillation and the waves' orbital motion
        assert np.allclose(np.linalg.norm(v, axis=1), sc.motion.speed, rtol=5e-3)
        assert (p.t_end - p.t_start) * sc.motion.speed == pytest.approx(line.length, rel=1e-9)
