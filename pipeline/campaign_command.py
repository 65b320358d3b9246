"""Merge several surveys of one region into one map (a campaign).

vgrav campaign DIR --out OUT [--scheduler ADDRESS] [--config FILE] [--no-tracks]
vgrav campaign SURVEY SURVEY ... --out OUT

DIR holds a campaign.toml (name, members, optional reference depth and a fixed [layout]:
docs/campaign.md), or the arguments are survey folders. Every survey's joint graph is solved
on one shared field layout and its own variables are eliminated onto the field's sources and
level (its information contribution, saved as OUT/surveys/NAME/contribution.npz); the
contributions are summed with one prior and solved for the merged map and its sigmas,
written as OUT/products/map.tif, map.nc, map.csv and summary.json. The per-survey solves run
as dask tasks: on a local cluster started for the run, or on the one at --scheduler. A rerun
solves only the surveys whose files, configuration or layout changed.

Then every survey is back-substituted (unless --no-tracks): solved again with the other
surveys' information on the field, which updates its trajectory, sensors and line values from
the merged map and writes its products to OUT/surveys/NAME/products; the refreshed
contributions are merged once more for the final map. The campaign report
(OUT/products/report.html, crossovers.csv) has the crossovers within and between surveys and
each survey's level against the others and against the merged map. Adding a survey changes
what the others see, so every survey's back-substitution runs again; with --no-tracks only
the new survey is solved.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def campaign(spec, out: Path, *, tracks: bool = True, report: bool = True, **kw):
    """:func:`vgrav.pipeline.campaign.run.run_campaign` with ``vgrav run``'s survey runner for
    the back-substitution (``tracks``) and the campaign report (``report``)."""
    from vgrav.pipeline.campaign.run import run_campaign
    from vgrav.pipeline.run import run_survey
    from vgrav.reports.campaign import build_campaign_report

    return run_campaign(spec, out, runner=run_survey if tracks else None,
                        reporter=build_campaign_report if tracks and report else None, **kw)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", type=Path, metavar="DIR",
                        help="a campaign folder (campaign.toml) or several survey folders")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running dask scheduler (tcp://host:port); default: a "
                             "local cluster of one worker process per core")
    parser.add_argument("--config", type=Path, default=None,
                        help="processing configuration (TOML), as for 'vgrav run'")
    parser.add_argument("--no-report", action="store_true",
                        help="no report.html and crossovers.csv (the report needs the "
                             "back-substituted tracks)")
    parser.add_argument("--no-tracks", action="store_true",
                        help="the merged map only: no back-substitution of the surveys' "
                             "tracks and sensors (OUT/surveys/NAME/products)")


def main(args: argparse.Namespace) -> int:
    from vgrav.pipeline.campaign.spec import load_campaign

    spec = load_campaign(args.paths)
    res = campaign(spec, args.out, config_path=args.config, scheduler=args.scheduler,
                   tracks=not args.no_tracks, report=not args.no_report)
    lvl = res.level.as_dict()
    print(f"campaign {spec.name}: {len(spec.members)} surveys (solved "
          f"{', '.join(res.solved) or 'none'}; reused {', '.join(res.reused) or 'none'}), "
          f"{res.layout.grid.nx} x {res.layout.grid.ny} nodes, dg level sigma "
          f"{lvl['dg']['sigma']:.2f} mGal; products: {args.out / 'products'}")
    if res.tracks:
        print(f"back-substituted {', '.join(res.updated) or 'none (all reused)'}; "
              f"each survey's products: {args.out / 'surveys'}/NAME/products")
    return 0
