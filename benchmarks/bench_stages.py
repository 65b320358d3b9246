"""Benchmark: every stage of ``vgrav run`` end to end, joint and staged, cold and warm.

Issue 14's table: the demo, tsl-reference (8 h) and the 24 h scaling case of
:mod:`bench_run` (:data:`bench_run.SCALING`), each run by the joint and by the staged method,
with the QA report (end to end), first with an empty numba cache (``NUMBA_CACHE_DIR`` a new
folder: every kernel compiled, as on first use after an install) and then with that cache
filled (warm). Every run is ``vgrav -q run SURVEY [--method staged]`` in its own process under
``/usr/bin/time -v`` (wall time and peak RSS: the largest process of the run's tree, forked
children count the pages they share); the stage times come from summary.json. The machine's
processor, cores and memory head the table. Usage::

    .venv/bin/python benchmarks/bench_stages.py [--cases demo 8 24] [--work DIR]
        [--json FILE] [--from-json FILE] [--write-docs]

With ``--write-docs`` the table replaces the ``## Every stage`` section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import tempfile
from pathlib import Path

from bench_run import DEMO, SCALING, VGRAV, _head, _uptime, simulate, time_v
from docs_section import replace_section

#: this benchmark's section of docs/benchmarks.md
HEADING = "## Every stage"
#: stage columns in this order (summary.json's names); stages a run adds later follow them
STAGES = ["load", "preprocess", "build_graph", "solve", "covariance", "line_values",
          "staged", "ekf", "along_track", "levelling", "gridding", "products", "report"]
METHODS = ("joint", "staged")


def machine() -> str:
    """Processor, cores and memory of this machine (Linux /proc; the platform elsewhere)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 1024**2:.0f} GB memory"
    except (OSError, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, Python {platform.python_version()}"


def one_run(folder: Path, out: Path, method: str, cache: Path) -> dict:
    """``vgrav run`` of ``folder`` into ``out`` with ``cache`` as numba's cache."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    load_before = os.getloadavg()[0]
    cmd = [*VGRAV, "-q", "run", str(folder), "--out", str(out)]
    if method == "staged":
        cmd += ["--method", "staged"]
    wall, peak, _ = time_v(cmd, env=env)
    summary = json.loads((out / "summary.json").read_text())
    return {"wall": wall, "peak_gb": peak, "stages": summary["timing"]["stage_seconds"],
            "load": (load_before, os.getloadavg()[0])}


def measure(cases: list[str], work: Path) -> list[dict]:
    """Each case simulated once, then per method a cold and a warm run."""
    records = []
    for name in cases:
        case = DEMO if name == "demo" else SCALING[int(name)]
        folder = work / case.name.replace(" ", "-").replace("(", "").replace(")", "")
        sim = simulate(case, folder)
        for method in METHODS:
            cache = Path(tempfile.mkdtemp(prefix="numba-", dir=work))
            for label in ("cold", "warm"):
                res = one_run(folder, work / f"out-{folder.name}-{method}-{label}", method, cache)
                res.update(case=case.name, hours=sim["hours"], method=method, cache=label)
                records.append(res)
                print(f"{case.name} ({sim['hours']:.2f} h), {method}, {label}: wall "
                      f"{res['wall']:.1f} s, peak {res['peak_gb']:.2f} GB; "
                      + ", ".join(f"{k} {v:.1f}" for k, v in res["stages"].items()), flush=True)
    return records


def table(records: list[dict]) -> str:
    """The markdown table: one row per (case, method, cache)."""
    present = {k for r in records for k in r["stages"]}
    cols = [s for s in STAGES if s in present]
    cols += sorted(present - set(cols) - {"total"})
    head = ["case", "survey (h)", "method", "numba cache", "wall (s)", "peak RSS (GB)",
            *cols, "stage total"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in records:
        st = r["stages"]
        cells = [r["case"], f"{r['hours']:.2f}", r["method"], r["cache"], f"{r['wall']:.1f}",
                 f"{r['peak_gb']:.2f}", *(f"{st[c]:.1f}" if c in st else "-" for c in cols),
                 f"{st.get('total', float('nan')):.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def section(records: list[dict], meta: dict) -> str:
    loads = [x for r in records for x in r["load"]]
    return (f"{HEADING} of vgrav run: joint and staged, cold and warm (issue 14)\n\n"
            f"Regenerate with `python benchmarks/bench_stages.py --write-docs` (measured "
            f"{meta['when']} at commit {meta['head']}; {meta['machine']}; load average "
            f"{min(loads):.1f}-{max(loads):.1f}, {meta['uptime']} at the end). Each case is "
            "simulated with its default seed; every run is `vgrav -q run SURVEY [--method "
            "staged]` with the QA report, in its own process under `/usr/bin/time -v`, first "
            "with an empty `NUMBA_CACHE_DIR` (cold: every kernel compiled, as on first use) "
            "and then with the same cache filled (warm). Stage times (s) from summary.json; "
            "`-` where a method has no such stage; `staged` is the staged method's whole "
            "processing, `ekf` to `gridding` its parts. Peak RSS is that of the largest process of "
            "the run's tree (forked children count the pages they share with the parent).\n\n"
            + table(records) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=["demo", "8", "24"],
                    help="demo and hours of bench_run's scaling cases")
    ap.add_argument("--work", type=Path, default=None, help="keep the surveys here")
    ap.add_argument("--json", type=Path, default=None, help="save the records")
    ap.add_argument("--from-json", type=Path, default=None, help="table saved records")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    if args.from_json is not None:
        saved = json.loads(args.from_json.read_text())
        records, meta = saved["records"], saved["meta"]
    else:
        with tempfile.TemporaryDirectory() as tmp:
            work = args.work or Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            records = measure(args.cases, work)
        meta = {"when": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                "head": _head(), "machine": machine(), "uptime": _uptime()}
        if args.json is not None:
            args.json.write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    text = section(records, meta)
    print(text)
    if args.write_docs:
        replace_section(text, HEADING)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
