"""The solver's reuse of the previous factor near convergence (``reuse_factor_fraction``).

A pose-graph loop (nonlinear in the headings) solved with and without the reuse: the same
solution, one factorisation fewer with it, and the decrease the previous factor predicts for
the reused step close to the decrease the step brings.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

import vgrav.pipeline.joint.solver as solver_module
from vgrav.pipeline.joint.solver import SolverConfig, solve


def _loop(n: int = 30, seed: int = 4):
    rng = np.random.default_rng(seed)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.05, 0.05, 0.02]))
    step = gtsam.Pose2(1.0, 0.0, 2 * np.pi / n)
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    pose = gtsam.Pose2()
    for k in range(n):
        noisy = gtsam.Pose2(*(np.array([step.x(), step.y(), step.theta()])
                              + rng.normal(size=3) * [0.05, 0.05, 0.02]))
        graph.add(gtsam.BetweenFactorPose2(k, (k + 1) % n, noisy, odo))
        if k + 1 < n:
            values.insert(k, pose)
            # a poor start: dead reckoning with a heading error growing along the loop
            pose = pose.compose(gtsam.Pose2(noisy.x(), noisy.y(), noisy.theta() + 0.03))
    values.insert(n - 1, pose)
    return graph, values


def _solve(fraction: float, monkeypatch, tolerance: float = 1e-3):
    graph, values = _loop()
    calls = []
    real = solver_module.ldl_factor

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(solver_module, "ldl_factor", counting)
    config = dataclasses.replace(SolverConfig(), reuse_factor_fraction=fraction,
                                 relative_tolerance=tolerance, absolute_tolerance=tolerance,
                                 max_iterations=50)
    result = solve(graph, [], values, lambda v: None, config=config)
    assert result.converged
    return result.values, len(calls), result


def test_reuse_gives_the_same_solution_with_fewer_factorisations(monkeypatch):
    _, n_full, res_full = _solve(0.0, monkeypatch)
    reused, n_reused, res_reused = _solve(1.0, monkeypatch)
    exact, _, res_exact = _solve(0.0, monkeypatch, tolerance=1e-14)
    assert n_reused < n_full
    # both stop within the tolerance of the optimum: the cost within the absolute tolerance
    # (1e-3), the poses within what that cost allows (sqrt(2e-3) of a 0.05 m sigma)
    for res in (res_full, res_reused):
        assert res.final_cost - res_exact.final_cost < 1e-3
    for k in range(30):
        a, b = exact.atPose2(k), reused.atPose2(k)
        assert np.allclose([a.x(), a.y(), a.theta()], [b.x(), b.y(), b.theta()], atol=3e-3)
    # the covariances still get a factor (the one before the reused step)
    assert res_reused.last_factor is not None


def test_predicted_decrease_matches_the_step(monkeypatch, caplog):
    caplog.set_level("INFO", logger="vgrav.pipeline.joint.solver")
    _solve(1.0, monkeypatch)
    reused = [r for r in caplog.records if "step with the previous factor" in r.getMessage()]
    assert reused, "no step was taken with the previous factor"
    # the iteration log line that follows carries the decrease the step brought
    lines = [r.getMessage() for r in caplog.records]
    i = lines.index(reused[-1].getMessage())
    predicted = float(lines[i].split("decrease of ")[1].split(",")[0])
    actual = float(lines[i + 1].split("(-")[1].split(")")[0])
    assert actual == pytest.approx(predicted, rel=0.5, abs=1e-9)
