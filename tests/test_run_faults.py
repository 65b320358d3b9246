"""End to end on faulty data: an IMU gap, DVL dropouts, depth spikes and GNSS outliers.

Issue 4's contract for faulty input: gaps in the IMU are bridged with a larger uncertainty, DVL
dropouts widen the uncertainty instead of breaking the solve, outliers are down-weighted and
counted per sensor and line, and a solve that does not converge exits non-zero without writing
products. The demo survey is simulated with every one of these faults switched on (seeded);
the injected spikes and outliers are found from the survey files against the truth, never from
the processor's own output.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline import cli
from vgrav.pipeline.evaluation.metrics import evaluate
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
from vgrav.pipeline.run import run_survey
from vgrav.surveys.scenario import resolve_scenario
from vgrav.surveys.scenario_sections import ImuFault
from vgrav.surveys.simulate import simulate

pytestmark = pytest.mark.slow

GAP = (900.0, 20.0)  # s: start and length of the IMU gap, on tack T02 of the demo


def faulty_demo():
    sc = resolve_scenario("demo")
    return dataclasses.replace(
        sc,
        imu=dataclasses.replace(sc.imu, fault=(ImuFault(kind="gap", t_start=GAP[0],
                                                        duration=GAP[1]),)),
        dvl=dataclasses.replace(sc.dvl, dropout_fraction=0.15, dropout_length=25.0),
        depth=dataclasses.replace(sc.depth, spike_probability=0.01, spike_size=1.0),
        gnss=dataclasses.replace(sc.gnss, outlier_probability=0.05, outlier_size=30.0))


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    base = tmp_path_factory.mktemp("faulty")
    simulate(faulty_demo(), base / "survey", seed=3)
    out = run_survey(base / "survey", report=False)
    return base / "survey", out


def _truth_at(survey, t, columns):
    traj = pd.read_csv(survey / "truth" / "trajectory.csv")
    return {c: np.interp(t, traj["t"], traj[c]) for c in columns}


def test_outliers_and_spikes_are_rejected_and_counted(faulty):
    survey, out = faulty
    summary = json.loads((out / "summary.json").read_text())
    rejected = summary["rejected"]
    res = pd.read_csv(out / "residuals.csv")
    # depth spikes: below the wave zone the depth file against the true IMU height is off by
    # far more than any noise (spikes of 1 m sigma against about 2 cm); the port lever arm is
    # a few decimetres, constant on a level vehicle
    depth = pd.read_csv(survey / "depth.csv")
    h_true = _truth_at(survey, depth["t"], ["h"])["h"]
    off = (depth["depth"] + h_true).to_numpy(copy=True)
    deep = -h_true > 10.0
    off -= np.median(off[deep])
    spike_t = depth["t"][deep & (np.abs(off) > 0.1)].to_numpy()
    assert spike_t.size >= 5
    rej = res[(res.sensor == "depth") & (res.rejected == 1)]
    rej_deep = rej.loc[np.isin(rej["t"], depth["t"][deep]), "t"].to_numpy()
    found = np.isin(spike_t, rej_deep)
    assert found.mean() >= 0.9, (spike_t[~found], rej_deep)
    # and good rows are not thrown away
    assert np.isin(rej_deep, spike_t, invert=True).sum() <= 2
    # GNSS outliers: 30 m per axis against 3 m noise
    gnss = pd.read_csv(survey / "gnss.csv")
    tr = _truth_at(survey, gnss["t"], ["lat", "lon"])
    d_north = (gnss["lat"] - tr["lat"]) * 111_132.0
    d_east = (gnss["lon"] - tr["lon"]) * 111_320.0 * np.cos(np.radians(tr["lat"]))
    big = np.hypot(d_north, d_east).to_numpy() > 25.0
    assert big.sum() >= 3
    # gross outliers are screened before the solve (against their surfacing), the rest by the
    # robust loss; summary.json counts both, per line
    assert rejected["gnss"]["rejected"] >= big.sum()
    assert rejected["gnss"]["rejected"] == rejected["gnss"]["screened"] + rejected["gnss"]["robust"]
    assert rejected["gnss"]["rejected"] <= big.sum() + 8
    # counted per line too
    assert sum(rejected["depth"]["by_line"].values()) == rejected["depth"]["rejected"]


def _position_z(survey, out, mask_fn):
    """Horizontal position errors (m) and error/sigma of the track states selected by
    ``mask_fn(t)``, against the truth."""
    track = pd.read_csv(out / "track.csv")
    t = track["t"].to_numpy()
    m = mask_fn(t)
    tr = _truth_at(survey, t[m], ["lat", "lon"])
    d_n = (track["lat"].to_numpy()[m] - tr["lat"]) * 111_132.0
    d_e = (track["lon"].to_numpy()[m] - tr["lon"]) * 111_320.0 * np.cos(np.radians(tr["lat"]))
    z = np.concatenate([d_e / track["sigma_east"].to_numpy()[m],
                        d_n / track["sigma_north"].to_numpy()[m]])
    return np.hypot(d_e, d_n), z


def test_imu_gap_splits_the_chain_without_inventing_states(faulty):
    survey, out = faulty
    summary = json.loads((out / "summary.json").read_text())
    log = "\n".join(summary["preprocess_log"])
    assert "1 gap(s)" in log and f"{GAP[0]:.3f}" in log
    track = pd.read_csv(out / "track.csv")
    t = track["t"].to_numpy()
    # no keyframe inside the gap: nothing is interpolated where no IMU data exist
    assert not np.any((t > GAP[0] + 0.5) & (t < GAP[0] + GAP[1] - 0.5))
    sig = np.hypot(track["sigma_east"], track["sigma_north"]).to_numpy()
    before = sig[t <= GAP[0]][-1]
    after = sig[t >= GAP[0] + GAP[1]][0]
    assert after >= before
    # the track on both sides is as good as its sigmas say
    err, z = _position_z(survey, out, lambda t: np.abs(t - GAP[0] - GAP[1] / 2) < 90.0)
    assert np.sqrt(np.mean(err ** 2)) < 1.0
    assert np.sqrt(np.mean(z ** 2)) < 2.0


def _dvl_bursts(survey, min_length):
    """(start, end) of the runs of invalid DVL pings longer than ``min_length`` s."""
    dvl = pd.read_csv(survey / "dvl.csv")
    bad = ~dvl["valid"].astype(bool).to_numpy()
    t = dvl["t"].to_numpy()
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    runs = [(t[i], t[j - 1]) for i, j in zip(edges[::2], edges[1::2], strict=True)]
    return [(a, b) for a, b in runs if b - a >= min_length]


def test_dvl_dropouts_are_bridged_honestly_and_the_map_survives(faulty):
    survey, out = faulty
    lines = pd.read_csv(survey / "lines.csv")
    bursts = _dvl_bursts(survey, 10.0)
    assert len(bursts) >= 5
    summary = json.loads((out / "summary.json").read_text())
    log = "\n".join(summary["preprocess_log"])
    n_dropouts = int(log.split("dead reckoning: ")[-1].split(" DVL dropout")[0])
    assert n_dropouts >= len(bursts)

    def in_bursts(t):
        m = np.zeros(t.shape, bool)
        for a, b in bursts:
            m |= (t >= a) & (t <= b)
        return m & ((t < GAP[0] - 30.0) | (t > GAP[0] + GAP[1] + 30.0))

    err, z = _position_z(survey, out, in_bursts)
    assert err.size >= 50
    assert np.sqrt(np.mean(err ** 2)) < 1.0
    assert np.sqrt(np.mean(z ** 2)) < 2.0
    # the map still carries the field: far better than no map (12 mGal regional level)
    ev = evaluate(read_products(out), read_truth(survey / "truth"), lines=lines)
    cov = ev["map"]["covered"]
    assert cov["dg"]["rms"] < 2.0
    assert 0.3 < cov["dg"]["rms_normalized"] < 2.0


def test_a_stretch_with_only_the_gap_link_as_position_still_solves_honestly(faulty, tmp_path):
    # no end tie and no GNSS after 1000 s: after the gap, only the gap's links carry the
    # absolute position (a velocity-only link left it free; a link to the dead-reckoned pose,
    # 90 m off there, dragged it)
    survey, _ = faulty
    cut = tmp_path / "survey"
    shutil.copytree(survey, cut, ignore=shutil.ignore_patterns("products"))
    gnss = pd.read_csv(cut / "gnss.csv")
    gnss[gnss["t"] < 1000.0].to_csv(cut / "gnss.csv", index=False)
    text = (cut / "survey.toml").read_text(encoding="utf-8")
    ties = [i for i in range(len(text)) if text.startswith("[[gravity_tie]]", i)]
    assert len(ties) == 2
    end = text.find("\n[", ties[1] + 1)
    (cut / "survey.toml").write_text(text[:ties[1]] + text[end + 1:], encoding="utf-8")
    out = run_survey(cut, report=False)
    err, z = _position_z(cut, out, lambda t: t > GAP[0] + GAP[1])
    assert np.sqrt(np.mean(err ** 2)) < 2.0
    assert np.sqrt(np.mean(z ** 2)) < 1.6


def test_a_solve_that_does_not_converge_exits_1_and_writes_nothing(faulty, tmp_path, capsys):
    survey, _ = faulty
    config = tmp_path / "one_iteration.toml"
    config.write_text("[solver]\nmax_iterations = 1\nrelative_tolerance = 1e-12\n"
                      "absolute_tolerance = 1e-12\n", encoding="utf-8")
    out = tmp_path / "products"
    code = cli.main(["run", str(survey), "--out", str(out), "--config", str(config),
                     "--no-report"])
    err = capsys.readouterr().err
    assert code == 1
    assert "did not converge" in err and "no products written" in err
    assert not out.exists()
