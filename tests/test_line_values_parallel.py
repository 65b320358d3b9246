"""The raw line values computed in a forked child beside the solve (issue 14: both cores)
equal those computed in the process, and a failing child falls back to the process."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.pipeline.config import load_run_config
from vgrav.pipeline.preprocess.prepare import prepare
from vgrav.pipeline.staged import line_values as lv
from vgrav.surveys.reader import load_survey
from vgrav.surveys.simulate import simulate


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lv") / "demo"
    simulate("demo", folder, duration_scale=0.1)
    config = load_run_config(None)
    survey = load_survey(folder)
    prep = prepare(survey, config.preprocess)
    n = len(prep.t_key)
    rng = np.random.default_rng(1)
    bias = rng.normal(size=(1, 6)) * np.r_[1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7]
    return prep, survey, config, bias, np.zeros(n - 1, int)


def _values(small, stage):
    prep, survey, config, bias, idx = small
    return lv.line_values(prep, survey, config.staged, bias_e=bias, bias_index=idx,
                          raw_stage=stage)


def test_child_equals_in_process(small):
    prep, survey, config, _, _ = small
    stage = lv.RawStage(prep, survey, config.staged, parallel=True)
    assert stage._proc is not None  # a fork happened (Linux, 2 cores)
    forked = _values(small, stage)
    here = _values(small, None)
    assert list(forked.columns) == list(lv.LINE_VALUE_COLUMNS)
    np.testing.assert_array_equal(forked.to_numpy(), here.to_numpy())


def test_failing_child_falls_back(small, monkeypatch, caplog):
    prep, survey, config, _, _ = small
    real = lv._raw_stage

    def broken(*args):
        raise RuntimeError("injected")

    monkeypatch.setattr(lv, "_raw_stage", broken)
    stage = lv.RawStage(prep, survey, config.staged, parallel=True)  # the child inherits it
    monkeypatch.setattr(lv, "_raw_stage", real)
    with caplog.at_level("WARNING", logger="vgrav"):
        values = _values(small, stage)
    assert "the child process failed (RuntimeError: injected)" in caplog.text
    np.testing.assert_array_equal(values.to_numpy(), _values(small, None).to_numpy())


def test_close_stops_the_child(small):
    prep, survey, config, _, _ = small
    stage = lv.RawStage(prep, survey, config.staged, parallel=True)
    proc = stage._proc
    stage.close()
    assert not proc.is_alive() and stage._proc is None
