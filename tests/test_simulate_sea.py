"""The simulator's terms the estimator may not model: tides and surge (the vehicle, the depth
sensor, GNSS and the water layer follow the instantaneous sea surface), lines at several
depths, depth-sensor offset and drift, the solid-Earth tide, tie deflections, the reference
field; and that the demo, which uses none of them, is unchanged."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers.folder_fingerprint import differences, fingerprint
from survey_edits import folder_hash

from vgrav.factors.earth.ellipsoids import G_NEWTON, MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.rotations import rot_nb_from_euler
from vgrav.factors.earth.tides import longman_tide, utc_from_survey_time
from vgrav.pipeline import cli
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.reference_model import correlated_field
from vgrav.surveys.scenario import parse_scenario, resolve_scenario
from vgrav.surveys.sea_level import SeaLevel, evaluate_cosines, smooth_process
from vgrav.surveys.simulate import _gravity_function, simulate
from vgrav.surveys.tables import ReferenceFieldTable, SeaSurfaceSeries
from vgrav.surveys.tidal_gravity import earth_tide_up, water_layer_tide_up
from vgrav.surveys.trajectory import build_trajectory
from vgrav.surveys.truth_field import TruthField

DATA = Path(__file__).parent / "data"
DEMO_SCALE = 0.25
TWO_PI_G_RHO = 2.0 * math.pi * G_NEWTON * 1027.0

SCENARIO = {
    "area": {"lat": 60.0, "lon": 25.0, "water_depth": 150.0},
    "lines": {"tack_heading": 35.0, "tack_length": 400.0, "tack_spacing": 150.0,
              "tack_count": 3, "tie_length": 400.0, "tie_count": 1,
              "tack_depths": [40.0, 80.0], "tie_depths": [60.0]},
    "motion": {"depth": 60.0},
    "surfacing": {"every_tacks": 0, "duration": 60.0},
    "gravity_ties": {"duration": 60.0},
    "sea": {"tides": [[1.5, 1.0, 30.0], [0.4, 0.7, -50.0]], "surge_sigma": 0.2,
            "surge_time": 1800.0},
}


# --------------------------------------------------------------------------------------------
# the demo is unchanged


def test_demo_unchanged_by_the_new_options(tmp_path):
    """The demo (none of the options) matches the fingerprint recorded before they existed,
    and stating every new key at its default gives a byte-identical folder."""
    plain = tmp_path / "plain"
    simulate("demo", plain, duration_scale=DEMO_SCALE)
    recorded = json.loads((DATA / "demo_fingerprint.json").read_text())
    assert differences(fingerprint(plain), recorded) == []
    sc = resolve_scenario("demo").replace(
        lines={"tack_depths": (), "tie_depths": ()},
        sea={"tides": (), "surge_sigma": 0.0, "ssh_file": "none"},
        depth={"bias_sigma": 0.0, "drift_sigma": 0.0},
        gravity_ties={"deflection": True},
        field={"earth_tide": "none"},
        reference_field={"kind": "none"})
    explicit = tmp_path / "explicit"
    simulate(sc, explicit, duration_scale=DEMO_SCALE)
    assert folder_hash(explicit) == folder_hash(plain)


# --------------------------------------------------------------------------------------------
# the sea surface and the trajectory


def test_sea_level_jet_is_consistent():
    sc = parse_scenario(SCENARIO)
    sea = SeaLevel.from_scenario(sc, np.random.default_rng(3))
    assert sea.varies and len(sea.cosines) == 2 + 32
    t = np.linspace(0.0, 7200.0, 41)
    j = sea.jet(t)
    h = 1e-3
    np.testing.assert_allclose(j.d1, (sea(t + h) - sea(t - h)) / (2 * h), atol=1e-9)
    np.testing.assert_allclose(j.d2, (sea.jet(t + h).d1 - sea.jet(t - h).d1) / (2 * h),
                               atol=1e-11)
    # the tides as given: amplitude cos(2 pi t / period + phase), period in hours
    tides = SeaLevel(0.0, sea.cosines[:2])
    expect = 1.5 * np.cos(2 * np.pi * t / 3600.0 + math.radians(30.0)) + \
        0.4 * np.cos(2 * np.pi * t / 2520.0 - math.radians(50.0))
    np.testing.assert_allclose(tides(t), expect, atol=1e-12)


def test_vehicle_height_follows_the_tide():
    """Same mission with and without the moving sea: the positions differ by exactly
    ssh(t) - ssh0 along the up axis, the velocities and accelerations by its derivatives."""
    sc = parse_scenario(SCENARIO)
    sea = SeaLevel.from_scenario(sc, np.random.default_rng(3))
    moving = build_trajectory(sc, np.random.default_rng(11), sea)
    still = build_trajectory(sc, np.random.default_rng(11))
    t = np.linspace(0.0, moving.duration, 3001)
    a, b = moving.evaluate(t), still.evaluate(t)
    up0 = moving.rot_e_enu0[:, 2]
    j = sea.jet(t)
    np.testing.assert_allclose(a.r_e - b.r_e, np.outer(j.v - sea.ssh0, up0), atol=1e-8)
    np.testing.assert_allclose(a.v_e - b.v_e, np.outer(j.d1, up0), atol=1e-12)
    np.testing.assert_allclose(a.a_e - b.a_e, np.outer(j.d2, up0), atol=1e-14)
    np.testing.assert_array_equal(a.rot_eb, b.rot_eb)
    np.testing.assert_allclose(moving.sea_surface(t), sea(t))
    np.testing.assert_array_equal(still.sea_surface(t), sc.scenario.sea_surface_height)


def test_lines_at_their_depths_with_bounded_vertical_speed():
    sc = parse_scenario(SCENARIO)
    traj = build_trajectory(sc, np.random.default_rng(11))
    want = {"T01": 40.0, "T02": 80.0, "T03": 40.0, "X01": 60.0}
    assert {ln.line_id: ln.depth for ln in traj.lines} == want
    t_all = np.linspace(0.0, traj.duration, 200001)
    nominal = traj.depth.jet(t_all)
    assert np.max(np.abs(nominal.d1)) <= sc.motion.vertical_speed * (1 + 1e-9)
    lines = {p.line_id: p for p in traj.phases if p.kind in ("tack", "tie")}
    for line_id, depth in want.items():
        p = lines[line_id]
        t = np.linspace(p.t_start, p.t_end, 500)
        j = traj.depth.jet(t)
        np.testing.assert_allclose(j.v, depth, atol=1e-9)
        assert np.max(np.abs(j.d1)) < 1e-12
    # the depth changes between lines happen inside the connections (kind "turn")
    turns = [p for p in traj.phases if p.kind == "turn"]
    moving = np.abs(nominal.d1) > 0
    inside = np.zeros(t_all.shape, bool)
    for p in turns:
        inside |= (t_all >= p.t_start) & (t_all <= p.t_end)
    for p in traj.phases:
        if p.kind == "transit":  # hover ascents and descents
            inside |= (t_all >= p.t_start) & (t_all <= p.t_end)
    assert np.all(inside[moving])
    assert sc.line_depths == (40.0, 80.0, 40.0, 60.0)


def test_a_depth_change_that_does_not_fit_the_connection_is_an_error():
    sc = parse_scenario({**SCENARIO, "motion": {"depth": 60.0, "vertical_speed": 0.05}})
    with pytest.raises(InputError) as info:
        build_trajectory(sc, np.random.default_rng(11))
    msg = str(info.value)
    assert "depth change from T01 to T02" in msg and "vertical_speed = 0.05" in msg


def test_new_scenario_keys_are_checked():
    with pytest.raises(InputError) as info:
        parse_scenario({"lines": {"tack_depths": [100.0, 500.0], "tie_depths": "deep"},
                        "sea": {"tides": [[1.0, 12.42]], "ssh_file": "yes"},
                        "depth": {"drift_sigma": -1.0},
                        "field": {"earth_tide": "moon"},
                        "reference_field": {"components": ["dg", "g"], "length": 0.0}},
                       source="s.toml")
    joined = "\n".join(info.value.messages)
    for part in ("s.toml: [lines] tack_depths = [100.0, 500.0]: 500.0 m is not above the sea "
                 "floor", "[lines] tie_depths = 'deep': expected an array of numbers",
                 "[sea] tides = [[1.0, 12.42]]: expected an array of [a, b, c] number triples",
                 "[sea] ssh_file = 'yes': expected one of 'none', 'series'",
                 "[depth] drift_sigma = -1.0: expected at least 0.0",
                 "[field] earth_tide = 'moon'", "[reference_field] length = 0.0",
                 "[reference_field] components = ['dg', 'g']"):
        assert part in joined, part
    with pytest.raises(InputError, match=r"tides #1 = \[1.0, -2.0, 0.0\]"):
        parse_scenario({"sea": {"tides": [[1.0, -2.0, 0.0]]}})


# --------------------------------------------------------------------------------------------
# gravity that varies in time


def test_water_layer_tide_up():
    h = np.array([-50.0, 0.5, 0.8, 1.2, 3.0])
    up = water_layer_tide_up(h, 1.0, 0.0, 1027.0)
    # below the added layer: pulled up by the whole plate; above it: pulled down
    assert up[0] == pytest.approx(TWO_PI_G_RHO)
    assert up[-1] == pytest.approx(-TWO_PI_G_RHO) and up[3] == pytest.approx(-TWO_PI_G_RHO)
    assert up[1] == pytest.approx(0.0, abs=1e-20)           # in the middle of the layer
    assert up[2] == pytest.approx(TWO_PI_G_RHO * (0.2 - 0.8))
    # a low tide removes water: the opposite sign; no tide, no term
    assert water_layer_tide_up(-50.0, -0.7, 0.0, 1027.0) == pytest.approx(-0.7 * TWO_PI_G_RHO)
    assert water_layer_tide_up(-50.0, 0.0, 0.0, 1027.0) == 0.0
    # 0.0431 mGal per metre of tide below the layer: half the static slab gradient
    assert TWO_PI_G_RHO / MGAL == pytest.approx(0.0861363 / 2, rel=1e-4)


def test_earth_tide_models_agree():
    pytest.importorskip("skyfield")
    pytest.importorskip("skyfield_data")
    t = np.arange(0.0, 86400.0, 600.0)
    lat, lon, h = np.full(t.shape, 43.5), np.full(t.shape, 39.5), np.full(t.shape, -150.0)
    from vgrav.factors.earth.geodesy import resolve_ellipsoid

    ell = resolve_ellipsoid("WGS84")
    origin = "2026-06-01T00:00:00Z"
    de421 = earth_tide_up("de421", origin, t, lat, lon, h, ell)
    longman = earth_tide_up("longman", origin, t, lat, lon, h, ell)
    assert np.ptp(de421) / MGAL > 0.1                         # a real tide
    assert np.max(np.abs(de421 - longman)) / MGAL < 0.006     # Longman's 1 % (test_tides.py)
    assert np.all(earth_tide_up("none", origin, t, lat, lon, h, ell) == 0.0)


def test_gravity_function_adds_the_tides_to_the_imu_gravity():
    sc = parse_scenario(SCENARIO)
    sea = SeaLevel.from_scenario(sc, np.random.default_rng(3))
    traj = build_trajectory(sc, np.random.default_rng(11), sea)
    fld = TruthField.from_scenario(sc, np.random.default_rng(0))
    grav = _gravity_function(traj, fld, 0.5, traj.duration, 5.0, earth_tide="longman",
                             time_origin=sc.scenario.time_origin)
    t = np.linspace(0.0, traj.duration, 777)
    r_e = traj.evaluate(t).r_e
    lat, lon, h = ecef_to_geodetic(r_e, fld.ellipsoid)
    up = enu_to_ecef_matrix(lat, lon)[..., :, 2]
    tide = longman_tide(utc_from_survey_time(sc.scenario.time_origin, t), lat, lon, h)
    layer = water_layer_tide_up(h, sea(t), 0.0, 1027.0)
    diff = np.einsum("ni,ni->n", grav(r_e, t) - grav.static(r_e, t), up)
    np.testing.assert_allclose(diff, tide + layer, atol=1e-6 * MGAL)
    assert np.ptp(layer) / MGAL > 0.05          # the tide moves the layer term visibly
    assert _gravity_function(traj, fld, 0.5, traj.duration, 5.0).tidal is not None
    still = build_trajectory(sc, np.random.default_rng(11))
    g0 = _gravity_function(still, fld, 0.5, traj.duration, 5.0)
    assert g0.tidal is None and g0.static is g0


# --------------------------------------------------------------------------------------------
# a simulated folder with all of it


@pytest.fixture(scope="module")
def tidal_demo(tmp_path_factory):
    sc = resolve_scenario("demo").replace(
        lines={"tack_depths": (25.0, 35.0)},
        waves={"height": 0.0},
        sea={"tides": ((1.0, 12.4206, 40.0),), "surge_sigma": 0.1, "ssh_file": "series",
             "ssh_file_step": 30.0},
        depth={"sigma": 0.0, "bias_sigma": 0.05, "drift_sigma": 0.03},
        field={"earth_tide": "longman"},
        gravity_ties={"deflection": False},
        reference_field={"kind": "truth-plus-error", "components": ("xi", "eta"),
                         "spacing": 400.0, "margin": 1000.0})
    out = tmp_path_factory.mktemp("tidal") / "survey"
    res = simulate(sc, out, duration_scale=DEMO_SCALE)
    return sc.scaled(DEMO_SCALE), out, res


def test_tidal_folder_passes_check_and_loads_the_v11_inputs(tidal_demo):
    sc, out, _ = tidal_demo
    assert cli.main(["check", str(out)]) == 0
    survey = load_survey(out)
    ssh = survey.config.survey.sea_surface_height
    assert isinstance(ssh, SeaSurfaceSeries)
    assert ssh.t[0] <= survey.imu.t[0] and ssh.t[-1] >= survey.imu.t[-1]
    assert np.all(np.diff(ssh.t) == 30.0)
    truth = pd.read_csv(out / "truth" / "sea_surface.csv")
    at = np.isin(truth["t"], ssh.t)
    np.testing.assert_allclose(ssh.ssh[np.isin(ssh.t, truth["t"])], truth["ssh"][at],
                               atol=1e-12)  # no model error asked for
    assert np.ptp(truth["ssh"]) > 0.05
    ref = survey.config.survey.reference_field
    assert isinstance(ref, ReferenceFieldTable) and ref.length == sc.reference_field.length
    assert np.all(np.isnan(ref.dg)) and np.all(np.isnan(ref.dg_sigma))
    assert np.all(ref.xi_sigma == sc.reference_field.sigma_defl)
    doc = tomllib.loads((out / "survey.toml").read_text())
    assert doc["survey"]["sea_surface_height"] == "ssh.csv"
    assert doc["survey"]["reference_field"] == "reference.csv"
    assert all("xi" not in tie for tie in doc["gravity_tie"])    # deflection = false


def test_depth_sensor_reads_below_the_instantaneous_surface_with_offset_and_drift(tidal_demo):
    sc, out, _ = tidal_demo
    depth = pd.read_csv(out / "depth.csv")
    traj = pd.read_csv(out / "truth" / "trajectory.csv").set_index("t")
    ssh = pd.read_csv(out / "truth" / "sea_surface.csv").set_index("t")["ssh"]
    sensors = pd.read_csv(out / "truth" / "sensors.csv").set_index("t")
    t = depth["t"].to_numpy()
    tr = traj.loc[t]
    rot_nb = rot_nb_from_euler(tr["roll"].to_numpy(), tr["pitch"].to_numpy(),
                               tr["heading"].to_numpy())
    down = rot_nb @ np.asarray(sc.depth.lever_arm)
    true_port = ssh.loc[t].to_numpy() - (tr["h"].to_numpy() - down[:, 2])
    error = depth["depth"].to_numpy() - true_port
    bias = sensors.loc[t, "depth_bias"].to_numpy()
    np.testing.assert_allclose(error, bias, atol=2e-4)
    rate = (bias[-1] - bias[0]) / (t[-1] - t[0]) * 3600.0
    np.testing.assert_allclose(bias, bias[0] + rate * (t - t[0]) / 3600.0, atol=1e-12)
    assert bias[0] != 0.0 and rate != 0.0


def test_lines_flown_at_their_depths_below_the_moving_surface(tidal_demo):
    _, out, res = tidal_demo
    traj = pd.read_csv(out / "truth" / "trajectory.csv")
    ssh = pd.read_csv(out / "truth" / "sea_surface.csv")["ssh"].to_numpy()
    lines = pd.read_csv(out / "lines.csv")
    depth = ssh - traj["h"].to_numpy()
    means = {}
    for _, row in lines[lines["kind"].isin(["tack", "tie"])].iterrows():
        on = (traj["t"] >= row.t_start) & (traj["t"] <= row.t_end)
        means[row.line_id] = float(np.mean(depth[on]))
    # depth-keeping oscillation 0.2 m rms: line means within a few centimetres
    assert means["T01"] == pytest.approx(25.0, abs=0.1)
    assert means["T02"] == pytest.approx(35.0, abs=0.1)
    assert means["T03"] == pytest.approx(25.0, abs=0.1)
    assert means["X01"] == pytest.approx(30.0, abs=0.1)
    assert 25.0 < res.reference_depth < 35.0


def test_ties_are_tide_free_and_tidal_gravity_is_recorded(tidal_demo):
    sc, out, _ = tidal_demo
    doc = tomllib.loads((out / "survey.toml").read_text())
    fld = TruthField.from_scenario(sc, np.random.default_rng(0))
    for tie in doc["gravity_tie"]:
        r = geodetic_to_ecef(tie["lat"], tie["lon"], tie["h"], sc.scenario.ellipsoid)
        g = np.linalg.norm(fld.gravity_ecef(r[None])) / MGAL
        assert abs(tie["gravity"] - g) < 5 * sc.gravity_ties.sigma
    tg = pd.read_csv(out / "truth" / "tidal_gravity.csv")
    traj = pd.read_csv(out / "truth" / "trajectory.csv")
    ssh = pd.read_csv(out / "truth" / "sea_surface.csv")["ssh"].to_numpy()
    tide = longman_tide(utc_from_survey_time(sc.scenario.time_origin, traj["t"]),
                        traj["lat"], traj["lon"], traj["h"]) / MGAL
    np.testing.assert_allclose(tg["earth_tide_up"], tide, atol=1e-5)
    layer = water_layer_tide_up(traj["h"], ssh, 0.0, 1027.0) / MGAL
    np.testing.assert_allclose(tg["water_layer_up"], layer, atol=1e-9)


def test_ssh_file_error_is_smooth_and_of_its_size(tmp_path):
    sc = resolve_scenario("demo").replace(
        sea={"tides": ((1.0, 12.4206, 0.0),), "ssh_file": "series", "ssh_file_sigma": 0.05,
             "ssh_file_error_time": 600.0})
    out = tmp_path / "s"
    simulate(sc, out, duration_scale=DEMO_SCALE)
    series = pd.read_csv(out / "ssh.csv")
    truth = pd.read_csv(out / "truth" / "sea_surface.csv").set_index("t")["ssh"]
    err = series["ssh"].to_numpy() - truth.reindex(series["t"]).to_numpy()
    err = err[np.isfinite(err)]
    assert 0.0 < np.max(np.abs(err)) < 6 * 0.05
    assert np.max(np.abs(np.diff(err))) < 0.05     # 60 s steps of a 600 s process


# --------------------------------------------------------------------------------------------
# the random processes


def test_smooth_process_autocorrelation():
    """Over many draws E[x(0) x(s)] = sigma^2 exp(-s^2 / (2 T^2))."""
    rng = np.random.default_rng(5)
    sigma, tau = 0.3, 1000.0
    lags = np.array([0.0, 500.0, 1000.0, 2000.0])
    n = 3000
    prod = np.empty((n, len(lags)))
    for i in range(n):
        rows = smooth_process(sigma, tau, rng)
        x = evaluate_cosines(rows, np.concatenate([[0.0], lags]))
        prod[i] = x[0] * x[1:]
    est = prod.mean(axis=0)
    expect = sigma ** 2 * np.exp(-lags ** 2 / (2 * tau ** 2))
    se = sigma ** 2 * np.sqrt((1 + np.exp(-lags ** 2 / tau ** 2)) / n)
    assert np.all(np.abs(est - expect) < 5 * se), (est, expect)


@pytest.mark.parametrize(("covariance", "model"), [
    ("gaussian", lambda d, L: np.exp(-d ** 2 / (2 * L ** 2))),
    ("exponential", lambda d, L: np.exp(-d / L)),
])
def test_correlated_field_covariance(covariance, model):
    rng = np.random.default_rng(9)
    sigma, length = 2.0, 5000.0
    d = np.array([0.0, 2500.0, 5000.0, 10000.0])
    x = np.concatenate([[0.0], d * math.cos(0.7)])
    y = np.concatenate([[0.0], d * math.sin(0.7)])
    n = 3000
    prod = np.empty((n, len(d)))
    for i in range(n):
        f = correlated_field(x, y, sigma=sigma, length=length, covariance=covariance, rng=rng)
        prod[i] = f[0] * f[1:]
    est = prod.mean(axis=0)
    rho = model(d, length)
    se = sigma ** 2 * np.sqrt((1 + rho ** 2) / n)
    assert np.all(np.abs(est - sigma ** 2 * rho) < 5 * se), (est, sigma ** 2 * rho)


def test_ties_at_the_surfacings_in_between():
    sc = parse_scenario({**SCENARIO, "surfacing": {"every_tacks": 2, "duration": 60.0},
                         "gravity_ties": {"duration": 60.0, "at_surfacings": True}})
    traj = build_trajectory(sc, np.random.default_rng(11))
    assert len(traj.ties) == 3
    ids = [p.line_id for p in traj.phases if p.line_id.startswith("gravity-tie")]
    assert ids == ["gravity-tie-start", "gravity-tie-02", "gravity-tie-end"]
    t0, t1 = traj.ties[1]
    s = traj.evaluate(np.linspace(t0, t1, 50))
    assert np.max(np.abs(s.v_e)) < 1e-9 and np.max(np.abs(s.w_eb_b)) < 1e-12  # at rest, calm
    assert np.all(s.heave == 0.0)
    # without the option the same mission has the two ties only
    assert len(build_trajectory(parse_scenario({**SCENARIO, "surfacing": {
        "every_tacks": 2, "duration": 60.0}}), np.random.default_rng(11)).ties) == 2
