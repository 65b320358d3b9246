"""Process a survey folder with the joint factor graph and write the products.

vgrav run SURVEY [--out DIR] [--config FILE] [--method {joint,staged}] [--no-report]

Loads and validates the survey (exactly the checks of 'vgrav check', before any work),
preprocesses it, solves every tack in one graph, computes the uncertainties and writes the
products of SURVEY_FORMAT.md (map.tif, map.nc, map.csv, track.csv, sensors.csv, survey.gpkg,
summary.json, report.html, vgrav.log) into SURVEY/products (or DIR) as one transaction: the new
set is built beside the old one and swapped in whole, so an interrupted run leaves the previous
products complete. Files in the folder that vgrav did not write are kept. A solve that does not
converge exits with status 1 and writes no products. '--method staged' runs the conventional
staged chain instead (EKF + RTS smoother, along-track gravity, crossover levelling, gridding;
docs/staged.md) and writes the same products.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["StageClock", "add_arguments", "main", "run_survey", "split_timing", "write_set"]

log = logging.getLogger(__name__)

EXIT_NOT_CONVERGED = 1
EXIT_WRITE_FAILED = 1
METHODS = ("joint", "staged")
#: a stage that runs longer than this (s) shows a live progress line
PROGRESS_AFTER_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("survey", type=Path, help="survey folder")
    parser.add_argument("--out", type=Path, default=None,
                        help="products folder (default: SURVEY/products)")
    parser.add_argument("--config", type=Path, default=None,
                        help="processing configuration (TOML; 'vgrav config --template' writes "
                             "a commented one; the settings block of a summary.json loads too)")
    parser.add_argument("--no-report", action="store_true", help="do not write report.html")
    parser.add_argument("--method", choices=METHODS, default="joint",
                        help="joint: one factor graph (default); staged: EKF + RTS, along-track, "
                             "crossover levelling, gridding (docs/staged.md)")


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def _is_time_key(key: str) -> bool:
    return key.endswith("_s") or key.endswith("seconds")


def split_timing(obj):
    """Split wall times out of a nested summary block: ``(without_times, times)``.

    Keys ending in ``_s`` or ``seconds`` are wall times; they change from run to run, so they
    go to summary.json's ``timing`` block and everything else stays byte-identical on a rerun.
    Lists keep their length (a solver history keeps one entry per iteration on both sides).
    """
    if isinstance(obj, dict):
        kept, times = {}, {}
        for key, value in obj.items():
            if _is_time_key(str(key)):
                times[key] = value
                continue
            k, t = split_timing(value)
            kept[key] = k
            if t not in (None, {}, []) and not (isinstance(t, list) and not any(t)):
                times[key] = t
        return kept, times
    if isinstance(obj, list):
        pairs = [split_timing(v) for v in obj]
        return [p[0] for p in pairs], [p[1] for p in pairs]
    return obj, None


class StageClock:
    """Wall time of every stage, and a live progress line (rich) for the long ones.

    ``with clock.stage("solve") as update:`` times the block; ``update(completed, total,
    text)`` moves its bar. A stage shows its progress line once it has run for
    :data:`PROGRESS_AFTER_S` seconds (short stages stay silent); nothing is shown when
    ``show`` is False (``-q``, or stderr is not a terminal).
    """

    def __init__(self, *, show: bool = True) -> None:
        self.seconds: dict[str, float] = {}
        self._progress = None
        if show:
            from rich.progress import (
                BarColumn,
                Progress,
                SpinnerColumn,
                TextColumn,
                TimeElapsedColumn,
            )

            from vgrav.pipeline.cli import console

            self._progress = Progress(SpinnerColumn(), TextColumn("{task.description}"),
                                      BarColumn(), TextColumn("{task.fields[note]}"),
                                      TimeElapsedColumn(), console=console(), transient=True,
                                      auto_refresh=True)

    def __enter__(self) -> StageClock:
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.stop()

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator:
        t0 = time.perf_counter()
        task = None
        progress = self._progress
        if progress is not None:
            task = progress.add_task(name, total=None, note="", visible=False,
                                     start=True)

        def update(completed: float | None = None, total: float | None = None,
                   text: str = "") -> None:
            if task is None:
                return
            visible = time.perf_counter() - t0 >= PROGRESS_AFTER_S
            progress.update(task, completed=completed, total=total, note=text, visible=visible)

        timer = None
        if task is not None:
            import threading

            # a stage with no updates of its own still shows its line after PROGRESS_AFTER_S
            def reveal() -> None:
                with contextlib.suppress(KeyError):  # the stage may just have ended
                    progress.update(task, visible=True)

            timer = threading.Timer(PROGRESS_AFTER_S, reveal)
            timer.daemon = True
            timer.start()
        try:
            yield update
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
            if timer is not None:
                timer.cancel()
                progress.remove_task(task)
            log.info("%s: %.2f s", name, self.seconds[name])


class _LogBuffer(logging.Handler):
    """Keeps the run's log records (formatted) for vgrav.log in the products folder."""

    def __init__(self) -> None:
        super().__init__(level=logging.DEBUG)
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append(self.format(record))
        except Exception:  # a log record must never stop the run
            self.handleError(record)


