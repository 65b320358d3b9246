"""Analysis: the information limit on the map's dg set by the accelerometer-bias random walk.

A gravimeter's vertical accelerometer bias and the gravity disturbance enter a line's data as a
sum. Only two things tell them apart: gravity ties (absolute) and repeated visits of the same
place at other times (crossovers, relative). This script computes, for a scenario's real
mission plan (the simulator's own trajectory planner), the posterior sigma of the map dg by
generalised least squares on a reduced model that keeps only what carries information on the
level, independently of the joint graph's code:

- the vertical bias, one value per ``--dt`` (the joint graph's 60 s bias epoch): initial
  ``accel_bias_sigma``, random walk ``accel_bias_random_walk``, linear drift with prior
  ``accel_bias_drift`` (the scenario's own figures);
- the disturbance at the map nodes (``products.grid_spacing``), bilinear as in the graph, with
  the graph's weak absolute prior and first-difference smoothness prior ([graph] defaults);
- one observation per step while the vehicle is inside the grid within
  ``[map].depth_tolerance`` of the survey depth (as the graph): field + bias + drift x t,
  white noise from ``accel_vrw`` and the graph's sub-grid field sigma
  (``[graph].field_sigma_enu`` up, per 1 s interval), both averaged over the step;
- the gravity ties: the mean bias over each tie window to ``gravity_ties.sigma``.

Everything else (kinematic acceleration from depth and DVL, attitude, deflections) is taken as
known. The result is the rms of the node sigmas over the nodes within one grid spacing of a tack
("covered", as ``vgrav evaluate``) and over those within half a spacing ("on the tacks"; with
tacks two spacings apart, every other column of covered nodes lies between tacks, where only the
smoothness prior reaches), for the bundled plan and for plan and sensor variants.

Measured agreement with the joint graph's own posterior: tsl-reference 1.43 here against the
graph's 1.22 mGal (the graph is 15 % tighter: information the reduced model leaves out, or
overconfidence; its errors are 1.41 mGal, z 1.30), demo 0.92 against 1.01 mGal.
Usage::

    .venv/bin/python benchmarks/bench_dg_bound.py                     # table -> docs/benchmarks.md
    .venv/bin/python benchmarks/bench_dg_bound.py --scenario demo --no-write
    .venv/bin/python benchmarks/bench_dg_bound.py --products /tmp/x/products   # graph's sigmas

``--products`` adds the joint graph's own posterior dg sigma (map.csv, covered nodes) of a run
of the same scenario, as the check that the reduced model and the full graph agree.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from docs_section import DOC, replace_section

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## dg information bound"

#: (label, {section: {key: value}}) variants of the scenario, evaluated in this order
VARIANTS = (
    ("bundled plan and sensors", {}),
    ("tie lines first", {"lines": {"order": "ties-first"}}),
    ("four tie lines (700 m)", {"lines": {"tie_count": 4, "tie_spacing": 700.0}}),
    ("surface after every 6 tacks", {"surfacing": {"every_tacks": 6}}),
    ("vertical speed 1.0 m/s", {"motion": {"vertical_speed": 1.0}}),
    ("bias random walk 1.0 mGal/sqrt(h)", {"imu": {"accel_bias_random_walk": 1.0}}),
    ("bias random walk 0.7 mGal/sqrt(h)", {"imu": {"accel_bias_random_walk": 0.7}}),
    ("bias random walk 0.5 mGal/sqrt(h)", {"imu": {"accel_bias_random_walk": 0.5}}),
)


def _variant(sc, changes: dict):
    for section, values in changes.items():
        sc = dataclasses.replace(sc, **{section: dataclasses.replace(getattr(sc, section),
                                                                     **values)})
    return sc


def dg_bound(sc, *, dt: float = 60.0, field_sigma_up: float | None = None,
             sigma_abs: float | None = None, sigma_diff: float | None = None) -> dict:
    """Posterior dg sigma of the reduced model (see the module docstring).

    Parameters
    ----------
    sc : Scenario
        The scenario (plan, sensor figures, grid spacing).
    dt : float
        Bias step and observation averaging time (s).
    field_sigma_up : float, optional
        Sub-grid field noise of one 1 s interval (mGal); default the graph's
        ``[graph].field_sigma_enu`` up.
    sigma_abs, sigma_diff : float, optional
        Absolute and first-difference map priors (mGal); default the graph's
        ``map_sigma_abs`` and ``map_sigma_diff`` (up).

    Returns
    -------
    dict
        ``rms_sigma`` and ``rms_sigma_on_tacks`` (mGal), ``n_covered``, ``hours``,
        ``line_km``.
    """
    from vgrav.factors.earth.geodesy import product_crs
    from vgrav.factors.grid import MapGrid
    from vgrav.pipeline.config import MapConfig
    from vgrav.pipeline.joint.graph import GraphConfig
    from vgrav.surveys.trajectory import build_trajectory

    graph, map_cfg = GraphConfig(), MapConfig()
    field_sigma_up = graph.field_sigma_enu[2] * 1e5 if field_sigma_up is None else field_sigma_up
    sigma_abs = graph.map_sigma_abs[2] if sigma_abs is None else sigma_abs
    sigma_diff = graph.map_sigma_diff[2] if sigma_diff is None else sigma_diff
    traj = build_trajectory(sc, np.random.default_rng(0))
    imu = sc.imu
    ssh = sc.scenario.sea_surface_height
    t = np.arange(0.0, traj.duration - dt / 2, dt) + dt / 2
    truth = traj.truth(t)
    # as the graph: every interval inside the grid within [map].depth_tolerance of the survey
    # depth observes the map (tacks, ties, turns and the transits at depth)
    on_line = np.abs(ssh - truth["h"] - sc.motion.depth) <= map_cfg.depth_tolerance
    # the product grid exactly as the run builds it: the CRS of the tack centre, aligned to the
    # spacing, covering the tack states (1 s keyframes) plus the run's default margin
    t_tack = np.concatenate([np.arange(p.t_start, p.t_end, 1.0) for p in traj.phases
                             if p.kind == "tack"])
    tack = traj.truth(t_tack)
    crs = product_crs(sc.products.crs, float(np.mean(tack["lon"])), float(np.mean(tack["lat"])))
    x_t, y_t = MapGrid(crs, 0.0, 0.0, 1.0, 2, 2).to_xy(tack["lon"], tack["lat"])
    grid = MapGrid.covering(crs, x_t, y_t, spacing=sc.products.grid_spacing,
                            margin=map_cfg.margin)
    weights = grid.bilinear(*grid.to_xy(truth["lon"], truth["lat"]))
    on_line &= weights.inside
    nn = grid.n_nodes
    nb = t.size
    i_drift, i_node = nb, nb + 1
    rows, cols, vals, sig = [], [], [], []

    def add(c, v, s):
        r = len(sig)
        rows.extend([r] * len(c))
        cols.extend(c)
        vals.extend(v)
        sig.append(s)

    add([0], [1.0], max(imu.accel_bias_sigma, 1e-6))
    add([i_drift], [1.0], max(imu.accel_bias_drift, 1e-6))           # mGal/h
    for j in range(nn):
        add([i_node + j], [1.0], sigma_abs)
    q = imu.accel_bias_random_walk * math.sqrt(dt / 3600.0)
    for k in range(nb - 1):
        add([k, k + 1], [-1.0, 1.0], max(q, 1e-9))
    s_obs = math.hypot(imu.accel_vrw, field_sigma_up) / math.sqrt(dt)
    for k in np.flatnonzero(on_line):
        add([k, i_drift, *(i_node + weights.nodes[k]).tolist()],
            [1.0, t[k] / 3600.0, *weights.weights[k].tolist()], s_obs)
    for a, b in traj.ties:
        k = np.flatnonzero((t >= a) & (t < b))
        if k.size == 0:
            k = np.array([int(np.argmin(np.abs(t - 0.5 * (a + b))))])
        add([*k.tolist(), i_drift], [1.0 / k.size] * k.size + [float(t[k].mean() / 3600.0)],
            sc.gravity_ties.sigma)
    for iy in range(grid.ny):
        for ix in range(grid.nx):
            j = iy * grid.nx + ix
            if ix + 1 < grid.nx:
                add([i_node + j, i_node + j + 1], [1.0, -1.0], sigma_diff)
            if iy + 1 < grid.ny:
                add([i_node + j, i_node + j + grid.nx], [1.0, -1.0], sigma_diff)
    w = 1.0 / np.asarray(sig)
    a_mat = sp.csr_matrix((vals, (rows, cols)), shape=(len(sig), nb + 1 + nn))
    a_mat = sp.diags(w) @ a_mat
    info = (a_mat.T @ a_mat).tocsc()
    # node marginals: solve for the node columns of the inverse only
    lu = spla.splu(info)
    rhs = np.zeros((nb + 1 + nn, nn))
    rhs[i_node + np.arange(nn), np.arange(nn)] = 1.0
    cov_nodes = lu.solve(rhs)[i_node:, :]
    sigma = np.sqrt(np.diag(cov_nodes))
    covered, on_tacks = _near_tacks(grid, x_t, y_t)
    return {"rms_sigma": float(np.sqrt(np.mean(sigma[covered] ** 2))),
            "rms_sigma_on_tacks": float(np.sqrt(np.mean(sigma[on_tacks] ** 2))),
            "n_covered": int(covered.sum()), "hours": traj.duration / 3600.0,
            "line_km": sum(ln.length for ln in traj.lines) / 1000.0}


def _near_tacks(grid, x_t, y_t) -> tuple[np.ndarray, np.ndarray]:
    """Flat masks of the nodes within one grid spacing of a tack state (``vgrav evaluate``'s
    "covered") and within half a spacing ("on the tacks": without the nodes between tacks more
    than one spacing apart, which only the map's smoothness prior reaches)."""
    from vgrav.pipeline.evaluation.metrics import nodes_near

    return (nodes_near(grid, x_t, y_t, grid.spacing),
            nodes_near(grid, x_t, y_t, 0.5 * grid.spacing))


def graph_sigma(products: Path) -> tuple[float, float]:
    """rms of map.csv's dg_sigma over the covered nodes and those on the tacks (constrained
    nodes, the run's own tack states, as ``vgrav evaluate``), mGal."""
    import pandas as pd

    from vgrav.pipeline.evaluation.metrics import cover_states
    from vgrav.pipeline.products.reader import read_products

    prod = read_products(products)
    survey = products.parent
    lines = pd.read_csv(survey / "lines.csv") if (survey / "lines.csv").exists() else None
    states, _ = cover_states(prod, lines)
    tr = prod.track
    states &= np.isfinite(tr["lat"].to_numpy(float))
    grid = prod.map.grid
    x, y = grid.to_xy(tr["lon"].to_numpy(float)[states], tr["lat"].to_numpy(float)[states])
    covered, on_tacks = _near_tacks(grid, x, y)
    constrained = prod.map.constrained.ravel()
    sigma = prod.map.dg_sigma.ravel()
    return (float(np.sqrt(np.mean(sigma[covered & constrained] ** 2))),
            float(np.sqrt(np.mean(sigma[on_tacks & constrained] ** 2))))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="tsl-reference")
    parser.add_argument("--dt", type=float, default=60.0)
    parser.add_argument("--products", type=Path, default=None,
                        help="products folder of a run of the scenario (with evaluation.json)")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from vgrav.surveys.scenario import resolve_scenario

    base = resolve_scenario(args.scenario)
    t0 = time.perf_counter()
    lines = [f"Scenario `{args.scenario}`; reduced-model posterior sigma of the map dg, rms "
             "over the covered nodes and over those on the tacks (`python "
             "benchmarks/bench_dg_bound.py"
             + ("" if args.scenario == "tsl-reference" else f" --scenario {args.scenario}")
             + "`, method in its docstring).", "",
             "| variant | hours | km of lines | covered nodes | dg sigma, covered (mGal) | "
             "on the tacks (mGal) |", "|---|---|---|---|---|---|"]
    for label, changes in VARIANTS:
        r = dg_bound(_variant(base, changes), dt=args.dt)
        lines.append(f"| {label} | {r['hours']:.2f} | {r['line_km']:.1f} | {r['n_covered']} | "
                     f"{r['rms_sigma']:.2f} | {r['rms_sigma_on_tacks']:.2f} |")
        print(lines[-1], flush=True)
    if args.products is not None:
        g_cov, g_tacks = graph_sigma(args.products)
        lines += ["", "The joint graph's own posterior on a run of the bundled plan "
                      "(`vgrav simulate SCENARIO X && vgrav run X`, then `--products "
                      f"X/products`): {g_cov:.2f} mGal rms over the covered nodes, "
                      f"{g_tacks:.2f} on the tacks."]
        print(lines[-1])
    lines.append("")
    lines.append(f"({time.perf_counter() - t0:.0f} s.)")
    if not args.no_write:
        replace_section(f"{SECTION}\n\n" + "\n".join(lines), SECTION)
        print(f"written to {DOC} ({SECTION})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
