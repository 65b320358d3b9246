"""`vgrav evaluate`: errors of products against a synthetic truth with known injected errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pyproj
import pytest

from vgrav.factors.grid import MapGrid
from vgrav.pipeline import cli
from vgrav.pipeline.evaluate import resolve_inputs
from vgrav.pipeline.evaluation.metrics import error_stats, evaluate, wrap_degrees
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.products.writer import write_products
from vgrav.pipeline.solution import MapProduct
from vgrav.surveys.columns import TRACK
from vgrav.surveys.errors import InputError

EPSG = 32636
X0, Y0, S, NX, NY = 300000.0, 6650000.0, 250.0, 9, 7
TRACK_IY = 3  # the track runs along this row of nodes
SPEED = 5.0  # m/s, along grid x: 400 s span the grid
TO_LONLAT = pyproj.Transformer.from_crs(EPSG, 4326, always_xy=True)
GEOD = pyproj.Geod(ellps="WGS84")
D_EAST, D_NORTH, D_UP = 2.0, -1.0, 0.5  # injected position error, m


def field(x, y):
    """Truth map fields: bilinear in x, y, so bilinear interpolation reproduces them exactly."""
    u, v = (np.asarray(x) - X0) / 1000.0, (np.asarray(y) - Y0) / 1000.0
    return {"dg": 10.0 + 1.5 * u - 2.0 * v + 0.7 * u * v,
            "xi": -3.0 + 0.4 * u + 0.1 * v - 0.2 * u * v,
            "eta": 1.0 - 0.3 * u + 0.6 * v + 0.05 * u * v}


def truth_tables(heading_fn=None):
    # Fine truth grid, offset by half its spacing so product nodes fall inside its cells.
    fx = np.arange(X0 - 475.0, X0 + (NX - 1) * S + 500.0, 50.0)
    fy = np.arange(Y0 - 475.0, Y0 + (NY - 1) * S + 500.0, 50.0)
    xx, yy = np.meshgrid(fx, fy)
    lon, lat = TO_LONLAT.transform(xx.ravel(), yy.ravel())
    tmap = pd.DataFrame({"x": xx.ravel(), "y": yy.ravel(), "lon": lon, "lat": lat,
                         **field(xx.ravel(), yy.ravel())})
    t = np.arange(0.0, 400.0 + 1e-9, 0.1)
    lon, lat = TO_LONLAT.transform(X0 + SPEED * t, np.full(t.shape, Y0 + TRACK_IY * S))
    heading = np.full(t.shape, 90.0) if heading_fn is None else heading_fn(t)
    traj = pd.DataFrame({"t": t, "lat": lat, "lon": lon, "h": -100.0, "v_east": SPEED,
                         "v_north": 0.0, "v_up": 0.0, "roll": 1.0, "pitch": -2.0,
                         "heading": heading})
    track_field = pd.DataFrame({"t": t, "dg": 5.0 + 0.01 * t, "xi": 2.0 - 0.001 * t,
                                "eta": 0.5 + 0.002 * t})
    sensors = pd.DataFrame({"t": [0.0, 400.0], "accel_bias_z": [1e-4, 3e-4]})
    return {"map": tmap, "trajectory": traj, "track_field": track_field, "sensors": sensors}


def product_map():
    grid = MapGrid(pyproj.CRS.from_epsg(EPSG), X0, Y0, S, NX, NY)
    xn, yn = grid.node_xy()
    true = {k: v.reshape(NY, NX) for k, v in field(xn, yn).items()}
    iy, ix = np.mgrid[0:NY, 0:NX]
    near = np.abs(iy - TRACK_IY) <= 1
    constrained = np.ones((NY, NX), bool)
    constrained[0, 0] = False
    return MapProduct(
        grid=grid,
        dg=true["dg"] + np.where(near, 0.3, -1.0), dg_sigma=np.full((NY, NX), 0.3),
        xi=true["xi"] + np.where((ix + iy) % 2 == 0, 0.5, -0.5),
        xi_sigma=np.full((NY, NX), 0.25),
        eta=true["eta"], eta_sigma=np.full((NY, NX), np.nan),
        constrained=constrained, reference_depth_m=100.0)


def product_track(tables, t=None, heading=None):
    t = np.append(0.55 + np.arange(400.0), 401.0) if t is None else t  # last: after the truth
    lon, lat = TO_LONLAT.transform(X0 + SPEED * t, np.full(t.shape, Y0 + TRACK_IY * S))
    az = math.degrees(math.atan2(D_EAST, D_NORTH))
    lon, lat, _ = GEOD.fwd(lon, lat, np.full(t.shape, az), np.full(t.shape, math.hypot(
        D_EAST, D_NORTH)))
    tf = tables["track_field"]
    frame = pd.DataFrame({
        "t": t, "line_id": "L1", "lat": lat, "lon": lon, "h": -100.0 + D_UP, "depth": 100.0,
        "v_east": SPEED + 0.01, "v_north": 0.0, "v_up": 0.0, "roll": 1.0 + 10.0 / 3600,
        "pitch": -2.0, "heading": (90.0 - 5.0 / 3600) if heading is None else heading,
        "dg": np.interp(t, tf["t"], tf["dg"]) + 0.2, "xi": np.interp(t, tf["t"], tf["xi"]),
        "eta": np.interp(t, tf["t"], tf["eta"]) - 0.1,
        "sigma_east": 2.0, "sigma_north": 0.5, "sigma_up": 0.25,
        "dg_sigma": 0.1, "xi_sigma": 1.0, "eta_sigma": np.nan})
    return frame[list(TRACK)]


def make_survey(root, *, tables=None, track=None, lines=None, sensors=None):
    tables = truth_tables() if tables is None else tables
    root.mkdir(parents=True, exist_ok=True)
    (root / "survey.toml").write_text('[survey]\nname = "synthetic"\n')
    truth = root / "truth"
    truth.mkdir()
    for name, frame in tables.items():
        frame.to_csv(truth / f"{name}.csv", index=False)
    if lines is not None:
        lines.to_csv(root / "lines.csv", index=False)
    if sensors is None:
        sensors = pd.DataFrame({"t": [0.0, 200.0, 400.0],
                                "accel_bias_z": np.array([1e-4, 2e-4, 3e-4]) + 1e-5,
                                "accel_bias_z_sigma": 1e-5, "gyro_bias_x": 0.0,
                                "gyro_bias_x_sigma": 1.0})
    write_products(root / "products", map_product=product_map(),
                   track=product_track(tables) if track is None else track, sensors=sensors,
                   summary={"survey": {"name": "synthetic"}}, ellipsoid="WGS84",
                   time_origin="2026-06-01T00:00:00Z")
    return root


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    return make_survey(tmp_path_factory.mktemp("eval") / "survey")


@pytest.fixture(scope="module")
def result(survey):
    return evaluate(read_products(survey / "products"), read_truth(survey / "truth"),
                    cover_distance_m=1.5 * S)


def test_error_stats():
    s = error_stats([0.3, -0.3, np.nan, 0.3], [0.3, 0.3, 1.0, np.nan])
    assert s["n"] == 3 and s["n_normalized"] == 2
    assert s["mean"] == pytest.approx(0.1) and s["rms"] == pytest.approx(0.3)
    assert s["max_abs"] == pytest.approx(0.3) and s["rms_normalized"] == pytest.approx(1.0)
    empty = error_stats([])
    assert empty["n"] == 0 and empty["rms"] is None and empty["rms_normalized"] is None


def test_map_errors_over_covered_area(result):
    cov = result["map"]["covered"]
    assert cov["n_nodes"] == 3 * NX and cov["n_outside_truth"] == 0
    assert result["map"]["n_cover_states"] == 401 and result["map"]["cover_lines"] == "all"
    dg = cov["dg"]
    assert dg["n"] == 3 * NX
    for key, want in (("rms", 0.3), ("mean", 0.3), ("max_abs", 0.3), ("rms_normalized", 1.0)):
        assert dg[key] == pytest.approx(want, rel=1e-5), key
    xi = cov["xi"]
    assert xi["rms"] == pytest.approx(0.5, rel=1e-5)
    assert xi["rms_normalized"] == pytest.approx(2.0, rel=1e-5)
    assert abs(xi["mean"]) < 0.5 / 3 * 1.0001  # checkerboard of +-0.5 over 27 nodes
    eta = cov["eta"]
    assert eta["rms"] < 1e-5 and eta["rms_normalized"] is None  # no sigma


def test_map_errors_over_constrained_nodes(result):
    con = result["map"]["constrained"]
    n = NX * NY - 1
    assert con["n_nodes"] == n
    n_far = n - 3 * NX
    want = math.sqrt((3 * NX * 0.09 + n_far * 1.0) / n)
    assert con["dg"]["rms"] == pytest.approx(want, rel=1e-5)
    assert con["dg"]["max_abs"] == pytest.approx(1.0, rel=1e-5)
    assert con["dg"]["mean"] == pytest.approx((3 * NX * 0.3 - n_far) / n, rel=1e-5)


def test_track_errors(result):
    tr = result["track"]
    assert tr["n_states"] == 401 and tr["n_outside_truth"] == 1
    pos = tr["position"]
    assert pos["east"]["n"] == 400
    assert pos["east"]["mean"] == pytest.approx(D_EAST, abs=1e-4)
    assert pos["north"]["mean"] == pytest.approx(D_NORTH, abs=1e-4)
    assert pos["up"]["mean"] == pytest.approx(D_UP, abs=1e-4)
    assert pos["east"]["rms_normalized"] == pytest.approx(1.0, abs=1e-4)
    assert pos["north"]["rms_normalized"] == pytest.approx(2.0, abs=1e-3)
    assert pos["horizontal"]["rms"] == pytest.approx(math.hypot(D_EAST, D_NORTH), abs=1e-4)
    assert pos["horizontal"]["rms_normalized"] == pytest.approx(math.sqrt(2.5), abs=1e-3)
    assert tr["velocity"]["east"]["mean"] == pytest.approx(0.01, abs=1e-9)
    assert tr["velocity"]["north"]["rms"] == 0.0
    assert tr["attitude"]["roll"]["mean"] == pytest.approx(10.0, abs=1e-5)
    assert tr["attitude"]["heading"]["mean"] == pytest.approx(-5.0, abs=1e-5)
    assert tr["attitude"]["pitch"]["rms"] < 1e-5
    f = tr["field"]
    assert f["dg"]["rms"] == pytest.approx(0.2, abs=1e-5)
    assert f["dg"]["rms_normalized"] == pytest.approx(2.0, abs=1e-4)
    assert f["xi"]["rms"] < 1e-5 and f["xi"]["rms_normalized"] < 1e-5
    assert f["eta"]["mean"] == pytest.approx(-0.1, abs=1e-5)
    assert f["eta"]["rms_normalized"] is None


def test_sensor_errors(result):
    s = result["sensors"]
    assert set(s) == {"accel_bias_z"}  # gyro_bias_x has no truth
    assert s["accel_bias_z"]["n"] == 3
    assert s["accel_bias_z"]["mean"] == pytest.approx(1e-5, rel=1e-6)
    assert s["accel_bias_z"]["rms_normalized"] == pytest.approx(1.0, rel=1e-6)


def _somigliana_wgs84(lat_deg, h):
    """Normal gravity (m/s^2), closed Somigliana formula with the second-order height term."""
    a, f, gm, w = 6378137.0, 1 / 298.257223563, 3.986004418e14, 7.292115e-5
    ge, gp = 9.7803253359, 9.8321849379
    b = a * (1 - f)
    k = (b * gp - a * ge) / (a * ge)
    e2 = f * (2 - f)
    s2 = math.sin(math.radians(lat_deg)) ** 2
    g0 = ge * (1 + k * s2) / math.sqrt(1 - e2 * s2)
    m = w * w * a * a * b / gm
    return g0 * (1 - 2 / a * (1 + f + m - 2 * f * s2) * h + 3 * h * h / (a * a))


def test_accel_bias_truth_includes_the_scale_error_times_gravity(tmp_path):
    # The sensor outputs K (f + b): without scale states the estimated bias is K b + (K - 1) f.
    tables = truth_tables()
    kx, kz = 1.0 - 3e-5, 1.0 + 2e-5
    tables["sensors"] = pd.DataFrame({"t": [0.0, 400.0], "accel_bias_x": [2e-4, 2e-4],
                                      "accel_bias_z": [1e-4, 3e-4], "accel_scale_x": kx,
                                      "accel_scale_z": kz})
    traj = tables["trajectory"]
    gamma = _somigliana_wgs84(float(traj["lat"].iloc[0]), -100.0)
    roll, pitch = math.radians(1.0), math.radians(-2.0)
    f_x = gamma * math.sin(pitch)                       # FRD, at rest: f = -g
    f_z = -gamma * math.cos(roll) * math.cos(pitch)
    t = np.array([0.0, 200.0, 400.0])
    true_x = kx * 2e-4 + (kx - 1) * f_x
    true_z = kz * np.interp(t, [0, 400], [1e-4, 3e-4]) + (kz - 1) * f_z
    est = pd.DataFrame({"t": t, "accel_bias_x": true_x + 2e-6, "accel_bias_x_sigma": 1e-6,
                        "accel_bias_z": true_z - 1e-6, "accel_bias_z_sigma": 1e-6})
    root = make_survey(tmp_path / "s", tables=tables, sensors=est)
    s = evaluate(read_products(root / "products"), read_truth(root / "truth"))["sensors"]
    # (K - 1) g is 20-30 ppm of g, 20-30 mGal: the errors would be that large without it
    assert s["accel_bias_x"]["mean"] == pytest.approx(2e-6, abs=1e-10)
    assert s["accel_bias_z"]["mean"] == pytest.approx(-1e-6, abs=1e-10)
    assert s["accel_bias_z"]["rms_normalized"] == pytest.approx(1.0, abs=1e-4)


def test_heading_wraps_through_north(tmp_path):
    def heading(t):  # crosses north at t = 5 s
        return np.mod(359.0 + 0.2 * t, 360.0)

    tables = truth_tables(heading_fn=heading)
    # 4.998 s: truth 359.9996 deg, product 0.0006 deg (the difference itself wraps).
    t = np.array([4.45, 4.95, 4.998, 5.0, 5.05, 5.55, 6.0])
    track = product_track(tables, t=t, heading=np.mod(heading(t) + 0.001, 360.0))
    root = make_survey(tmp_path / "s", tables=tables, track=track)
    res = evaluate(read_products(root / "products"), read_truth(root / "truth"))
    att = res["track"]["attitude"]["heading"]
    assert att["n"] == t.size
    assert att["mean"] == pytest.approx(3.6, abs=1e-6)
    assert att["max_abs"] == pytest.approx(3.6, abs=1e-6)
    assert wrap_degrees(0.01 - 359.99) == pytest.approx(0.02)
    assert wrap_degrees(359.99 - 0.01) == pytest.approx(-0.02)


def test_tack_lines_define_the_covered_area(tmp_path):
    # Only the first 100 s are a tack: the covered area shrinks to nodes near x < 500 m.
    lines = pd.DataFrame({"line_id": ["A", "B"], "t_start": [0.0, 100.5],
                          "t_end": [100.0, 402.0], "kind": ["tack", "turn"]})
    root = make_survey(tmp_path / "s", lines=lines)
    assert cli.main(["evaluate", str(root), "--cover-distance", str(1.5 * S)]) == 0
    res = json.loads((root / "products" / "evaluation.json").read_text())
    assert res["map"]["cover_lines"] == "tack"
    assert res["map"]["n_cover_states"] == 100
    # States reach x = 5 * 99.55 + 2 m; nodes ix = 0..3 are within 375 m, on 3 rows.
    assert res["map"]["covered"]["n_nodes"] == 4 * 3


def test_cli_writes_evaluation_json(survey, capsys, tmp_path):
    out = tmp_path / "e.json"
    assert cli.main(["evaluate", str(survey / "products"), "--json", str(out),
                     "--cover-distance", "375"]) == 0
    text = capsys.readouterr().out
    assert "evaluation written to" in text and "heading" in text
    res = json.loads(out.read_text())
    assert set(res) >= {"format_version", "products", "truth", "survey", "units", "map",
                        "track", "sensors"}
    assert res["survey"] == "synthetic"
    assert res["map"]["covered"]["dg"]["rms_normalized"] == pytest.approx(1.0, rel=1e-5)
    assert not (survey / "products" / "evaluation.json").exists()


def test_resolve_inputs(survey):
    p, t, j, s = resolve_inputs(survey)
    assert (p, t, j, s) == (survey / "products", survey / "truth",
                            survey / "products" / "evaluation.json", survey)
    p, t, _, s = resolve_inputs(survey / "products")
    assert (p, t, s) == (survey / "products", survey / "truth", survey)


@pytest.mark.parametrize("case, message", [
    ("missing", "no such folder"),
    ("neither", "neither a products folder"),
    ("no_products", "has no products/ folder"),
    ("no_truth", "no --truth given"),
    ("bad_truth_arg", "--truth"),
    ("truth_file_missing", "map.csv: missing"),
    ("truth_wrong_crs", "must be in the product CRS"),
    ("truth_not_grid", "not a complete regular grid"),
    ("truth_bad_cell", "is not a number"),
    ("products_incomplete", "track.csv: missing"),
])
def test_bad_inputs_exit_2(case, message, tmp_path, capsys):
    args = None
    if case == "missing":
        args = [str(tmp_path / "nope")]
    elif case == "neither":
        (tmp_path / "x").mkdir()
        args = [str(tmp_path / "x")]
    elif case == "no_products":
        (tmp_path / "s").mkdir()
        (tmp_path / "s" / "survey.toml").write_text("")
        args = [str(tmp_path / "s")]
    else:
        root = make_survey(tmp_path / "s")
        args = [str(root)]
        truth = root / "truth"
        if case == "no_truth":
            for p in truth.iterdir():
                p.unlink()
            truth.rmdir()
        elif case == "bad_truth_arg":
            args += ["--truth", str(tmp_path / "elsewhere")]
        elif case == "truth_file_missing":
            (truth / "map.csv").unlink()
        elif case == "truth_wrong_crs":
            m = pd.read_csv(truth / "map.csv")
            m["x"] += 100.0
            m.to_csv(truth / "map.csv", index=False)
        elif case == "truth_not_grid":
            m = pd.read_csv(truth / "map.csv")
            m.drop(index=17).to_csv(truth / "map.csv", index=False)
        elif case == "truth_bad_cell":
            lines = (truth / "trajectory.csv").read_text().splitlines()
            lines[3] = lines[3].replace(",-100.0,", ",deep,", 1)
            (truth / "trajectory.csv").write_text("\n".join(lines) + "\n")
        elif case == "products_incomplete":
            (root / "products" / "track.csv").unlink()
    assert cli.main(["evaluate", *args]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_extension_columns_in_track_are_ignored(tmp_path):
    tables = truth_tables()
    track = product_track(tables).assign(kind="tack", speed=SPEED)
    root = make_survey(tmp_path / "s", tables=tables, track=track)
    res = evaluate(read_products(root / "products"), read_truth(root / "truth"))
    assert res["track"]["position"]["east"]["mean"] == pytest.approx(D_EAST, abs=1e-4)


def test_negative_cover_distance_is_input_error(survey):
    with pytest.raises(InputError, match="cover distance"):
        evaluate(read_products(survey / "products"), read_truth(survey / "truth"),
                 cover_distance_m=-1.0)
