"""Benchmark of ``vgrav run`` (joint method): wall time, peak memory and stage times.

Simulates each case with ``vgrav simulate`` into a temporary folder, then runs
``vgrav run SURVEY --no-report`` in its own process under ``/usr/bin/time -v`` (peak RSS of
the run alone) and reads the stage times from products/summary.json. Cases: ``demo``,
``tsl-reference`` and the tsl-reference scaling series (1, 2, 4 and 8 hours through
``--duration-scale``). Usage::

    .venv/bin/python benchmarks/bench_run.py [--cases demo tsl-reference scaling]
        [--repeat N] [--write-docs]

With ``--write-docs`` the tables replace the ``## vgrav run`` section of docs/benchmarks.md.
Targets (issue 4): tsl-reference <= 120 s wall and <= 6 GB peak, demo <= 60 s; issue 7:
tsl-reference <= 60 s. The machine is shared: repeat and report the spread.
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VGRAV = [sys.executable, "-m", "vgrav.pipeline.cli"]
TSL_HOURS = 8.09  # tsl-reference at --duration-scale 1
#: stage columns first in this order; stages summary.json adds later (e.g. line_values) follow
STAGES = ["load", "preprocess", "build_graph", "solve", "covariance", "products", "total"]


def simulate(scenario: str, folder: Path, scale: float | None) -> float:
    """Simulate the case; return its duration in hours (as ``vgrav simulate`` reports it)."""
    cmd = [*VGRAV, "simulate", scenario, str(folder)]
    if scale is not None:
        cmd += ["--duration-scale", f"{scale:g}"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return float(re.search(r": ([\d.]+) h,", out.stdout + out.stderr)[1])


def run(folder: Path) -> dict:
    """One ``vgrav run`` under /usr/bin/time -v: wall, peak RSS, stage times, graph size."""
    out = subprocess.run(["/usr/bin/time", "-v", *VGRAV, "-q", "run", str(folder),
                          "--no-report"], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"vgrav run {folder} failed:\n{out.stderr[-2000:]}")
    peak_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", out.stderr)[1])
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", out.stderr)[1]
    secs = sum(float(p) * 60**i for i, p in enumerate(reversed(wall.split(":"))))
    summary = json.loads((folder / "products" / "summary.json").read_text())
    solver = summary["solver"]
    return {"wall": secs, "peak_gb": peak_kb / 1024**2, "stages": summary["stage_seconds"],
            "keyframes": solver.get("n_keyframes"), "iterations": solver.get("iterations")}


def _cases(names: list[str]) -> list[tuple[str, str, float | None]]:
    cases = []
    if "demo" in names:
        cases.append(("demo", "demo", None))
    if "tsl-reference" in names:
        cases.append(("tsl-reference (8.09 h)", "tsl-reference", None))
    if "scaling" in names:
        for hours in (1, 2, 4):
            cases.append((f"tsl-reference {hours} h", "tsl-reference", hours / TSL_HOURS))
    return cases


def _fmt(results: list[dict], key: str) -> str:
    vals = [r["stages"].get(key, float("nan")) for r in results]
    lo, hi = min(vals), max(vals)
    return f"{lo:.1f}" if hi - lo < 0.05 * max(hi, 1e-9) + 0.05 else f"{lo:.1f}-{hi:.1f}"


def table(rows: list[tuple[str, list[dict]]]) -> str:
    seen = [k for _, res in rows for r in res for k in r["stages"]]
    stages = [s for s in STAGES[:-1] if s in seen]
    stages += [s for s in dict.fromkeys(seen) if s not in stages and s != "total"]
    head = ("| case | keyframes | GN iterations | " + " | ".join(stages)
            + " | total (stages) | wall | peak RSS |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, res in rows:
        walls = [r["wall"] for r in res]
        peaks = [r["peak_gb"] for r in res]
        lines.append(f"| {name} | {res[0]['keyframes']:,} | {res[0]['iterations']} | "
                     + " | ".join(_fmt(res, s) for s in stages)
                     + f" | {_fmt(res, 'total')} | {min(walls):.0f}-{max(walls):.0f} s | "
                     f"{max(peaks):.2f} GB |")
    return "\n".join(lines)


def write_docs(text: str) -> None:
    path = ROOT / "docs" / "benchmarks.md"
    doc = path.read_text()
    start = doc.index("## vgrav run")
    nxt = doc.find("\n## ", start + 1)
    end = len(doc) if nxt < 0 else nxt + 1
    path.write_text(doc[:start] + text.rstrip() + "\n" + ("\n" + doc[end:] if nxt >= 0 else ""))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="*", default=["demo", "tsl-reference", "scaling"])
    parser.add_argument("--repeat", type=int, default=1, help="runs per case")
    parser.add_argument("--write-docs", action="store_true",
                        help="replace the tables in docs/benchmarks.md")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, scenario, scale in _cases(args.cases):
            folder = Path(tmp) / re.sub(r"\W+", "_", name)
            hours = simulate(scenario, folder, scale)
            if scale is not None:  # --duration-scale does not scale the fixed parts (ties)
                name = f"tsl-reference, scale {scale:.3f} ({hours:.2f} h)"
            res = [run(folder) for _ in range(args.repeat)]
            rows.append((name, res))
            walls = ", ".join(f"{r['wall']:.1f}" for r in res)
            print(f"{name}: wall {walls} s, peak "
                  f"{max(r['peak_gb'] for r in res):.2f} GB, stages "
                  + ", ".join(f"{k} {v:.1f}" for k, v in res[0]["stages"].items()), flush=True)
    # the 8 h point of the scaling table is the full tsl-reference run
    text = table(rows)
    print(text)
    if args.write_docs:
        today = datetime.date.today().isoformat()
        write_docs(f"## vgrav run (joint method)\n\nMeasured {today} by "
                   f"`python benchmarks/bench_run.py --repeat {args.repeat} --write-docs` on "
                   "this 2-core machine, shared with other engineers' jobs (timings are noisy: "
                   "ranges over the repeats). Stage times (s) from summary.json; wall time and "
                   "peak RSS from `/usr/bin/time -v vgrav run SURVEY --no-report` (simulated "
                   "with `vgrav simulate`, default seeds). The tsl-reference rows at 1, 2 and 4 h "
                   "use `--duration-scale` 1/8, 1/4, 1/2 (it shortens the tacks, not the ties and "
                   "turns, so the durations are longer than the scale suggests); the 8 h point is "
                   "the full tsl-reference run.\n\n"
                   + text + "\n\nTargets: tsl-reference <= 120 s and <= 6 GB (issue 4), "
                   "60 s (issue 7); demo <= 60 s.\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
