"""Re-render the QA report of a products folder: crossovers.csv, summary.json's crossovers
section and report.html (see docs/reports.md)."""

from __future__ import annotations

import argparse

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
    parser.add_argument("--out", metavar="HTML", help="write the report here instead")


def main(args: argparse.Namespace) -> int:
    from vgrav.reports.report import build_report

    thresholds = {c: v for c, v in (("dg", args.threshold_dg), ("xi", args.threshold_xi),
                                    ("eta", args.threshold_eta)) if v is not None}
    result = build_report(
        args.products, threshold=thresholds or None, lines=args.lines,
        kinds=None if args.all_lines else ("tack", "tie"), recompute=args.recompute,
        min_angle=args.min_angle, min_dt=args.min_dt, self_crossings=not args.no_self,
        ends="exclude" if args.exclude_ends else "include", levelling_mode=args.levelling,
        datum=args.datum, figures=not args.no_figures, view3d=not args.no_3d, output=args.out)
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
