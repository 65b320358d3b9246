"""Benchmark: the in-house sparse L D L^T against other sparse solvers on a real survey system.

Issue 14 asks whether the compiled L D L^T of :mod:`vgrav.pipeline.joint.sparse_ldl` earns its
place. This runs ``vgrav run`` on a survey (by default tsl-reference, 8 h at 200 Hz, simulated
into ``--work``) with the solver's factorisation wrapped so that the first Gauss-Newton normal
equations (already in the METIS order the solve uses) are kept, then factorises and solves that
one system with each candidate, ``--repeat`` times, alternating:

- ``in-house``: :func:`~vgrav.pipeline.joint.sparse_ldl.ldl_factor` (Jacobi-scaled up-looking
  L D L^T, numba);
- ``SuperLU (order kept)``: :func:`scipy.sparse.linalg.splu` with ``permc_spec="NATURAL"`` on
  the permuted matrix, diagonal pivots, symmetric mode (supernodal, BLAS);
- ``SuperLU (COLAMD)``: scipy's own column order;
- ``CHOLMOD (cholespy)``: when ``cholespy`` is importable (its own AMD order, supernodal).

GTSAM's multifrontal QR/Cholesky of the same graph is measured by the run itself
(``[solver] linear_solver = "qr"``; docs/benchmarks.md quotes it). Reported: factor and solve
times (median), the relative residual ``|A x - b| / |b|`` for a random right-hand side, the
distance of each solution from the in-house one, and the factor's stored entries. The
residuals are large for every solver: the system's condition number is about 1e12 (the
products' covariance notes), so they measure the system, not the solver. Usage::

    .venv/bin/python benchmarks/bench_linear_solvers.py [--scenario tsl-reference]
        [--seed 2026] [--repeat 3] [--work DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[1]


def capture_system(survey: Path, out: Path) -> sp.csc_matrix:
    """The first normal-equation matrix of ``vgrav run SURVEY`` (in elimination order)."""
    import vgrav.pipeline.joint.solver as solver
    from vgrav.pipeline.cli import main as cli

    kept: list[sp.csc_matrix] = []
    factor = solver.ldl_factor

    def keep(matrix, perm, *, permuted=False):
        if not kept:
            kept.append(sp.csc_matrix(matrix) if permuted else None)
        return factor(matrix, perm, permuted=permuted)

    solver.ldl_factor = keep
    try:
        status = cli(["-q", "run", str(survey), "--out", str(out), "--no-report"])
    finally:
        solver.ldl_factor = factor
    if status != 0 or not kept or kept[0] is None:
        raise SystemExit(f"vgrav run {survey} exited {status} without a permuted system")
    return kept[0]


def candidates():
    """(name, factorise(A) -> (solve, stored entries)) of every solver available here."""
    from vgrav.pipeline.joint.sparse_ldl import ldl_factor

    def inhouse(a):
        f = ldl_factor(a, np.arange(a.shape[0]), permuted=True)
        return f.solve, int(f.lx.size + f.d.size)      # L (strictly lower) and D

    def superlu(spec):
        def run(a):
            lu = spla.splu(a, permc_spec=spec, diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            return lu.solve, int(lu.L.nnz + lu.U.nnz)
        return run

    out = [("in-house L D L^T", inhouse), ("SuperLU (order kept)", superlu("NATURAL")),
           ("SuperLU (COLAMD)", superlu("COLAMD"))]
    try:
        from cholespy import CholeskySolverD, MatrixType
    except ImportError:
        return out

    def cholmod(a):
        s = CholeskySolverD(a.shape[0], a.indptr.astype(np.int32), a.indices.astype(np.int32),
                            a.data, MatrixType.CSC)

        def solve(b):
            x = np.zeros_like(b)
            s.solve(b, x)
            return x
        return solve, -1

    out.append(("CHOLMOD (cholespy)", cholmod))
    return out


def measure(a: sp.csc_matrix, repeat: int) -> list[dict]:
    """Factor and solve ``a`` with every candidate, alternating, ``repeat`` times."""
    b = np.random.default_rng(0).standard_normal(a.shape[0])
    rows: dict[str, dict] = {}
    first = None
    for _ in range(repeat):
        reference = None
        for name, factorise in candidates():
            row = rows.setdefault(name, {"solver": name, "factor": [], "solve": [],
                                         "error": None})
            work = a.copy()            # SuperLU equilibrates its input in place
            try:
                t0 = time.perf_counter()
                solve, stored = factorise(work)
                t1 = time.perf_counter()
                x = solve(b)
                t2 = time.perf_counter()
            except Exception as exc:   # a solver that fails is a result, not a crash
                row["error"] = f"{type(exc).__name__}: {exc}"
                continue
            row["factor"].append(t1 - t0)
            row["solve"].append(t2 - t1)
            row["stored"] = stored
            row["residual"] = float(np.linalg.norm(a @ x - b) / np.linalg.norm(b))
            if reference is None:      # the in-house solution of this repeat
                reference = x
                if first is None:
                    first = x
                # the same factorisation again: its rounding differs from run to run
                row["repeat_distance"] = max(row.get("repeat_distance", 0.0), float(
                    np.linalg.norm(x - first) / np.linalg.norm(first)))
            row["distance"] = float(np.linalg.norm(x - reference) / np.linalg.norm(reference))
    return list(rows.values())


def table(rows: list[dict], n: int, nnz: int) -> str:
    lines = [f"System: {n:,} unknowns, {nnz:,} stored entries (both triangles).", "",
             "| solver | factor (s, median) | solve (s) | factor entries | relative residual "
             "| distance from the in-house solution | failures |",
             "|---|---|---|---|---|---|---|"]
    spread = rows[0].get("repeat_distance") if rows else None
    for r in rows:
        f = f"{statistics.median(r['factor']):.2f}" if r["factor"] else "-"
        s = f"{statistics.median(r['solve']):.3f}" if r["solve"] else "-"
        stored = f"{r['stored']:,}" if r.get("stored", -1) >= 0 else "-"
        lines.append(f"| {r['solver']} | {f} | {s} | {stored} | "
                     f"{r.get('residual', float('nan')):.2e} | "
                     f"{r.get('distance', float('nan')):.2e} | {r['error'] or '-'} |")
    if spread is not None:
        lines += ["", f"The in-house solutions of the repeats differ from the first by up to "
                  f"{spread:.2e} (relative; each solver gets a fresh copy of the matrix)."]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="tsl-reference")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--work", type=Path, default=None, help="keep (and reuse) the survey here")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    work = args.work or Path(tempfile.mkdtemp(prefix="vgrav-solvers-"))
    survey = work / f"{args.scenario}-{args.seed}"
    from vgrav.pipeline.cli import main as cli

    if not (survey / "survey.toml").is_file():
        if cli(["-q", "simulate", args.scenario, str(survey), "--seed", str(args.seed),
                "--force"]) != 0:
            raise SystemExit(f"vgrav simulate {args.scenario} failed")
    a = capture_system(survey, work / "products")
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    rows = measure(a, args.repeat)
    print(f"{args.scenario} seed {args.seed}, {args.repeat} alternating repeats, load {load}")
    print(table(rows, a.shape[0], a.nnz))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
