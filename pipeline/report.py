"""Re-render the QA report of a products folder: crossovers.csv, summary.json's crossovers
section, report.html and view3d.vtm (see docs/reports.md).

The products folder is rewritten as one transaction (as 'vgrav run' writes it): the new files
are made in a copy beside it (hard links, no data copied) that replaces the folder in one step,
so an interrupted report leaves the previous one complete. With --out the report goes to that
file instead and the products folder is only read.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("products", metavar="PRODUCTS_DIR", help="products folder of a run")
    parser.add_argument("--recompute", action="store_true",
                        help="recompute crossovers.csv from track.csv even if it exists")
    parser.add_argument("--lines", metavar="LINES_CSV",
                        help="line segmentation (default: PRODUCTS_DIR/lines.csv, else the "
                             "survey folder's lines.csv)")
    parser.add_argument("--all-lines", action="store_true",
                        help="crossovers between all labelled lines, not only tacks and ties")
    parser.add_argument("--threshold-dg", type=float, metavar="MGAL",
                        help="flag crossovers with |coe_dg| above this (default 3 robust sigma)")
    parser.add_argument("--threshold-xi", type=float, metavar="ARCSEC")
    parser.add_argument("--threshold-eta", type=float, metavar="ARCSEC")
    parser.add_argument("--min-angle", type=float, default=10.0, metavar="DEG",
                        help="reject crossings at a smaller angle (default 10)")
    parser.add_argument("--min-dt", type=float, default=60.0, metavar="S",
                        help="passes closer in time are not a crossover (default 60)")
    parser.add_argument("--no-self", action="store_true", help="ignore self-crossings")
    parser.add_argument("--exclude-ends", action="store_true",
                        help="drop crossings that lie on a line's end (touching lines)")
    parser.add_argument("--levelling", choices=("c", "t", "d"), default="t",
                        help="levelling model of the raw values: c offset, t offset + drift in "
                             "time, d offset + drift in distance (default t)")
    parser.add_argument("--datum", default="mean",
                        help="levelling datum: 'mean' or the id of a reference line")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    parser.add_argument("--no-3d", action="store_true", help="skip the pyvista 3D view")
    parser.add_argument("--min-crossovers", type=int, default=10, metavar="N",
                        help="fewest crossings for a stated accuracy or automatic flags "
                             "(default 10)")
    parser.add_argument("--min-dof", type=int, default=5, metavar="N",
                        help="fewest levelling degrees of freedom for levelled statistics "
                             "(default 5)")
    parser.add_argument("--out", metavar="HTML", help="write the report here instead")


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vgrav.pipeline.cli import progress_wanted
    from vgrav.pipeline.products.transaction import ProductsWriteError, products_transaction
    from vgrav.pipeline.run import StageClock
    from vgrav.reports.report import QAThresholds, build_report
    from vgrav.surveys.errors import InputError

    thresholds = {c: v for c, v in (("dg", args.threshold_dg), ("xi", args.threshold_xi),
                                    ("eta", args.threshold_eta)) if v is not None}
    products = Path(args.products)
    if not products.is_dir():
        raise InputError(f"{products}: not a directory")
    options = dict(
        threshold=thresholds or None, lines=args.lines,
        kinds=None if args.all_lines else ("tack", "tie"), recompute=args.recompute,
        min_angle=args.min_angle, min_dt=args.min_dt, self_crossings=not args.no_self,
        ends="exclude" if args.exclude_ends else "include", levelling_mode=args.levelling,
        datum=args.datum, figures=not args.no_figures, view3d=not args.no_3d,
        qa=QAThresholds(min_crossovers=args.min_crossovers, min_dof=args.min_dof))
    try:
        with StageClock(show=progress_wanted(args)) as clock, clock.stage("report") as update:
            if args.out is not None:
                result = build_report(products, output=args.out, progress=update, **options)
            else:
                with products_transaction(products) as tmp:
                    _clone(products, tmp)
                    result = build_report(tmp, progress=update, **options)
                result = _moved(result, tmp, products)
    except ProductsWriteError as exc:
        print(f"error: report: {exc}", file=sys.stderr)
        return 1
    print(result.quality_statement)
    stats = result.statistics
    if len(stats):
        print(stats[["n", "mean", "std", "rms", "internal_accuracy"]].to_string(
            float_format=lambda v: f"{v:.3f}"))
    print(f"report: {result.html_path}")
    if result.crossovers_path is not None:
        print(f"crossovers: {result.crossovers_path}")
    print(f"summary: {result.summary_path}")
    return 0


def _clone(src, dst) -> None:
    """Hard-link every entry of the products folder into the staging folder (copies where
    links fail): the report replaces its files by rename, so the originals stay untouched.
    The 3D scene is copied instead: VTK rewrites its files in place."""
    for entry in os.scandir(src):
        if entry.name.startswith("."):
            continue
        target = os.path.join(dst, entry.name)
        in_place = entry.name.startswith("view3d")
        copy = shutil.copy2 if in_place else _link
        if entry.is_dir(follow_symlinks=False):
            shutil.copytree(entry.path, target, symlinks=True, copy_function=copy)
        else:
            copy(entry.path, target)


def _link(src, dst) -> None:
    if os.path.islink(src):
        os.symlink(os.readlink(src), dst)
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _moved(result, tmp, products):
    """The ReportResult with the staging folder's paths replaced by the products folder's."""
    def fix(path):
        if path is None:
            return None
        try:
            return products / path.relative_to(tmp)
        except ValueError:
            return path
    return dataclasses.replace(result, html_path=fix(result.html_path),
                               crossovers_path=fix(result.crossovers_path),
                               summary_path=fix(result.summary_path))
