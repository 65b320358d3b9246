"""Benchmark: a simulated campaign (issue 18) with 1 and 2 dask workers, the merged map
against each survey alone over several seeds, and the cost of adding a survey.

For each seed N (members N, N+1, ...) the campaign scenario (``--scenario``: the bundled
``demo-campaign``, three 0.5 h surveys, or ``six-surveys``, six 2.2 h surveys) is simulated
once; then ``run_campaign`` runs it on a fresh ``LocalCluster`` of W worker processes (one
thread each), for each W of ``--workers``, each into its own output folder (nothing reused),
with the back-substitution and the report unless ``--no-tracks``. Per run: the wall time, the
stage times (layout, surveys, merge, back-substitution, report) and the merge's share of the
wall time, and the peak RSS of each worker process (``ru_maxrss`` asked of the workers after
the run). The merged maps of the runs are compared (they must agree), then the merged map
and each survey alone are evaluated against the truth
(:func:`vgrav.pipeline.campaign.evaluation.evaluate_campaign`).

``--add-last``: the campaign is also run on a fixed layout (the union layout of all members,
written as campaign.toml ``[layout]``) first without its last member and then with it, into
one output folder with the most workers: the second run's solved surveys and stage times are
the cost of adding a survey. Usage::

    nice .venv/bin/python benchmarks/bench_campaign.py [--scenario six-surveys]
        [--seeds 1 11 21] [--workers 1 2] [--no-tracks] [--add-last]
        [--duration-scale 1.0] [--work DIR] [--json FILE]
    .venv/bin/python benchmarks/bench_campaign.py --from-json FILE --work DIR

Prints one line per run and the markdown tables of docs/benchmarks.md, "Campaign (issue 18)".
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

COMPONENTS = ("dg", "xi", "eta")


def _load() -> str:
    p = Path("/proc/loadavg")
    return p.read_text().split()[0] if p.exists() else "-"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_once(folder: Path, out: Path, workers: int, *, tracks: bool = True) -> dict:
    from distributed import Client, LocalCluster

    from vgrav.pipeline.campaign.spec import load_campaign
    from vgrav.pipeline.campaign_command import campaign

    spec = load_campaign([folder])
    load = _load()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        t0 = time.perf_counter()
        res = campaign(spec, out, scheduler=cluster.scheduler_address, tracks=tracks)
        wall = time.perf_counter() - t0
        rss = sorted(client.run(_peak_rss_mb).values())
    sec = res.seconds
    return {"workers": workers, "wall_s": wall, "load": load, "seconds": sec,
            "merge_share": sec["merge"] / wall, "worker_peak_rss_mb": rss, "result": res}


def _fixed_layout_toml(folder: Path, members: list[str]) -> str:
    """campaign.toml text for ``members`` on the union layout of every member of ``folder``."""
    from vgrav.pipeline.campaign.run import campaign_layout
    from vgrav.pipeline.campaign.spec import load_campaign
    from vgrav.pipeline.campaign.tasks import dask_client
    from vgrav.pipeline.config import load_run_config

    spec = load_campaign([folder])
    with dask_client(None, len(spec.members)) as client:
        lay = campaign_layout(spec, load_run_config(None), client)
    g = lay.grid
    bounds = [g.x0, g.y0, g.x0 + (g.nx - 1) * g.spacing, g.y0 + (g.ny - 1) * g.spacing]
    epsg = g.crs.to_epsg()
    max_depth = lay.h_ref - lay.h_deep + lay.reference_depth
    return (f'name = "{spec.name}-fixed"\nmembers = {json.dumps(members)}\n[layout]\n'
            f"crs = {epsg}\nbounds = {json.dumps(bounds)}\nspacing = {g.spacing}\n"
            f"reference_depth = {lay.reference_depth}\nmax_depth = {max_depth}\n"
            f"sea_surface_height = {lay.h_ref + lay.reference_depth}\n"
            f'ellipsoid = "{lay.ellipsoid}"\n')


def add_last(folder: Path, out: Path, workers: int, *, tracks: bool) -> dict:
    """The campaign on a fixed layout without its last member, then with it (one output
    folder): what adding a survey costs."""
    import shutil

    from vgrav.pipeline.campaign.spec import load_campaign

    names = list(load_campaign([folder]).members)
    fixed = out / "campaign"
    fixed.mkdir(parents=True, exist_ok=True)
    for n in names:
        link = fixed / n
        if not link.exists():
            link.symlink_to((folder / n).resolve())
    out_run = out / "out"
    shutil.rmtree(out_run, ignore_errors=True)
    result = {"added": names[-1]}
    for label, members in (("first", names[:-1]), ("second", names)):
        (fixed / "campaign.toml").write_text(_fixed_layout_toml(folder, members),
                                             encoding="utf-8")
        r = run_once(fixed, out_run, workers, tracks=tracks)
        res = r.pop("result")
        result[label] = {"solved": res.solved, "reused": res.reused,
                         "updated": getattr(res, "updated", []), "wall_s": r["wall_s"],
                         "seconds": r["seconds"], "load": r["load"]}
    return result


def campaign_tie_level_z(folder: Path) -> dict | None:
    """The ties' own level z of a simulated campaign: the mean over every member's tie
    deflections of (declared - true), over the sigma of that mean (bench_tie_levels)."""
    from bench_tie_levels import mean_error_z, survey_tie_errors

    from vgrav.pipeline.campaign.spec import load_campaign

    errors, sigmas = {"xi": [], "eta": []}, []
    for member in load_campaign([folder]).members.values():
        e, s = survey_tie_errors(member)
        for c in errors:
            errors[c] += e[c]
        sigmas += s
    return mean_error_z(errors, sigmas)


def level_table(evals: list[dict], work: Path) -> str:
    """Markdown: per seed, the merged map's level z (mean error over the covered nodes over
    summary.json's level sigma) beside the ties' own level z, and both pooled."""
    from bench_consistency import honest_interval, pooled

    rows, own, graph = [], {"xi": [], "eta": []}, {"xi": [], "eta": []}
    dg = []
    for ev in evals:
        ties = campaign_tie_level_z(work / f"seed{ev['seed']}")
        lv = ev["level"]
        cells = [str(ev["seed"])]
        z_dg = lv["dg"]["error"] / lv["dg"]["sigma"]
        dg.append(z_dg)
        cells.append(f"{lv['dg']['error']:+.3f} / {lv['dg']['sigma']:.3f} ({z_dg:+.2f})")
        for c in ("xi", "eta"):
            z = lv[c]["error"] / lv[c]["sigma"]
            graph[c].append(z)
            own[c].append(ties[c] if ties else float("nan"))
            cells.append(f"{lv[c]['error']:+.2f} / {lv[c]['sigma']:.2f} ({z:+.2f}); "
                         f"ties {own[c][-1]:+.2f}")
        rows.append("| " + " | ".join(cells) + " |")
    lo, hi = honest_interval(len(evals))
    pooled_cells = [f"pooled z ({len(evals)} seeds; exact sigma: {lo:.2f} .. {hi:.2f})",
                    f"{pooled(dg):.2f}"]
    for c in ("xi", "eta"):
        corr = (float(np.corrcoef(own[c], graph[c])[0, 1]) if len(evals) > 2
                else float("nan"))
        pooled_cells.append(f"map {pooled(graph[c]):.2f}; ties {pooled(own[c]):.2f}; "
                            f"correlation {corr:.2f}")
    head = ("| seed | dg level error / sigma mGal (z) | xi level error / sigma \" (z); "
            "ties' own z | eta likewise |\n|---|---|---|---|")
    return head + "\n" + "\n".join(rows) + "\n| " + " | ".join(pooled_cells) + " |"


def coverage_table(evals: list[dict]) -> str:
    """Markdown: the merged map's dg error and sigma by the number of surveys covering a node,
    pooled over the seeds (``merged_by_coverage`` of the evaluations)."""
    pooled_rows = {}
    for ev in evals:
        for k, st in ev["merged_by_coverage"].items():
            d = st["dg"]
            if d["rms"] is None or not d["n"]:
                continue
            acc = pooled_rows.setdefault(int(k), [0, 0.0, 0.0])
            acc[0] += d["n"]
            acc[1] += d["n"] * d["rms"] ** 2
            acc[2] += d["n"] * d["rms_normalized"] ** 2
    lines = ["| covered by | nodes | dg rms error (mGal) | implied rms sigma | z |",
             "|---|---|---|---|---|"]
    for k in sorted(pooled_rows):
        n, e2, z2 = pooled_rows[k]
        rms, z = np.sqrt(e2 / n), np.sqrt(z2 / n)
        lines.append(f"| {k} survey{'s' if k > 1 else ''} | {n} | {rms:.3f} | {rms / z:.3f} | "
                     f"{z:.2f} |")
    return "\n".join(lines)


def _first_products(ev: dict, runs: list[dict], work: Path) -> Path:
    """The products folder of the first run of an evaluation's seed (the one evaluated)."""
    w = next(r["workers"] for r in runs if r.get("seed") == ev["seed"] and "workers" in r)
    return work / f"seed{ev['seed']}-w{w}" / "products"


