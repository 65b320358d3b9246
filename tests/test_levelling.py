"""x2sys-style least-squares levelling against exact synthetic offset + drift cases."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline.crossovers.levelling import apply_levelling, level_lines

sys.path.insert(0, str(Path(__file__).parent))


def _network(rng, offsets, drifts, *, n_per_pair=4, span=7200.0, self_rows=0, refs=None):
    """Crossovers between every pair of lines at random times, COE from exact line errors.

    Line L's error is offsets[L] + drifts[L] (per hour) * (t - ref_L).
    """
    lines = list(offsets)
    refs = refs or {name: 3600.0 * k + span / 2 for k, name in enumerate(lines)}

    def err(name, t):
        return offsets[name] + drifts[name] * (t - refs[name]) / 3600.0

    rows = []
    for i, a in enumerate(lines):
        for b in lines[i + 1:]:
            for _ in range(n_per_pair):
                ta, tb = rng.uniform(0, span, 2) + np.array([3600.0 * i,
                                                             3600.0 * lines.index(b)])
                rows.append((a, b, ta, tb, err(a, ta) - err(b, tb)))
        for _ in range(self_rows):
            ta, tb = np.sort(rng.uniform(0, span, 2)) + 3600.0 * i
            rows.append((a, a, ta, tb, err(a, ta) - err(a, tb)))
    return pd.DataFrame(rows, columns=["line_a", "line_b", "t_a", "t_b", "coe_dg"]), refs


def test_offset_and_drift_recovered_exactly_up_to_the_datum(rng):
    offsets = {"L1": 2.0, "L2": -1.0, "L3": 0.5, "L4": 4.0}
    drifts = {"L1": 0.3, "L2": -0.7, "L3": 1.1, "L4": 0.0}
    table, refs = _network(rng, offsets, drifts)
    res = level_lines(table, mode="t", line_refs=refs)
    mean_offset = np.mean(list(offsets.values()))
    for name in offsets:
        assert res.lines.at[name, "offset"] == pytest.approx(offsets[name] - mean_offset,
                                                             abs=1e-10)
        assert res.lines.at[name, "drift"] == pytest.approx(drifts[name], abs=1e-10)
    assert res.lines["determined"].all()
    assert res.rank_deficiency == 0
    assert res.sigma0 == pytest.approx(0.0, abs=1e-9)
    assert res.dof == len(table) - 2 * len(offsets) + 1
    # the datum: offsets sum to zero
    assert res.lines["offset"].sum() == pytest.approx(0.0, abs=1e-10)
    levelled = apply_levelling(table, {"dg": res})
    np.testing.assert_allclose(levelled["coe_dg"], 0.0, atol=1e-9)
    assert (levelled["stage"] == "levelled").all()


def test_reference_line_datum_holds_that_line_fixed(rng):
    offsets = {"A": 0.0, "B": 3.0, "C": -2.0}
    drifts = {"A": 0.0, "B": 0.4, "C": -0.9}
    table, refs = _network(rng, offsets, drifts)
    res = level_lines(table, mode="t", datum="A", line_refs=refs)
    assert res.datum == "A"
    for name in offsets:
        assert res.lines.at[name, "offset"] == pytest.approx(offsets[name], abs=1e-10)
        assert res.lines.at[name, "drift"] == pytest.approx(drifts[name], abs=1e-10)
    # an unknown reference line falls back to the mean datum, with a note
    res = level_lines(table, mode="t", datum="nope", line_refs=refs)
    assert res.datum == "mean" and any("nope" in n for n in res.notes)


def test_offset_mode_and_weights(rng):
    offsets = {"A": 1.0, "B": -0.5, "C": 0.25}
    table, _ = _network(rng, offsets, dict.fromkeys(offsets, 0.0))
    res = level_lines(table, mode="c")
    mean = np.mean(list(offsets.values()))
    for name in offsets:
        assert res.lines.at[name, "offset"] == pytest.approx(offsets[name] - mean, abs=1e-12)
    assert res.lines["drift"].isna().all()
    # an outlier with (almost) zero weight does not move the solution
    bad = pd.concat([table, pd.DataFrame([("A", "B", 10.0, 20.0, 50.0)],
                                         columns=table.columns)], ignore_index=True)
    w = np.r_[np.ones(len(table)), 1e-12]
    res_w = level_lines(bad, mode="c", weights=w)
    assert res_w.lines.at["A", "offset"] == pytest.approx(offsets["A"] - mean, abs=1e-6)


def test_distance_mode_uses_along_track_distance(rng):
    offsets = {"A": 1.0, "B": -1.0}
    drift_km = {"A": 0.2, "B": -0.1}     # per km
    refs = {"A": 2000.0, "B": 3000.0}
    rows = []
    for _ in range(6):
        da, db = rng.uniform(0, 5000, 2)
        ea = offsets["A"] + drift_km["A"] * (da - refs["A"]) / 1000.0
        eb = offsets["B"] + drift_km["B"] * (db - refs["B"]) / 1000.0
        rows.append(("A", "B", 0.0, 100.0, da, db, ea - eb))
    table = pd.DataFrame(rows, columns=["line_a", "line_b", "t_a", "t_b", "dist_a", "dist_b",
                                        "coe_dg"])
    res = level_lines(table, mode="d", line_refs=refs)
    assert res.lines.at["A", "drift"] == pytest.approx(0.2, abs=1e-10)
    assert res.lines.at["B", "drift"] == pytest.approx(-0.1, abs=1e-10)
    assert res.lines.at["A", "offset"] - res.lines.at["B", "offset"] == pytest.approx(2.0,
                                                                                      abs=1e-10)
    assert res.drift_unit == "km"


def test_common_drift_is_observable_not_part_of_the_datum(rng):
    # every line has the same drift; crossings at different times see it
    offsets = {"A": 0.0, "B": 0.0, "C": 0.0}
    drifts = {"A": 0.5, "B": 0.5, "C": 0.5}
    table, refs = _network(rng, offsets, drifts)
    res = level_lines(table, mode="t", line_refs=refs)
    np.testing.assert_allclose(res.lines["drift"], 0.5, atol=1e-10)


def test_self_crossings_constrain_drift_only(rng):
    offsets = {"A": 1.0, "B": -1.0}
    drifts = {"A": 0.8, "B": -0.3}
    table, refs = _network(rng, offsets, drifts, n_per_pair=1, self_rows=3)
    res = level_lines(table, mode="t", line_refs=refs)
    assert res.lines.at["A", "drift"] == pytest.approx(0.8, abs=1e-10)
    assert res.lines.at["B", "drift"] == pytest.approx(-0.3, abs=1e-10)
    assert res.lines.at["A", "n"] == 4


def test_disconnected_groups_get_their_own_datum(rng):
    o1, o2 = {"A": 1.0, "B": 3.0}, {"C": -2.0, "D": 6.0}
    t1, _ = _network(rng, o1, dict.fromkeys(o1, 0.0))
    t2, _ = _network(rng, o2, dict.fromkeys(o2, 0.0))
    res = level_lines(pd.concat([t1, t2], ignore_index=True), mode="c")
    assert res.lines.at["A", "offset"] == pytest.approx(-1.0, abs=1e-12)
    assert res.lines.at["C", "offset"] == pytest.approx(-4.0, abs=1e-12)
    assert res.lines.loc[["A", "B"], "group"].nunique() == 1
    assert res.lines.at["A", "group"] != res.lines.at["C", "group"]


def test_short_lines_keep_only_an_offset_and_undetermined_parameters_are_marked():
    # B's two crossings are 10 s apart: no drift for B
    table = pd.DataFrame({"line_a": ["A", "A", "A"], "line_b": ["B", "B", "C"],
                          "t_a": [0.0, 3000.0, 6000.0], "t_b": [8000.0, 8010.0, 9000.0],
                          "coe_dg": [1.0, 2.0, 0.5]})
    res = level_lines(table, mode="t")
    assert not res.lines.at["B", "drift_estimated"]
    assert np.isnan(res.lines.at["B", "drift"])
    # C with a single crossing cannot have both an offset and a drift with A's drift free
    assert res.lines.at["A", "drift_estimated"]
    assert res.n_used == 3


def test_nan_rows_ignored_and_bad_mode_rejected():
    table = pd.DataFrame({"line_a": ["A", "A"], "line_b": ["B", "B"], "t_a": [0.0, 10.0],
                          "t_b": [100.0, 110.0], "coe_dg": [1.0, np.nan]})
    res = level_lines(table, mode="c")
    assert res.n_used == 1
    assert res.lines.at["A", "offset"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="mode"):
        level_lines(table, mode="x")
    with pytest.raises(ValueError, match="coe_zz"):
        level_lines(table, component="zz")


def _geometry_case(tmp_path, errors, n_ties):
    from helpers.synthetic_products import make_products

    from vgrav.pipeline.crossovers.coe import crossover_errors
    from vgrav.pipeline.crossovers.crossings import find_crossings
    from vgrav.reports.products import project_track, read_products, track_crs

    make_products(tmp_path, n_tacks=3, n_ties=n_ties, tack_length=1500.0, spacing=400.0, dt=2.0,
                  linear_field=True, noise_adjusted=0.0, noise_raw=0.0, line_errors=errors,
                  write_map=False, write_sensors=False, write_residuals=False,
                  write_summary=False, surface=False, repeat_first=False)
    prod = read_products(tmp_path)
    track = project_track(prod.track, track_crs(prod))
    kinds = dict(zip(prod.lines.line_id, prod.lines.kind, strict=True))
    sel = track[track.line_id.map(kinds).isin(["tack", "tie"])]
    cross = find_crossings(sel.t, sel.x, sel.y, sel.line_id, lat=sel.lat, lon=sel.lon)
    assert len(cross) == 3 * n_ties
    mids = {r.line_id: 0.5 * (r.t_start + r.t_end) for r in prod.lines.itertuples()}
    return crossover_errors(cross, {"raw": prod.track_raw}), mids


def test_offsets_recovered_through_the_geometry(tmp_path):
    """Synthetic products with a linear field (exact interpolation), no noise: crossovers from
    the track geometry, then offset levelling, recover the raw lines' offsets exactly."""
    offs = {"T01": 1.0, "T02": -2.0, "T03": 0.5, "L01": 3.0, "L02": -1.0}
    errors = {k: {"dg": (v, 0.0)} for k, v in offs.items()}
    table, _ = _geometry_case(tmp_path, errors, n_ties=2)
    res = level_lines(table, mode="c")
    mean = np.mean(list(offs.values()))
    for name, v in offs.items():
        assert res.lines.at[name, "offset"] == pytest.approx(v - mean, abs=1e-6), name


