"""The per-survey work as dask.distributed tasks.

By default a ``LocalCluster`` of worker processes started for the run (one single-threaded
worker per core, at most one per survey: the solves hold the GIL in GTSAM's linearisation,
and HDF5, under map.nc, is not thread-safe), so nothing has to be started; ``scheduler``
connects to a running cluster instead (``dask scheduler`` + ``dask worker``, or a
``LocalCluster`` of another process), whose workers must have vgrav installed and see the
survey folders and the output folder at the same paths.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator

from vgrav.surveys.errors import InputError

__all__ = ["dask_client", "extent_task", "member_results"]

log = logging.getLogger(__name__)


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_tasks: int) -> Iterator:
    """A ``distributed.Client``: of ``scheduler`` (an address), else of a LocalCluster of
    single-threaded worker processes, one per survey up to the machine's cores."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            log.info("campaign: dask scheduler %s, %d workers", scheduler,
                     len(client.scheduler_info().get("workers", {})))
            yield client
        finally:
            client.close()
        return
    workers = max(1, min(os.cpu_count() or 1, n_tasks))
    # dask's own INFO lines (scheduler, nannies, connections) are not the user's business, and
    # a failing task is reported here, naming its survey: the workers log nothing below
    # CRITICAL (their "Compute Failed" would print the task's traceback)
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(max(logging.WARNING, quiet.getEffectiveLevel()))
    try:
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=logging.CRITICAL) as cluster, \
                Client(cluster) as client:
            log.info("campaign: local dask cluster, %d worker processes", workers)
            yield client
    finally:
        quiet.setLevel(level)


def member_results(futures: dict, what: str, folders: dict | None = None) -> dict:
    """The results of per-member futures (name -> future), in order. A member's failure is
    raised as the same kind of error with the member named: bad input as
    :class:`~vgrav.surveys.errors.InputError`, a solve that failed as
    :class:`~vgrav.pipeline.solution.SolveFailed`."""
    from distributed import as_completed

    from vgrav.pipeline.solution import SolveFailed

    # progress as the members finish (a campaign of long surveys runs for minutes)
    names = {fut.key: name for name, fut in futures.items()}
    for k, fut in enumerate(as_completed(list(futures.values())), start=1):
        if fut.status == "finished":
            log.info("campaign: %s: %s done (%d of %d)", names[fut.key], what, k, len(futures))
    out = {}
    for name, fut in futures.items():
        where = f"campaign member {name}"
        if folders and name in folders:
            where += f" ({folders[name]}, {what})"
        else:
            where += f" ({what})"
        try:
            out[name] = fut.result()
        except InputError as exc:
            raise InputError([f"{where}: {m}" for m in exc.messages]) from None
        except SolveFailed as exc:
            raise SolveFailed(f"{where}: {exc}") from None
    return out


def extent_task(survey_dir: str, config):
    """Load and preprocess a survey; its layout extent
    (:func:`vgrav.pipeline.joint.inputs.survey_extent`)."""
    from pathlib import Path

    from vgrav.pipeline.joint.inputs import survey_extent
    from vgrav.pipeline.preprocess.prepare import prepare
    from vgrav.surveys.reader import load_survey

    survey = load_survey(Path(survey_dir))
    return survey_extent(prepare(survey, config.preprocess), survey)
