"""Benchmark of ``vgrav run`` (joint method): wall time, peak memory and stage times.

Cases: ``demo``; a scaling series of about 1, 2, 4 and 8 hours of survey built from the
bundled ``tsl-reference`` scenario (same sensors, speed and depth; fewer or shorter lines and
fewer surfacings, see :data:`SCALING`; the 8 h point is tsl-reference unmodified); and the
cold-start cost of ``vgrav demo`` (an empty numba cache, then a warm one).

Every survey is simulated in a child process into a temporary folder, then
``vgrav run SURVEY --no-report`` runs in its own process under ``/usr/bin/time -v`` (wall time
and the peak RSS of that run alone); the stage times come from products/summary.json. A demo
run first compiles (or loads) the numba kernels and is not timed. Usage::

    .venv/bin/python benchmarks/bench_run.py [--cases demo scaling cold-start]
        [--hours 1 2 4 8 [24]] [--repeat N] [--write-docs]

With ``--write-docs`` the results replace the ``## vgrav run`` section of docs/benchmarks.md.
Targets (issue 4): tsl-reference <= 120 s wall and <= 6 GB peak, demo <= 60 s; issue 7:
tsl-reference <= 60 s. The machine is shared: the load average is recorded around every run.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import multiprocessing
import os
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from docs_section import replace_section

ROOT = Path(__file__).resolve().parents[1]
#: start of this benchmark's heading in docs/benchmarks.md
HEADING = "## vgrav run"
VGRAV = [sys.executable, "-m", "vgrav.pipeline.cli"]
BASE = "tsl-reference"
#: stage columns in this order; stages summary.json adds later follow them
STAGES = ["load", "preprocess", "build_graph", "solve", "covariance", "line_values", "products"]


@dataclass(frozen=True)
class Case:
    """One benchmark survey: a bundled scenario and the overrides of some of its sections."""

    name: str
    scenario: str
    overrides: dict = field(default_factory=dict)
    pattern: str = ""


#: The scaling series: overrides of tsl-reference's ``[lines]`` and ``[surfacing]`` only
#: (sensors, speed, depth, gravity ties and field unchanged). The fixed part of the mission
#: (a 600 s gravity tie at each end, the 1162 s descent to and ascent from 300 m at 0.6 m/s
#: and the final 300 s at the surface) is already 3824 s = 1.06 h, so the 1 h point is one
#: short tack with a 60 s final surfacing (about 1.1 h); every intermediate surfacing adds
#: 2555 s. The other lengths were chosen so that the simulated durations come out near 2 and
#: 4 h (the actual durations are printed and tabled).
SCALING: dict[int, Case] = {
    1: Case("1 h", BASE, {"lines": {"tack_count": 1, "tack_length": 500.0, "tie_count": 0},
                          "surfacing": {"every_tacks": 0, "duration": 60.0}},
            "1 tack x 0.5 km, no tie line, 60 s final surfacing"),
    2: Case("2 h", BASE, {"lines": {"tack_count": 2, "tack_length": 1000.0, "tie_count": 1,
                                    "tie_length": 1000.0},
                          "surfacing": {"every_tacks": 0}},
            "2 tacks x 1.0 km, 1 tie x 1.0 km, surfacing at the end only"),
    4: Case("4 h", BASE, {"lines": {"tack_count": 3, "tack_length": 2100.0, "tie_count": 1,
                                    "tie_length": 1500.0}},
            "3 tacks x 2.1 km, 1 tie x 1.5 km, surfacing after the 3rd tack"),
    8: Case("tsl-reference (8 h)", BASE, {},
            "tsl-reference as bundled: 6 tacks x 2.6 km, 2 ties x 2.5 km, surfacing every 3 "
            "tacks"),
    # issue 14's linear-cost check: 24.0 h simulated, three times the 8 h survey (until
    # 2026-12-25 25 tacks and 7.6 km ties, 28.1 h)
    24: Case("24 h", BASE, {"lines": {"tack_count": 21, "tie_length": 6400.0}},
             "21 tacks x 2.6 km, 2 ties x 6.4 km across them, surfacing every 3 tacks"),
}
DEMO = Case("demo", "demo", {}, "bundled demo")


def _simulate_child(case: Case, folder: str) -> dict:
    from vgrav.surveys.scenario import resolve_scenario
    from vgrav.surveys.simulate import simulate

    sc = resolve_scenario(case.scenario)
    if case.overrides:
        sc = sc.replace(**case.overrides)
    res = simulate(sc, folder)
    return {"hours": res.duration / 3600.0, "imu_rows": res.imu_rows}


def simulate(case: Case, folder: Path) -> dict:
    """Simulate ``case`` into ``folder`` in a child process (the parent stays small)."""
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        return pool.submit(_simulate_child, case, str(folder)).result()


def time_v(cmd: list[str], env: dict | None = None) -> tuple[float, float, str]:
    """Run ``cmd`` under /usr/bin/time -v: wall (s), peak RSS (GB), its stdout."""
    out = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True,
                         env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-3000:]}")
    peak_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", out.stderr)[1])
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", out.stderr)[1]
    secs = sum(float(p) * 60**i for i, p in enumerate(reversed(wall.split(":"))))
    return secs, peak_kb / 1024**2, out.stdout


def graph_size(solver: dict) -> tuple[int, int]:
    """Variables and scalar unknowns of the joint graph (summary.json ``solver.n_variables``,
    ``n_unknowns``: the graph's own counts)."""
    return int(solver["n_variables"]), int(solver["n_unknowns"])


def run(folder: Path) -> dict:
    """One ``vgrav run --no-report``: wall, peak RSS, stage times, graph size, load."""
    load_before = os.getloadavg()[0]
    wall, peak, _ = time_v([*VGRAV, "-q", "run", str(folder), "--no-report"])
    summary = json.loads((folder / "products" / "summary.json").read_text())
    solver = summary["solver"]
    n_var, n_unk = graph_size(solver)
    return {"wall": wall, "peak_gb": peak, "stages": summary["timing"]["stage_seconds"],
            "keyframes": solver["n_keyframes"], "iterations": solver["iterations"],
            "variables": n_var, "unknowns": n_unk,
            "load": (load_before, os.getloadavg()[0])}


def cold_start(tmp: Path) -> dict:
    """``vgrav demo`` with an empty numba cache (every kernel compiled), then warm."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba-cache"))
    out = {}
    for label in ("cold", "warm"):
        workdir = tmp / f"demo-{label}"
        load_before = os.getloadavg()[0]
        wall, peak, _ = time_v([*VGRAV, "demo", "--workdir", str(workdir)], env=env)
        summary = json.loads((workdir / "demo" / "products" / "summary.json").read_text())
        out[label] = {"wall": wall, "peak_gb": peak, "stages": summary["timing"]["stage_seconds"],
                      "load": (load_before, os.getloadavg()[0])}
        print(f"vgrav demo, {label} numba cache: wall {wall:.1f} s, stages "
              + ", ".join(f"{k} {v:.1f}" for k, v in out[label]["stages"].items()),
              flush=True)
    return out


def _fmt(results: list[dict], key: str) -> str:
    vals = [r["stages"].get(key, float("nan")) for r in results]
    lo, hi = min(vals), max(vals)
    return f"{lo:.1f}" if hi - lo < 0.05 * max(hi, 1e-9) + 0.05 else f"{lo:.1f}-{hi:.1f}"


def _range(vals: list[float], fmt: str = ".0f") -> str:
    lo, hi = min(vals), max(vals)
    return f"{lo:{fmt}}" if f"{lo:{fmt}}" == f"{hi:{fmt}}" else f"{lo:{fmt}}-{hi:{fmt}}"


def table(rows: list[tuple[str, dict, list[dict]]]) -> str:
    """Markdown table: one row per case (``name``, simulation info, run results)."""
    seen = [k for _, _, res in rows for r in res for k in r["stages"]]
    stages = [s for s in STAGES if s in seen]
    stages += [s for s in dict.fromkeys(seen) if s not in stages and s != "total"]
    head = ("| case | survey (h) | keyframes | variables (unknowns) | GN iterations | "
            + " | ".join(stages) + " | total (stages) | wall (s) | wall per survey hour (s) "
            "| peak RSS (GB) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, sim, res in rows:
        r0 = res[0]
        walls = [r["wall"] for r in res]
        lines.append(
            f"| {name} | {sim['hours']:.2f} | {r0['keyframes']:,} | {r0['variables']:,} "
            f"({r0['unknowns']:,}) | {r0['iterations']} | "
            + " | ".join(_fmt(res, s) for s in stages)
            + f" | {_fmt(res, 'total')} | {_range(walls)} | "
            f"{_range([w / sim['hours'] for w in walls])} | "
            f"{max(r['peak_gb'] for r in res):.2f} |")
    return "\n".join(lines)


def cold_table(cold: dict) -> str:
    stages = [s for s in STAGES if s in cold["cold"]["stages"]]
    head = "| numba cache | wall (s) | " + " | ".join(stages) + " | run total | peak RSS (GB) |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for label, text in (("cold", "empty (first use: every kernel compiled)"),
                        ("warm", "warm (same cache, second run)")):
        r = cold[label]
        lines.append(f"| {text} | {r['wall']:.1f} | "
                     + " | ".join(f"{r['stages'][s]:.1f}" for s in stages)
                     + f" | {r['stages']['total']:.1f} | {r['peak_gb']:.2f} |")
    return "\n".join(lines)


def _load_range(results: list[dict]) -> str:
    vals = [v for r in results for v in r["load"]]
    return f"{min(vals):.1f}-{max(vals):.1f}"


#: measurements of earlier code kept for comparison (not regenerated)
HISTORY = """\
At commit 47204c7 (2026-12-14 05:06 UTC, load average 1.9-2.1), when the 4 h and 8 h solves
took 8 Gauss-Newton iterations, the same benchmark gave: demo 8 s wall (stage total 6.0 s),
1 h 10 s, 2 h 17 s, 4 h 28 s (solve 15.4 s), tsl-reference 52 s (solve 28.5 s, covariance
6.0 s, 1.89 GB); cold-start demo 89 s, warm 20 s.

Before the sparse `L D L^T` solver (2026-12-14, same machine; GTSAM multifrontal QR after a
failed Cholesky on every solve, and SuperLU for the covariance):

| case | solve | covariance | wall | peak RSS |
|---|---|---|---|---|
| demo | 5.7-6.9 s | 11.9-19.0 s | 19-33 s | 0.93 GB |
| tsl-reference | 94-110 s (8 iterations at 10-13 s) | 177-531 s | 303-646 s | 8.35-8.42 GB |

In the 646 s run (pyinstrument) most of the time was SuperLU solves of the map's joint
covariance (440 s, 630 dense right-hand sides of 353 k rows), the selected inverse (70 s) and
GTSAM QR (56 s). The peak memory came from the right-hand-side arrays of those solves
(n x 630 doubles, copied 3-4 times). After the sparse solver, in the quietest tsl-reference
run of that day one Gauss-Newton iteration took about 3.4 s: assembly 1.0, `J^T J` 1.0,
`L D L^T` 1.3 and the retraction 0.2 s.
"""


def section(rows, cold, *, repeat: int, uptime: tuple[str, str], head: str, when: str) -> str:
    """The ``## vgrav run`` section of docs/benchmarks.md (``when``: time of the measurement)."""
    results = [r for _, _, res in rows for r in res]
    by_name = {name: res for name, _, res in rows}
    per_hour = [r["stages"]["total"] / sim["hours"] for _, sim, res in rows for r in res]
    out = [
        "## vgrav run (joint method)", "",
        f"Regenerate with `python benchmarks/bench_run.py --repeat {repeat} --write-docs` "
        f"(measured {when} at commit {head}). Every survey is simulated with its default seed; "
        "`vgrav run SURVEY --no-report` then runs in its own process under `/usr/bin/time -v` "
        "(wall time and the peak RSS of that survey alone) and the stage times (s) come from "
        "products/summary.json `timing.stage_seconds`. A demo run before the first measurement "
        "compiles or loads the numba kernels and is not timed. Keyframes are 1 s apart; "
        "variables and scalar unknowns are those of the joint graph. `load` is reading the survey "
        "folder; `line_values` is the staged method's per-line values, which the joint run "
        "computes too.", "",
        "The machine has 2 cores shared with other engineers' jobs: the 1-minute load average "
        f"was {_load_range(results)} around these runs (`uptime` before: {uptime[0]}; after: "
        f"{uptime[1]}), so the times are pessimistic by up to about 2x and noisy"
        + (" (ranges over the repeats)." if repeat > 1 else "."), "",
        "The 1-8 h series is tsl-reference (same sensors, 2.5 kn, 300 m depth, same gravity "
        "ties) with fewer or shorter lines and fewer surfacings; the 8 h row is tsl-reference "
        "unmodified. A mission's fixed part (a 600 s gravity tie at each end, the 1162 s "
        "descent to 300 m and ascent, and the last surfacing) is already 1.06 h, so the "
        "shortest point is about 1.1 h:", "",
        "| point | line pattern (overrides of `[lines]` and `[surfacing]`) |", "|---|---|",
        *[f"| {c.name} | {c.pattern} |" for c in SCALING.values()], "",
        table(rows), "",
        f"Wall time minus the stage total (interpreter start, imports, loading the numba "
        f"cache) is {_range([r['wall'] - r['stages']['total'] for r in results], '.1f')} s "
        f"per run; the stage total per survey hour is {_range(per_hour, '.1f')} s over the "
        "cases (about linear in the survey length, within the noise of the shared machine).",
        "",
    ]
    if cold:
        c, w = cold["cold"], cold["warm"]
        out += [
            "### Cold start", "",
            "`vgrav demo --workdir DIR` (simulate, run with the report, evaluate) with a new "
            "empty `NUMBA_CACHE_DIR`, as on first use on a fresh machine where every numba "
            "kernel is compiled, then again with the same, now filled, cache. Stage times of "
            "the run from summary.json; `line_values` holds the EKF's compilation "
            f"(load average {_load_range([c, w])}):", "",
            cold_table(cold), "",
            f"First use costs {c['wall'] - w['wall']:.0f} s more wall time than a warm start "
            f"({c['wall']:.0f} s against {w['wall']:.0f} s), of which "
            f"{c['stages']['line_values'] - w['stages']['line_values']:.0f} s in "
            "`line_values`.", "",
        ]
    tsl_name = SCALING[8].name
    tsl = [r["wall"] for r in by_name.get(tsl_name, [])]
    demo = [r["wall"] for r in by_name.get("demo", [])]
    if tsl:
        peak = max(r["peak_gb"] for r in by_name[tsl_name])
        ok = "met" if max(tsl) <= 120 and peak <= 6 else "not met"
        ok7 = "met" if min(tsl) <= 60 else f"not met under this load (best {min(tsl):.0f} s)"
        out += [f"Targets: tsl-reference <= 120 s and <= 6 GB (issue 4): {ok} "
                f"({_range(tsl)} s, {peak:.2f} GB); 60 s (issue 7): {ok7}"
                + (f"; demo <= 60 s: {'met' if max(demo) <= 60 else 'not met'} "
                   f"({_range(demo)} s)." if demo else "."), ""]
    out += ["### History", "", HISTORY]
    return "\n".join(out).rstrip() + "\n"


def _sources() -> dict[str, int]:
    """Modification times of the package's modules: a numba cache (and a measurement) is only
    valid for one version of the code, and other engineers commit while this runs."""
    return {str(p.relative_to(ROOT)): p.stat().st_mtime_ns
            for d in ("factors", "surveys", "pipeline", "reports") for p in (ROOT / d).glob("*.py")}


def _head() -> str:
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()


def _uptime() -> str:
    text = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return text[text.find("load average"):] if "load average" in text else text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="*", default=["demo", "scaling", "cold-start"],
                        choices=["demo", "scaling", "cold-start"])
    parser.add_argument("--hours", nargs="*", type=int, default=[1, 2, 4, 8],
                        choices=list(SCALING), help="points of the scaling series")
    parser.add_argument("--repeat", type=int, default=1, help="runs per case")
    parser.add_argument("--no-warmup", action="store_true",
                        help="skip the untimed demo run (numba kernels already cached)")
    parser.add_argument("--save-json", type=Path, default=None,
                        help="also write the raw results (JSON) to this file")
    parser.add_argument("--from-json", type=Path, default=None,
                        help="do not measure: write the docs from results saved by --save-json")
    parser.add_argument("--write-docs", action="store_true",
                        help="replace the vgrav run section of docs/benchmarks.md")
    args = parser.parse_args()
    if args.from_json:
        saved = json.loads(args.from_json.read_text())
        if saved["changed"]:
            print(f"{args.from_json}: sources changed during that measurement", file=sys.stderr)
            return 3
        rows = [tuple(r) for r in saved["rows"]]
        print(table(rows))
        if args.write_docs:
            replace_section(section(rows, saved["cold"], repeat=len(rows[0][2]),
                                    uptime=tuple(saved["uptime"]), head=saved["head"],
                                    when=saved["when"]), HEADING)
        return 0
    cases = ([DEMO] if "demo" in args.cases else []) + (
        [SCALING[h] for h in args.hours] if "scaling" in args.cases else [])
    up_before, sources, head = _uptime(), _sources(), _head()
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(f"HEAD {head}; {up_before}", flush=True)
    rows, cold = [], None
    with tempfile.TemporaryDirectory(prefix="bench_run_") as tmp:
        tmp = Path(tmp)
        if cases and not args.no_warmup:
            simulate(DEMO, tmp / "warmup")
            run(tmp / "warmup")
        for case in cases:
            folder = tmp / re.sub(r"\W+", "_", case.name)
            sim = simulate(case, folder)
            res = [run(folder) for _ in range(args.repeat)]
            rows.append((case.name, sim, res))
            print(f"{case.name}: {sim['hours']:.3f} h, {sim['imu_rows']:,} IMU rows; wall "
                  + ", ".join(f"{r['wall']:.1f}" for r in res) + " s, peak "
                  f"{max(r['peak_gb'] for r in res):.2f} GB, load "
                  f"{_load_range(res)}; stages "
                  + ", ".join(f"{k} {v:.1f}" for k, v in res[0]["stages"].items()), flush=True)
        if "cold-start" in args.cases:
            cold = cold_start(tmp)
    up_after = _uptime()
    print(up_after)
    changed = sorted(k for k, v in _sources().items() if sources.get(k) != v)
    if args.save_json:
        args.save_json.write_text(json.dumps(
            {"head": head, "when": when, "uptime": [up_before, up_after], "changed": changed,
             "rows": rows, "cold": cold}, indent=1))
    if rows:
        print(table(rows))
    if cold:
        print(cold_table(cold))
    if changed:
        print(f"warning: sources changed during the measurement ({', '.join(changed)}); "
              "the numbers mix code versions", file=sys.stderr)
    if args.write_docs:
        if changed:
            print("not writing docs/benchmarks.md: measure again", file=sys.stderr)
            return 3
        if not (rows and cold and SCALING[8].name in [n for n, _, _ in rows]):
            print("--write-docs needs every case (demo, scaling with 8 h, cold-start)",
                  file=sys.stderr)
            return 2
        replace_section(section(rows, cold, repeat=args.repeat, uptime=(up_before, up_after),
                                head=head, when=when), HEADING)
    return 0


if __name__ == "__main__":
    sys.exit(main())
