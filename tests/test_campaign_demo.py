"""Campaign scenarios (``vgrav simulate demo-campaign``), the merged map against the truth and
``vgrav demo --campaign`` (issue 18).

One run of the campaign demo at a reduced duration (three surveys of about 15 minutes) serves
the end-to-end tests; the scenario parsing and the line offset are checked without simulating.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vgrav.pipeline.campaign.spec import load_campaign
from vgrav.pipeline.cli import main
from vgrav.surveys.campaign_scenario import (
    bundled_campaigns,
    is_campaign_scenario,
    load_campaign_scenario,
)
from vgrav.surveys.errors import InputError
from vgrav.surveys.scenario import resolve_scenario
from vgrav.surveys.trajectory import _plan_lines

#: x the scenario's own 0.5: surveys of about 15 minutes
SCALE = "0.5"


def test_bundled_campaign_scenario():
    assert "demo-campaign" in bundled_campaigns()
    assert is_campaign_scenario("demo-campaign") and not is_campaign_scenario("demo")
    cs = load_campaign_scenario("demo-campaign")
    names = [m[0] for m in cs.members]
    assert names == ["day1", "day2", "day3"]
    scs = [m[2] for m in cs.members]
    assert [m[1] for m in cs.members] == [1, 2, 3] == [s.scenario.seed for s in scs]
    assert len({s.lines.tack_heading for s in scs}) == 3
    assert len({s.scenario.time_origin for s in scs}) == 3
    assert scs[2].imu.accel_vrw > scs[0].imu.accel_vrw == scs[1].imu.accel_vrw
    # one field and one area for all, the tide given in ssh.csv
    assert all(s.field == scs[0].field and s.area == scs[0].area for s in scs)
    assert all(s.sea.tides and s.sea.ssh_file == "series" for s in scs)


def test_campaign_scenario_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nbase = "demo"\n[[member]]\nname = "a"\n'
                   'area = {lat = 10.0}\n', encoding="utf-8")
    with pytest.raises(InputError, match=r"member\]\] #1 \[area\]"):
        load_campaign_scenario(bad)
    bad.write_text('[campaign]\nbase = "demo"\nspeed = 1\n[[member]]\nname = "a"\n',
                   encoding="utf-8")
    with pytest.raises(InputError, match=r"unknown key.*speed"):
        load_campaign_scenario(bad)
    bad.write_text('[campaign]\nbase = "demo"\n[[member]]\nname = "a"\n'
                   'lines = {tack_count = 0}\n', encoding="utf-8")
    with pytest.raises(InputError, match=r"member a.*tack_count"):
        load_campaign_scenario(bad)
    assert main(["simulate", str(bad), str(tmp_path / "out")]) == 2


def test_line_offset_moves_the_pattern_only():
    sc = resolve_scenario("demo")
    moved = sc.replace(lines={"offset_east": 80.0, "offset_north": -60.0})
    for a, b in zip(_plan_lines(sc), _plan_lines(moved), strict=True):
        assert (a.line_id, a.heading, a.length) == (b.line_id, b.heading, b.length)
        assert math.isclose(b.start[0] - a.start[0], 80.0, abs_tol=1e-9)
        assert math.isclose(b.start[1] - a.start[1], -60.0, abs_tol=1e-9)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    import contextlib
    import io

    work = tmp_path_factory.mktemp("campaign-demo")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["-q", "demo", "--campaign", "--workdir", str(work),
                     "--duration-scale", SCALE])
    return code, buf.getvalue(), work


def test_campaign_demo_runs(demo_run):
    code, text, work = demo_run
    assert code == 0, text
    folder = work / "demo-campaign"
    spec = load_campaign([folder])
    assert list(spec.members) == ["day1", "day2", "day3"]
    for m in spec.members.values():
        assert (m / "truth" / "map.csv").is_file() and (m / "ssh.csv").is_file()
    products = work / "demo-campaign-merged" / "products"
    for name in ("map.tif", "map.csv", "summary.json", "evaluation.json"):
        assert (products / name).is_file(), name
        assert str(products / name) in text
    assert "merged map error: dg" in text
    summary = json.loads((products / "summary.json").read_text())
    assert summary["solved"] == ["day1", "day2", "day3"]


def test_merged_map_against_truth(demo_run):
    _, _, work = demo_run
    ev = json.loads((work / "demo-campaign-merged" / "products" / "evaluation.json").read_text())
    # one field: the members' truth maps agree wherever two reach a node
    assert ev["truth_spread"] < 1e-9
    merged = ev["merged"]
    assert merged["n_nodes"] >= 10
    assert merged["dg"]["rms"] < 1.0 and merged["xi"]["rms"] < 1.5
    for comp in ("dg", "xi", "eta"):
        assert 0.1 < merged[comp]["rms_normalized"] < 3.0, comp
    shared, ratios = 0, []
    for name, s in ev["surveys"].items():
        cov = s["covered"]
        assert cov["alone"]["n_nodes"] == cov["merged"]["n_nodes"] > 0, name
        shared += s["shared"]["alone"]["n_nodes"]
        # the merged dg is better than the survey alone on its own nodes (each survey's data
        # are in it). Not the deflections: their error on a survey's nodes is almost all its
        # level, the luck of its own ties (day3 alone eta 0.07" against the merged 0.28",
        # which averages three surveys' ties, level z 0.68); the merged sigma below each
        # survey's is test_campaign's
        ratios.append(cov["merged"]["dg"]["rms"] / cov["alone"]["dg"]["rms"])
        assert ratios[-1] < 1.25, (name, ratios[-1])
    assert np.mean(ratios) < 1.0, ratios
    assert shared > 0
    # the merged map by coverage: the nodes of every k add up to the covered nodes, and the
    # nodes no other survey covers are those covered once
    by = ev["merged_by_coverage"]
    assert set(by) <= {"1", "2", "3"} and sum(v["n_nodes"] for v in by.values()) == \
        merged["n_nodes"]
    assert by["1"]["dg"]["rms"] is not None


def test_evaluate_campaign_output(demo_run, capsys):
    """`vgrav evaluate` on a campaign's output folder: the merged map against the members'
    truth and each back-substituted survey against its own; the campaign report is there."""
    _, _, work = demo_run
    out = work / "demo-campaign-merged"
    assert (out / "products" / "report.html").is_file()
    assert (out / "products" / "crossovers.csv").is_file()
    capsys.readouterr()
    assert main(["evaluate", str(out)]) == 0
    text = capsys.readouterr().out
    assert "merged map error" in text and "day3 back-substituted" in text
    ev = json.loads((out / "products" / "evaluation.json").read_text())
    assert ev["merged"]["n_nodes"] >= 10 and ev["merged"]["dg"]["rms"] < 1.0
    assert sum(v["n_nodes"] for v in ev["merged_by_coverage"].values()) == \
        ev["merged"]["n_nodes"]
    for name in ("day1", "day2", "day3"):
        s = ev["surveys"][name]
        # the back-substituted track carries the merged field: its dg error is the map's
        assert s["track"]["field"]["dg"]["rms"] < 1.0, name
        assert 0.2 < s["track"]["field"]["dg"]["rms_normalized"] < 3.0, name
    assert main(["evaluate", str(out / "products"), "--truth", str(work)]) == 2


def test_six_surveys_scenario():
    """Issue 18's benchmark campaign: six surveys of about 2 h, one field, six days."""
    cs = load_campaign_scenario("six-surveys")
    scs = [m[2] for m in cs.members]
    assert [m[0] for m in cs.members] == [f"day{i}" for i in range(1, 7)]
    assert len({s.lines.tack_heading for s in scs}) == 6
    assert len({s.scenario.time_origin for s in scs}) == 6
    assert all(s.lines.tack_count == 6 and s.lines.tie_count == 2 for s in scs)
    assert sum(s.imu.accel_vrw > scs[0].imu.accel_vrw for s in scs) == 2
    assert all(s.field == scs[0].field and s.area == scs[0].area for s in scs)


