"""Crossover detection and the QA report for an 8-hour survey-sized products folder.

Builds a synthetic products folder shaped like ``tsl-reference`` (8 h at 1 solved state per
second, 8 tacks of 2.5 km 300 m apart with turns, 3 tie lines, a repeat tack, a surfacing;
map grid 50 m, sensors.csv, residuals.csv, summary.json), then times

1. crossover detection alone (tack/tie states, :func:`find_crossings`), at 1 Hz and at 10 Hz
   (linear scaling check),
2. the whole ``build_report`` (crossovers, statistics, levelling, every figure including the
   pyvista 3D view when installed, report.html, summary.json), best of ``--repeat`` runs.

Target (issue 14): the report in at most 3 s on the 2-core project machine. Run::

    .venv/bin/python benchmarks/bench_report.py [--repeat 2] [--keep DIR]

The output is markdown for docs/benchmarks.md (section "Report").
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.synthetic_products import make_products

from vgrav.pipeline.crossovers.crossings import find_crossings
from vgrav.reports.products import project_track, read_products, track_crs
from vgrav.reports.report import build_report

SURVEY = {"n_tacks": 8, "n_ties": 3, "tack_length": 2500.0, "spacing": 300.0, "speed": 1.3,
          "grid_spacing": 50.0}


def _detect(directory: Path, repeat: int) -> tuple[float, int, int]:
    prod = read_products(directory)
    track = project_track(prod.track, track_crs(prod))
    kinds = dict(zip(prod.lines.line_id, prod.lines.kind, strict=True))
    sel = track[track.line_id.map(kinds).isin(["tack", "tie"])]
    best = np.inf
    n = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        c = find_crossings(sel.t, sel.x, sel.y, sel.line_id, lat=sel.lat, lon=sel.lon)
        best = min(best, time.perf_counter() - t0)
        n = len(c)
    return best, n, len(sel)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--keep", type=Path, help="write the products folder here and keep it")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="vgrav-bench-report-"))
    d1 = root / "hz1"
    t0 = time.perf_counter()
    survey = make_products(d1, dt=1.0, **SURVEY)
    gen = time.perf_counter() - t0
    hours = (survey.track.t.iloc[-1] - survey.track.t.iloc[0]) / 3600.0
    det1, n1, rows1 = _detect(d1, args.repeat)
    d10 = root / "hz10"
    make_products(d10, dt=0.1, write_map=False, write_sensors=False, write_residuals=False,
                  **SURVEY)
    det10, n10, rows10 = _detect(d10, args.repeat)

    runs = []
    result = None
    for _ in range(args.repeat):
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        result = build_report(d1, recompute=True)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        timings = dict(result.timings)
        timings["cpu"] = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
        timings["cpu_3d"] = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
        timings["load"] = os.getloadavg()[0]
        runs.append(timings)
    best = min(runs, key=lambda r: r["total"])
    html = result.html_path
    print(f"synthetic products: {hours:.2f} h, {len(survey.track)} states at 1 Hz, "
          f"{survey.track.line_id.nunique()} lines, generated in {gen:.1f} s "
          f"(load average {os.getloadavg()[0]:.1f})")
    print()
    print("| step | states | crossovers | wall time (s) |")
    print("|---|---|---|---|")
    print(f"| crossover detection, 1 Hz (tack/tie states) | {rows1} | {n1} | {det1:.3f} |")
    print(f"| crossover detection, 10 Hz | {rows10} | {n10} | {det10:.3f} |")
    for key in ("read", "crossovers", "statistics", "figures", "profiles", "holdout", "render",
                "view3d_wait", "html"):
        if key in best:
            print(f"| report: {key} | | | {best[key]:.2f} |")
    print(f"| **report total** (best of {args.repeat}) | {len(survey.track)} | "
          f"{result.crossovers_section['n_crossings']} | **{best['total']:.2f}** |")
    print()
    print(f"CPU time of that run: {best['cpu']:.2f} s in the report process (statistics, and "
          f"the figures it draws instead of waiting), {best['cpu_3d']:.2f} s in its child "
          f"processes (the two figure workers and the 3D view, all beside the statistics); "
          f"load average {best['load']:.1f} on {os.cpu_count()} cores")
    print(f"report.html {html.stat().st_size / 1e6:.2f} MB, {result.quality_statement}")
    print("wall totals of all runs: " + ", ".join(f"{r['total']:.2f}" for r in runs)
          + "; load averages: " + ", ".join(f"{r['load']:.1f}" for r in runs))
    if args.keep is None:
        print(f"(products in {root}; pass --keep DIR to choose where)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
