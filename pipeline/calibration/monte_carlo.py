"""Monte Carlo of the whole fixture calibration: simulate the readings, calibrate, collect the
errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.pipeline.calibration.estimator import estimate_block
from vgrav.surveys.fixture_model import (
    BlockParameters,
    FixtureDesign,
    FixtureErrors,
    simulate_readings,
)

__all__ = ["MonteCarloResult", "monte_carlo"]

@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Errors of the full procedure over trials: arrays (trials, M).

    ``bias`` (input units), ``scale`` (relative), ``align`` (rad, angle between the estimated and
    the true axis), ``nonlinearity``, and the pooled 95th percentiles of their absolute values.
    """

    bias: np.ndarray
    scale: np.ndarray
    align: np.ndarray
    nonlinearity: np.ndarray
    params: np.ndarray

    def p95(self, name: str) -> float:
        return float(np.quantile(np.abs(getattr(self, name)), 0.95))


def monte_carlo(design: FixtureDesign, truth: BlockParameters, errors: FixtureErrors, *,
                n_trials: int, rng: np.random.Generator, nonlinearity: bool = True,
                weighting: str = "ls") -> MonteCarloResult:
    """Simulate and calibrate ``n_trials`` times; collect the estimation errors."""
    axis_true = truth.axes
    bias, scale, align, nonlin, params = [], [], [], [], []
    for _ in range(n_trials):
        u0, u180, _ = simulate_readings(design, truth, errors, rng)
        est = estimate_block(design, u0, u180, nonlinearity=nonlinearity, weighting=weighting,
                             errors=errors if weighting == "wls" else None)
        p = est.params
        bias.append(p.bias - truth.bias)
        scale.append(p.scale / truth.scale - 1.0)
        cross = np.linalg.norm(np.cross(p.axes, axis_true), axis=1)
        dot = np.sum(p.axes * axis_true, axis=1)
        align.append(np.arctan2(cross, dot))
        nonlin.append(p.nonlinearity - truth.nonlinearity)
        params.append(np.column_stack([p.scale, est.axes_fixture, p.bias, p.nonlinearity]))
    return MonteCarloResult(bias=np.array(bias), scale=np.array(scale), align=np.array(align),
                            nonlinearity=np.array(nonlin), params=np.array(params))
