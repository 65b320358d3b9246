"""Benchmark: are the products' sigmas honest on surveys that do not share the estimator's model?

For every scenario of benchmarks/scenarios/ (tides, lines at several depths, a seamount's
deflections, gravimeter-grade sensors, scale factors and misalignments, Gauss-Markov biases
declared as random walks, depth-sensor drift, a long survey; each file says what it holds) and
every seed, the survey is simulated (``vgrav simulate``), processed by each method (``vgrav run
--method M --no-report``) and compared with its truth (``vgrav evaluate``), each step in its own
process through the command line, so a crash or a bad exit is one failed run with its message.
Per survey: over the map nodes the tacks cover, the rms error of dg, xi and eta, their
consistency z = rms(error / sigma), the mean error (the level) and the rms about it
(demeaned), the level's z against the products' level sigma and the relative z of the
level-removed errors against their relative sigma, and the horizontal position rms and z.
Per scenario and method: the pooled z ``sqrt(mean over seeds of z^2)``, the range of the
per-survey z, the errors pooled the same way, and how many surveys lie outside [0.8, 1.25];
the pooled level z against the interval an exact sigma gives for that many seeds. A z
outside [0.8, 1.25] (a survey) or [0.9, 1.1] (pooled) is marked. The tables go into
docs/benchmarks.md under
``## Consistency on independent simulations`` (that section only), every number into a JSON
file. Usage::

    .venv/bin/python benchmarks/bench_consistency.py                    # 6 scenarios x 12 seeds
    .venv/bin/python benchmarks/bench_consistency.py --scenarios seamount --seeds 1 2 3 \\
        --methods joint --work /tmp/consistency --no-write

``--work DIR`` keeps the simulated surveys (and the products) and reuses a survey whose
scenario file, seed and vgrav version are unchanged; without it a temporary folder is used.
The wall time of a run is the ``vgrav run`` process, start-up included.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import json
import math
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
RESULTS_JSON = Path(__file__).resolve().parent / "results" / "consistency.json"
SECTION = "## Consistency on independent simulations"
SCENARIOS = ("seamount", "two-depth", "gravimeter", "tide-mismatch", "tide-given", "long")
METHODS = ("joint", "staged")
DEFAULT_SEEDS = tuple(range(1, 13))
#: Per-survey and pooled ranges of an honest z = rms(error / sigma).
Z_SURVEY = (0.8, 1.25)
Z_POOLED = (0.9, 1.1)
#: Map components and units; "pos" is the horizontal position (m).
QUANTITIES = (("dg", "mGal"), ("xi", "arcsec"), ("eta", "arcsec"), ("pos", "m"))

CLI = "import sys; from vgrav.pipeline.cli import main; sys.exit(main())"


# --------------------------------------------------------------------------------------------
# running one survey


def _vgrav(args: Sequence[str], *, timeout: float | None = None) -> tuple[int, str, float]:
    """Run ``vgrav ARGS`` in a fresh process: (exit status, last stderr lines, wall s)."""
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", CLI, *args], capture_output=True,
                              text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, f"timed out after {timeout:g} s", time.perf_counter() - t0
    wall = time.perf_counter() - t0
    lines = [ln.strip() for ln in (proc.stderr or "").splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error")] or lines[-3:]
    return proc.returncode, " / ".join(errors[-3:]), wall


def _cache_key(scenario: Path, seed: int) -> str:
    from importlib.metadata import version

    h = hashlib.sha256(scenario.read_bytes())
    h.update(f"seed={seed};vgrav={version('vgrav')}".encode())
    return h.hexdigest()


def simulate_cached(scenario: Path, seed: int, folder: Path) -> tuple[float | None, str | None]:
    """Simulate ``scenario`` with ``seed`` into ``folder`` unless an identical one is there.

    Returns (wall time s, or None when reused; error message or None)."""
    key_file = folder.with_name(folder.name + ".key")
    key = _cache_key(scenario, seed)
    if (folder / "survey.toml").is_file() and (folder / "truth" / "map.csv").is_file() and \
            key_file.is_file() and key_file.read_text().strip() == key:
        return None, None
    folder.parent.mkdir(parents=True, exist_ok=True)
    status, message, wall = _vgrav(["-q", "simulate", str(scenario), str(folder), "--seed",
                                    str(seed), "--force", "--no-progress"])
    if status != 0:
        return wall, f"simulate exited {status}: {message}"
    key_file.write_text(key + "\n")
    return wall, None


def run_method(folder: Path, method: str, *, timeout: float | None = None) -> dict[str, Any]:
    """``vgrav run`` and ``vgrav evaluate`` of one method; the metrics or the error."""
    out = folder / f"products-{method}"
    if out.exists():
        shutil.rmtree(out)
    status, message, wall = _vgrav(["-q", "run", str(folder), "--out", str(out), "--method",
                                    method, "--no-report"], timeout=timeout)
    if status != 0:
        return {"error": f"run exited {status}: {message}", "wall": wall}
    ev_path = out / "evaluation.json"
    status, message, _ = _vgrav(["-q", "evaluate", str(out), "--json", str(ev_path)])
    if status != 0:
        return {"error": f"evaluate exited {status}: {message}", "wall": wall}
    record = metrics_from_evaluation(json.loads(ev_path.read_text()))
    record["wall"] = wall
    try:
        summary = json.loads((out / "summary.json").read_text())
        record["processing_s"] = float(sum(summary.get("stage_seconds", {}).values()))
    except (OSError, ValueError, TypeError):
        record["processing_s"] = None
    return record


# --------------------------------------------------------------------------------------------
# the numbers (pure functions: tests/test_bench_consistency.py)


def metrics_from_evaluation(ev: dict[str, Any]) -> dict[str, Any]:
    """One survey's figures from an evaluation.json: per map component over the covered nodes
    ``rms``, ``z`` (rms(error/sigma)), ``level`` (mean error), ``demeaned`` (rms about the
    mean) and ``n``; for ``pos`` the horizontal position's rms and z."""
    out: dict[str, Any] = {}
    covered = ev["map"]["covered"]
    for comp in ("dg", "xi", "eta"):
        s = covered[comp]
        rms, mean = s.get("rms"), s.get("mean")
        demeaned = (math.sqrt(max(rms * rms - mean * mean, 0.0))
                    if rms is not None and mean is not None else None)
        rel = s.get("relative") or {}
        out[comp] = {"n": s.get("n"), "rms": rms, "z": s.get("rms_normalized"), "level": mean,
                     "demeaned": demeaned, "level_sigma": s.get("level_sigma"),
                     "level_z": s.get("level_z"), "relative_z": rel.get("rms_normalized")}
    pos = ev["track"]["position"]["horizontal"]
    out["pos"] = {"n": pos.get("n"), "rms": pos.get("rms"), "z": pos.get("rms_normalized"),
                  "level": None, "demeaned": None}
    return out