def _ties_frame(survey):
    import pandas as pd

    rows = [dataclasses.asdict(t) for t in survey.config.gravity_ties]
    return pd.DataFrame(rows)


def run_survey(survey_dir: Path, *, out: Path | None = None, config_path: Path | None = None,
               report: bool = True, progress: bool = False, method: str = "joint",
               config=None, hooks=None, summary_extra: dict | None = None) -> Path:
    """Run the joint (or staged) method on ``survey_dir``; return the products folder.

    Parameters
    ----------
    survey_dir : path
    out : path, optional
        Products folder (default ``survey_dir/products``).
    config_path : path, optional
        Processing configuration (TOML).
    report : bool
        Also build report.html (and crossovers.csv) in the same transaction.
    progress : bool
        Show live progress lines (rich) for stages over :data:`PROGRESS_AFTER_S` seconds.
    method : {"joint", "staged"}
    config : RunConfig, optional
        The configuration itself (instead of ``config_path``).
    hooks : JointHooks, optional
        Additions to the joint solve (:class:`vgrav.pipeline.joint.method.JointHooks`): a
        campaign's shared layout and the other surveys' information.
    summary_extra : dict, optional
        Blocks added to summary.json (a campaign's ``campaign`` block).

    Raises
    ------
    InputError
        Bad input (the survey, the configuration, an output folder that cannot be written);
        checked before any processing.
    SolveFailed
        The solve did not converge; nothing written.
    ProductsWriteError
        The file system refused the products (full, read-only); nothing written.
    """
    from vgrav.pipeline.config import load_run_config
    from vgrav.pipeline.products.transaction import check_writable
    from vgrav.surveys.reader import survey_folder

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    buffer = _LogBuffer()
    # vgrav.log keeps the INFO records of every vgrav module whatever the terminal shows (-q):
    # the terminal's handlers filter by their own levels
    vlog = logging.getLogger("vgrav")
    level = vlog.level
    vlog.addHandler(buffer)
    vlog.setLevel(min(vlog.getEffectiveLevel(), logging.INFO))
    try:
        wall = time.perf_counter()
        config = config if config is not None else load_run_config(config_path)
        if method == "staged" or (config.map.line_values and config.map.parallel_line_values):
            from vgrav.pipeline.staged import kernel_warmup

            # numba compiles the filter's and the along-track kernels while the survey loads
            # (and, for the joint method's line values, while it solves)
            kernel_warmup.start()
        # the survey folder before the products folder inside it: a missing folder or a link
        # loop is named as such (and never created by the writability probe)
        folder = survey_folder(survey_dir)
        out = Path(out) if out is not None else folder / "products"
        check_writable(out)  # before hours of processing
        with StageClock(show=progress) as clock:
            return _run(survey_dir, out, config, clock, buffer, report=report, method=method,
                        wall=wall, hooks=hooks, summary_extra=summary_extra)
    finally:
        vlog.removeHandler(buffer)
        vlog.setLevel(level)


