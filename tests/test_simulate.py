"""End-to-end simulation: folder contract, reader/check, determinism, noise statistics."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pandas as pd
import pytest
from scipy.interpolate import LinearNDInterpolator

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.pipeline import cli
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey
from vgrav.surveys.scenario import resolve_scenario
from vgrav.surveys.scenario_sections import ImuFault
from vgrav.surveys.simulate import _gravity_function, declared_imu, simulate
from vgrav.surveys.trajectory import build_trajectory
from vgrav.surveys.truth_field import TruthField

SCALE = 0.25          # a quarter of the demo's lines and stationary times: about 25 minutes
FILES = ["survey.toml", "imu.parquet", "depth.csv", "dvl.csv", "gnss.csv", "lines.csv",
         "truth/trajectory.csv", "truth/track_field.csv", "truth/map.csv", "truth/sensors.csv"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "demo"
    res = simulate("demo", out, duration_scale=SCALE)
    return out, res


def test_folder_contract_and_reader(demo):
    out, res = demo
    for name in FILES:
        assert (out / name).is_file(), name
    assert not (out / "calibration.toml").exists()
    survey = load_survey(out)                      # strict: every check of the reader passes
    assert survey.config.imu.kind == "increments"
    assert len(survey.config.gravity_ties) == 2
    assert survey.config.survey.reference_depth == pytest.approx(res.reference_depth)
    assert res.reference_depth == pytest.approx(30.0, abs=0.1)
    assert cli.main(["check", str(out)]) == 0
    lines = pd.read_csv(out / "lines.csv")
    assert np.all(lines["t_start"].to_numpy()[1:] == lines["t_end"].to_numpy()[:-1])
    assert set(lines["kind"]) <= {"tack", "tie", "turn", "transit", "surface"}
    assert (lines["kind"] == "tack").sum() == 3 and (lines["kind"] == "tie").sum() == 1
    imu = pd.read_parquet(out / "imu.parquet")
    assert list(imu.columns) == ["t", "dtheta_x", "dtheta_y", "dtheta_z", "dvel_x", "dvel_y",
                                 "dvel_z"]
    assert imu.iloc[0, 1:].isna().all() and not imu.iloc[1:].isna().any().any()
    assert np.allclose(np.diff(imu["t"]), 0.01)


def test_same_seed_byte_identical_other_seed_differs(demo, tmp_path):
    out, _ = demo
    again = tmp_path / "again"
    simulate("demo", again, duration_scale=SCALE)
    for name in FILES:
        assert (out / name).read_bytes() == (again / name).read_bytes(), name
    other = tmp_path / "other"
    simulate("demo", other, duration_scale=SCALE, seed=99)
    assert (other / "imu.parquet").read_bytes() != (out / "imu.parquet").read_bytes()
    assert "seed 99" in (other / "survey.toml").read_text()


def test_truth_is_consistent(demo):
    out, res = demo
    sc = resolve_scenario("demo").scaled(SCALE)
    doc = tomllib.loads((out / "survey.toml").read_text())
    track = pd.read_csv(out / "truth" / "track_field.csv")
    traj = pd.read_csv(out / "truth" / "trajectory.csv")
    mp = pd.read_csv(out / "truth" / "map.csv")
    assert np.array_equal(track["t"], traj["t"])
    # the map is at the reference depth; on the lines the vehicle is within centimetres of it,
    # so the track value is the map value (nearest node, 25 m grid) + the water-layer change
    lines = pd.read_csv(out / "lines.csv")
    on = np.zeros(len(traj), bool)
    for _, row in lines[lines["kind"].isin(["tack", "tie"])].iterrows():
        on |= (traj["t"] >= row.t_start) & (traj["t"] <= row.t_end)
    interp = LinearNDInterpolator(mp[["lon", "lat"]].to_numpy(), mp["dg"].to_numpy())
    dg_map = interp(traj["lon"][on], traj["lat"][on])
    depth = -traj["h"][on]
    expect = dg_map - 0.0861363 * (depth - res.reference_depth)
    assert np.nanmax(np.abs(track["dg"][on] - expect)) < 0.05
    # gravity ties: the absolute gravity at the tie point, within the tie's error
    fld = TruthField.from_scenario(sc, np.random.default_rng(0))
    for tie in doc["gravity_tie"]:
        r = geodetic_to_ecef(tie["lat"], tie["lon"], tie["h"], sc.scenario.ellipsoid)
        g = np.linalg.norm(fld.gravity_ecef(r[None])) / MGAL
        assert abs(tie["gravity"] - g) < 5 * sc.gravity_ties.sigma
    # declared figures: the bias model term by term (Gauss-Markov, random walk, drift)
    decl = declared_imu(sc)
    for key in ("accel_bias_instability", "accel_bias_random_walk", "accel_bias_drift"):
        assert doc["imu"][key] == pytest.approx(decl[key])
    assert decl["accel_bias_random_walk"] == sc.imu.accel_bias_random_walk == 2.0
    assert decl["accel_bias_drift"] == sc.imu.accel_bias_drift == 10.0


def test_field_spline_accuracy():
    """The bodies' field is splined in time for the IMU synthesis: check it against the exact
    field at random times (bound: 1e-6 mGal for the 0.5 s step)."""
    sc = resolve_scenario("demo").scaled(SCALE)
    traj = build_trajectory(sc, np.random.default_rng(1))
    fld = TruthField.from_scenario(sc, np.random.default_rng(1))
    grav = _gravity_function(traj, fld, sc.output.field_step, traj.duration, pad=5.0)
    t = np.random.default_rng(4).uniform(0.0, traj.duration, 3000)
    smp = traj.evaluate(t)
    err = grav.spline(t) - fld.bodies_ecef(smp.r_e)
    assert np.max(np.abs(err)) / MGAL < 1e-6
    assert np.max(np.abs(fld.bodies_ecef(smp.r_e))) / MGAL > 1.0


def test_noise_statistics_match_the_configuration(tmp_path):
    """White noise only: noisy minus error-free outputs (same seed, so the same motion) have
    the configured rms within sampling error."""
    base = resolve_scenario("demo").scaled(SCALE).ideal()
    noisy = base.replace(
        imu={"gyro_arw": 0.002, "accel_vrw": 1.0},
        depth={"sigma": 0.01}, dvl={"sigma": 0.003},
        gnss={"sigma_horizontal": 3.0, "sigma_vertical": 5.0, "sigma_velocity": 0.1})
    a, b = tmp_path / "ideal", tmp_path / "noisy"
    simulate(base, a)
    simulate(noisy, b)
    ia, ib = pd.read_parquet(a / "imu.parquet"), pd.read_parquet(b / "imu.parquet")
    dt = 0.01
    d_th = (ib[["dtheta_x", "dtheta_y", "dtheta_z"]] - ia[["dtheta_x", "dtheta_y",
                                                          "dtheta_z"]]).to_numpy()[1:]
    d_v = (ib[["dvel_x", "dvel_y", "dvel_z"]] - ia[["dvel_x", "dvel_y", "dvel_z"]]).to_numpy()[1:]
    n = d_th.size
    tol = 4 / math.sqrt(2 * n)
    assert np.std(d_th) == pytest.approx(0.002 * math.pi / 180 / 60 * math.sqrt(dt), rel=tol)
    assert np.std(d_v) == pytest.approx(1.0 * MGAL * math.sqrt(dt), rel=tol)
    # the velocity noise averaged over 60 s: the source's 0.1-0.2 mGal
    m = 6000
    k = len(d_v) // m
    avg = d_v[: k * m, 2].reshape(k, m).sum(axis=1) / (m * dt) / MGAL
    assert 0.05 < np.std(avg) < 0.3
    for name, col, sigma in (("depth.csv", "depth", 0.01), ("dvl.csv", "vx", 0.003)):
        da = pd.read_csv(a / name)
        db = pd.read_csv(b / name)
        diff = (db[col] - da[col]).dropna().to_numpy()
        assert np.std(diff) == pytest.approx(sigma, rel=4 / math.sqrt(2 * len(diff)))
    ga, gb = pd.read_csv(a / "gnss.csv"), pd.read_csv(b / "gnss.csv")
    assert np.array_equal(ga["t"], gb["t"])
    dh = (gb["h"] - ga["h"]).to_numpy()
    assert np.std(dh) == pytest.approx(5.0, rel=4 / math.sqrt(2 * len(dh)))


def test_redundant_pressure_csv_gap_and_fault(tmp_path):
    sc = resolve_scenario("demo").scaled(SCALE).ideal().replace(
        imu={"kind": "redundant", "gyro_arw": 0.002, "fault": (
            ImuFault(kind="step", sensor="gyro_3", t_start=600.0, magnitude=5.0),
            ImuFault(kind="gap", t_start=300.0, duration=0.5))},
        depth={"quantity": "pressure"}, output={"imu_format": "csv"})
    out = tmp_path / "red"
    simulate(sc, out)
    survey = load_survey(out)
    assert survey.calibration is not None and len(survey.calibration.gyro) == 6
    imu = pd.read_csv(out / "imu.csv")
    assert [c for c in imu.columns if c.startswith("gyro_")] == [f"gyro_{i}" for i in
                                                                  range(1, 7)]
    t = imu["t"].to_numpy()
    assert np.max(np.diff(t)) == pytest.approx(0.51)            # the gap: 50 samples lost
    assert not np.any((t > 300.0) & (t <= 300.5))
    # parity of the six gyros (nominal axes): the step on gyro 3 appears at 600 s
    axes = np.array(survey.calibration.gyro.axes)
    u = imu[[f"gyro_{i}" for i in range(1, 7)]].to_numpy()[1:]
    null = np.linalg.svd(axes.T)[2][3:]                          # 3 x 6, null @ axes = 0
    parity = u @ null.T
    tt = t[1:]
    before = parity[(tt > 320) & (tt < 590)].mean(axis=0)
    after = parity[(tt > 610) & (tt < 900)].mean(axis=0)
    expect = null[:, 2] * 5.0 * math.pi / 180 / 3600 * 0.01
    assert np.allclose(after - before, expect, atol=0.05 * np.abs(expect).max())
    depth = pd.read_csv(out / "depth.csv")
    assert "pressure" in depth.columns and depth["pressure"].max() > 25.0


def test_atomic_output_and_existing_folder(tmp_path):
    out = tmp_path / "x"

    def fail(stage, fraction):
        if stage == "map":
            raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        simulate("demo", out, duration_scale=0.1, progress=fail)
    assert not out.exists()
    assert not list(tmp_path.iterdir())
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="exists and is not empty"):
        simulate("demo", out, duration_scale=0.1)
    simulate("demo", out, duration_scale=0.1, overwrite=True)
    assert (out / "survey.toml").exists() and not (out / "keep.txt").exists()


def test_cli(tmp_path, capsys):
    out = tmp_path / "c"
    assert cli.main(["simulate", "demo", str(out), "--duration-scale", "0.1", "--seed", "3",
                     "--no-progress"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (out / "survey.toml").exists()
    assert cli.main(["simulate", "no-such", str(tmp_path / "d")]) == 2
    assert cli.main(["simulate", "demo", str(out)]) == 2       # exists
    assert cli.main(["simulate", "demo", str(tmp_path / "e"), "--seed", "-1"]) == 2


def test_rates_kind_is_increments_over_dt(demo, tmp_path):
    out, _ = demo
    rates = tmp_path / "rates"
    sc = resolve_scenario("demo").scaled(SCALE)
    simulate(sc.replace(imu={"kind": "rates"}), rates)
    load_survey(rates)
    a = pd.read_parquet(out / "imu.parquet").to_numpy()[1:]
    b = pd.read_parquet(rates / "imu.parquet").to_numpy()[1:]
    assert np.array_equal(a[:, 0], b[:, 0])
    assert np.allclose(b[:, 1:] * 0.01, a[:, 1:], rtol=1e-14, atol=1e-18)