def honest_interval(n: int, coverage: float = 0.95) -> tuple[float, float] | None:
    """The central ``coverage`` interval of a pooled z = sqrt(mean of n squared standard
    normal draws): what an honest sigma gives for n independent values (sqrt(chi2_n / n)).

    A map error that is mostly one level per survey is one such draw per survey, so its
    pooled z over 12 seeds lies within [0.9, 1.1] only about a third of the time even when
    the sigma is exact (docs/benchmarks.md)."""
    if n < 1:
        return None
    from scipy.stats import chi2

    tail = 0.5 * (1.0 - coverage)
    return (math.sqrt(chi2.ppf(tail, n) / n), math.sqrt(chi2.ppf(1.0 - tail, n) / n))


def _values(runs: Iterable[dict], quantity: str, key: str) -> list[float]:
    vals = [r[quantity][key] for r in runs if r.get(quantity) and r[quantity].get(key) is not None]
    return [float(v) for v in vals if math.isfinite(v)]


def pooled(values: Sequence[float]) -> float | None:
    """sqrt(mean of squares): the pooled z (or rms) over surveys."""
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def _mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


def summarize(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (scenario, method): run counts, failures and per quantity the pooled z, its range
    over the surveys, the number of surveys outside :data:`Z_SURVEY`, the pooled rms, level and
    demeaned errors (sqrt of the mean square over the surveys) and the signed mean level."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["scenario"], r["method"]), []).append(r)
    out = []
    for (scenario, method), runs in groups.items():
        ok = [r for r in runs if "error" not in r]
        row: dict[str, Any] = {
            "scenario": scenario, "method": method, "runs": len(runs), "ok": len(ok),
            "failures": [{"seed": r["seed"], "error": r["error"]} for r in runs
                         if "error" in r],
            "wall": (sum(r["wall"] for r in ok) / len(ok)) if ok else None,
        }
        for q, _unit in QUANTITIES:
            z = _values(ok, q, "z")
            row[q] = {
                "z_pooled": pooled(z),
                "z_min": min(z) if z else None, "z_max": max(z) if z else None,
                "z_outside": sum(not Z_SURVEY[0] <= v <= Z_SURVEY[1] for v in z),
                "n_z": len(z),
                "rms": pooled(_values(ok, q, "rms")),
                "level": pooled(_values(ok, q, "level")),
                "level_mean": _mean(_values(ok, q, "level")),
                "demeaned": pooled(_values(ok, q, "demeaned")),
            }
            if q == "pos":
                continue
            lz = _values(ok, q, "level_z")
            rz = _values(ok, q, "relative_z")
            interval = honest_interval(len(lz))
            row[q].update({
                "level_z_pooled": pooled(lz), "n_level_z": len(lz),
                "level_z_interval": interval,
                "level_sigma": pooled(_values(ok, q, "level_sigma")),
                "relative_z_pooled": pooled(rz),
                "relative_z_min": min(rz) if rz else None,
                "relative_z_max": max(rz) if rz else None,
                "relative_z_outside": sum(not Z_SURVEY[0] <= v <= Z_SURVEY[1] for v in rz),
                "n_relative_z": len(rz),
            })
        out.append(row)
    order = {s: i for i, s in enumerate(SCENARIOS)}
    out.sort(key=lambda r: (order.get(r["scenario"], len(order)), r["scenario"],
                            METHODS.index(r["method"]) if r["method"] in METHODS else 9))
    return out


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def _mark(v: float | None, bounds: tuple[float, float]) -> str:
    """The value, bold with a ! when outside ``bounds``."""
    text = _fmt(v)
    if v is not None and not bounds[0] <= v <= bounds[1]:
        return f"**{text}!**"
    return text


#: Columns of the level / relative table.
SPLIT_HEAD = ["method", "quantity", "level sigma", "level z", "honest 95 % interval",
              "relative z", "relative z range", "relative outside [0.8, 1.25]"]


def table_markdown(summary: Sequence[dict[str, Any]]) -> str:
    """One table per scenario: a row per method and quantity."""
    head = ["method", "quantity", "pooled z", "z range", "outside [0.8, 1.25]", "rms",
            "level", "demeaned"]
    blocks = []
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        rows = [r for r in summary if r["scenario"] == scenario]
        runs = "; ".join(f"{r['method']}: {r['ok']}/{r['runs']} runs ok, "
                         f"{_fmt(r['wall'], '.0f')} s per run" for r in rows)
        lines = [f"### {scenario}", "", runs, "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in rows:
            for q, unit in QUANTITIES:
                s = r[q]
                rng = ("-" if s["z_min"] is None else
                       f"{_mark(s['z_min'], Z_SURVEY)} .. {_mark(s['z_max'], Z_SURVEY)}")
                outside = f"{s['z_outside']}/{s['n_z']}" if s["n_z"] else "-"
                lines.append("| " + " | ".join([
                    r["method"], f"{q} ({unit})", _mark(s["z_pooled"], Z_POOLED), rng, outside,
                    _fmt(s["rms"]), _fmt(s["level"]), _fmt(s["demeaned"])]) + " |")
        split = [(r, q, unit) for r in rows for q, unit in QUANTITIES[:3]
                 if r[q].get("n_level_z")]
        if split:
            lines += ["", "The level (mean error over the nodes, against the products' level "
                      "sigma) and the level-removed (relative) values apart:", "",
                      "| " + " | ".join(SPLIT_HEAD) + " |", "|" + "---|" * len(SPLIT_HEAD)]
            for r, q, unit in split:
                s = r[q]
                lo_hi = s["level_z_interval"]
                rng = (f"{_mark(s['relative_z_min'], Z_SURVEY)} .. "
                       f"{_mark(s['relative_z_max'], Z_SURVEY)}")
                lines.append("| " + " | ".join([
                    r["method"], f"{q} ({unit})", _fmt(s["level_sigma"]),
                    _mark(s["level_z_pooled"], lo_hi), f"{lo_hi[0]:.2f} .. {lo_hi[1]:.2f}",
                    _mark(s["relative_z_pooled"], Z_POOLED), rng,
                    f"{s['relative_z_outside']}/{s['n_relative_z']}"]) + " |")
        for r in rows:
            for f in r["failures"]:
                lines.append(f"\nFailed: {r['method']} seed {f['seed']}: {f['error']}")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


# --------------------------------------------------------------------------------------------
# command line


def _scenario_file(name: str) -> Path:
    path = Path(name)
    if path.suffix == ".toml" and path.is_file():
        return path.resolve()
    path = SCENARIO_DIR / f"{name}.toml"
    if not path.is_file():
        raise SystemExit(f"scenario {name!r}: no {path} (known: {', '.join(SCENARIOS)})")
    return path


def survey_folder(work: Path, scenario: str, seed: int) -> Path:
    """Where the survey of ``scenario`` (its name) and ``seed`` lives under ``--work``."""
    return work / scenario / f"seed-{seed:03d}"


def _one_survey(work: Path, scenario: Path, seed: int, methods: Sequence[str],
                timeout: float | None) -> list[dict[str, Any]]:
    folder = survey_folder(work, scenario.stem, seed)
    base = {"scenario": scenario.stem, "seed": seed}
    sim_wall, error = simulate_cached(scenario, seed, folder)
    if error is not None:
        return [{**base, "method": m, "error": error, "wall": 0.0} for m in methods]
    out = []
    for method in methods:
        rec = {**base, "method": method, "simulate_s": sim_wall,
               **run_method(folder, method, timeout=timeout)}
        out.append(rec)
    return out


def _command_line(argv: Sequence[str]) -> str:
    """The regenerating command, without the local folders."""
    shown, skip = [], False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in ("--work", "--json"):
            skip = True
            continue
        if arg != "--no-write" and not arg.startswith(("--work=", "--json=")):
            shown.append(arg)
    return " ".join(["python benchmarks/bench_consistency.py", *shown]).strip()


def docs_text(summary: Sequence[dict], *, command: str, seeds: Sequence[int],
              wall_total: float, when: str | None = None) -> str:
    """The docs section; ``when`` the run's end (default: now)."""
    when = when or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    intro = (
        f"Regenerate with `{command}` ({when}, {platform.machine()}, shared 2-core machine; "
        f"seeds {' '.join(map(str, seeds))}; {wall_total / 60:.0f} min in all). The scenarios "
        "are benchmarks/scenarios/*.toml, each simulating terms the estimator does not model "
        "(the files say which). Over the map nodes within one grid spacing of a tack state: "
        "z = rms(error / sigma) per survey, pooled as sqrt(mean z^2) over the seeds; 'z "
        "range' the smallest and largest per-survey z, 'outside' how many surveys lie outside "
        f"[{Z_SURVEY[0]}, {Z_SURVEY[1]}]; rms, level (the mean error over the nodes) and "
        "demeaned (the rms about it) pooled as root mean squares over the seeds; pos the "
        "horizontal position along the track. Bold with ! marks a per-survey z outside "
        f"[{Z_SURVEY[0]}, {Z_SURVEY[1]}] or a pooled z outside [{Z_POOLED[0]}, {Z_POOLED[1]}]."
        " The second table of each scenario splits the map error as the products split "
        "the sigma: the level z is the mean error over the nodes divided by the level sigma "
        "(summary.json field_model.level), pooled as sqrt(mean z^2) over the seeds, and "
        "marked when it lies outside the central 95 % interval an exact sigma gives for that "
        "many seeds (sqrt(chi2_n / n)); the relative z is rms(level-removed error / relative "
        "sigma) per survey (map.csv *_rel_sigma), pooled and ranged as above. A per-survey z "
        "of an error that is mostly one level per survey is one normal draw: with an exact "
        "sigma it lies in [0.8, 1.25] a fifth to a third of the time (docs/benchmarks.md, "
        "'Reduced-model bound'), so the level is judged over the seeds and the pattern per "
        "survey. Every number, per survey too, is in benchmarks/results/consistency.json.")
    return f"{SECTION}\n\n{intro}\n\n{table_markdown(summary)}"


def _publish(records: list[dict], *, command: str, seeds: Sequence[int],
             methods: Sequence[str], wall_total: float, json_path: Path | None,
             write_docs: bool, when: str | None = None) -> None:
    """Summarize the surveys, print the tables, write every number to ``json_path`` (if
    given) and, with ``write_docs``, the tables into docs/benchmarks.md. ``when``: the run's
    end (default: now)."""
    when = when or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    summary = summarize(records)
    text = docs_text(summary, command=command, seeds=seeds, wall_total=wall_total, when=when)
    print(text)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({
            "command": command, "when": when, "seeds": list(seeds), "methods": list(methods),
            "z_survey": Z_SURVEY, "z_pooled": Z_POOLED, "wall_total_s": wall_total,
            "summary": summary,
            "surveys": sorted(records, key=lambda r: (r["scenario"], r["seed"], r["method"])),
        }, indent=1) + "\n")
        print(f"numbers written to {json_path}")
    if write_docs:
        from docs_section import DOC, replace_section

        replace_section(text, SECTION)
        print(f"written to {DOC} ({SECTION})")


def _from_json(path: Path, *, write: bool) -> int:
    """Summarize the surveys of a saved JSON again and write its tables (its own command)."""
    try:
        saved = json.loads(path.read_text())
        records, command = saved["surveys"], saved["command"]
        seeds, wall_total = saved["seeds"], float(saved["wall_total_s"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"{path}: not a bench_consistency JSON ({exc})") from None
    # a JSON written before _command_line dropped --no-write still names it
    command = " ".join(a for a in command.split() if a != "--no-write")
    methods = saved.get("methods") or sorted({r["method"] for r in records})
    # when the run ended: recorded since --from-json exists, else the file's time
    when = saved.get("when") or _dt.datetime.fromtimestamp(
        path.stat().st_mtime, _dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    _publish(records, command=command, seeds=seeds, methods=methods, wall_total=wall_total,
             json_path=RESULTS_JSON if write else None, write_docs=write, when=when)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS),
                        help="names in benchmarks/scenarios/ or .toml paths")
    parser.add_argument("--seeds", nargs="+", type=int, default=list(DEFAULT_SEEDS))
    parser.add_argument("--methods", default=",".join(METHODS),
                        help="comma-separated: joint,staged")
    parser.add_argument("--jobs", type=int, default=2, help="surveys processed at once")
    parser.add_argument("--work", type=Path, help="keep (and reuse) the surveys here")
    parser.add_argument("--json", type=Path, default=None,
                        help=f"all numbers (default {RESULTS_JSON.relative_to(ROOT)}; with "
                             "--no-write: WORK/consistency.json, or none)")
    parser.add_argument("--timeout", type=float, default=None, help="s per run (default none)")
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    parser.add_argument("--from-json", type=Path, default=None,
                        help="no runs: the tables of a saved JSON of this benchmark (its "
                             "surveys summarized again) into docs/benchmarks.md")
    parser.add_argument("--no-warmup", action="store_true",
                        help="skip the untimed run that compiles the numba kernels first")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        return _from_json(args.from_json, write=not args.no_write)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        parser.error(f"--methods {args.methods!r}: expected a comma-separated subset of "
                     f"{','.join(METHODS)}")
    scenarios = [_scenario_file(s) for s in args.scenarios]
    t_start = time.perf_counter()
    records: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        if not args.no_warmup:
            warm = work / "warmup"
            _vgrav(["-q", "simulate", "demo", str(warm), "--duration-scale", "0.1", "--force",
                    "--no-progress"])
            for m in methods:
                run_method(warm, m)
        tasks = [(sc, seed) for sc in scenarios for seed in args.seeds]
        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = {pool.submit(_one_survey, work, sc, seed, methods, args.timeout):
                       (sc, seed) for sc, seed in tasks}
            for fut in as_completed(futures):
                sc, seed = futures[fut]
                try:
                    recs = fut.result()
                except Exception as exc:  # the harness itself: report, keep going
                    recs = [{"scenario": sc.stem, "seed": seed, "method": m, "wall": 0.0,
                             "error": f"benchmark: {type(exc).__name__}: {exc}"}
                            for m in methods]
                for r in recs:
                    status = r.get("error") or (
                        f"z dg {_fmt(r['dg']['z'])} xi {_fmt(r['xi']['z'])} eta "
                        f"{_fmt(r['eta']['z'])}; rms dg {_fmt(r['dg']['rms'])} mGal, xi "
                        f"{_fmt(r['xi']['rms'])}\", eta {_fmt(r['eta']['rms'])}\"; "
                        f"{r['wall']:.0f} s")
                    print(f"{r['scenario']} seed {r['seed']} {r['method']}: {status}",
                          flush=True)
                records.extend(recs)
    wall_total = time.perf_counter() - t_start
    json_path = args.json or (RESULTS_JSON if not args.no_write else
                               args.work / "consistency.json" if args.work else None)
    _publish(records, command=_command_line(argv), seeds=args.seeds, methods=methods,
             wall_total=wall_total, json_path=json_path, write_docs=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
