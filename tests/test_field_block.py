"""The data's information on the field block from the first solve's last factor."""

from __future__ import annotations

import dataclasses

import numpy as np

from vgrav.factors.state import L, Q
from vgrav.pipeline.config import load_run_config
from vgrav.pipeline.joint.field_block import data_information, field_columns
from vgrav.pipeline.joint.graph import build_graph
from vgrav.pipeline.joint.inputs import graph_inputs
from vgrav.pipeline.joint.method import _solve
from vgrav.pipeline.preprocess.prepare import prepare
from vgrav.surveys.reader import load_survey
from vgrav.surveys.simulate import simulate


def test_information_from_the_last_factor_is_that_of_its_linearisation(tmp_path):
    """The first solve orders the field block last, so its last factor's trailing block is
    the information the field statistics need: the same, to rounding, as linearising and
    factorising again at the values that factor was computed at, and close to the
    information at the solution (one Gauss-Newton step further)."""
    simulate("demo", tmp_path / "s", duration_scale=0.2)
    config = load_run_config(None)
    survey = load_survey(tmp_path / "s")
    prep = prepare(survey, config.preprocess)
    inputs, _ = graph_inputs(prep, survey, config)
    graph = build_graph(inputs, dataclasses.replace(
        config.graph, dvl_scale_sigma=survey.config.dvl.scale_sigma))
    result = _solve(graph, graph.values, config, None,
                    max_iterations=config.field.first_solve_iterations)
    fs = inputs.field_setup
    keep = field_columns(result.last_system)
    assert np.array_equal(result.order[-keep.size:], keep)  # Q(0), L(0) last
    assert keep.size == fs.layer.n + 8 and int(Q(0)) != int(L(0))
    reused = data_information(graph, result, fs, at_last_factor=True)

    def relinearised(values):
        est = graph.to_estimate(values)
        for fam in result.families:
            fam.update(est)
        return data_information(graph, dataclasses.replace(result, values=values), fs)

    before = relinearised(result.last_values)
    scale = np.abs(before.info).max()
    np.testing.assert_allclose(reused.info, before.info, atol=1e-9 * scale)
    np.testing.assert_allclose(reused.eta, before.eta, atol=1e-9 * np.abs(before.eta).max())
    np.testing.assert_array_equal(reused.theta, before.theta)
    # at the solution, one step further: the field block moved (0.6 % here), the quadratic
    # model did not (eta 7e-5, H_d 3e-6 of their largest entries)
    after = relinearised(result.values)
    assert np.abs(after.theta - reused.theta).max() > 1e-3 * np.abs(after.theta).max()
    assert np.abs(after.info - reused.info).max() < 1e-4 * scale
    assert np.abs(after.eta - reused.eta).max() < 1e-3 * np.abs(after.eta).max()
