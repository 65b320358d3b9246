"""Benchmark: ``vgrav run`` of this checkout against an earlier commit, alternately.

The earlier commit is checked out as a detached git worktree and imported as ``vgrav`` through
``PYTHONPATH`` (a folder holding a ``vgrav`` link to it), with this checkout's virtual
environment: the same interpreter, libraries, survey folder and warm numba cache for both, so
only the code differs. The runs alternate (old, new, old, new, ...) so that a change of the
machine's load hits both. Each run is ``vgrav run SURVEY -q --no-report`` (with ``--report``:
the QA report too) in its own process under ``/usr/bin/time -v`` (wall time, peak RSS); the
stage times come from its summary.json. Usage::

    .venv/bin/python benchmarks/bench_against.py --commit 60404be [--scenario tsl-reference]
        [--seed 2026] [--repeat 2] [--work DIR] [--report]

Prints one line per run and a markdown table (medians).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_run import time_v

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "-"


def _run(survey: Path, out: Path, pythonpath: str | None, report: bool = False) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    code = "import sys; from vgrav.pipeline.cli import main; sys.exit(main())"
    load0 = _load()
    # -q before the command and the summary's older layout: commits of 2026-12-14 too
    flags = [] if report else ["--no-report"]
    wall, peak_gb, _ = time_v([sys.executable, "-c", code, "-q", "run", *flags, str(survey),
                               "--out", str(out)], env=env)
    summary = json.loads((out / "summary.json").read_text())
    stages = summary.get("timing", summary).get("stage_seconds", {})
    return {"wall": wall, "rss_gb": peak_gb, "stages": stages,
            "iterations": summary.get("solver", {}).get("iterations"), "load": (load0, _load())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commit", required=True, help="the earlier commit (any git revision)")
    ap.add_argument("--scenario", default="tsl-reference")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--work", type=Path, default=None, help="keep the survey here")
    ap.add_argument("--report", action="store_true", help="runs with the QA report")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="vgrav-against-"))
    work.mkdir(parents=True, exist_ok=True)
    tree = work / "old-tree"
    if not tree.exists():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree),
                        args.commit], check=True, capture_output=True)
    try:
        (work / "old-pkg").mkdir(exist_ok=True)
        link = work / "old-pkg" / "vgrav"
        if not link.exists():
            link.symlink_to(tree)
        survey = work / "survey"
        if not (survey / "survey.toml").exists():
            sim = ["simulate", "-q", args.scenario, str(survey), "--force"]
            if args.seed is not None:
                sim += ["--seed", str(args.seed)]
            subprocess.run([sys.executable, "-c", "import sys; from vgrav.pipeline.cli import main;"
                            " sys.exit(main())", *sim], check=True)
        # one untimed run each: numba caches of both trees
        _run(survey, work / "warm-old", str(work / "old-pkg"), args.report)
        _run(survey, work / "warm-new", None, args.report)
        rows = {"old": [], "new": []}
        for rep in range(args.repeat):
            for name, path in (("old", str(work / "old-pkg")), ("new", None)):
                r = _run(survey, work / f"{name}-{rep}", path, args.report)
                rows[name].append(r)
                st = " ".join(f"{k}={v:.1f}" for k, v in r["stages"].items())
                print(f"{name} {rep}: wall {r['wall']:.1f} s, peak {r['rss_gb']:.2f} GB, "
                      f"{r['iterations']} iterations, load {r['load'][0]} -> {r['load'][1]}; {st}",
                      flush=True)
        head = ["code", "wall (s)", "solve", "covariance", "line_values", "report",
                "stage total", "peak RSS (GB)"]
        print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
        for name, label in (("old", args.commit), ("new", "this checkout")):
            rs = rows[name]

            def med(key, rs=rs):
                return statistics.median(r["stages"].get(key, float("nan")) for r in rs)

            print(f"| {label} | {statistics.median(r['wall'] for r in rs):.1f} | {med('solve'):.1f}"
                  f" | {med('covariance'):.1f} | {med('line_values'):.1f} | {med('report'):.1f}"
                  f" | {med('total'):.1f} | "
                  f"{max(r['rss_gb'] for r in rs):.2f} |")
    finally:
        if args.work is None:  # a temporary tree: not left registered in the repository
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                            str(tree)], check=False, capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