def test_random_prisms_are_drawn_once_for_the_campaign():
    """A base with ``[field.random]`` gives every member the same prisms (one field), drawn
    around the union of their line patterns, and another field seed another field."""
    from pathlib import Path

    from vgrav.surveys.campaign_scenario import shared_random_field
    from vgrav.surveys.simulate import random_streams
    from vgrav.surveys.trajectory import planned_line_extent
    from vgrav.surveys.truth_field import TruthField, random_prisms

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "scenarios" / "campaigns"
    cs = load_campaign_scenario(path / "six-fields.toml")
    count = cs.members[0][2].field.random.count
    assert count > 0
    # each member alone would draw its own prisms from its own seed around its own pattern
    own = [random_prisms(sc, random_streams(seed)["field"], planned_line_extent(sc))
           for _, seed, sc in cs.members]
    assert own[0] != own[1]
    shared = shared_random_field(cs.members, 5)
    fields = [sc.field for _, _, sc in shared]
    assert all(f == fields[0] and f.random.count == 0 for f in fields)
    assert len(fields[0].prism) == len(cs.members[0][2].field.prism) + count
    ext = np.array([planned_line_extent(sc) for _, _, sc in cs.members])
    margin = cs.members[0][2].field.random.extent
    for p in fields[0].prism:
        centre = (0.5 * (p.east_min + p.east_max), 0.5 * (p.north_min + p.north_max))
        assert ext[:, 0].min() - margin <= centre[0] <= ext[:, 1].max() + margin
        assert ext[:, 2].min() - margin <= centre[1] <= ext[:, 3].max() + margin
    assert shared_random_field(cs.members, 5)[0][2].field == fields[0]   # reproducible
    assert shared_random_field(cs.members, 6)[0][2].field != fields[0]
    # the same body table for every member's truth field
    rng = np.random.default_rng(0)
    tables = [TruthField.from_scenario(sc, rng).body_table for _, _, sc in shared]
    assert all(np.array_equal(t, tables[0]) for t in tables)
    # without random prisms the members are the scenario's own
    plain = load_campaign_scenario("six-surveys")
    assert shared_random_field(plain.members, 5) == list(plain.members)
