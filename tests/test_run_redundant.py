"""End to end with a redundant IMU: `vgrav run` detects, isolates and excludes the faulty
sensors of the demo-redundant survey, and writes parity.csv, the summary's fdi block and the
report's section.

The issue (16) behind it: `vgrav run` did not pass the survey's ARW/VRW to the combination
and estimated the noise from the median parity^2 with its mean in it, so a 10 mGal
accelerometer step on one sensor went unnoticed. Here the scenario's 5 deg/h gyro step is
joined by a 10 mGal step on accelerometer 2.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline.run import run_survey
from vgrav.surveys.scenario import resolve_scenario
from vgrav.surveys.scenario_sections import ImuFault
from vgrav.surveys.simulate import simulate

pytestmark = pytest.mark.slow

ACCEL_STEP = ImuFault(kind="step", sensor="accel_2", t_start=1500.0, magnitude=10.0)


@pytest.fixture(scope="module")
def products(tmp_path_factory):
    sc = resolve_scenario("demo-redundant")
    sc = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu,
                                                         fault=(*sc.imu.fault, ACCEL_STEP)))
    base = tmp_path_factory.mktemp("redundant")
    simulate(sc, base / "survey")
    return run_survey(base / "survey"), sc


def test_both_faults_are_isolated_and_excluded_from_their_onset(products):
    out, sc = products
    summary = json.loads((out / "summary.json").read_text())
    fdi = summary["fdi"]
    found = {}
    for block in ("gyro", "accel"):
        (ev,) = fdi["blocks"][block]["events"]
        found[ev["sensor"]] = ev
        assert fdi["blocks"][block]["noise_declared"] is True
        assert fdi["blocks"][block]["noise_scale"][0] == pytest.approx(1.0, abs=0.05)
        assert fdi["blocks"][block]["max_statistic_healthy"] < fdi["blocks"][block]["threshold"]
    for fault in sc.imu.fault:
        ev = found[fault.sensor]
        assert ev["kind"] == "isolated" and ev["hypothesis"] == "step"
        assert ev["t_exclude"] <= fault.t_start < ev["t_detect"] < fault.t_start + 10.0
        assert ev["t_onset"] == pytest.approx(fault.t_start, abs=2.0)
        assert ev["magnitude"] == pytest.approx(fault.magnitude, rel=0.15)
    units = summary["units"]["parity.csv"]  # with every other CSV's, from the registry
    assert units == {"t": "s", "block": "", "parity_1": "1", "parity_2": "1", "parity_3": "1",
                     "statistic": "1", "threshold": "1", "hypothesis": "", "sensor": "",
                     "lag": "s", "n_active": "1", "excluded": ""}
    assert "parity.csv" in summary["files"]


def test_parity_csv(products):
    out, _ = products
    par = pd.read_csv(out / "parity.csv", keep_default_na=False, na_values=[""])
    assert list(par.columns) == ["t", "block", "parity_1", "parity_2", "parity_3", "statistic",
                                 "threshold", "hypothesis", "sensor", "lag", "n_active",
                                 "excluded"]
    assert set(par["block"]) == {"gyro", "accel"}
    acc = par[par["block"] == "accel"]
    assert np.all(np.diff(acc["t"]) > 0)
    after = acc["t"] > ACCEL_STEP.t_start + 5.0
    assert (acc.loc[after, "excluded"] == "accel_2").all()
    assert (acc.loc[after, "n_active"] == 5).all()
    assert acc.loc[~after & (acc["t"] < ACCEL_STEP.t_start - 20), "excluded"].isna().all()
    tested = acc["statistic"].notna()
    assert tested.mean() > 0.99
    hit = acc[(acc["t"] > ACCEL_STEP.t_start) & (acc["t"] < ACCEL_STEP.t_start + 5)]
    assert (hit["statistic"] > hit["threshold"]).any()
    assert (hit.loc[hit["statistic"] > hit["threshold"], "sensor"] == "accel_2").all()


def test_report_has_the_fault_detection_section(products):
    out, _ = products
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "Redundant IMU: fault detection" in html
    assert "accel_2" in html and "gyro_3" in html
    assert "fault detection statistic over time" in html