def _run(survey_dir: Path, out: Path, config, clock: StageClock, buffer: _LogBuffer, *,
         report: bool, method: str, wall: float, hooks=None,
         summary_extra: dict | None = None) -> Path:
    from datetime import UTC, datetime

    from vgrav.pipeline.joint.method import run_joint
    from vgrav.pipeline.preprocess.prepare import prepare_for_solve
    from vgrav.pipeline.products.writer import prepare_products
    from vgrav.surveys.reader import load_survey

    started = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    with clock.stage("load"):
        survey = load_survey(survey_dir)
    log.info("loaded %s", survey_dir)
    with clock.stage("preprocess"):
        survey, prep = prepare_for_solve(survey, config.preprocess)
    for line in prep.log:
        log.info("preprocess: %s", line)
    t0 = time.perf_counter()
    if method == "staged":
        from vgrav.pipeline.staged.method import run_staged

        with clock.stage("staged"):
            sol = run_staged(prep, survey, config)
    else:
        sol = _joint(run_joint, prep, survey, config, clock, hooks)
    log.info("%s method: %.2f s", method, time.perf_counter() - t0)
    solver, solver_times = split_timing(_jsonable(sol.solver))
    summary = {
        "survey": survey.config.survey.name,
        "method": method,
        "time_origin": survey.config.survey.time_origin.isoformat(),
        "solver": solver,
        "rejected": sol.rejected,
        "preprocess_log": list(prep.log),
        "lines_source": prep.lines_source,
        "settings": _jsonable(config),
        "field_model": getattr(sol, "field_model", {}),
        "stage_order": [*clock.seconds, *sol.stage_seconds, "products",
                        *(["report"] if report else []), "survey.gpkg"],
        **(summary_extra or {}),
    }
    extra = {"lines.csv": prep.lines}
    if prep.redundant:  # redundant IMU: the fault detection's parity.csv and summary block
        from vgrav.pipeline.preprocess.fdi_products import PARITY_CSV, fdi_summary, parity_frame

        summary["fdi"] = fdi_summary(prep.redundant, config.preprocess.fdi)
        extra[PARITY_CSV] = parity_frame(prep.redundant)
    origin = survey.config.survey.time_origin.isoformat()
    prepared = prepare_products(map_product=sol.map_product, track=sol.track,
                                sensors=sol.sensors, summary=summary,
                                ellipsoid=survey.config.survey.ellipsoid, time_origin=origin,
                                residuals=sol.residuals if len(sol.residuals) else None,
                                extra_files=extra)
    stage = {**clock.seconds, **{k: v for k, v in sol.stage_seconds.items()}}
    timing = {"started": started, "stage_seconds": stage, "solver": solver_times}
    write_set(out, prepared, lines=prep.lines, ties=_ties_frame(survey), report=report,
              clock=clock, timing=timing, log_lines=buffer.lines, wall=wall)
    return out


