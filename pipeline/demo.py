"""Simulate the bundled demo survey, process it, evaluate it against its truth, report it.

vgrav demo [--workdir DIR] [--seed N]
vgrav demo --campaign [--workdir DIR] [--seed N]

The whole product in one command: ``vgrav simulate demo``, ``vgrav run`` (with the QA report)
and ``vgrav evaluate``, in a work folder (default ``./vgrav-work``), then a list of where
everything is. With ``--campaign``: ``vgrav simulate demo-campaign`` (three surveys of the demo
area), ``vgrav campaign`` (the merged map), the merged map and each survey alone against the
truth (``evaluation.json`` beside the merged products), then where everything is.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workdir", type=Path, default=Path("vgrav-work"),
                        help="work folder (default: ./vgrav-work)")
    parser.add_argument("--seed", type=int, default=None, help="simulation seed")
    parser.add_argument("--scenario", default="demo",
                        help="bundled scenario name or scenario file (default: demo; with "
                             "--campaign: demo-campaign)")
    parser.add_argument("--campaign", action="store_true",
                        help="the campaign demo: three surveys simulated, merged and evaluated")
    parser.add_argument("--duration-scale", type=float, default=1.0, metavar="X",
                        help=argparse.SUPPRESS)


def main(args: argparse.Namespace) -> int:
    if args.campaign:
        return _campaign(args)
    from vgrav.pipeline.staged import kernel_warmup

    t0 = time.perf_counter()
    # on a first run numba compiles the line values' kernels meanwhile (the run's defaults);
    # forked before the imports below (about 2 s), so that the compiling starts at once
    kernel_warmup.start()
    from vgrav.pipeline import evaluate as evaluate_cmd
    from vgrav.pipeline.run import EXIT_NOT_CONVERGED, run_survey
    from vgrav.pipeline.solution import SolveFailed
    from vgrav.surveys.simulate import simulate

    survey_dir = args.workdir / Path(str(args.scenario)).stem
    print(f"[1/3] simulating {args.scenario} into {survey_dir} ...", flush=True)
    res = simulate(args.scenario, survey_dir, seed=args.seed, overwrite=True)
    print(f"      {res.duration / 60:.1f} min of survey, {res.imu_rows} IMU rows", flush=True)
    print("[2/3] processing with the joint factor graph ...", flush=True)
    try:
        products = run_survey(survey_dir)
    except SolveFailed as exc:
        print(f"error: {exc}; no products written")
        return EXIT_NOT_CONVERGED
    print("[3/3] evaluating against the simulation's truth ...", flush=True)
    evaluate_cmd.main(argparse.Namespace(target=str(products), truth=None, json_path=None,
                                         cover_distance=None))
    summary = json.loads((products / "summary.json").read_text())
    print()
    print(f"survey:      {survey_dir}")
    print(f"products:    {products}")
    for name in ("map.tif", "map.nc", "map.csv", "track.csv", "sensors.csv", "crossovers.csv",
                 "survey.gpkg", "summary.json", "evaluation.json", "report.html", "view3d.vtm",
                 "vgrav.log", "parity.csv"):
        if (products / name).exists():
            print(f"  {name:<15} {products / name}")
    ev = json.loads((products / "evaluation.json").read_text())
    cov = ev.get("map", {}).get("covered", {})
    if cov.get("dg"):
        print(f"map error over the tacks: dg {cov['dg']['rms']:.2f} mGal rms, "
              f"xi {cov['xi']['rms']:.2f}, eta {cov['eta']['rms']:.2f} arcsec rms "
              f"({cov['n_nodes']} nodes)")
    stages = summary.get("timing", {}).get("stage_seconds", {})
    print(f"solver: {summary['solver']['iterations']} iterations; stage times "
          + ", ".join(f"{k} {v:.1f} s" for k, v in stages.items()))
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


def _campaign(args: argparse.Namespace) -> int:
    from vgrav.pipeline.campaign.evaluation import evaluate_campaign, evaluation_lines
    from vgrav.pipeline.campaign.run import PRODUCTS_DIR
    from vgrav.pipeline.campaign.spec import load_campaign
    from vgrav.pipeline.campaign_command import campaign
    from vgrav.pipeline.config import load_run_config
    from vgrav.pipeline.solution import SolveFailed
    from vgrav.surveys.atomic import atomic_path
    from vgrav.surveys.campaign_scenario import simulate_campaign

    t0 = time.perf_counter()
    scenario = "demo-campaign" if args.scenario == "demo" else args.scenario
    folder = args.workdir / Path(str(scenario)).stem
    out = args.workdir / f"{Path(str(scenario)).stem}-merged"
    print(f"[1/3] simulating {scenario} into {folder} ...", flush=True)
    sims = simulate_campaign(scenario, folder, seed=args.seed, overwrite=True,
                             duration_scale=args.duration_scale)
    for r in sims:
        print(f"      {r.path.name}: {r.duration / 60:.1f} min, {r.imu_rows} IMU rows, "
              f"seed {r.seed}", flush=True)
    print(f"[2/3] merging the {len(sims)} surveys (one joint solve each, dask) ...", flush=True)
    spec = load_campaign([folder])
    try:
        res = campaign(spec, out)
    except SolveFailed as exc:
        print(f"error: {exc}; no products written")
        from vgrav.pipeline.run import EXIT_NOT_CONVERGED

        return EXIT_NOT_CONVERGED
    print("[3/3] evaluating the merged map and each survey alone against the truth ...",
          flush=True)
    ev = evaluate_campaign(res, load_run_config(None))
    products = out / PRODUCTS_DIR
    with atomic_path(products / "evaluation.json") as tmp:
        tmp.write_text(json.dumps(ev, indent=2) + "\n", encoding="utf-8")
    print()
    print(f"campaign:    {folder} (campaign.toml, {', '.join(spec.members)})")
    print(f"products:    {products}")
    for name in ("map.tif", "map.nc", "map.csv", "summary.json", "evaluation.json",
                 "report.html", "crossovers.csv"):
        print(f"  {name:<15} {products / name}")
    print(f"each survey (contribution, back-substituted products): {out / 'surveys'}")
    for line in evaluation_lines(ev):
        print(line)
    sec = res.seconds
    print(f"stage times: layout {sec['layout']:.1f} s, surveys {sec['surveys']:.1f} s, "
          f"merge {sec['merge']:.1f} s, back-substitution "
          f"{sec.get('back_substitution', 0.0):.1f} s")
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0
