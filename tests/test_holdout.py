"""The hold-out accuracy against truth on simulated surveys, and the headline rules."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers.synthetic_products import make_products, truth_field
from pyproj import Transformer

from vgrav.pipeline.crossovers.levelling import level_lines
from vgrav.reports.holdout import holdout
from vgrav.reports.report import QAThresholds, build_report, quality_statement

SURVEY = {"n_tacks": 8, "n_ties": 3, "spacing": 300.0, "tack_length": 2500.0,
          "repeat_first": False, "noise_raw": 0.3, "write_map": False, "write_sensors": False,
          "write_residuals": False}


def _survey(directory, seed: int, drift_scale: float):
    first = make_products(directory, seed=seed, **SURVEY)
    errors = {line: {c: (v[0], v[1] * drift_scale) for c, v in comps.items()}
              for line, comps in first.line_errors.items()}
    survey = make_products(directory, seed=seed, line_errors=errors, **SURVEY)
    build_report(directory, figures=False, recompute=True)
    xo = pd.read_csv(directory / "crossovers.csv", dtype={"line_a": str, "line_b": str})
    return survey, xo[(xo.stage == "raw") & (xo.line_a != xo.line_b)]


@pytest.mark.parametrize(("seed", "drift_scale"), [(1, 0.0), (2, 0.0), (3, 1.0)])
def test_holdout_matches_the_true_error_of_levelled_lines(tmp_path, seed, drift_scale):
    """The true error of a levelled line, along the whole line (not only at the crossings it
    was levelled to), minus the survey-wide mean that no crossover can see."""
    survey, raw = _survey(tmp_path, seed, drift_scale)
    ho = holdout(raw, components=("dg",), mode="c")["dg"]
    res = level_lines(raw, component="dg", mode="c")
    track = survey.track[survey.track.line_id.isin(set(raw.line_a) | set(raw.line_b))]
    x, y = Transformer.from_crs("EPSG:4326", survey.crs, always_xy=True).transform(
        track.lon.to_numpy(), track.lat.to_numpy())
    truth, _, _ = truth_field(x, y)
    err = track.dg_raw.to_numpy() - res.correction(track.line_id, track.t) - truth
    err -= err.mean()
    true_rms = float(np.sqrt(np.mean(err ** 2)))
    assert ho.n_lines_skipped == 0 and ho.d["crossing_id"].nunique() == len(raw) == 24
    assert 0.75 < ho.accuracy / true_rms < 1.5, (ho.accuracy, true_rms)
    # the raw internal accuracy (offsets and drifts of 1.5 mGal) is far from it, the adjusted
    # one of the synthetic "joint" values (truth + 0.05 mGal noise) far below it
    assert np.sqrt(np.mean(raw.coe_dg ** 2)) / np.sqrt(2) > 2 * true_rms


def test_a_line_with_one_crossing_cannot_be_held_out():
    raw = pd.DataFrame({"line_a": ["A", "A", "B"], "line_b": ["B", "C", "C"],
                        "t_a": [0.0, 10.0, 20.0], "t_b": [100.0, 200.0, 300.0],
                        "coe_dg": [1.0, 2.0, 0.5], "crossing_id": [0, 1, 2]})
    ho = holdout(raw, components=("dg",))["dg"]
    # each line has two crossings, but without the held-out line one crossing remains, whose
    # levelling fixes both other lines: A vs (B, C levelled by B-C) etc.
    assert ho.n == 6 and ho.n_lines == 3
    one = raw.iloc[:1]
    assert holdout(one, components=("dg",))["dg"].n == 0


def test_headline_needs_enough_crossovers():
    stats = pd.DataFrame()
    text, ok = quality_statement(stats, 3)
    assert not ok and text.startswith("Too few crossovers to judge") and "3 crossing" in text
    text, ok = quality_statement(stats, 0)
    assert not ok and text.startswith("No crossovers")
    text, ok = quality_statement(stats, 12, holdout={}, thresholds=QAThresholds(min_crossovers=5))
    assert not ok and "not an accuracy" in text
