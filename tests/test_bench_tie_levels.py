"""The ties' own deflection-level z (benchmarks/bench_tie_levels.py) on hand-computed cases."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_tie_levels as btl  # noqa: E402


def _track() -> pd.DataFrame:
    t = np.arange(0.0, 1000.0, 1.0)
    # the true deflection changes along the track; each tie sees its own stretch
    return pd.DataFrame({"t": t, "xi": 2.0 + 0.001 * t, "eta": -1.0 - 0.002 * t})


def test_mean_tie_error_over_the_sigma_of_the_mean():
    track = _track()
    ties = [
        {"t_start": 0.0, "t_end": 10.0, "xi": 2.005 + 0.5, "eta": -1.01 - 0.2,
         "deflection_sigma": 1.0},
        {"t_start": 900.0, "t_end": 910.0, "xi": 2.905 - 0.1, "eta": -2.81 + 0.8,
         "deflection_sigma": 2.0},
        {"t_start": 400.0, "t_end": 410.0, "gravity": 981000.0},  # no deflection: skipped
    ]
    z = btl.tie_level_z(ties, track)
    sigma_mean = math.sqrt(1.0 + 4.0) / 2.0
    assert z["n"] == 2
    assert math.isclose(z["xi"], 0.2 / sigma_mean, rel_tol=1e-9)
    assert math.isclose(z["eta"], 0.3 / sigma_mean, rel_tol=1e-9)


def test_no_tie_deflection_gives_none():
    assert btl.tie_level_z([{"t_start": 0.0, "t_end": 10.0}], _track()) is None


def test_table_pools_over_the_seeds(tmp_path):
    track = _track()
    records = []
    for seed, err in ((1, 0.6), (2, -1.2), (3, 0.3)):
        folder = tmp_path / "demo" / f"seed-{seed:03d}"
        (folder / "truth").mkdir(parents=True)
        track.to_csv(folder / "truth" / "track_field.csv", index=False)
        (folder / "survey.toml").write_text(
            "[[gravity_tie]]\nt_start = 0.0\nt_end = 10.0\n"
            f"xi = {2.005 + err}\neta = {-1.01 - err}\ndeflection_sigma = 1.0\n")
        # a map whose level z is the ties' in xi and their negative in eta
        records.append({"scenario": "demo", "seed": seed, "method": "joint",
                        "xi": {"level_z": err}, "eta": {"level_z": err}})
    text = btl.table({"surveys": records}, tmp_path)
    line = next(line for line in text.splitlines() if line.startswith("| demo"))
    row = [cell.strip() for cell in line.strip("| ").split("|")]
    pooled = math.sqrt((0.36 + 1.44 + 0.09) / 3)
    # sqrt(chi2_3 / 3) at 2.5 % and 97.5 %: chi2 tables give 0.216 and 9.348 for 3 dof
    assert row[:4] == ["demo", "3", "1", "0.27 .. 1.77"]
    assert float(row[4]) == round(pooled, 2) and float(row[5]) == round(pooled, 2)
    assert float(row[6]) == 1.0 and float(row[9]) == -1.0
