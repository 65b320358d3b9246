"""The staged method end to end: ``vgrav run --method staged`` on a short simulated survey.

The survey is the demo's geometry with 40 % line lengths and a tie line long enough to cross all
three tacks (28 minutes). Thresholds are set from measured values with a margin (seed 1, see
docs/staged.md); a broken stage (sign of the specific force, the tie level, the water layer, the
levelling) moves the along-track dg by several mGal and fails them.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline.evaluation.metrics import evaluate
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.run import run_survey

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def staged_products(tmp_path_factory):
    from vgrav.surveys.scenario import resolve_scenario
    from vgrav.surveys.simulate import simulate

    sc = resolve_scenario("demo").scaled(0.4).replace(lines={"tie_length": 330.0})
    base = tmp_path_factory.mktemp("staged")
    simulate(sc, base / "survey")
    out = run_survey(base / "survey", report=False, method="staged")
    return base / "survey", out


def test_products_valid(staged_products):
    survey, out = staged_products
    products = read_products(out)  # the contract's reader validates every file
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "staged"
    assert summary["solver"]["converged"]
    assert set(summary["timing"]["stage_seconds"]) >= {"ekf", "along_track", "levelling",
                                                        "gridding"}
    assert summary["solver"]["n_crossovers"] >= 3
    assert products.map.constrained.sum() >= 10
    for name in ("accel_bias_z", "gyro_bias_z", "dvl_scale", "dvl_misalignment_z"):
        assert name in products.sensors.columns
        assert np.all(products.sensors[f"{name}_sigma"] > 0)
    track = products.track
    for col in ("dg_raw", "xi_raw", "eta_raw", "dg_raw_sigma"):
        assert col in track.columns
    lines = pd.read_csv(survey / "lines.csv")
    kind = dict(zip(lines.line_id, lines.kind, strict=True))
    on_survey = track.line_id.map(kind).isin(["tack", "tie"]).to_numpy()
    # tacks and ties have values, turns and transits do not (default lines = "survey")
    assert np.isfinite(track.dg[on_survey]).mean() > 0.95
    assert not np.isfinite(track.dg[~on_survey]).any()


def test_along_track_and_map_against_truth(staged_products):
    survey, out = staged_products
    result = evaluate(read_products(out), read_truth(survey / "truth"),
                      lines=pd.read_csv(survey / "lines.csv"))
    field = result["track"]["field"]
    # measured (seed 1): along-track dg 0.77 mGal rms (z 0.8), xi 2.3", eta 1.9" (z 0.9)
    assert field["dg"]["n"] > 400
    assert field["dg"]["rms"] < 2.0, field["dg"]
    assert field["xi"]["rms"] < 5.0 and field["eta"]["rms"] < 5.0, field
    for comp in ("dg", "xi", "eta"):
        assert 0.2 < field[comp]["rms_normalized"] < 2.5, (comp, field[comp])
    covered = result["map"]["covered"]
    assert covered["dg"]["n"] >= 10
    assert covered["dg"]["rms"] < 2.0, covered["dg"]
    assert 0.1 < covered["dg"]["rms_normalized"] < 3.0, covered["dg"]
    pos = result["track"]["position"]["horizontal"]
    assert pos["rms"] < 1.0 and 0.3 < pos["rms_normalized"] < 2.0, pos


def test_staged_config_keys_are_strict(tmp_path):
    from vgrav.pipeline.config import load_run_config
    from vgrav.surveys.errors import InputError

    path = tmp_path / "run.toml"
    path.write_text("[staged]\nlevelling_mode = \"c\"\n[staged.ekf]\ngate = 4.0\n"
                    "[staged.along_track]\nfilter_sigma = 80.0\n")
    cfg = load_run_config(path)
    assert cfg.staged.levelling_mode == "c"
    assert cfg.staged.ekf.gate == 4.0
    assert cfg.staged.along_track.filter_sigma == 80.0
    path.write_text("[staged.ekf]\ngaet = 4.0\n")
    with pytest.raises(InputError, match="gaet"):
        load_run_config(path)


def test_levelling_removes_a_synthetic_line_offset():
    """An offset added to one line's along-track values is taken out by the levelling."""
    from vgrav.pipeline.staged.method import level_along_track

    rng = np.random.default_rng(3)
    # three east-west lines and one north-south tie line, 1 m/s, 400 m each
    rows = []
    t0 = 0.0
    for i, y0 in enumerate((-100.0, 0.0, 100.0)):
        x = np.arange(-200.0, 200.0, 1.0)
        rows.append(pd.DataFrame({"t": t0 + np.arange(x.size), "line_id": f"T{i}", "x": x,
                                  "y": np.full(x.size, y0)}))
        t0 += x.size + 200.0
    y = np.arange(-200.0, 200.0, 1.0)
    rows.append(pd.DataFrame({"t": t0 + np.arange(y.size), "line_id": "X", "x": np.zeros(y.size),
                              "y": y}))
    tab = pd.concat(rows, ignore_index=True)
    field_dg = 5.0 + 0.01 * tab.x.to_numpy()
    offsets = {"T0": 0.0, "T1": 3.0, "T2": 0.0, "X": 0.0}
    dg = field_dg + tab.line_id.map(offsets).to_numpy() + rng.normal(0, 0.01, len(tab))
    table = pd.DataFrame({"t": tab.t, "line_id": tab.line_id, "dg": dg, "xi": 0.0 * dg,
                          "eta": 0.0 * dg})
    lat = 45.0 + tab.y.to_numpy() / 111e3
    lon = 10.0 + tab.x.to_numpy() / 78e3
    lev, cross, _res = level_along_track(table, tab.x.to_numpy(), tab.y.to_numpy(), lat, lon,
                                        mode="c")
    assert (cross.stage == "raw").sum() == 3
    err = lev.dg.to_numpy() - field_dg
    # the datum is the mean: a 3 mGal offset on one of four lines leaves 0.75 on every line
    for line, e in pd.Series(err).groupby(tab.line_id.to_numpy()):
        assert abs(e.mean() - 0.75) < 0.05, (line, e.mean())
