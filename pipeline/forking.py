"""Forked helper processes: whether this process may have them, and a clean start for them.

Several stages put work on the second core in a forked child (the raw line values beside the
solve, the kernel warm-up, the report's figure workers, the 3D view): a fork shares the parent's
imported modules and arrays without pickling them. Where the platform has no fork, inside a
daemonic process (a dask worker may not have multiprocessing children), or in a thread other
than the main one, they run in the process itself instead.

A fork copies only the calling thread: a thread of a threaded dask worker (``--scheduler`` of
a cluster with ``processes=False``) that forked while the main thread multiplied matrices
hung both for good, OpenBLAS's fork handler waiting for its threads and the main thread's
product waiting for them too (seen in tests/test_campaign.py).
"""

from __future__ import annotations

import sys
import threading

__all__ = ["flush_standard_streams", "fork_context"]


def fork_context():
    """The ``"fork"`` multiprocessing context, or None where this process may not fork
    multiprocessing children (no fork on the platform, a daemonic process, or a call from a
    thread other than the main thread: see the module docstring)."""
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return None
    if threading.current_thread() is not threading.main_thread():
        return None
    return mp.get_context("fork")


def flush_standard_streams() -> None:
    """Flush stdout and stderr before a fork, so that nothing the parent buffered is written
    a second time by the child."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
