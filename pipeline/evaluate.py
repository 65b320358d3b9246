"""Compare products with a simulated survey's truth: map, track and sensor errors.

``vgrav evaluate SURVEY_OR_PRODUCTS [--truth DIR] [--json PATH]`` reads a products folder (or a
survey folder's ``products/``) and the survey's ``truth/`` folder, prints a table of errors
(product minus truth: rms, mean, max |error| and the consistency rms(error / sigma)) and writes
them to ``evaluation.json`` in the products folder (or ``--json PATH``). The keys are documented
in docs/products.md; the comparison itself is :mod:`vgrav.pipeline.evaluation`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

from vgrav.pipeline.evaluation.metrics import UNITS, evaluate
from vgrav.pipeline.evaluation.truth import read_lines, read_truth
from vgrav.surveys.errors import InputError

__all__ = ["EVALUATION_JSON", "add_arguments", "main", "resolve_inputs"]

EVALUATION_JSON = "evaluation.json"


# --------------------------------------------------------------------------------------------
# Command line


def resolve_inputs(target: str | os.PathLike, truth: str | os.PathLike | None = None,
                   json_path: str | os.PathLike | None = None
                   ) -> tuple[Path, Path, Path, Path | None]:
    """Find (products folder, truth folder, evaluation.json path, survey folder or None).

    ``target`` is a products folder (it holds summary.json or map.tif) or a survey folder (it
    holds survey.toml; its products are in ``products/``). Without ``truth``, the survey's
    ``truth/`` is used (for a products folder: the truth/ of the survey folder around it).
    """
    target = Path(target)
    if not target.exists():
        raise InputError(f"{target}: no such folder")
    if not target.is_dir():
        raise InputError(f"{target}: not a folder (give a survey or products folder)")
    survey: Path | None = None
    if (target / "summary.json").exists() or (target / "map.tif").exists():
        products = target
        if (target.parent / "survey.toml").is_file():
            survey = target.parent
    elif (target / "survey.toml").is_file():
        survey = target
        products = target / "products"
        if not products.is_dir():
            raise InputError(f"{target}: survey folder has no products/ folder "
                             f"(run `vgrav run {target}` first)")
    else:
        raise InputError(f"{target}: neither a products folder (no summary.json or map.tif) "
                         "nor a survey folder (no survey.toml)")
    if truth is None:
        if survey is None or not (survey / "truth").is_dir():
            raise InputError(f"{target}: no --truth given and no truth/ folder in the survey "
                             "folder (only simulated surveys have one)")
        truth_dir = survey / "truth"
    else:
        truth_dir = Path(truth)
        if not truth_dir.is_dir():
            raise InputError(f"--truth {truth_dir}: no such folder")
    out = Path(json_path) if json_path is not None else products / EVALUATION_JSON
    return products, truth_dir, out, survey


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", metavar="SURVEY_OR_PRODUCTS",
                        help="a products folder, or a survey folder (its products/ is used)")
    parser.add_argument("--truth", metavar="DIR", default=None,
                        help="truth folder (default: SURVEY/truth)")
    parser.add_argument("--json", metavar="PATH", default=None, dest="json_path",
                        help="where to write the evaluation (default: PRODUCTS/evaluation.json)")
    parser.add_argument("--cover-distance", metavar="M", type=float, default=None,
                        help="nodes within this distance (m) of a tack state form the covered "
                             "area (default: one grid spacing)")


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def _print_table(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"vgrav evaluate: {result.get('survey') or result['products']}",
                  caption="error = product - truth; z = error / sigma")
    for name, justify in (("quantity", "left"), ("unit", "left"), ("n", "right"),
                          ("mean", "right"), ("rms", "right"), ("max |err|", "right"),
                          ("rms(z)", "right")):
        table.add_column(name, justify=justify, no_wrap=True)

    def row(label: str, unit: str, s: dict[str, Any], *, end: bool = False) -> None:
        table.add_row(label, unit, _fmt(s["n"]), _fmt(s["mean"]), _fmt(s["rms"]),
                      _fmt(s["max_abs"]), _fmt(s["rms_normalized"]), end_section=end)

    m = result["map"]
    for region in ("constrained", "covered"):
        comps = ("dg", "xi", "eta")
        for i, comp in enumerate(comps):
            row(f"map {region} {comp}", UNITS["map"][comp], m[region][comp],
                end=i == len(comps) - 1)
    tr = result["track"]
    for key in ("east", "north", "up", "horizontal"):
        row(f"position {key}", "m", tr["position"][key], end=key == "horizontal")
    for key in ("east", "north", "up"):
        row(f"velocity {key}", "m/s", tr["velocity"][key], end=key == "up")
    for key in ("roll", "pitch", "heading"):
        row(f"attitude {key}", "arcsec", tr["attitude"][key], end=key == "heading")
    for key in ("dg", "xi", "eta"):
        row(f"track {key}", UNITS["field"][key], tr["field"][key], end=key == "eta")
    for name, s in result["sensors"].items():
        unit, factor = _sensor_display_unit(name)
        shown = {**s, **{k: None if s[k] is None else s[k] * factor
                         for k in ("mean", "rms", "max_abs")}}
        row(name, unit, shown)
    # a pipe or a narrow terminal would otherwise fold the quantity names away
    console = Console()
    Console(width=max(console.width, 110)).print(table)


def _sensor_display_unit(name: str) -> tuple[str, float]:
    """Unit and factor from SI (evaluation.json keeps SI) for the on-screen table."""
    if name.startswith("accel_bias"):
        return "mGal", 1e5
    if name.startswith("gyro_bias"):
        return "deg/h", math.degrees(1.0) * 3600.0
    if "scale" in name:
        return "ppm", 1e6
    return "", 1.0


def main(args: argparse.Namespace) -> int:
    from vgrav.pipeline.campaign.evaluation import is_campaign_output
    from vgrav.pipeline.products.reader import read_products
    from vgrav.surveys.atomic import atomic_path

    campaign = is_campaign_output(Path(args.target)) if Path(args.target).is_dir() else None
    if campaign is not None:
        return _campaign(campaign, args)
    products_dir, truth_dir, json_out, survey = resolve_inputs(args.target, args.truth,
                                                               args.json_path)
    products = read_products(products_dir)
    truth = read_truth(truth_dir)
    lines = read_lines(products_dir, survey)
    result = evaluate(products, truth, cover_distance_m=args.cover_distance, lines=lines)
    with atomic_path(json_out) as tmp:
        tmp.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    _print_table(result)
    print(f"evaluation written to {json_out}")
    return 0


def _campaign(products: Path, args: argparse.Namespace) -> int:
    """A campaign's output: the merged map against the members' truth, and each member's
    back-substituted products against its own (``--truth`` does not apply)."""
    from vgrav.pipeline.campaign.evaluation import (
        campaign_evaluation_lines,
        evaluate_campaign_products,
    )
    from vgrav.surveys.atomic import atomic_path

    if args.truth is not None:
        raise InputError(f"--truth {args.truth}: a campaign is evaluated against each member "
                         "survey's own truth/ folder; leave --truth out")
    result = evaluate_campaign_products(products)
    json_out = Path(args.json_path) if args.json_path else products / EVALUATION_JSON
    with atomic_path(json_out) as tmp:
        tmp.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    for line in campaign_evaluation_lines(result):
        print(line)
    print(f"evaluation written to {json_out}")
    return 0
