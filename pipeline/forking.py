"""Forked helper processes: whether this process may have them, and a clean start for them.

Several stages put work on the second core in a forked child (the raw line values beside the
solve, the kernel warm-up, the report's figure workers, the 3D view): a fork shares the parent's
imported modules and arrays without pickling them. Where the platform has no fork, or inside a
daemonic process (a dask worker may not have multiprocessing children), they run in the
process itself instead.
"""

from __future__ import annotations

import sys

__all__ = ["flush_standard_streams", "fork_context"]


def fork_context():
    """The ``"fork"`` multiprocessing context, or None where this process may not fork
    multiprocessing children (no fork on the platform, or a daemonic process)."""
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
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
