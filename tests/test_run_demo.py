"""End to end: simulate the demo survey, process it with the joint graph, check against truth.

The thresholds are set so that a broken field coupling fails: the recovered dg map must be far
better than no map at all (the demo field has a 12 mGal regional level plus local bodies), and
the run must produce every product of the contract, and the map's errors must agree with its
own sigmas (statistical consistency, the simulator's fixed seed).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgrav.pipeline.evaluation.metrics import evaluate
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.run import run_survey
from vgrav.surveys.simulate import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_products(tmp_path_factory):
    base = tmp_path_factory.mktemp("demo")
    simulate("demo", base / "survey")
    out = run_survey(base / "survey", report=False)
    return base / "survey", out


def test_products_complete(demo_products):
    _, out = demo_products
    for name in ("map.tif", "map.csv", "track.csv", "sensors.csv", "summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solver"]["converged"]
    stages = summary["timing"]["stage_seconds"]   # wall times only in the timing block
    assert set(stages) >= {"load", "preprocess", "solve", "covariance", "line_values",
                           "products", "survey.gpkg", "total"}
    assert summary["stage_order"][:2] == ["load", "preprocess"]
    assert "line_values" in summary["stage_order"] and "report" not in summary["stage_order"]
    # the solver history per iteration, its wall times apart
    history = summary["solver"]["history"]
    assert len(history) == summary["solver"]["iterations"] and "cost" in history[0]
    assert not any(k.endswith("_s") for k in history[0])
    assert "linearize_s" in summary["timing"]["solver"]["history"][0]
    for name in ("map.nc", "survey.gpkg", "vgrav.log"):
        assert (out / name).is_file(), name


def test_map_recovers_gravity_disturbance(demo_products):
    survey, out = demo_products
    products = read_products(out)
    truth = read_truth(survey / "truth")
    result = evaluate(products, truth)
    dg = result["map"]["constrained"]["dg"]
    # the truth's own rms about zero over the same nodes: what a map of zeros would score
    mp = products.map
    xn, yn = mp.grid.node_xy()
    constrained = np.isfinite(mp.band("dg").ravel())
    true_dg = truth.map.interpolate(xn[constrained], yn[constrained])["dg"]
    zero_rms = float(np.sqrt(np.nanmean(true_dg**2)))
    assert dg["n"] >= 10
    assert dg["rms"] < 0.25 * zero_rms, (dg, zero_rms)
    # measured on seed 1 over the covered nodes: dg 0.29 mGal (rms error/sigma 0.49), xi 0.51
    # and eta 0.27 arcsec, almost all level (relative 0.035", 0.040"): the level comes from
    # the two ties' deflections (1 arcsec each), so its sigma is 0.71"
    covered = result["map"]["covered"]
    assert covered["dg"]["rms"] < 1.0, covered["dg"]
    assert 0.3 < covered["dg"]["rms_normalized"] < 1.6, covered["dg"]
    for comp in ("xi", "eta"):
        c = covered[comp]
        assert c["rms"] < 1.6, (comp, c)
        assert c["level_sigma"] > 0.3 and abs(c["level_z"]) < 3.0, (comp, c)
        assert c["relative"]["rms"] < 0.2 and c["relative"]["rms_normalized"] < 1.6, (comp, c)


def test_track_position_accurate_and_consistent(demo_products):
    survey, out = demo_products
    result = evaluate(read_products(out), read_truth(survey / "truth"))
    pos = result["track"]["position"]
    # measured on seed 1: 0.14 m rms, rms(error/sigma) 0.63; the up channel 2.7 cm, which the
    # sea level the survey does not know (0.5 m sigma, GNSS 5 m up at the end) leaves open
    assert pos["horizontal"]["rms"] < 0.5
    assert 0.4 < pos["horizontal"]["rms_normalized"] < 1.6
    assert pos["up"]["rms"] < 0.1


def test_residuals_in_sensor_units(demo_products):
    """residuals.csv: signed, one row per component; residual = normalized x sigma, the
    declared sensor noise (depth 1 cm) plus the wave motion the pressure sensor does not see
    (0.15 m x exp(-0.08 depth): 1.4 cm at the demo's 30 m)."""
    import pandas as pd

    _, out = demo_products
    res = pd.read_csv(out / "residuals.csv")
    assert {"depth", "dvl_x", "dvl_y", "dvl_z", "gnss_east", "gnss_north", "gnss_up"} <= set(
        res["sensor"])
    depth = res[(res["sensor"] == "depth") & (res["rejected"] == 0)]
    ratio = depth["residual"] / depth["normalized"]
    ratio = ratio[np.abs(depth["normalized"]) > 1e-3]
    assert (ratio >= 0.01 - 1e-9).all()  # never below survey.toml [depth].sigma, m
    # on the tacks the residuals match their sigmas (measured: rms 1.16; 1.9 without the wave
    # term, whose 7-9 s period shows in the residuals)
    on_tack = depth[depth["line_id"].astype(str).str.match(r"T\d")]
    assert len(on_tack) > 100
    np.testing.assert_allclose(ratio[on_tack.index.intersection(ratio.index)], 0.0168, rtol=0.05)
    assert 0.6 < np.sqrt(np.mean(on_tack["normalized"] ** 2)) < 1.5
    assert (depth["residual"] < 0).any() and (depth["residual"] > 0).any()  # signed


def test_map_beats_the_per_line_solution(demo_products):
    """The joint map at the vehicle against the conventional per-line along-track values
    (track.csv ``*_raw``, no crossover coupling), both against the truth along the lines.
    Measured on seed 1: dg 0.52 vs 0.61 mGal, xi 0.63 vs 1.6", eta 0.80 vs 1.9"."""
    import pandas as pd

    survey, out = demo_products
    track = pd.read_csv(out / "track.csv")
    field = pd.read_csv(survey / "truth" / "track_field.csv")
    ok = track["dg_raw"].notna() & track["dg"].notna()
    assert ok.sum() > 500
    rms = {}
    for comp in ("dg", "xi", "eta"):
        truth = np.interp(track["t"][ok], field["t"], field[comp])
        rms[comp] = (float(np.sqrt(np.mean((track[comp][ok] - truth) ** 2))),
                     float(np.sqrt(np.mean((track[f"{comp}_raw"][ok] - truth) ** 2))))
    assert rms["dg"][0] < rms["dg"][1], rms
    assert rms["xi"][0] < 0.6 * rms["xi"][1] and rms["eta"][0] < 0.6 * rms["eta"][1], rms
    # the joint calibration brings the lines' own values together at the crossings
    assert np.isfinite(track["dg_line"][ok]).all()


def test_statistics_uncertainty_widens_sigmas_not_values(demo_products, tmp_path):
    """The fitted field statistics' own uncertainty (summary.json field_model) adds to the
    map's sigmas and leaves its values alone; switched off, the plug-in sigmas come back."""
    import dataclasses

    import pandas as pd

    from vgrav.pipeline.config import load_run_config

    survey, out = demo_products
    summary = json.loads((out / "summary.json").read_text())
    info = summary["field_model"]["statistics_uncertainty"]
    n_layer = len(summary["field_model"]["source_sigma_mgal"])
    assert len(info["log_sigma_factor"]) == n_layer + 2
    assert all(f > 1.0 for f in info["log_sigma_factor"])
    assert 0.0 <= info["variance_increase_median"] <= info["variance_increase_max"]
    config = load_run_config(None)
    plain = dataclasses.replace(config, field=dataclasses.replace(
        config.field, statistics_uncertainty=False))
    out_plain = run_survey(survey, out=tmp_path / "plain", report=False, config=plain)
    assert json.loads((out_plain / "summary.json").read_text())["field_model"][
        "statistics_uncertainty"] is None
    with_u = pd.read_csv(out / "map.csv", comment="#")
    without = pd.read_csv(out_plain / "map.csv", comment="#")
    both = with_u.merge(without, on=["x", "y"], suffixes=("", "_plain"))
    assert len(both) >= 0.9 * len(without)
    for comp in ("dg", "xi", "eta"):
        np.testing.assert_array_equal(both[comp], both[f"{comp}_plain"])
        assert np.all(both[f"{comp}_sigma"] >= both[f"{comp}_sigma_plain"] - 1e-9), comp
        assert np.all(both[f"{comp}_rel_sigma"] >= both[f"{comp}_rel_sigma_plain"] - 1e-9)
    assert np.any(both["dg_sigma"] > both["dg_sigma_plain"] * 1.001)