def test_drifts_through_straight_line_geometry_leave_only_the_planar_trend(tmp_path):
    """Offsets and drifts on straight lines at constant speed: the fit is exact (levelled COE
    zero) and exactly the trends that are linear along every line of an east-west / north-south
    grid (x, y and x*y) stay undetermined."""
    errors = {"T01": {"dg": (1.0, 0.5)}, "T02": {"dg": (-2.0, -1.0)}, "T03": {"dg": (0.5, 0.2)},
              "L01": {"dg": (3.0, 2.0)}, "L02": {"dg": (-1.0, 0.7)}, "L03": {"dg": (0.2, -0.4)},
              "L04": {"dg": (0.0, 1.5)}, "L05": {"dg": (-0.7, 0.1)}}
    table, mids = _geometry_case(tmp_path, errors, n_ties=5)
    res = level_lines(table, mode="t", line_refs=mids)
    assert res.rank_deficiency == 3
    levelled = apply_levelling(table, {"dg": res})
    np.testing.assert_allclose(levelled["coe_dg"], 0.0, atol=1e-6)
    # the truth differs from the solution by such a trend only: true minus estimated
    # corrections at the crossings fit a + b x + c y + d x y exactly
    for side in ("a", "b"):
        est = res.correction(table[f"line_{side}"], table[f"t_{side}"])
        tru = np.array([errors[l]["dg"][0] + errors[l]["dg"][1] * (t - mids[l]) / 3600.0
                        for l, t in zip(table[f"line_{side}"], table[f"t_{side}"], strict=True)])
        x = (table["x"] - table["x"].mean()) / 1e3
        y = (table["y"] - table["y"].mean()) / 1e3
        design = np.column_stack([np.ones(len(table)), x, y, x * y])
        coef, *_ = np.linalg.lstsq(design, tru - est, rcond=None)
        np.testing.assert_allclose(design @ coef, tru - est, atol=1e-6)
