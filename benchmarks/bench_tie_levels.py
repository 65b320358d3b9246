"""Benchmark: is the deflection level's z what the tie deflections' own errors give?

Without deflections at the ties the data do not determine the absolute xi, eta level
(docs/benchmarks.md, "Reduced-model bound"); with them the level is the ties' mean, and its
error is the mean of the ties' errors, a draw the simulator made. Over 24 surveys an exact
level sigma gives a pooled level z in [0.72, 1.28] only 95 % of the time: a z of 1.3 may be
the draws and not the sigma. This benchmark takes the draws out of the question: for every
survey of a bench_consistency run (its ``--work`` folders) it computes the ties' own level z,
the mean over the ties of (declared deflection - true deflection at the tie) divided by the
sigma of that mean (sqrt(sum sigma_i^2) / n), and sets it beside the joint graph's level z
(consistency.json, ``level_z``). Equal z and a correlation near 1: the level and its sigma are
the ties', honestly carried to the map.

Run after bench_consistency, on its folders::

    python benchmarks/bench_tie_levels.py --consistency benchmarks/results/consistency.json \\
        --surveys WORK [--write]
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_consistency import honest_interval, pooled, survey_folder

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Deflection level against the ties' own errors"


def tie_errors(ties: Sequence[dict], truth_track: pd.DataFrame
               ) -> tuple[dict[str, list[float]], list[float]]:
    """Each tie's deflection error (declared - true, arcsec) and its declared sigma.

    Parameters
    ----------
    ties : sequence of dict
        survey.toml ``[[gravity_tie]]`` tables (``t_start``, ``t_end`` s; ``xi``, ``eta``,
        ``deflection_sigma`` arcsec); ties without a deflection are skipped.
    truth_track : DataFrame
        truth/track_field.csv (``t`` s, ``xi``, ``eta`` arcsec): the true deflection along the
        track, at the tie point while the vehicle rests there.

    Returns
    -------
    errors : dict
        ``{"xi": [...], "eta": [...]}``, one per tie with a deflection.
    sigmas : list
        Their ``deflection_sigma``.
    """
    t = truth_track["t"].to_numpy(float)
    errors = {"xi": [], "eta": []}
    sigmas = []
    for tie in ties:
        if "xi" not in tie or "deflection_sigma" not in tie:
            continue
        at = (t >= float(tie["t_start"])) & (t <= float(tie["t_end"]))
        if not at.any():
            continue
        for c in errors:
            errors[c].append(float(tie[c]) - float(truth_track[c].to_numpy(float)[at].mean()))
        sigmas.append(float(tie["deflection_sigma"]))
    return errors, sigmas


def survey_tie_errors(folder: Path) -> tuple[dict[str, list[float]], list[float]]:
    """:func:`tie_errors` of a simulated survey folder (its survey.toml ties and
    truth/track_field.csv)."""
    doc = tomllib.loads((folder / "survey.toml").read_text(encoding="utf-8"))
    return tie_errors(doc.get("gravity_tie", []),
                      pd.read_csv(folder / "truth" / "track_field.csv"))


def mean_error_z(errors: dict[str, list[float]], sigmas: list[float]) -> dict | None:
    """The mean of independent errors over the sigma of that mean (sqrt(sum sigma_i^2) / n),
    per component: ``{"xi": z, "eta": z, "n": count}``; None without errors."""
    if not sigmas:
        return None
    n = len(sigmas)
    sigma_mean = np.sqrt(np.sum(np.square(sigmas))) / n
    return {c: float(np.mean(v) / sigma_mean) for c, v in errors.items()} | {"n": n}


def tie_level_z(ties: Sequence[dict], truth_track: pd.DataFrame) -> dict[str, float] | None:
    """The ties' mean deflection error over its sigma, per component (:func:`tie_errors`):
    ``{"xi": z, "eta": z, "n": ties}``; None without tie deflections."""
    return mean_error_z(*tie_errors(ties, truth_track))


def table(consistency: dict, surveys: Path, method: str = "joint") -> str:
    """The markdown table: one row per scenario with tie deflections."""
    rows = []
    records = [r for r in consistency["surveys"] if r["method"] == method and "error" not in r]
    for scenario in sorted({r["scenario"] for r in records}):
        own = {"xi": [], "eta": []}
        graph = {"xi": [], "eta": []}
        n_ties = set()
        for r in sorted((r for r in records if r["scenario"] == scenario),
                        key=lambda r: r["seed"]):
            try:
                z = mean_error_z(*survey_tie_errors(survey_folder(surveys, scenario,
                                                                  r["seed"])))
            except OSError:
                continue
            if z is None:
                continue
            n_ties.add(z["n"])
            for c in own:
                level_z = r[c].get("level_z")
                if level_z is None or not np.isfinite(level_z):
                    continue
                own[c].append(z[c])
                graph[c].append(level_z)
        if not own["xi"]:
            continue
        lo, hi = honest_interval(len(own["xi"]))
        cells = [scenario, str(len(own["xi"])), ", ".join(map(str, sorted(n_ties))),
                 f"{lo:.2f} .. {hi:.2f}"]
        for c in ("xi", "eta"):
            corr = (float(np.corrcoef(own[c], graph[c])[0, 1]) if len(own[c]) > 2
                    else float("nan"))
            cells += [f"{pooled(own[c]):.2f}", f"{pooled(graph[c]):.2f}", f"{corr:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    head = ("| scenario | surveys | ties per survey | 95 % of an exact sigma's pooled z | "
            "xi: ties' own level z | xi: map level z | correlation | eta: ties' own level z | "
            "eta: map level z | correlation |\n|---|---|---|---|---|---|---|---|---|---|")
    return head + "\n" + "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--consistency", type=Path,
                        default=ROOT / "benchmarks" / "results" / "consistency.json")
    parser.add_argument("--surveys", type=Path, required=True,
                        help="bench_consistency's --work folder")
    parser.add_argument("--method", default="joint")
    parser.add_argument("--write", action="store_true",
                        help=f"write the table into docs/benchmarks.md ({SECTION})")
    args = parser.parse_args(argv)
    try:
        consistency = json.loads(args.consistency.read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"{args.consistency}: {exc}") from None
    text = table(consistency, args.surveys, args.method)
    when = consistency.get("when", "?")
    block = (f"{SECTION}\n\nRegenerate with `python benchmarks/bench_tie_levels.py --consistency "
             f"benchmarks/results/consistency.json --surveys WORK --write` (the folders of the "
             f"bench_consistency run of {when}). {__doc__.split(chr(10) + chr(10))[1]} "
             f"Pooled z = sqrt(mean z^2) over the surveys; the {args.method} method's level z "
             f"is the mean map error over the covered nodes divided by summary.json's level "
             f"sigma. The simulator draws a survey's random numbers from its seed alone "
             f"(surveys/simulate.py: one SeedSequence per run), so scenarios with the same "
             f"seeds and tie count share their tie errors: equal 'ties' own' columns are one "
             f"set of draws, not independent confirmations.\n\n{text}\n")
    print(block)
    if args.write:
        from docs_section import replace_section

        replace_section(block, SECTION)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
