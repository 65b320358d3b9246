"""Compile the raw line values' numba kernels ahead, in a forked process, on a first run.

On a fresh install numba compiles the filter, the smoother and the along-track kernels the first
time they run: 7-19 s of type inference and LLVM on this 2-core machine (docs/benchmarks.md "Cold
start"). The raw stage (:class:`~vgrav.pipeline.staged.line_values.RawStage`) runs them in a
child forked after the preprocessing, and the joint solve is done long before that child has
compiled them. :func:`start` forks a process at the very start of ``vgrav run`` (or of
``vgrav demo``, before the survey is simulated) that only compiles these kernels, from the
argument types recorded here, into numba's on-disk cache; the raw stage's child waits for it
(:func:`wait`) and then loads the compiled code instead of compiling it again. The filter's
kernel (the longest) and the others compile in two processes where there are three cores or
more (:data:`GROUPS`); with two, the parent compiles the warm-up's last kernels itself once it
waits for the raw stage (:func:`assist`).

With a warm cache every compile is a cache load (well under a second). Where the cache cannot be
written (a read-only install without a writable ``NUMBA_CACHE_DIR``) the warm-up's work is lost
and the child compiles as before: slower, never wrong. A kernel whose arguments change gets a
new specialisation at its first real call, as without the warm-up;
tests/test_line_values_parallel.py checks that the recorded types are the ones a run uses.
"""

from __future__ import annotations

import importlib
import logging
import os
import time

__all__ = ["KERNELS", "assist", "before_first_use", "codes", "compile_kernels", "signature",
           "start", "wait"]

log = logging.getLogger(__name__)

#: the raw stage's top-level kernels and their argument types, one code per argument:
#: ``f1``/``f2``/``f3`` C-contiguous float64 arrays of that many dimensions, ``i1`` int64 and
#: ``b1`` bool 1-D arrays, ``f`` a float64 scalar
KERNELS: dict[str, str] = {
    "vgrav.pipeline.preprocess.ekf.filter:_filter_kernel":
        "f1 f1 f2 f2 f2 b1 i1 f2 f3 f2 f3 f1 f1 f1 f2 f2 f1 i1 f1 f1 f1 f1 i1 f1 f2 f2 f2 f2 f1 "
        "i1 f1 f2 f3 f2 f1 f1 i1 f2 f1 f f f2 f1",
    "vgrav.pipeline.preprocess.ekf.smoother:_smoother_kernel": "f3 f3 f3 f2",
    "vgrav.pipeline.staged.along_track:_difference_kernel":
        "f1 f2 f2 f3 f2 f2 f1 f2 f2 f2 b1 i1 f2 f3 f2 f1 f2 f",
    "vgrav.pipeline.staged.along_track:_gauss_kernel": "f1 f2 b1 f1 f f",
    "vgrav.pipeline.staged.along_track:_velocity_term_kernel": "f1 f1 b1 f1 f f f2",
}

#: the kernels each warm-up process compiles on a machine of three cores or more: the
#: filter's alone (the longest), the rest in a second process. With two cores one process
#: compiles them all on the core the parent leaves free (a second one slowed the parent's own
#: compilation as much as it gained: docs/benchmarks.md "Cold start").
GROUPS: tuple[tuple[str, ...], ...] = (
    ("vgrav.pipeline.preprocess.ekf.filter:_filter_kernel",),
    tuple(k for k in KERNELS if not k.endswith(":_filter_kernel")),
)

#: the warm-ups of this process tree: [(process, read end of its pipe)], or None. A pipe ends
#: when its warm-up process does, however it ends, so a wait can never outlive it.
_active = None

#: each warm-up's kernels and how many of them it has compiled so far (a shared counter that
#: the warm-up raises after each): [(paths, counter)], or None. :func:`assist` reads it.
_progress = None


def signature(codes: str) -> tuple:
    """The numba argument types of a :data:`KERNELS` code string."""
    from numba import types

    scalar = {"f": types.float64}
    dtype = {"f": types.float64, "i": types.int64, "b": types.boolean}
    out = []
    for code in codes.split():
        if code in scalar:
            out.append(scalar[code])
        else:
            out.append(types.Array(dtype[code[0]], int(code[1:]), "C"))
    return tuple(out)


def codes(sig: tuple) -> str:
    """The :data:`KERNELS` code string of numba argument types (the inverse of
    :func:`signature`; for updating :data:`KERNELS` when a kernel's arguments change)."""
    from numba import types

    out = []
    for t in sig:
        if isinstance(t, types.Array):
            kind = {types.float64: "f", types.int64: "i", types.boolean: "b"}.get(t.dtype, "?")
            out.append(f"{kind}{t.ndim}" + ("" if t.layout == "C" else f"({t.layout})"))
        else:
            out.append("f" if t == types.float64 else f"?{t}")
    return " ".join(out)


