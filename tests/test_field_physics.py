"""End to end, the physics of the field model on one small survey (issue 12's tests).

The demo survey with its tacks at two depths (20 and 40 m) and a 1 m M2 tide, the tide given
as a ``t, ssh`` series (SURVEY_FORMAT.md v1.1), processed three ways:

- as simulated: the ties give the deflection of the vertical (1 arcsec sigma) and the sea
  surface is known in time;
- the ties' deflections withheld: the deflection level is then barely determined (only the
  Earth rate turning a tilt error against a fixed deflection tells them apart), so its sigma
  must grow and still cover the error;
- the tide withheld (the constant mean surface instead of the series): the heights no longer
  follow the tide, and the sea-level process must take it up with an honest sigma.

Lines at two depths see one potential field, continued to the product surface at the mean
depth: the map must agree with the truth there within its sigmas.
"""

from __future__ import annotations

import shutil
import tomllib

import numpy as np
import pandas as pd
import pytest
import tomli_w

from vgrav.pipeline.evaluation.metrics import evaluate
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.run import run_survey
from vgrav.surveys.scenario import parse_scenario
from vgrav.surveys.simulate import simulate

pytestmark = pytest.mark.slow

TIDE_M = 1.0


def _scenario():
    from importlib import resources

    text = resources.files("vgrav.surveys").joinpath("scenarios/demo.toml").read_text()
    data = tomllib.loads(text)
    data["scenario"]["name"] = "demo-two-depth-tide"
    data["lines"]["tack_depths"] = [20.0, 40.0]
    data["lines"]["tie_depths"] = [30.0]
    data.setdefault("sea", {})
    data["sea"]["tides"] = [[TIDE_M, 12.4206, 40.0]]
    data["sea"]["ssh_file"] = "series"
    return parse_scenario(data, source="test_field_physics", name="demo-two-depth-tide")


def _without_deflections(folder) -> None:
    doc = tomllib.loads((folder / "survey.toml").read_text())
    for tie in doc.get("gravity_tie", []):
        for key in ("xi", "eta", "deflection_sigma"):
            tie.pop(key, None)
    (folder / "survey.toml").write_text(tomli_w.dumps(doc))


def _without_tide(folder) -> None:
    doc = tomllib.loads((folder / "survey.toml").read_text())
    series = pd.read_csv(folder / doc["survey"]["sea_surface_height"])
    doc["survey"]["sea_surface_height"] = float(series["ssh"].mean())
    (folder / "survey.toml").write_text(tomli_w.dumps(doc))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("field_physics")
    survey = base / "given"
    simulate(_scenario(), survey)
    out = {}
    for name, edit in (("given", None), ("no_deflection", _without_deflections),
                       ("no_tide", _without_tide)):
        folder = survey
        if edit is not None:
            folder = base / name
            shutil.copytree(survey, folder, ignore=shutil.ignore_patterns("products"))
            edit(folder)
        products = run_survey(folder, out=base / f"products-{name}", report=False)
        out[name] = (folder, evaluate(read_products(products), read_truth(survey / "truth")),
                     read_products(products))
    return out


def test_two_depths_continued_to_one_surface(runs):
    _, result, products = runs["given"]
    covered = result["map"]["covered"]
    assert products.summary["field_model"]["level"]["n_nodes"] > 0
    # one potential field seen at 20 and 40 m, mapped at the mean depth
    # measured (seed 1): dg 0.32 mGal, z 0.65; xi, eta level -0.21, 0.55 +- 0.71 arcsec
    assert covered["dg"]["rms"] < 0.6, covered["dg"]
    assert 0.3 < covered["dg"]["rms_normalized"] < 1.8, covered["dg"]
    for comp in ("xi", "eta"):
        assert abs(covered[comp]["level_z"]) < 3.0, (comp, covered[comp])
        assert covered[comp]["relative"]["rms_normalized"] < 1.8, (comp, covered[comp])


def test_deflection_level_sigma_grows_without_tie_deflections(runs):
    given = runs["given"][1]["map"]["covered"]
    free = runs["no_deflection"][1]["map"]["covered"]
    for comp in ("xi", "eta"):
        # the level comes from the ties' deflections (1 arcsec each) when they are given
        assert given[comp]["level_sigma"] < 1.0, (comp, given[comp])
        # measured: 7.7 and 8.1 arcsec against 0.71 (the Earth rate turning a tilt error
        # against the fixed deflection separates little in 40 minutes)
        assert free[comp]["level_sigma"] > 4.0 * given[comp]["level_sigma"], (comp, free[comp])
        # and the larger sigma still covers the error
        assert abs(free[comp]["level_z"]) < 3.0, (comp, free[comp])
        # the pattern does not depend on the level
        assert free[comp]["relative"]["rms"] < 2.0 * given[comp]["relative"]["rms"] + 0.05


def test_heights_follow_the_tide_series(runs):
    folder, _, products = runs["given"]
    track = products.track
    truth = read_truth(folder / "truth").trajectory
    h_true = np.interp(track["t"], truth["t"], truth["h"])
    err = track["h"].to_numpy(float) - h_true
    # the surface moves by 2 m peak to peak; the heights follow it to millimetres (3 mm)
    assert float(np.sqrt(np.mean(err**2))) < 0.015


def test_a_tide_left_out_is_taken_up_by_the_sea_level_process(runs):
    folder, result, products = runs["no_tide"]
    track = products.track
    truth = read_truth(folder / "truth").trajectory
    h_true = np.interp(track["t"], truth["t"], truth["h"])
    err = track["h"].to_numpy(float) - h_true
    z = err / track["sigma_up"].to_numpy(float)
    rms = float(np.sqrt(np.mean(err**2)))
    # the depth rows, the vertical channel and the fixes recover most of the 1 m tide (3.4 cm
    # rms left, against 3 mm with the series); the sigma covers what is left
    assert 0.015 < rms < 0.2, rms
    assert float(np.sqrt(np.mean(z**2))) < 2.0, (rms, z)
    covered = result["map"]["covered"]
    assert covered["dg"]["rms_normalized"] < 2.0, covered["dg"]
