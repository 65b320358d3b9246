"""Crossover statistics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vgrav.reports.statistics import (
    coe_statistics,
    find_repeat_lines,
    flag_crossovers,
    line_statistics,
    repeat_line_statistics,
    summarize,
)


def test_summarize_hand_computed():
    # e = 1, -2, 3, 0.5 (NaN ignored)
    s = summarize([1.0, -2.0, np.nan, 3.0, 0.5])
    assert s["n"] == 4
    assert s["mean"] == pytest.approx(0.625)                   # 2.5 / 4
    # sum of squared deviations: 0.140625 + 6.890625 + 5.640625 + 0.015625 = 12.6875
    assert s["std"] == pytest.approx(np.sqrt(12.6875 / 3))
    assert s["rms"] == pytest.approx(np.sqrt(14.25 / 4))         # 1 + 4 + 9 + 0.25
    assert s["internal_accuracy"] == pytest.approx(np.sqrt(14.25 / 4) / np.sqrt(2))
    assert (s["min"], s["max"]) == (-2.0, 3.0)
    assert s["median_abs"] == pytest.approx(1.5)                 # |e| = 0.5, 1, 2, 3
    assert np.isnan(summarize([2.0])["std"]) and summarize([2.0])["rms"] == 2.0
    assert summarize([])["n"] == 0 and np.isnan(summarize([])["rms"])


def _table():
    # three lines; raw has A +1 biased, adjusted small errors
    rows = [
        ("A", "B", 0.0, 100.0, 1.0, 0.2, -0.2, "raw"),
        ("A", "C", 10.0, 200.0, 1.2, 0.0, 0.4, "raw"),
        ("B", "C", 110.0, 210.0, 0.1, -0.3, 0.0, "raw"),
        ("C", "A", 220.0, 400.0, -0.9, 0.1, 0.1, "raw"),
        ("A", "A", 20.0, 420.0, 0.0, 0.5, -0.5, "raw"),
        ("A", "B", 0.0, 100.0, 0.1, 0.0, 0.0, "adjusted"),
        ("A", "C", 10.0, 200.0, -0.1, 0.1, 0.0, "adjusted"),
        ("B", "C", 110.0, 210.0, 0.05, 0.0, 0.1, "adjusted"),
        ("C", "A", 220.0, 400.0, 0.0, -0.1, 0.0, "adjusted"),
        ("A", "A", 20.0, 420.0, 0.2, 0.0, 0.0, "adjusted"),
    ]
    return pd.DataFrame(rows, columns=["line_a", "line_b", "t_a", "t_b", "coe_dg", "coe_xi",
                                       "coe_eta", "stage"])


def test_coe_statistics_by_stage_and_component():
    st = coe_statistics(_table())
    assert list(st.index.get_level_values(0).unique()) == ["raw", "adjusted"]
    raw_dg = st.loc[("raw", "dg")]
    e = np.array([1.0, 1.2, 0.1, -0.9, 0.0])
    assert raw_dg["n"] == 5
    assert raw_dg["mean"] == pytest.approx(e.mean())
    assert raw_dg["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert raw_dg["std"] == pytest.approx(np.std(e, ddof=1))
    assert st.loc[("adjusted", "eta"), "rms"] == pytest.approx(np.sqrt(0.01 / 5))   # one 0.1


def test_line_statistics_orientation_and_self_crossings():
    raw = _table().query("stage == 'raw'")
    lt = line_statistics(raw, component="dg")
    # A: +1.0 (A-B), +1.2 (A-C), +0.9 (C-A flipped); self-crossing 0.0 counted in n and rms only
    assert lt.at["A", "n"] == 4 and lt.at["A", "n_self"] == 1
    assert lt.at["A", "mean"] == pytest.approx((1.0 + 1.2 + 0.9) / 3)
    assert lt.at["A", "rms"] == pytest.approx(np.sqrt((1.0 + 1.44 + 0.81 + 0.0) / 4))
    assert lt.at["A", "max_abs"] == pytest.approx(1.2)
    # B: -1.0 (A-B flipped), +0.1 (B-C)
    assert lt.at["B", "mean"] == pytest.approx(-0.45)
    # offset-only levelling, mean datum: line errors c with c_A - c_B = 1.0, c_A - c_C = 1.2,
    # c_B - c_C = 0.1, c_C - c_A = -0.9; the least-squares solution (sum zero)
    A = np.array([[1, -1, 0], [1, 0, -1], [0, 1, -1], [-1, 0, 1], [1, 1, 1]], float)
    y = np.array([1.0, 1.2, 0.1, -0.9, 0.0])
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    np.testing.assert_allclose(lt.loc[["A", "B", "C"], "bias"], c, atol=1e-12)
    assert lt["bias"].sum() == pytest.approx(0.0, abs=1e-12)


def test_flags_absolute_and_robust_thresholds():
    raw = _table().query("stage == 'raw'").reset_index(drop=True)
    # five crossovers are too few for a robust spread: by default no automatic flags at all
    flagged, used = flag_crossovers(raw, thresholds={"dg": 1.05})
    assert used["xi"] == np.inf and used["eta"] == np.inf
    flagged, used = flag_crossovers(raw, thresholds={"dg": 1.05}, min_count=5)
    assert used["dg"] == 1.05
    assert "dg" in flagged.loc[flagged.coe_dg.abs() > 1.05, "flags"].iloc[0]
    # robust default for xi: xi = 0.2, 0, -0.3, 0.1, 0.5; median 0.1; |deviations| 0.1, 0.1,
    # 0.4, 0, 0.4; MAD 0.1; threshold 3 * 1.4826 * 0.1
    assert used["xi"] == pytest.approx(3 * 1.4826 * 0.1)
    # eta = -0.2, 0.4, 0, 0.1, -0.5: median 0, MAD 0.2
    assert used["eta"] == pytest.approx(3 * 1.4826 * 0.2)
    assert set(flagged.index) == {1, 4}
    assert flagged.at[1, "flags"] == "dg"        # 1.2 > 1.05
    assert flagged.at[4, "flags"] == "xi"        # the self-crossing: xi 0.5 > 0.445
    flagged, _ = flag_crossovers(raw, thresholds={"dg": 0.05, "xi": 0.25, "eta": 10})
    assert flagged.at[0, "flags"] == "dg"
    assert flagged.at[3, "flags"] == "dg"
    assert flagged.at[2, "flags"] == "dg,xi"     # dg 0.1, xi -0.3
    assert 4 in flagged.index and flagged.at[4, "flags"] == "xi"


def _line(name, t0, x0, x1, y, n=201):
    s = np.linspace(0, 1, n)
    return pd.DataFrame({"t": t0 + np.arange(n, dtype=float), "line_id": name,
                         "x": x0 + s * (x1 - x0), "y": np.full(n, float(y))})


def test_repeat_lines_found_by_geometry():
    a = _line("A", 0, 0, 2000, 0)
    b = _line("B", 1000, 2000, 0, 4.0)          # same path, opposite direction, 4 m off
    c = _line("C", 2000, 0, 2000, 500.0)        # parallel, 500 m away
    d = pd.DataFrame({"t": 3000 + np.arange(201.0), "line_id": "D",
                      "x": np.full(201, 1000.0), "y": np.linspace(-1000, 1000, 201)})
    e = _line("E", 4000, 1500, 2500, 2.0)       # half of A's length on A's path
    pairs = find_repeat_lines(pd.concat([a, b, c, d, e], ignore_index=True), tolerance=20.0)
    got = {(r.line_a, r.line_b) for r in pairs.itertuples()}
    assert got == {("A", "B"), ("A", "E"), ("B", "E")}
    ab = pairs.set_index(["line_a", "line_b"]).loc[("A", "B")]
    assert ab.direction == "opposite"
    assert ab.separation_rms == pytest.approx(4.0, abs=0.5)
    assert ab.overlap_m == pytest.approx(2000.0, rel=0.02)


def test_repeat_line_differences():
    a = _line("A", 0, 0, 2000, 0)
    b = _line("B", 1000, 2000, 0, 4.0, n=157)   # other sampling
    for df, off in ((a, 0.0), (b, -0.3)):
        df["dg"] = 5.0 + 0.002 * df["x"] + off   # linear field: interpolation exact
        df["xi"] = 1.0
    pairs = find_repeat_lines(pd.concat([a, b], ignore_index=True), tolerance=20.0)
    st = repeat_line_statistics(pairs, {"adjusted": pd.concat([a, b], ignore_index=True)},
                                components=("dg", "xi", "eta"))
    dg = st.set_index("component").loc["dg"]
    assert dg["n"] == 157
    assert dg["mean"] == pytest.approx(0.3, abs=1e-9)            # a minus b
    assert dg["std"] == pytest.approx(0.0, abs=1e-9)
    assert st.set_index("component").loc["xi", "rms"] == pytest.approx(0.0)
    assert "eta" not in set(st.component)