def _dispatcher(path: str):
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def compile_kernels(paths=None, progress=None) -> list[str]:
    """Compile (or load from numba's cache) the kernels ``paths`` (default: all of
    :data:`KERNELS`); the names of those that failed (their real first call compiles them).
    ``progress``: a shared counter raised by one after each kernel."""
    failed = []
    for path in paths if paths is not None else KERNELS:
        try:
            _dispatcher(path).compile(signature(KERNELS[path]))
        except Exception:  # a warm-up is an optimisation: never a failure of the run
            failed.append(path)
        if progress is not None:
            progress.value += 1
    return failed


def _main(send, paths, progress=None) -> None:
    # quiet: the parent owns the terminal; numba's "cannot cache" warning is the parent's too
    import warnings

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    warnings.simplefilter("ignore")
    try:
        send.send(compile_kernels(paths, progress))
    finally:
        send.close()


def start(enabled: bool = True) -> None:
    """Fork the warm-up process unless one runs already, ``enabled`` is false, the machine has
    one core, fork is unavailable, or this is a daemonic process (a dask worker)."""
    global _active, _progress
    from vgrav.pipeline.forking import flush_standard_streams, fork_context

    if _active is not None or not enabled or (os.cpu_count() or 1) < 2:
        return
    ctx = fork_context()
    if ctx is None:
        return
    flush_standard_streams()
    started, progress = [], []
    for paths in GROUPS if (os.cpu_count() or 1) >= 3 else (tuple(KERNELS),):
        recv, send = ctx.Pipe(duplex=False)
        counter = ctx.Value("i", 0, lock=False)  # one writer (the warm-up), readers only
        proc = ctx.Process(target=_main, args=(send, paths, counter), daemon=True,
                           name="vgrav-kernel-warmup")
        try:
            proc.start()
        except OSError as exc:  # no memory or process slot: the child compiles instead
            log.info("kernel warm-up: not started (%s)", exc)
            recv.close()
            send.close()
            break
        send.close()  # only the warm-up holds the write end: its exit ends the pipe
        started.append((proc, recv))
        progress.append((paths, counter))
    if started:
        _active, _progress = started, progress
        log.debug("kernel warm-up: compiling the line-value kernels in process(es) %s",
                  ", ".join(str(p.pid) for p, _ in started))


def wait(timeout: float = 300.0) -> float:
    """Wait (at most ``timeout`` s) until the warm-up has compiled or ended; the seconds
    waited (0 if there is none). Its result stays in the pipe for every other waiter."""
    if _active is None:
        return 0.0
    t0 = time.perf_counter()
    for _proc, conn in _active:
        _ended(conn, max(timeout - (time.perf_counter() - t0), 0.0))
    return time.perf_counter() - t0


def before_first_use(where: str, *, compile_here: bool = False) -> float:
    """Before this process runs the kernels: with ``compile_here``, :func:`assist` (this
    process has nothing else to do meanwhile), then :func:`wait`, logging a wait of more than
    half a second as ``where``'s; the seconds waited."""
    if compile_here:
        assist()
    waited = wait()
    if waited > 0.5:
        log.info("%s: waited %.1f s for the kernel warm-up (first use: numba compiles the "
                 "filter once into its cache)", where, waited)
    return waited


def _ended(conn, timeout: float = 0.0) -> bool:
    """Whether a warm-up's pipe holds its result or has ended, waiting up to ``timeout`` s
    (a closed pipe counts as ended: nothing to wait for). Nothing is read."""
    try:
        return conn.poll(timeout)
    except (OSError, ValueError):
        return True


def assist(stop=None) -> list[str]:
    """Compile here, into numba's cache, the kernels a running warm-up has not reached yet,
    from the last of its list backwards, while this process would otherwise wait (the parent
    of ``vgrav run`` waiting for the raw stage's child); the kernels compiled.

    On two cores the one warm-up compiles the filter's kernel (the longest) first and the
    others after it, while the parent compiles and runs its own work; once the parent waits,
    its core is free for the warm-up's last kernels, which the warm-up (and the raw stage's
    child) then load from the cache. A kernel the warm-up has started is left to it.
    ``stop()`` true ends the assistance between two kernels (the awaited result is there).
    """
    if _progress is None:
        return []
    done = []
    for (_proc, conn), (paths, counter) in zip(_active, _progress, strict=True):
        for index in range(len(paths) - 1, -1, -1):
            # the kernel the warm-up compiles now (or has compiled) is at index counter.value
            if _ended(conn) or index <= counter.value or (stop is not None and stop()):
                break
            if not compile_kernels((paths[index],)):
                done.append(paths[index])
    if done:
        log.debug("kernel warm-up: compiled %s here while waiting", ", ".join(done))
    return done
