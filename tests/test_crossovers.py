"""Crossover detection against hand-constructed geometry, and the COE sign convention."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vgrav.pipeline.crossovers.coe import crossover_errors, values_at
from vgrav.pipeline.crossovers.crossings import find_crossings
from vgrav.reports.crossovers_csv import read_crossovers, write_crossovers
from vgrav.surveys.columns import CROSSOVERS
from vgrav.surveys.errors import InputError


def _tracks(*lines):
    """Concatenate (line_id, t, x, y) tuples into arrays."""
    t = np.concatenate([np.asarray(tt, float) for _, tt, _, _ in lines])
    x = np.concatenate([np.asarray(xx, float) for _, _, xx, _ in lines])
    y = np.concatenate([np.asarray(yy, float) for _, _, _, yy in lines])
    ids = np.concatenate([[name] * len(tt) for name, tt, _, _ in lines])
    return t, x, y, ids


def _straight(name, t0, p0, p1, n):
    s = np.linspace(0.0, 1.0, n)
    return (name, t0 + np.arange(n, dtype=float),
            p0[0] + s * (p1[0] - p0[0]), p0[1] + s * (p1[1] - p0[1]))


def test_perpendicular_crossing_point_times_headings():
    # A: east along y = 0 from x = -10 to 10 (1 m steps, 1 s); B: north along x = 0.5 later
    a = _straight("A", 0.0, (-10, 0), (10, 0), 21)
    b = _straight("B", 100.0, (0.5, -10), (0.5, 10), 21)
    c = find_crossings(*_tracks(a, b))
    assert len(c) == 1
    r = c.iloc[0]
    assert (r.line_a, r.line_b) == ("A", "B")
    assert r.x == pytest.approx(0.5) and r.y == pytest.approx(0.0, abs=1e-12)
    assert r.t_a == pytest.approx(10.5)       # 10.5 m from A's start at 1 m/s
    assert r.t_b == pytest.approx(110.0)
    assert r.angle == pytest.approx(90.0)
    assert r.heading_a == pytest.approx(90.0) and r.heading_b == pytest.approx(0.0)
    assert r.dist_a == pytest.approx(10.5) and r.dist_b == pytest.approx(10.0)
    assert not r.touch
    assert np.isnan(r.lat)


def test_crossing_through_shared_vertices_counted_once():
    # both lines have a vertex exactly at the crossing, with coordinates that do not round
    # exactly (0.1 steps)
    xs = np.round(np.arange(-20, 21) * 0.1, 12)
    steps = 0.1 * np.arange(xs.size)        # 1 m/s
    a = ("A", steps, xs, np.zeros_like(xs))
    b = ("B", 100 + steps, np.zeros_like(xs), xs)
    c = find_crossings(*_tracks(a, b))
    assert len(c) == 1
    assert c.x.iloc[0] == pytest.approx(0.0, abs=1e-12)
    assert c.t_a.iloc[0] == pytest.approx(2.0) and c.t_b.iloc[0] == pytest.approx(102.0)
    # a diagonal line through many vertices of a grid-like line
    d = ("D", 200 + steps, xs, xs)
    c = find_crossings(*_tracks(a, d))
    assert len(c) == 1 and c.angle.iloc[0] == pytest.approx(45.0)


def test_near_parallel_lines_rejected_by_angle_threshold():
    # B crosses A at 5 degrees at x = 50
    ang = np.radians(5.0)
    a = _straight("A", 0.0, (0, 0), (100, 0), 101)
    p0 = (50 - 50 * np.cos(ang), -50 * np.sin(ang))
    p1 = (50 + 50 * np.cos(ang), 50 * np.sin(ang))
    b = _straight("B", 500.0, p0, p1, 101)
    tr = _tracks(a, b)
    c = find_crossings(*tr)
    assert len(c) == 0
    assert c.attrs["rejected"]["near_parallel"] == 1
    c = find_crossings(*tr, min_angle=2.0)
    assert len(c) == 1
    assert c.angle.iloc[0] == pytest.approx(5.0)
    assert c.x.iloc[0] == pytest.approx(50.0) and c.y.iloc[0] == pytest.approx(0.0, abs=1e-9)
    assert c.t_a.iloc[0] == pytest.approx(50.0) and c.t_b.iloc[0] == pytest.approx(550.0)


def test_exactly_parallel_and_collinear_overlap_give_no_crossing():
    a = _straight("A", 0.0, (0, 0), (100, 0), 101)
    b = _straight("B", 500.0, (50, 0), (150, 0), 101)       # collinear, overlapping
    c = _straight("C", 1000.0, (0, 10), (100, 10), 101)     # parallel, 10 m apart
    res = find_crossings(*_tracks(a, b, c), min_angle=0.0)
    assert len(res) == 0
    assert res.attrs["rejected"]["parallel"] > 0


def test_line_crossing_itself():
    # a lasso: east 0..100 at y = 0, north, west at y = 50, then south across the first leg at
    # x = 30 down to y = -20 (2 m steps, 1 s)
    def leg(p0, p1):
        n = round(float(np.hypot(p1[0] - p0[0], p1[1] - p0[1])) / 2.0)
        s = np.arange(n) / n
        return p0[0] + s * (p1[0] - p0[0]), p0[1] + s * (p1[1] - p0[1])

    pts = [leg((0, 0), (100, 0)), leg((100, 0), (100, 50)), leg((100, 50), (30, 50)),
           leg((30, 50), (30, -20))]
    x = np.concatenate([p[0] for p in pts])
    y = np.concatenate([p[1] for p in pts])
    t = np.arange(x.size, dtype=float)
    c = find_crossings(t, x, y, ["L"] * x.size)
    assert len(c) == 1
    r = c.iloc[0]
    assert r.line_a == r.line_b == "L"
    assert r.x == pytest.approx(30.0) and r.y == pytest.approx(0.0, abs=1e-9)
    assert r.t_a == pytest.approx(15.0)                  # 30 m at 2 m/s
    assert r.t_b == pytest.approx(50 + 25 + 35 + 25)     # legs of 50, 25, 35 s, then 25 s
    assert r.angle == pytest.approx(90.0)
    assert len(find_crossings(t, x, y, ["L"] * x.size, self_crossings=False)) == 0


def test_lines_touching_at_an_end():
    # T junction: B ends exactly on A
    a = _straight("A", 0.0, (0, 0), (100, 0), 51)
    b = _straight("B", 500.0, (40, 60), (40, 0), 31)
    tr = _tracks(a, b)
    c = find_crossings(*tr)
    assert len(c) == 1
    assert bool(c.touch.iloc[0])
    assert c.x.iloc[0] == pytest.approx(40.0) and c.t_b.iloc[0] == pytest.approx(530.0)
    ex = find_crossings(*tr, ends="exclude")
    assert len(ex) == 0 and ex.attrs["rejected"]["touch"] == 1
    # end to end, much later: B starts where A ended
    b2 = _straight("B", 500.0, (100, 0), (100, 60), 31)
    c = find_crossings(*_tracks(a, b2))
    assert len(c) == 1 and bool(c.touch.iloc[0])
    assert c.t_a.iloc[0] == pytest.approx(50.0) and c.t_b.iloc[0] == pytest.approx(500.0)
    # end to end at the same instant: consecutive lines meeting at a corner are no crossover
    b3 = _straight("B", 51.0, (100, 0), (100, 60), 31)
    c = find_crossings(*_tracks(a, b3))
    assert len(c) == 0 and c.attrs["rejected"]["same_instant"] == 1


def test_chronological_order_defines_line_a():
    z = _straight("Z", 0.0, (0, -10), (0, 10), 21)          # earlier, named last
    a = _straight("A", 100.0, (-10, 0), (10, 0), 21)
    c = find_crossings(*_tracks(a, z))
    assert (c.line_a.iloc[0], c.line_b.iloc[0]) == ("Z", "A")
    assert c.t_a.iloc[0] < c.t_b.iloc[0]


def test_hovering_jitter_is_not_a_crossover(rng):
    a = _straight("A", 0.0, (0, 0), (100, 0), 101)
    n = 300
    hover = ("A", 101.0 + np.arange(n), 100 + rng.normal(0, 0.02, n), rng.normal(0, 0.02, n))
    c = find_crossings(*_tracks(a, hover))
    assert len(c) == 0
    assert len(find_crossings(*_tracks(a, hover), min_speed=0.0)) > 0


def _brute_force(t, x, y, ids, min_dt):
    """All proper crossings between non-adjacent segments (general position, O(n^2))."""
    segs = []
    for name in pd.unique(ids):
        k = np.flatnonzero(ids == name)
        for i in range(k.size - 1):
            segs.append((name, k[i], k[i + 1]))
    out = set()
    for p in range(len(segs)):
        na, a0, a1 = segs[p]
        for q in range(p + 1, len(segs)):
            nb, b0, b1 = segs[q]
            if na == nb and (a1 == b0 or b1 == a0):
                continue
            r = np.array([x[a1] - x[a0], y[a1] - y[a0]])
            s = np.array([x[b1] - x[b0], y[b1] - y[b0]])
            w = np.array([x[b0] - x[a0], y[b0] - y[a0]])
            den = r[0] * s[1] - r[1] * s[0]
            if den == 0:
                continue
            u = (w[0] * s[1] - w[1] * s[0]) / den
            v = (w[0] * r[1] - w[1] * r[0]) / den
            if 0 <= u <= 1 and 0 <= v <= 1:
                ta = t[a0] + u * (t[a1] - t[a0])
                tb = t[b0] + v * (t[b1] - t[b0])
                if abs(ta - tb) >= min_dt:
                    out.add(tuple(sorted((round(ta, 6), round(tb, 6)))))
    return out


def test_agrees_with_brute_force_on_random_walks(rng):
    lines = []
    t0 = 0.0
    for name in ("P", "Q", "R"):
        n = 130
        heading = np.cumsum(rng.normal(0, 0.5, n))
        x = np.cumsum(3 * np.cos(heading)) + rng.uniform(-10, 10)
        y = np.cumsum(3 * np.sin(heading)) + rng.uniform(-10, 10)
        lines.append((name, t0 + np.arange(n, dtype=float), x, y))
        t0 += 1000.0
    t, x, y, ids = _tracks(*lines)
    expected = _brute_force(t, x, y, ids, min_dt=10.0)
    assert len(expected) > 10
    for kwargs in ({}, {"batch_pairs": 7, "cell_size": 1.0}, {"cell_size": 500.0},
                   {"max_cells_per_segment": 1}):
        c = find_crossings(t, x, y, ids, min_angle=0.0, min_dt=10.0, min_speed=0.0, **kwargs)
        got = {tuple(sorted((round(a, 6), round(b, 6)))) for a, b in zip(c.t_a, c.t_b,
                                                                          strict=True)}
        assert got == expected, kwargs


def test_long_segment_across_many_short_ones():
    # a tie with only two states (one 10 km segment) across 20 densely sampled tacks
    tacks = [_straight(f"T{k}", 10_000.0 * k, (0, 500 * k), (10_000, 500 * k), 5001)
             for k in range(20)]
    tie = ("X", np.array([250_000.0, 260_000.0]), np.array([5000.0, 5000.0]),
           np.array([-100.0, 10_000.0]))
    c = find_crossings(*_tracks(*tacks, tie))
    assert len(c) == 20
    assert set(c.line_b) == {"X"}
    np.testing.assert_allclose(np.sort(c.y.to_numpy()), 500.0 * np.arange(20), atol=1e-9)


def test_geodetic_headings_and_position():
    from pyproj import Transformer

    tr = Transformer.from_crs("EPSG:32636", "EPSG:4326", always_xy=True)
    a = _straight("A", 0.0, (500_000, 4_800_000), (502_000, 4_800_000), 201)
    b = _straight("B", 1000.0, (501_000, 4_799_000), (501_000, 4_801_000), 201)
    t, x, y, ids = _tracks(a, b)
    lon, lat = tr.transform(x, y)
    c = find_crossings(t, x, y, ids, lat=lat, lon=lon)
    assert len(c) == 1
    r = c.iloc[0]
    lon0, lat0 = tr.transform(501_000.0, 4_800_000.0)
    assert r.lat == pytest.approx(lat0, abs=1e-7) and r.lon == pytest.approx(lon0, abs=1e-7)
    # zone 36 central meridian is 33 E; at 501 km easting grid north is within a few
    # hundredths of a degree of true north
    assert r.heading_b == pytest.approx(0.0, abs=0.05) or r.heading_b == pytest.approx(360.0,
                                                                                       abs=0.05)
    assert r.heading_a == pytest.approx(90.0, abs=0.05)


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="same length"):
        find_crossings([0, 1], [0, 1], [0], ["A", "A"])
    with pytest.raises(ValueError, match="ends"):
        find_crossings([0, 1], [0, 1], [0, 1], ["A", "A"], ends="maybe")
    assert len(find_crossings([], [], [], [])) == 0


# ---------------------------------------------------------------- crossover errors (COE)

def _biased_tracks(bias_a=1.0, a_first=True):
    """A and B cross at (0, 0); the field is 10 + x (mGal), A reads bias_a higher."""
    a = _straight("A", 0.0 if a_first else 1000.0, (-10, 0), (10, 0), 21)
    b = _straight("B", 1000.0 if a_first else 0.0, (0, -10), (0, 10), 21)
    t, x, y, ids = _tracks(a, b)
    field = 10.0 + x
    dg = field + np.where(ids == "A", bias_a, 0.0)
    track = pd.DataFrame({"t": t, "line_id": ids, "x": x, "y": y, "dg": dg,
                          "xi": np.where(ids == "A", 2.0, 0.5), "eta": np.zeros_like(x)})
    return track.sort_values("t").reset_index(drop=True)


def test_coe_sign_is_earlier_line_minus_later_line():
    track = _biased_tracks(bias_a=1.0, a_first=True)
    cross = find_crossings(track.t, track.x, track.y, track.line_id)
    coe = crossover_errors(cross, {"adjusted": track})
    r = coe.iloc[0]
    assert (r.line_a, r.line_b) == ("A", "B")
    assert r.dg_a == pytest.approx(11.0) and r.dg_b == pytest.approx(10.0)
    assert r.coe_dg == pytest.approx(1.0)
    assert r.coe_xi == pytest.approx(1.5)
    # the biased line passes second: the sign flips
    track = _biased_tracks(bias_a=1.0, a_first=False)
    cross = find_crossings(track.t, track.x, track.y, track.line_id)
    r = crossover_errors(cross, {"adjusted": track}).iloc[0]
    assert (r.line_a, r.line_b) == ("B", "A")
    assert r.coe_dg == pytest.approx(-1.0)
    assert r.coe_xi == pytest.approx(-1.5)


def test_coe_stages_share_crossings_and_missing_values_are_nan():
    track = _biased_tracks()
    cross = find_crossings(track.t, track.x, track.y, track.line_id)
    raw = track.copy()
    raw["dg"] = raw["dg"] + np.where(raw["line_id"] == "B", 3.0, 0.0)
    raw = raw.drop(columns="eta")
    coe = crossover_errors(cross, {"raw": raw, "adjusted": track})
    assert list(coe.columns[:len(CROSSOVERS)]) == list(CROSSOVERS)
    assert list(coe.stage) == ["raw", "adjusted"]
    assert coe.crossing_id.tolist() == [0, 0]
    assert coe.coe_dg.tolist() == pytest.approx([-2.0, 1.0])
    assert np.isnan(coe.coe_eta.iloc[0]) and coe.coe_eta.iloc[1] == pytest.approx(0.0)


def test_values_at_interpolates_in_time_per_line():
    track = pd.DataFrame({"t": [0.0, 10.0, 20.0, 30.0], "line_id": ["A", "A", "B", "B"],
                          "dg": [0.0, 10.0, 100.0, 200.0]})
    v = values_at(track, ["A", "B", "B", "C", "A"], [5.0, 25.0, 40.0, 5.0, 2.5], ["dg", "xi"])
    np.testing.assert_allclose(v["dg"][:2], [5.0, 150.0])
    assert np.isnan(v["dg"][2]) and np.isnan(v["dg"][3])      # outside the line, unknown line
    assert v["dg"][4] == pytest.approx(2.5)
    assert np.isnan(v["xi"]).all()


def test_crossovers_csv_round_trip(tmp_path):
    track = _biased_tracks()
    cross = find_crossings(track.t, track.x, track.y, track.line_id)
    coe = crossover_errors(cross, {"raw": track, "adjusted": track})
    path = write_crossovers(tmp_path / "crossovers.csv", coe)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:len(CROSSOVERS)] == list(CROSSOVERS)
    back = read_crossovers(path)
    assert back.line_a.tolist() == coe.line_a.tolist()
    np.testing.assert_allclose(back.coe_dg, coe.coe_dg)
    np.testing.assert_allclose(back.t_b, coe.t_b, rtol=1e-12)
    assert back.touch.dtype == bool
    assert list(tmp_path.iterdir()) == [path]       # no temporary left behind


def test_crossovers_csv_reader_names_file_row_and_value(tmp_path):
    path = tmp_path / "crossovers.csv"
    rows = [",".join(CROSSOVERS),
            "A,B,1.0,2.0,59.9,30.2,1.0,0.5,0.5,0.1,0.2,raw",
            "A,B,1.0,2.0,59.9,30.2,1.0,0.5,abc,0.1,0.2,levelled",
            ",B,1.0,2.0,59.9,30.2,1.0,0.5,0.5,0.1,0.2,adjusted"]
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError) as err:
        read_crossovers(path)
    text = "\n".join(err.value.messages)
    assert "row 2, column coe_dg: 'abc' is not a number" in text
    assert "row 2, column stage: 'levelled'" in text
    assert "row 3, column line_a: empty line id" in text
    assert str(path) in text
    path.write_text("line_a,line_b\nA,B\n")
    with pytest.raises(InputError, match="missing column"):
        read_crossovers(path)