def write_set(out: Path, prepared, *, lines, ties, report: bool, clock: StageClock,
              timing: dict, log_lines: list[str], wall: float) -> None:
    """Write the whole products set as one transaction: the products, the report, survey.gpkg,
    vgrav.log and the summary's timing block and files manifest; then swap it in.

    Parameters
    ----------
    out : path
        The products folder.
    prepared : PreparedProducts
        The checked tables (:func:`~vgrav.pipeline.products.writer.prepare_products`).
    lines, ties : DataFrame
        The segmentation the run used (lines.csv) and the gravity ties (survey.gpkg).
    report : bool
        Build report.html and crossovers.csv.
    clock : StageClock
    timing : dict
        The timing block so far (``stage_seconds`` is completed here).
    log_lines : list of str
        The run's log so far (vgrav.log).
    wall : float
        ``time.perf_counter()`` at the start of the run.
    """
    from vgrav.pipeline.products.files import LOG_FILE, SUMMARY_JSON
    from vgrav.pipeline.products.transaction import products_transaction
    from vgrav.pipeline.products.writer import write_product_files

    stage = timing.setdefault("stage_seconds", {})
    with products_transaction(out) as tmp:
        with clock.stage("products"):
            names = write_product_files(tmp, prepared)
        if report:
            from vgrav.reports.report import build_report

            with clock.stage("report") as update:
                result = build_report(tmp, progress=update)
            timing["report_seconds"] = result.timings
        with clock.stage("survey.gpkg"):
            _write_gpkg(tmp, prepared.track, lines, ties, prepared.time_origin)
        stage.update({k: clock.seconds[k] for k in ("products", "report", "survey.gpkg")
                      if k in clock.seconds})
        stage["total"] = time.perf_counter() - wall
        (tmp / LOG_FILE).write_text("\n".join(log_lines) + "\n", encoding="utf-8")
        _finish_summary(tmp / SUMMARY_JSON, timing, sorted({*names, *_listing(tmp)}))


def _joint(run_joint, prep, survey, config, clock: StageClock, hooks=None):
    """The joint method with a progress line per stage (graph, solve, covariance, line values)."""
    current = {}

    def on_stage(name: str) -> None:
        ctx = current.pop("ctx", None)
        if ctx is not None:
            ctx.__exit__(None, None, None)
        if name:
            ctx = clock.stage(name)
            current["update"] = ctx.__enter__()
            current["ctx"] = ctx

    def solver_progress(iteration: int, cost: float) -> None:
        update = current.get("update")
        if update is not None:
            update(text=f"iteration {iteration}, cost {cost:.6g}")

    try:
        sol = run_joint(prep, survey, config, progress=solver_progress, on_stage=on_stage,
                        hooks=hooks)
    finally:
        on_stage("")
    for name in ("build_graph", "solve", "covariance", "line_values"):
        clock.seconds.pop(name, None)  # the method's own stage_seconds are the record
    return sol


def _listing(directory: Path) -> list[str]:
    return [p.name for p in directory.iterdir()]


def _write_gpkg(directory: Path, track, lines, ties, time_origin: str) -> None:
    from vgrav.pipeline.products.files import CROSSOVERS_CSV, SURVEY_GPKG
    from vgrav.pipeline.products.gpkg import write_survey_gpkg

    crossovers = None
    if (directory / CROSSOVERS_CSV).is_file():
        from vgrav.reports.crossovers_csv import read_crossovers

        crossovers = read_crossovers(directory / CROSSOVERS_CSV)
    write_survey_gpkg(directory / SURVEY_GPKG, track=track, lines=lines, crossovers=crossovers,
                      ties=ties, time_origin=time_origin)


def _finish_summary(path: Path, timing: dict, files: list[str]) -> None:
    """Add the ``timing`` block (the only part that changes on a rerun) and the ``files``
    manifest (what vgrav wrote: a rerun replaces these and keeps the rest)."""
    summary = json.loads(path.read_text(encoding="utf-8"))
    summary["files"] = files
    summary["timing"] = timing
    path.write_text(json.dumps(summary, indent=2, ensure_ascii=False, allow_nan=False) + "\n",
                    encoding="utf-8")


def main(args: argparse.Namespace) -> int:
    from vgrav.pipeline.cli import progress_wanted
    from vgrav.pipeline.products.transaction import ProductsWriteError
    from vgrav.pipeline.solution import SolveFailed

    try:
        out = run_survey(args.survey, out=args.out, config_path=args.config,
                         report=not args.no_report, method=args.method,
                         progress=progress_wanted(args))
    except SolveFailed as exc:
        print(f"error: {exc}; no products written", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    except ProductsWriteError as exc:
        print(f"error: products: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    print(f"products: {out}")
    return 0