def _saved_coverage(ev: dict, runs: list[dict], work: Path) -> dict:
    """``merged_by_coverage`` of an earlier run's first output folder."""
    from vgrav.pipeline.campaign.evaluation import evaluate_campaign_products

    return evaluate_campaign_products(_first_products(ev, runs, work))["merged_by_coverage"]


def _err(stats: dict) -> tuple[float, float]:
    return stats["rms"], stats["rms_normalized"]


def _saved_level(ev: dict, runs: list[dict], work: Path) -> dict:
    """The merged level of an earlier run's first output folder (summary.json) with the
    mean error of its evaluation."""
    summary = json.loads((_first_products(ev, runs, work) / "summary.json")
                         .read_text(encoding="utf-8"))
    return {c: {"error": ev["merged"][c]["mean"],
                "sigma": summary["field_model"]["level"][c]["sigma"]} for c in COMPONENTS}


def print_tables(runs_all: list[dict], evals: list[dict], workers, work: Path) -> None:
    """The markdown tables of docs/benchmarks.md from the runs and evaluations."""
    print("\n| workers | wall (s, median) | layout | surveys | merge | back-substitution | "
          "merge share | peak RSS per worker (MB) |")
    print("|---|---|---|---|---|---|---|---|")
    runs = [r for r in runs_all if "add_last" not in r]
    for w in workers:
        rs = [r for r in runs if r["workers"] == w]

        def med(key, rs=rs):
            return statistics.median(r["seconds"][key] for r in rs)

        rss = max(m for r in rs for m in r["worker_peak_rss_mb"])
        bsub = statistics.median(r["seconds"].get("back_substitution", 0.0) for r in rs)
        print(f"| {w} | {statistics.median(r['wall_s'] for r in rs):.1f} | {med('layout'):.1f} "
              f"| {med('surveys'):.1f} | {med('merge'):.2f} | {bsub:.1f} | "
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
    for r in runs_all:
        if "add_last" in r:
            a = r["add_last"]
            print(f"\nseed {r['seed']}, adding {a['added']}: first run solved "
                  f"{a['first']['solved']} in {a['first']['wall_s']:.1f} s; the second solved "
                  f"{a['second']['solved']} and back-substituted {a['second']['updated']} in "
                  f"{a['second']['wall_s']:.1f} s ({json.dumps(a['second']['seconds'])})")
    print("\nThe merged level (mean error over the covered nodes) against its sigma, and the "
          "ties' own level z (every member's tie deflections):\n")
    print(level_table(evals, work))
    print("\nThe merged dg by the number of surveys whose lines cover a node, pooled over the "
          "seeds:\n")
    print(coverage_table(evals))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 11, 21])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--scenario", default="demo-campaign")
    ap.add_argument("--no-tracks", action="store_true")
    ap.add_argument("--add-last", action="store_true")
    ap.add_argument("--duration-scale", type=float, default=1.0)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--from-json", type=Path, default=None,
                    help="print the tables of an earlier run's --json (with its --work)")
    args = ap.parse_args()
    if args.from_json is not None:
        if args.work is None:
            ap.error("--from-json needs the run's --work folder")
        doc = json.loads(args.from_json.read_text(encoding="utf-8"))
        evals = doc["evaluations"]
        for ev in evals:
            ev.setdefault("level", _saved_level(ev, doc["runs"], args.work))
            if "merged_by_coverage" not in ev:
                ev["merged_by_coverage"] = _saved_coverage(ev, doc["runs"], args.work)
        workers = sorted({r["workers"] for r in doc["runs"] if "workers" in r})
        print_tables(doc["runs"], evals, workers, args.work)
        return 0

    from vgrav.pipeline.campaign.evaluation import evaluate_campaign
    from vgrav.pipeline.config import load_run_config
    from vgrav.surveys.campaign_scenario import simulate_campaign

    work = args.work or Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    config = load_run_config(None)
    runs, evals = [], []
    for seed in args.seeds:
        folder = work / f"seed{seed}"
        t0 = time.perf_counter()
        sims = simulate_campaign(args.scenario, folder, seed=seed, overwrite=True,
                                 duration_scale=args.duration_scale)
        print(f"seed {seed}: simulated {len(sims)} surveys of {sims[0].duration / 60:.1f} min "
              f"in {time.perf_counter() - t0:.1f} s", flush=True)
        first = None
        for w in args.workers:
            r = run_once(folder, work / f"seed{seed}-w{w}", w, tracks=not args.no_tracks)
            res = r.pop("result")
            if first is None:
                first = res
                ev = evaluate_campaign(res, config)
                level = {c: {"error": ev["merged"][c]["mean"], "sigma": res.level.sigma[c]}
                         for c in COMPONENTS}
                evals.append({"seed": seed, **ev, "level": level})
            else:
                diff = max(float(np.nanmax(np.abs(getattr(res.map_product, c)
                                                  - getattr(first.map_product, c))))
                           for c in COMPONENTS)
                r["max_map_difference"] = diff
            r["seed"] = seed
            runs.append(r)
            s = r["seconds"]
            print(f"  {w} worker(s): wall {r['wall_s']:.1f} s (layout {s['layout']:.1f}, "
                  f"surveys {s['surveys']:.1f}, merge {s['merge']:.2f}, back-substitution "
                  f"{s.get('back_substitution', 0.0):.1f}), worker peak RSS "
                  f"{', '.join(f'{m:.0f}' for m in r['worker_peak_rss_mb'])} MB, load "
                  f"{r['load']}" + (f", map diff {r['max_map_difference']:.1e}"
                                    if "max_map_difference" in r else ""), flush=True)

        if args.add_last:
            added = add_last(folder, work / f"seed{seed}-add", max(args.workers),
                             tracks=not args.no_tracks)
            runs.append({"seed": seed, "add_last": added})

    runs_all = runs
    print_tables(runs_all, evals, args.workers, work)
    if args.json:
        args.json.write_text(json.dumps({"runs": runs_all, "evaluations": evals}, indent=2,
                                        default=float), encoding="utf-8")
    print(f"\nwork folder: {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
