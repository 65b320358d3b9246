"""Simulate a survey from a scenario and write the survey folder, with its exact truth.

SCENARIO is a scenario TOML file or the name of a bundled scenario (``demo``,
``demo-redundant``: the demo with a six-sensor redundant IMU and a gyro fault, ``tsl-reference``,
``high-latitude``; ``surveys/demo.toml`` also names the bundled demo). The
folder follows SURVEY_FORMAT.md and holds truth/ (trajectory, field along the track, the map at
the reference depth, the sensor errors). Scenario keys: docs/scenarios.md.

A campaign scenario (``demo-campaign``, or a TOML file with a ``[campaign]`` table) writes a
campaign folder instead: campaign.toml and one survey folder per member, each with its truth/
(``vgrav campaign OUT_DIR --out ...`` merges them; --seed N gives member i the seed N + i).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO",
                        help="scenario TOML file, or a bundled scenario name (demo, ...)")
    parser.add_argument("out_dir", metavar="OUT_DIR", help="survey folder to write")
    parser.add_argument("--seed", type=int, default=None, metavar="N",
                        help="random seed (default: the scenario's [scenario] seed)")
    parser.add_argument("--duration-scale", type=float, default=1.0, metavar="X",
                        help="scale line lengths and stationary times by X (default 1)")
    parser.add_argument("--noise-only", action="store_true",
                        help="switch every systematic sensor error off, keep the white noise "
                             "(the noise-only floor of a method)")
    parser.add_argument("--force", action="store_true",
                        help="replace OUT_DIR if it exists and is not empty")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


_LABELS = {"trajectory": "planning the mission", "field": "field along the track",
           "imu": "IMU synthesis", "truth": "truth along the track", "sensors": "depth, DVL, GNSS",
           "map": "truth map", "write": "writing the folder"}


def main(args: argparse.Namespace) -> int:
    import logging
    import time

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from vgrav.surveys.errors import InputError
    from vgrav.surveys.simulate import simulate

    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed {args.seed}: expected a non-negative integer")
    if not args.duration_scale > 0:
        raise InputError(f"--duration-scale {args.duration_scale}: expected a positive number")
    from vgrav.surveys.campaign_scenario import is_campaign_scenario

    if is_campaign_scenario(args.scenario):
        return _simulate_campaign(args)
    console = Console(stderr=True)
    quiet = args.no_progress or logging.getLogger().getEffectiveLevel() > logging.INFO
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description:<24}"), BarColumn(), TimeElapsedColumn(),
                  console=console, disable=quiet, transient=True) as bar:
        tasks: dict[str, int] = {}

        def progress(stage: str, fraction: float) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(_LABELS.get(stage, stage), total=1.0)
            bar.update(tasks[stage], completed=fraction)

        res = simulate(args.scenario, args.out_dir, seed=args.seed,
                       duration_scale=args.duration_scale, progress=progress,
                       overwrite=args.force, noise_only=args.noise_only)
    print(f"wrote {res.path}: {res.duration / 3600:.2f} h, {res.imu_rows} IMU rows, "
          f"seed {res.seed}, reference depth {res.reference_depth:.2f} m, "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


def _simulate_campaign(args: argparse.Namespace) -> int:
    import time

    from vgrav.surveys.campaign_scenario import simulate_campaign
    from vgrav.surveys.errors import InputError

    if args.noise_only:
        raise InputError(f"--noise-only: not available for the campaign scenario "
                         f"{args.scenario!r}")
    t0 = time.perf_counter()
    results = simulate_campaign(args.scenario, args.out_dir, seed=args.seed,
                                duration_scale=args.duration_scale, overwrite=args.force)
    for r in results:
        print(f"wrote {r.path}: {r.duration / 3600:.2f} h, {r.imu_rows} IMU rows, seed {r.seed}")
    print(f"wrote {args.out_dir}/campaign.toml: {len(results)} surveys, reference depth "
          f"{results[0].reference_depth:.2f} m, {time.perf_counter() - t0:.1f} s "
          f"(merge: vgrav campaign {args.out_dir} --out OUT)")
    return 0
