"""The consistency benchmark's numbers and tables on a tiny hand-made case (not the full run:
that is benchmarks/bench_consistency.py itself)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_consistency as bc  # noqa: E402
from docs_section import replace_section  # noqa: E402


def _evaluation(z_dg: float, rms_dg: float, mean_dg: float, z_pos: float = 1.0,
                level_sigma: float | None = 0.5, rel_z: float | None = 1.0) -> dict:
    def stats(z, rms, mean):
        out = {"n": 40, "mean": mean, "rms": rms, "max_abs": None if rms is None else 2 * rms,
               "rms_normalized": z, "n_normalized": 40}
        if level_sigma is not None and mean is not None:
            out.update(level_error=mean, level_sigma=level_sigma, level_z=mean / level_sigma,
                       relative={"n": 40, "rms_normalized": rel_z})
        return out
    covered = {"dg": stats(z_dg, rms_dg, mean_dg), "xi": stats(1.0, 0.5, 0.3),
               "eta": stats(None, None, None)}
    return {"map": {"covered": covered},
            "track": {"position": {"horizontal": stats(z_pos, 0.4, 0.35)}}}


def _records() -> list[dict]:
    out = []
    for seed, (z, rms, mean) in enumerate([(0.6, 1.0, 0.6), (1.2, 1.0, -0.8), (1.5, 2.0, 0.0)],
                                          start=1):
        out.append({"scenario": "seamount", "seed": seed, "method": "joint", "wall": 10.0 + seed,
                    **bc.metrics_from_evaluation(_evaluation(z, rms, mean))})
    out.append({"scenario": "seamount", "seed": 1, "method": "staged", "wall": 5.0,
                **bc.metrics_from_evaluation(_evaluation(1.0, 1.5, 0.0))})
    out.append({"scenario": "seamount", "seed": 2, "method": "staged", "wall": 3.0,
                "error": "run exited 1: error: solve: the system is singular"})
    out.append({"scenario": "two-depth", "seed": 1, "method": "joint", "wall": 7.0,
                **bc.metrics_from_evaluation(_evaluation(1.0, 0.3, 0.1))})
    return out


def test_metrics_from_an_evaluation():
    m = bc.metrics_from_evaluation(_evaluation(1.3, 0.5, 0.3))
    assert m["dg"] == {"n": 40, "rms": 0.5, "z": 1.3, "level": 0.3,
                       "demeaned": pytest.approx(0.4), "level_sigma": 0.5,
                       "level_z": pytest.approx(0.6), "relative_z": 1.0}
    staged = bc.metrics_from_evaluation(_evaluation(1.3, 0.5, 0.3, level_sigma=None))
    assert staged["dg"]["level_z"] is None and staged["dg"]["relative_z"] is None
    assert m["eta"]["rms"] is None and m["eta"]["demeaned"] is None
    assert m["pos"]["rms"] == 0.4 and m["pos"]["z"] == 1.0 and m["pos"]["level"] is None


def test_summary_pools_over_the_seeds_and_keeps_failures():
    rows = bc.summarize(_records())
    assert [(r["scenario"], r["method"]) for r in rows] == [
        ("seamount", "joint"), ("seamount", "staged"), ("two-depth", "joint")]
    joint = rows[0]
    assert joint["runs"] == joint["ok"] == 3 and joint["failures"] == []
    assert joint["wall"] == pytest.approx(12.0)
    dg = joint["dg"]
    assert dg["z_pooled"] == pytest.approx(math.sqrt((0.36 + 1.44 + 2.25) / 3))
    assert (dg["z_min"], dg["z_max"], dg["z_outside"], dg["n_z"]) == (0.6, 1.5, 2, 3)
    assert dg["rms"] == pytest.approx(math.sqrt(2.0))
    assert dg["level"] == pytest.approx(math.sqrt((0.36 + 0.64) / 3))
    assert dg["level_mean"] == pytest.approx(-0.2 / 3)
    assert dg["demeaned"] == pytest.approx(math.sqrt((0.64 + 0.36 + 4.0) / 3))
    assert joint["eta"]["z_pooled"] is None and joint["eta"]["n_z"] == 0
    # the level against its sigma over the seeds: levels 0.6, -0.8, 0.0 at a sigma of 0.5
    assert dg["level_z_pooled"] == pytest.approx(math.sqrt((1.44 + 2.56) / 3))
    assert dg["n_level_z"] == 3 and dg["relative_z_pooled"] == pytest.approx(1.0)
    assert dg["relative_z_outside"] == 0 and joint["eta"]["n_level_z"] == 0
    staged = rows[1]
    assert staged["runs"] == 2 and staged["ok"] == 1
    assert staged["failures"] == [{"seed": 2, "error": "run exited 1: error: solve: the "
                                                       "system is singular"}]


def test_table_marks_z_outside_the_ranges_and_lists_failures():
    table = bc.table_markdown(bc.summarize(_records()))
    lines = table.splitlines()
    assert lines[0] == "### seamount" and "### two-depth" in lines
    assert "joint: 3/3 runs ok, 12 s per run; staged: 1/2 runs ok, 5 s per run" in table
    dg = next(ln for ln in lines if ln.startswith("| joint | dg (mGal)"))
    cells = [c.strip() for c in dg.strip("|").split("|")]
    assert cells[2] == "**1.16!**"               # pooled 1.163: outside [0.9, 1.1]
    assert cells[3] == "**0.60!** .. **1.50!**"  # per survey outside [0.8, 1.25]
    assert cells[4] == "2/3" and cells[5] == "1.41"
    xi = next(ln for ln in lines if ln.startswith("| joint | xi (arcsec)"))
    assert "| 1.00 | 1.00 .. 1.00 | 0/3 |" in xi  # honest: no marks
    eta = next(ln for ln in lines if ln.startswith("| joint | eta (arcsec)"))
    assert "| - | - | - |" in eta
    assert "Failed: staged seed 2: run exited 1: error: solve: the system is singular" in table


def test_honest_interval_is_the_chi_square_quantile_of_a_pooled_z():
    lo, hi = bc.honest_interval(12)
    # chi2 quantiles of 12 degrees of freedom: 4.404 and 23.337 (tables)
    assert lo == pytest.approx(math.sqrt(4.4038 / 12), rel=1e-4)
    assert hi == pytest.approx(math.sqrt(23.3367 / 12), rel=1e-4)
    assert bc.honest_interval(0) is None
    # a Monte Carlo of honest surveys: the pooled z of 12 normal draws falls inside 95 % of
    # the time, and inside [0.9, 1.1] far less often
    import numpy as np

    z = np.sqrt(np.mean(np.random.default_rng(3).standard_normal((20000, 12)) ** 2, axis=1))
    assert np.mean((z >= lo) & (z <= hi)) == pytest.approx(0.95, abs=0.01)
    assert np.mean((z >= 0.9) & (z <= 1.1)) < 0.45


def test_level_table_marks_a_level_outside_its_interval():
    recs = [{"scenario": "seamount", "seed": s, "method": "joint", "wall": 1.0,
             **bc.metrics_from_evaluation(_evaluation(2.0, 1.0, 1.0, rel_z=rz))}
            for s, rz in ((1, 0.9), (2, 1.4), (3, 1.0))]
    table = bc.table_markdown(bc.summarize(recs))
    dg = [ln for ln in table.splitlines() if ln.startswith("| joint | dg (mGal)")][1]
    cells = [c.strip() for c in dg.strip("|").split("|")]
    lo, hi = bc.honest_interval(3)
    assert cells[2] == "0.50" and cells[3] == "**2.00!**"      # level 1.0 at sigma 0.5
    assert cells[4] == f"{lo:.2f} .. {hi:.2f}"
    assert cells[5] == "**1.12!**" and cells[6] == "0.90 .. **1.40!**" and cells[7] == "1/3"


def test_docs_section_and_command(tmp_path):
    argv = ["--scenarios", "seamount", "--work", "/tmp/x", "--seeds", "1", "2", "--json=/a.json"]
    command = bc._command_line(argv)
    assert command == "python benchmarks/bench_consistency.py --scenarios seamount --seeds 1 2"
    text = bc.docs_text(bc.summarize(_records()), command=command, seeds=[1, 2],
                        wall_total=600.0)
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\n## Other\n\nkept\n")
    replace_section(text, bc.SECTION, doc)
    replace_section(text, bc.SECTION, doc)         # a rerun replaces its own section only
    out = doc.read_text()
    assert out.count(bc.SECTION) == 1 and "## Other\n\nkept" in out
    assert f"`{command}`" in out and "### seamount" in out
    # a re-rendered run keeps the time it was made
    again = bc.docs_text(bc.summarize(_records()), command=command, seeds=[1, 2],
                         wall_total=600.0, when="2026-01-02 03:04 UTC")
    assert "(2026-01-02 03:04 UTC, " in again


def test_every_benchmark_scenario_parses():
    from vgrav.surveys.scenario import load_scenario

    for name in bc.SCENARIOS:
        sc = load_scenario(bc.SCENARIO_DIR / f"{name}.toml")
        assert sc.scenario.name == name
        assert sc.field.earth_tide == "de421"
