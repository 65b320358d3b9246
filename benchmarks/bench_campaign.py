"""Benchmark: the demo campaign (three surveys, issue 18) with 1 and 2 dask workers, and the
merged map against each survey alone over several seeds.

For each seed N (members N, N+1, N+2) the bundled ``demo-campaign`` is simulated once; then
``run_campaign`` runs it on a fresh ``LocalCluster`` of W worker processes (one thread each),
for W = 1 and 2, each into its own output folder (nothing reused). Per run: the wall time,
the stage times (layout, surveys, merge) and the merge's share of the wall time, and the peak
RSS of each worker process (``ru_maxrss`` asked of the workers after the run). The merged maps
of the two runs are compared (they must agree), then the merged map and each survey alone are
evaluated against the truth (:func:`vgrav.pipeline.campaign.evaluation.evaluate_campaign`).
Usage::

    nice .venv/bin/python benchmarks/bench_campaign.py [--seeds 1 11 21] [--workers 1 2]
        [--duration-scale 1.0] [--work DIR] [--json FILE]

Prints one line per run and the markdown tables of docs/benchmarks.md, "Campaign (issue 18)".
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

COMPONENTS = ("dg", "xi", "eta")


def _load() -> str:
    p = Path("/proc/loadavg")
    return p.read_text().split()[0] if p.exists() else "-"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_once(folder: Path, out: Path, workers: int) -> dict:
    from distributed import Client, LocalCluster

    from vgrav.pipeline.campaign.run import run_campaign
    from vgrav.pipeline.campaign.spec import load_campaign

    spec = load_campaign([folder])
    load = _load()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        t0 = time.perf_counter()
        res = run_campaign(spec, out, scheduler=cluster.scheduler_address)
        wall = time.perf_counter() - t0
        rss = sorted(client.run(_peak_rss_mb).values())
    sec = res.seconds
    return {"workers": workers, "wall_s": wall, "load": load, "seconds": sec,
            "merge_share": sec["merge"] / wall, "worker_peak_rss_mb": rss, "result": res}


def _err(stats: dict) -> tuple[float, float]:
    return stats["rms"], stats["rms_normalized"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 11, 21])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--duration-scale", type=float, default=1.0)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    from vgrav.pipeline.campaign.evaluation import evaluate_campaign
    from vgrav.pipeline.config import load_run_config
    from vgrav.surveys.campaign_scenario import simulate_campaign

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    config = load_run_config(None)
    runs, evals = [], []
    for seed in args.seeds:
        folder = work / f"seed{seed}"
        t0 = time.perf_counter()
        sims = simulate_campaign("demo-campaign", folder, seed=seed, overwrite=True,
                                 duration_scale=args.duration_scale)
        print(f"seed {seed}: simulated {len(sims)} surveys of {sims[0].duration / 60:.1f} min "
              f"in {time.perf_counter() - t0:.1f} s", flush=True)
        first = None
        for w in args.workers:
            r = run_once(folder, work / f"seed{seed}-w{w}", w)
            res = r.pop("result")
            if first is None:
                first = res
                ev = evaluate_campaign(res, config)
                evals.append({"seed": seed, **ev})
            else:
                diff = max(float(np.nanmax(np.abs(getattr(res.map_product, c)
                                                  - getattr(first.map_product, c))))
                           for c in COMPONENTS)
                r["max_map_difference"] = diff
            r["seed"] = seed
            runs.append(r)
            s = r["seconds"]
            print(f"  {w} worker(s): wall {r['wall_s']:.1f} s (layout {s['layout']:.1f}, "
                  f"surveys {s['surveys']:.1f}, merge {s['merge']:.2f}), worker peak RSS "
                  f"{', '.join(f'{m:.0f}' for m in r['worker_peak_rss_mb'])} MB, load "
                  f"{r['load']}" + (f", map diff {r['max_map_difference']:.1e}"
                                    if "max_map_difference" in r else ""), flush=True)

    print("\n| workers | wall (s, median) | layout | surveys | merge | merge share | "
          "peak RSS per worker (MB) |")
    print("|---|---|---|---|---|---|---|")
    for w in args.workers:
        rs = [r for r in runs if r["workers"] == w]

        def med(key, rs=rs):
            return statistics.median(r["seconds"][key] for r in rs)

        rss = max(m for r in rs for m in r["worker_peak_rss_mb"])
        print(f"| {w} | {statistics.median(r['wall_s'] for r in rs):.1f} | {med('layout'):.1f} "
              f"| {med('surveys'):.1f} | {med('merge'):.2f} | "
              f"{100 * statistics.median(r['merge_share'] for r in rs):.1f} % | {rss:.0f} |")

    print("\n| seed | map | nodes | dg rms mGal (z) | xi rms \" (z) | eta rms \" (z) |")
    print("|---|---|---|---|---|---|")

    def row(seed, label, st):
        cells = " | ".join("{:.2f} ({:.2f})".format(*_err(st[c])) for c in COMPONENTS)
        print(f"| {seed} | {label} | {st['n_nodes']} | {cells} |")

    for ev in evals:
        row(ev["seed"], "merged", ev["merged"])
        for name, s in ev["surveys"].items():
            row(ev["seed"], f"{name} alone", s["covered"]["alone"])
            row(ev["seed"], f"merged on {name}", s["covered"]["merged"])

    print("\n| over seeds | dg rms (z) | xi rms (z) | eta rms (z) |")
    print("|---|---|---|---|")
    names = list(evals[0]["surveys"])
    for label, get in [("merged (all covered)", lambda e: [e["merged"]])] + [
            (f"{n} alone / merged on its nodes",
             lambda e, n=n: [e["surveys"][n]["covered"]["alone"],
                             e["surveys"][n]["covered"]["merged"]]) for n in names]:
        cells = []
        for c in COMPONENTS:
            parts = []
            for k in range(len(get(evals[0]))):
                rms = np.sqrt(np.mean([get(e)[k][c]["rms"] ** 2 for e in evals]))
                z = np.sqrt(np.mean([get(e)[k][c]["rms_normalized"] ** 2 for e in evals]))
                parts.append(f"{rms:.2f} ({z:.2f})")
            cells.append(" / ".join(parts))
        print(f"| {label} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "evaluations": evals}, indent=2,
                                        default=float), encoding="utf-8")
    print(f"\nwork folder: {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
