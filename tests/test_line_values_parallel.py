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


def test_kernel_warmup_types_are_the_ones_a_run_uses(small):
    """The warm-up compiles what the raw stage then calls: the recorded argument types of
    every kernel are among those a real raw stage compiles (or loads) for them."""
    from vgrav.pipeline.staged import kernel_warmup as kw

    prep, survey, config, _, _ = small
    lv._raw_stage(prep, survey, config.staged)
    for path, recorded in kw.KERNELS.items():
        used = kw._dispatcher(path).signatures
        assert kw.signature(recorded) in used, (
            f"{path}: the run uses {[kw.codes(s) for s in used]}, KERNELS records {recorded!r}")
        assert kw.codes(kw.signature(recorded)) == " ".join(recorded.split())


def test_kernel_warmup_process_compiles_once_and_the_stage_waits(small, monkeypatch):
    import os

    from vgrav.pipeline.staged import kernel_warmup as kw

    assert kw.compile_kernels() == []
    monkeypatch.setattr(kw, "_active", None)
    kw.start(enabled=False)
    assert kw._active is None and kw.wait() == 0.0
    kw.start()
    first = list(kw._active)
    assert len(first) == (len(kw.GROUPS) if (os.cpu_count() or 1) >= 3 else 1)
    assert sorted(k for g in kw.GROUPS for k in g) == sorted(kw.KERNELS)
    kw.start()                                  # one warm-up per process tree
    assert kw._active == first
    assert kw.wait(120.0) >= 0.0
    for proc, conn in first:
        assert conn.poll(0) and conn.recv() == []   # every kernel compiled or loaded
        proc.join(30.0)
        assert proc.exitcode == 0
    assert kw.wait(0.1) < 0.1                   # the ended pipes: no waiting after that
    # a raw stage forked now waits for nothing and gives the same values as before
    prep, survey, config, _, _ = small
    stage = lv.RawStage(prep, survey, config.staged, parallel=True)
    np.testing.assert_array_equal(_values(small, stage).to_numpy(),
                                  _values(small, None).to_numpy())


def test_a_dead_kernel_warmup_does_not_hold_the_stage(small, monkeypatch):
    """A warm-up process that dies without a word (killed, crashed) ends its pipe: a wait
    returns at once instead of at its timeout."""
    import multiprocessing as mp
    import os
    import signal
    import time

    from vgrav.pipeline.staged import kernel_warmup as kw

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=time.sleep, args=(60,), daemon=True)
    proc.start()
    send.close()  # as start() does: the child holds the only write end (inherited)
    monkeypatch.setattr(kw, "_active", [(proc, recv)])
    os.kill(proc.pid, signal.SIGKILL)
    t0 = time.perf_counter()
    kw.wait(30.0)
    assert time.perf_counter() - t0 < 5.0
    proc.join(5.0)


def test_assist_compiles_what_the_warmup_has_not_reached(small, monkeypatch):
    """While the parent waits, it compiles the warm-up's last kernels, back to (not including)
    the one the warm-up compiles now; nothing once the warm-up has ended, its counter is at
    the end, or the awaited result is there."""
    import multiprocessing as mp
    import time

    from vgrav.pipeline.staged import kernel_warmup as kw

    monkeypatch.setattr(kw, "_active", None)
    monkeypatch.setattr(kw, "_progress", None)
    assert kw.assist() == []                    # no warm-up
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=time.sleep, args=(60,), daemon=True)  # a warm-up still busy
    proc.start()
    send.close()
    try:
        paths = tuple(kw.KERNELS)
        counter = ctx.Value("i", 0, lock=False)
        monkeypatch.setattr(kw, "_active", [(proc, recv)])
        monkeypatch.setattr(kw, "_progress", [(paths, counter)])
        assert kw.assist(stop=lambda: True) == []
        counter.value = len(paths) - 1
        assert kw.assist() == []                # it compiles the last one itself
        counter.value = 2
        assert kw.assist() == list(paths[:2:-1])  # from the end back to index 3
        for path in paths[3:]:
            assert kw.signature(kw.KERNELS[path]) in kw._dispatcher(path).signatures
        counter.value = 0
        calls = []
        assert kw.assist(stop=lambda: calls.append(1) or len(calls) > 1) == [paths[-1]]
    finally:
        proc.kill()
        proc.join(5.0)
    assert kw.assist() == []                    # the warm-up's pipe has ended


def test_no_fork_from_a_thread(small):
    """A fork copies only the calling thread: from a thread other than the main one (a
    threaded dask worker) the raw stage runs in the process, where it gives the same values
    (a fork there hung OpenBLAS beside a matrix product of the main thread)."""
    import threading

    from vgrav.pipeline.forking import fork_context

    prep, survey, config, _, _ = small
    assert fork_context() is not None
    seen = {}

    def in_thread():
        seen["context"] = fork_context()
        seen["stage"] = lv.RawStage(prep, survey, config.staged, parallel=True)

    worker = threading.Thread(target=in_thread)
    worker.start()
    worker.join()
    assert seen["context"] is None and seen["stage"]._proc is None
    np.testing.assert_array_equal(_values(small, seen["stage"]).to_numpy(),
                                  _values(small, None).to_numpy())
