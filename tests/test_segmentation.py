"""Tests of vgrav.pipeline.preprocess.segmentation on a synthetic lawnmower survey."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.pipeline.preprocess.segmentation import SegmentationOptions, detect_lines, line_index
from vgrav.surveys import columns as C

DT = 2.0


def _lawnmower(rng, weave=2.0, n_tacks=6, tack_time=1200.0, n_ties=3, tie_time=600.0):
    """Heading and depth of a survey: surface, dive, 6 tacks, surfacing, 3 ties, surface.

    Returns t, heading, depth and the true phases [(kind, t_start, t_end)].
    """
    phases = []
    heading, depth = [], []
    state = {"h": 30.0, "z": 0.0}

    def add(kind, duration, h_end=None, z_end=None):
        n = round(duration / DT)
        h0, z0 = state["h"], state["z"]
        h1 = h0 if h_end is None else h_end
        z1 = z0 if z_end is None else z_end
        s = (np.arange(n) + 1) / n
        dh = (h1 - h0 + 180.0) % 360.0 - 180.0
        if kind == "turn" and abs(dh) < 1e-9:
            dh = 180.0
        heading.extend(h0 + dh * s)
        depth.extend(z0 + (z1 - z0) * s)
        state["h"], state["z"] = h0 + dh, z1
        t0 = (len(heading) - n) * DT
        phases.append((kind, t0, len(heading) * DT))

    add("surface", 300.0)
    add("transit", 200.0, z_end=100.0)
    for i in range(n_tacks):
        add("tack", tack_time, h_end=30.0 if i % 2 == 0 else 210.0)
        if i < n_tacks - 1:
            add("turn", 60.0, h_end=210.0 if i % 2 == 0 else 30.0)
    add("transit", 200.0, z_end=0.0)
    add("surface", 300.0)
    add("transit", 200.0, h_end=120.0, z_end=100.0)
    for i in range(n_ties):
        add("tie", tie_time, h_end=120.0 if i % 2 == 0 else 300.0)
        if i < n_ties - 1:
            add("turn", 60.0, h_end=300.0 if i % 2 == 0 else 120.0)
    t = np.arange(len(heading)) * DT
    h = np.asarray(heading) % 360.0
    on_line = np.zeros(len(t), bool)
    for kind, a, b in phases:
        if kind in ("tack", "tie"):
            on_line[(t >= a) & (t < b)] = True
    # Heading-control weave and depth noise (bigger near the surface: waves).
    h = h + on_line * weave * np.sin(2 * np.pi * t / 90.0) + rng.normal(0, 0.3, len(t))
    z = np.asarray(depth) + rng.normal(0, 0.05, len(t))
    return t, h % 360.0, z, phases


def test_lawnmower_pattern():
    rng = np.random.default_rng(12)
    t, h, z, phases = _lawnmower(rng)
    lines = detect_lines(t, h, z)
    assert list(lines.columns[:4]) == list(C.LINES)
    # Touching, non-overlapping, in time order.
    np.testing.assert_array_equal(lines.t_start.to_numpy()[1:], lines.t_end.to_numpy()[:-1])
    assert lines.line_id.is_unique
    counts = lines.kind.value_counts()
    assert counts["tack"] == 6 and counts["tie"] == 3 and counts["surface"] == 2
    assert counts["turn"] == 7
    assert list(lines.line_id[lines.kind == "tack"]) == [f"T{i:02d}" for i in range(1, 7)]
    assert list(lines.line_id[lines.kind == "tie"]) == ["X01", "X02", "X03"]
    # Each true line is found within the smoothing window at both ends.
    true_lines = [(k, a, b) for k, a, b in phases if k in ("tack", "tie")]
    found = lines[lines.kind.isin(["tack", "tie"])]
    for (kind, a, b), (_, row) in zip(true_lines, found.iterrows(), strict=True):
        assert row.kind == kind
        assert abs(row.t_start - a) <= 30.0 and abs(row.t_end - b) <= 30.0
    np.testing.assert_allclose(found.heading.to_numpy() % 180.0,
                               [30.0] * 6 + [120.0] * 3, atol=1.5)
    # Every keyframe but the last falls in a segment.
    idx = line_index(t, lines)
    assert np.all(idx >= 0)


def test_family_with_more_time_is_the_tacks():
    # Two 10-min lines at 30/210 deg and four 20-min lines at 120/300 deg: the latter are tacks.
    rng = np.random.default_rng(3)
    t, h, z, _ = _lawnmower(rng, n_tacks=2, tack_time=600.0, n_ties=4, tie_time=1200.0)
    lines = detect_lines(t, h, z)
    tacks = lines[lines.kind == "tack"]
    ties = lines[lines.kind == "tie"]
    assert len(tacks) == 4 and len(ties) == 2
    np.testing.assert_allclose(tacks.heading.to_numpy() % 180.0, 120.0, atol=1.5)
    np.testing.assert_allclose(ties.heading.to_numpy() % 180.0, 30.0, atol=1.5)


def test_short_runs_and_options():
    rng = np.random.default_rng(4)
    t, h, z, _ = _lawnmower(rng)
    # Lines must last 30 min: only transits/turns remain apart from surface periods.
    lines = detect_lines(t, h, z, options=SegmentationOptions(min_duration=1800.0))
    assert not lines.kind.isin(["tack", "tie"]).any()
    assert (lines.kind == "surface").sum() == 2


def test_bad_input():
    with pytest.raises(ValueError, match="1-D"):
        detect_lines(np.arange(3.0), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="increasing"):
        detect_lines(np.array([0.0, 1.0, 1.0]), np.zeros(3), np.zeros(3))
