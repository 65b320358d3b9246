"""Benchmark: the joint method against the staged (conventional) method on simulated surveys.

For every scenario and seed the survey is simulated once, then each method runs in its own
subprocess (``vgrav.pipeline.run.run_survey``, no report; peak RSS is the run's own) and is
evaluated against the truth (:func:`vgrav.pipeline.evaluation.metrics.evaluate`). One markdown
table, the mean over the seeds, is printed and written into docs/benchmarks.md under
``## Joint vs staged`` (that section only is replaced). Usage::

    .venv/bin/python benchmarks/bench_methods.py                      # full: 3 scenarios x 3 seeds
    .venv/bin/python benchmarks/bench_methods.py --quick              # duration scale 0.25
    .venv/bin/python benchmarks/bench_methods.py --scenarios demo --seeds 1 2 --noise-only

Columns: map rms error of dg (mGal), xi and eta (arcsec) over the grid nodes within one grid
spacing of a tack state ("covered"), horizontal position rms (m), consistency rms(error/sigma)
of the map dg/xi/eta and of the horizontal position, crossover internal accuracy (rms of the
crossover errors of track.csv's dg divided by sqrt 2, mGal; ``dg_obs`` when track.csv has it),
wall time of ``run`` (s, load to products) and its peak memory (MB). ``--noise-only`` adds the
same surveys with every systematic sensor error switched off (``vgrav simulate --noise-only``):
the floor each method reaches with white noise alone.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from docs_section import DOC, replace_section

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Joint vs staged"
SCENARIOS = ("demo", "tsl-reference", "high-latitude")
METHODS = ("joint", "staged")
QUICK_SCALE = 0.25

CHILD = r"""
import json, math, resource, sys, time
from pathlib import Path
import numpy as np
import pandas as pd
survey, out, method = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
t0 = time.perf_counter()
from vgrav.pipeline.run import run_survey
run_survey(survey, out=out, report=False, method=method)
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
from vgrav.pipeline.evaluation.metrics import evaluate
from vgrav.pipeline.evaluation.truth import read_truth
from vgrav.pipeline.products.reader import read_products
lines = pd.read_csv(survey / "lines.csv") if (survey / "lines.csv").exists() else None
prod = read_products(out)
ev = evaluate(prod, read_truth(survey / "truth"), lines=lines)
cov = ev["map"]["covered"]
pos = ev["track"]["position"]["horizontal"]
res = {"wall": wall, "peak_mb": peak, "n_nodes": cov["n_nodes"], "pos_rms": pos["rms"],
       "pos_z": pos["rms_normalized"]}
for c in ("dg", "xi", "eta"):
    res[f"{c}_rms"] = cov[c]["rms"]
    res[f"{c}_z"] = cov[c]["rms_normalized"]
# crossover internal accuracy from the along-track values of track.csv
from vgrav.pipeline.crossovers.coe import crossover_errors
from vgrav.pipeline.crossovers.crossings import find_crossings
tr = prod.track
# the joint method's track dg is its map at the vehicle (self-consistent at every crossing):
# its lines' own values are dg_line (vgrav.pipeline.staged.line_values)
col = "dg_line" if "dg_line" in tr.columns else "dg"
x, y = prod.map.grid.to_xy(tr["lon"].to_numpy(float), tr["lat"].to_numpy(float))
kinds = dict(zip(lines.line_id.astype(str), lines.kind.astype(str))) if lines is not None else {}
use = tr["line_id"].astype(str).map(kinds).isin(["tack", "tie"]).to_numpy() & \
    np.isfinite(tr[col].to_numpy(float))
cross = find_crossings(tr["t"][use], x[use], y[use], tr["line_id"][use], lat=tr["lat"][use],
                       lon=tr["lon"][use])
def internal(column):
    table = crossover_errors(cross, {"s": tr.assign(dg=tr[column])}, components=("dg",))
    coe = table["coe_dg"].to_numpy(float)
    coe = coe[np.isfinite(coe)]
    return (float(np.sqrt(np.mean(coe**2)) / math.sqrt(2)) if coe.size else None), int(coe.size)
