"""Process a survey folder with the joint factor graph and write the products.

vgrav run SURVEY [--out DIR] [--config FILE] [--method {joint,staged}]

Loads and validates the survey (exactly the checks of ``vgrav check``, before any work),
preprocesses it, solves every tack in one graph, computes the uncertainties and writes the
products of SURVEY_FORMAT.md atomically into SURVEY/products (or DIR). A solve that does not
converge exits with status 1 and writes no products. ``--method staged`` runs the conventional
staged chain instead (EKF + RTS smoother, along-track gravity, crossover levelling, gridding;
:mod:`vgrav.pipeline.staged.method`, docs/staged.md) and writes the same products.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "main", "run_survey"]

log = logging.getLogger(__name__)

EXIT_NOT_CONVERGED = 1
METHODS = ("joint", "staged")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("survey", type=Path, help="survey folder")
    parser.add_argument("--out", type=Path, default=None,
                        help="products folder (default: SURVEY/products)")
    parser.add_argument("--config", type=Path, default=None,
                        help="processing configuration (TOML; see docs/processing.md)")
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


def run_survey(survey_dir: Path, *, out: Path | None = None, config_path: Path | None = None,
               report: bool = True, progress=None, method: str = "joint") -> Path:
    """Run the joint (or staged) method on ``survey_dir``; return the products folder."""
    from vgrav.pipeline.config import load_run_config
    from vgrav.pipeline.joint.method import run_joint
    from vgrav.pipeline.preprocess.prepare import prepare
    from vgrav.pipeline.products.writer import write_products
    from vgrav.surveys.reader import load_survey

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    wall = time.perf_counter()
    config = load_run_config(config_path)
    t0 = time.perf_counter()
    survey = load_survey(survey_dir)
    t_load = time.perf_counter() - t0
    log.info("loaded %s in %.2f s", survey_dir, t_load)
    t0 = time.perf_counter()
    prep = prepare(survey, config.preprocess)
    t_prep = time.perf_counter() - t0
    for line in prep.log:
        log.info("preprocess: %s", line)
    if method == "staged":
        from vgrav.pipeline.staged.method import run_staged

        sol = run_staged(prep, survey, config, progress=progress)
    else:
        sol = run_joint(prep, survey, config, progress=progress)
    out = Path(out) if out is not None else Path(survey_dir) / "products"
    stage = {"load": t_load, "preprocess": t_prep, **sol.stage_seconds}
    summary = {
        "survey": survey.config.survey.name,
        "method": method,
        "time_origin": survey.config.survey.time_origin.isoformat(),
        "solver": sol.solver,
        "rejected": sol.rejected,
        "preprocess_log": list(prep.log),
        "lines_source": prep.lines_source,
        "settings": _jsonable(config),
        "stage_seconds": stage,
    }
    extra = {"lines.csv": prep.lines}
    if prep.redundant:  # redundant IMU: the fault detection's parity.csv and summary block
        from vgrav.pipeline.preprocess.fdi_products import PARITY_CSV, fdi_summary, parity_frame

        summary["fdi"] = fdi_summary(prep.redundant, config.preprocess.fdi)
        extra[PARITY_CSV] = parity_frame(prep.redundant)
    t0 = time.perf_counter()
    write_products(out, map_product=sol.map_product, track=sol.track, sensors=sol.sensors,
                   summary=summary, ellipsoid=survey.config.survey.ellipsoid,
                   time_origin=survey.config.survey.time_origin.isoformat(),
                   residuals=sol.residuals if len(sol.residuals) else None,
                   extra_files=extra)
    stage["products"] = time.perf_counter() - t0
    if report:
        try:
            from vgrav.reports.report import build_report
        except ImportError:  # the reports package is optional at this stage
            build_report = None
        if build_report is not None:
            t0 = time.perf_counter()
            build_report(out)
            stage["report"] = time.perf_counter() - t0
    stage["total"] = time.perf_counter() - wall
    _update_stage_times(out, stage)
    return out


def _update_stage_times(out: Path, stage: dict) -> None:
    from vgrav.surveys.atomic import atomic_path

    path = out / "summary.json"
    summary = json.loads(path.read_text())
    summary["stage_seconds"] = stage
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False))


def main(args: argparse.Namespace) -> int:
    from vgrav.pipeline.solution import SolveFailed

    try:
        out = run_survey(args.survey, out=args.out, config_path=args.config,
                         report=not args.no_report, method=args.method)
    except SolveFailed as exc:
        print(f"error: {exc}; no products written", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    print(f"products: {out}")
    return 0