res["xover_dg"], res["n_coe"] = internal(col)
res["xover_raw"] = internal("dg_raw")[0] if "dg_raw" in tr.columns else None
res["xover_column"] = col
print(json.dumps(res))
"""

SIM_CHILD = r"""
import sys, json
from vgrav.surveys.simulate import simulate
kw = json.loads(sys.argv[3])
simulate(sys.argv[1], sys.argv[2], overwrite=True, **kw)
"""

COLUMNS = (("dg_rms", "dg", "{:.2f}"), ("xi_rms", "xi", "{:.2f}"), ("eta_rms", "eta", "{:.2f}"),
           ("pos_rms", "pos", "{:.2f}"), ("dg_z", "z dg", "{:.2f}"), ("xi_z", "z xi", "{:.2f}"),
           ("eta_z", "z eta", "{:.2f}"), ("pos_z", "z pos", "{:.2f}"),
           ("xover_dg", "xover dg", "{:.2f}"), ("xover_raw", "xover raw", "{:.2f}"),
           ("wall", "wall", "{:.0f}"),
           ("peak_mb", "peak", "{:.0f}"))


def simulate(scenario: str, folder: Path, *, seed: int, scale: float, noise_only: bool) -> None:
    kw = {"seed": seed, "duration_scale": scale}
    if noise_only:
        kw["noise_only"] = True
    subprocess.run([sys.executable, "-c", SIM_CHILD, scenario, str(folder), json.dumps(kw)],
                   check=True, capture_output=True, text=True)


def run_method(survey: Path, method: str) -> dict:
    out = survey / f"products-{method}"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(survey), str(out), method],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-3:]
        return {"error": " / ".join(tail)}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _mean(values):
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return sum(vals) / len(vals) if vals else None


def table_markdown(rows: list[dict]) -> str:
    head = ["scenario", "method", "seeds"] + [c[1] for c in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["scenario"], row["method"], str(row["n"])]
        for key, _, fmt in COLUMNS:
            v = row.get(key)
            cells.append("-" if v is None else fmt.format(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--quick", action="store_true",
                        help=f"duration scale {QUICK_SCALE} (line lengths, ties, surfacings)")
    parser.add_argument("--duration-scale", type=float, default=None)
    parser.add_argument("--noise-only", action="store_true",
                        help="also run the noise-only surveys (systematic errors off)")
    parser.add_argument("--keep", type=Path, help="keep the surveys and products here")
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    parser.add_argument("--no-warmup", action="store_true",
                        help="skip the untimed run on a tiny survey that compiles the numba "
                             "kernels (else the first timed run of each method includes it)")
    args = parser.parse_args()
    scale = args.duration_scale or (QUICK_SCALE if args.quick else 1.0)
    variants = [False, True] if args.noise_only else [False]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        if not args.no_warmup:
            warm = root / "warmup"
            simulate("demo", warm, seed=1, scale=0.1, noise_only=False)
            for method in args.methods:
                run_method(warm, method)
        for scenario in args.scenarios:
            for noise in variants:
                results = {m: [] for m in args.methods}
                for seed in args.seeds:
                    folder = root / f"{scenario}{'-noise' if noise else ''}-s{seed}"
                    simulate(scenario, folder, seed=seed, scale=scale, noise_only=noise)
                    for method in args.methods:
                        res = run_method(folder, method)
                        status = res.get("error") or (
                            f"dg {res['dg_rms']:.2f} mGal, xi {res['xi_rms']:.2f}\", eta "
                            f"{res['eta_rms']:.2f}\", pos {res['pos_rms']:.2f} m, "
                            f"{res['wall']:.0f} s, {res['peak_mb']:.0f} MB")
                        print(f"{folder.name} {method}: {status}", flush=True)
                        results[method].append(res)
                for method, runs in results.items():
                    ok = [r for r in runs if "error" not in r]
                    row = {"scenario": scenario + (" (noise only)" if noise else ""),
                           "method": method, "n": len(ok)}
                    for key, _, _ in COLUMNS:
                        row[key] = _mean([r.get(key) for r in ok])
                    if len(ok) < len(runs):
                        row["method"] += f" ({len(runs) - len(ok)} failed)"
                    rows.append(row)
    table = table_markdown(rows)
    print(table)
    if not args.no_write:
        shown, skip = [], False
        for arg in sys.argv[1:]:  # the regenerating command, without local folders
            if skip:
                skip = False
                continue
            if arg == "--keep":
                skip = True
                continue
            if not arg.startswith("--keep="):
                shown.append(arg)
        cmd = "python benchmarks/bench_methods.py " + " ".join(shown)
        when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
        text = (f"Regenerate with `{cmd.strip()}` (duration scale {scale:g}, seeds "
                f"{' '.join(map(str, args.seeds))}; {when}, {platform.machine()}, shared "
                "2-core machine: wall times are noisy). Mean over the seeds. Map errors over "
                "the covered nodes (within one grid spacing of a tack state): dg mGal, xi/eta "
                "arcsec; pos: horizontal position rms, m; z: rms(error/sigma); xover dg: "
                "crossover internal accuracy rms(COE)/sqrt(2) of the adjusted per-line values "
                "(mGal; joint: track.csv dg_line, each line's along-track values with the joint "
                "solution's biases; staged: the levelled track dg, zero by construction when the "
                "levelling has no degrees of freedom); xover raw: the same for dg_raw (the "
                "per-line along-track values before any crossover coupling); wall: `run` from "
                "load to products, s; peak: MB; '-': no crossings. In quick mode the lines are a "
                "quarter long (the demo's tie line then crosses one tack only), so the figures "
                "are a smoke test; `python benchmarks/bench_methods.py` is the full table.\n\n"
                + table)
        replace_section(f"{SECTION}\n\n{text}", SECTION)
        print(f"written to {DOC} ({SECTION})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
