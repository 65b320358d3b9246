"""Gauss-Newton with step control, driven from Python over GTSAM's linear algebra.

Each iteration re-linearises the vectorised factor families in numpy (their GTSAM
``CustomFactor`` rows only return cached blocks), linearises the built-in factors (IMU
preintegration, priors) in C++, and solves the joint linear system with GTSAM's multifrontal
Cholesky on a COLAMD ordering. A step that does not lower the total robust cost is halved until
it does (a damped Gauss-Newton); robust weights are refreshed at every linearisation (IRLS).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam

from vgrav.factors.batch import FactorFamily

__all__ = ["SolveResult", "SolverConfig", "solve"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SolverConfig:
    """Convergence criteria (configuration ``[solver]``).

    Parameters
    ----------
    max_iterations : int
    relative_tolerance : float
        Stop when the cost decreases by less than this fraction.
    absolute_tolerance : float
        Stop when the cost decreases by less than this amount.
    max_step_halvings : int
        Step halvings tried before an iteration is declared failed.
    linear_solver : {"auto", "cholesky", "qr"}
        Elimination of the linearised system (multifrontal, COLAMD ordering).
    """

    max_iterations: int = 20
    relative_tolerance: float = 1e-5
    absolute_tolerance: float = 1e-3
    max_step_halvings: int = 8
    linear_solver: str = "auto"  # cholesky | qr | auto (Cholesky, QR when it fails)


@dataclass
class SolveResult:
    values: gtsam.Values
    converged: bool
    iterations: int
    initial_cost: float
    final_cost: float
    history: list[dict] = field(default_factory=list)
    message: str = ""
    #: the families' CustomFactor rows (cached linearisation at ``values``), for covariances
    custom: gtsam.NonlinearFactorGraph | None = None

    def linearize(self, builtin: gtsam.NonlinearFactorGraph) -> gtsam.GaussianFactorGraph:
        """The whole system linearised at the solution (built-in plus vectorised rows)."""
        gfg = builtin.linearize(self.values)
        gfg.push_back(self.custom.linearize(self.values))
        return gfg


def _solve_linear(gfg: gtsam.GaussianFactorGraph, method: str) -> tuple[gtsam.VectorValues, str]:
    """Multifrontal elimination (COLAMD); QR when Cholesky meets a near-singular pivot.

    GTSAM's Cholesky works on the information matrix, squaring the condition number of the
    whitened Jacobian; QR works on the Jacobian itself and survives the scale spread of a
    navigation-grade IMU (relative rotations known to 1e-7 rad, absolute heading to 1e-3).

    Returns the solution and the method to use from now on (``auto`` turns into ``qr`` after
    the first failure, so that later iterations do not try Cholesky again).
    """
    if method == "qr":
        return gfg.eliminateMultifrontal(None, gtsam.EliminateQR).optimize(), method
    try:
        return gfg.optimize(), method
    except RuntimeError as exc:
        if "Indeterminate" not in str(exc) or method != "auto":
            raise
        log.info("Cholesky met a near-singular pivot; eliminating with QR from now on")
        return gfg.eliminateMultifrontal(None, gtsam.EliminateQR).optimize(), "qr"


def _cost(builtin: gtsam.NonlinearFactorGraph, families: list[FactorFamily], values, est):
    return builtin.error(values) + sum(f.error(est) for f in families)


def solve(builtin: gtsam.NonlinearFactorGraph, families: list[FactorFamily],
          values: gtsam.Values, to_estimate: Callable[[gtsam.Values], object], *,
          config: SolverConfig = SolverConfig(),
          progress: Callable[[int, float], None] | None = None) -> SolveResult:
    """Minimise the total cost of ``builtin`` plus ``families`` starting from ``values``.

    Parameters
    ----------
    to_estimate : callable
        Converts GTSAM values to the numpy estimate the families evaluate.
    progress : callable, optional
        Called as ``progress(iteration, cost)`` after every iteration.
    """
    custom = gtsam.NonlinearFactorGraph()
    est = to_estimate(values)
    for fam in families:
        fam.update(est)
        for factor in fam.gtsam_factors():
            custom.add(factor)
    cost = _cost(builtin, families, values, est)
    linear_solver = config.linear_solver
    result = SolveResult(values=values, converged=False, iterations=0, initial_cost=cost,
                         final_cost=cost)
    log.info("solve: %d built-in factors, %d vectorised rows in %d families, cost %.6g",
             builtin.size(), custom.size(), len(families), cost)
    for it in range(1, config.max_iterations + 1):
        t0 = time.perf_counter()
        for fam in families:
            fam.update(est)
        gfg = builtin.linearize(values)
        gfg.push_back(custom.linearize(values))
        t_lin = time.perf_counter() - t0
        delta, linear_solver = _solve_linear(gfg, linear_solver)
        t_solve = time.perf_counter() - t0 - t_lin
        step = 1.0
        for _ in range(config.max_step_halvings + 1):
            trial = values.retract(delta if step == 1.0 else delta.scale(step))
            trial_est = to_estimate(trial)
            trial_cost = _cost(builtin, families, trial, trial_est)
            if trial_cost <= cost:
                break
            step *= 0.5
        else:
            result.message = (f"iteration {it}: no step lowered the cost "
                              f"({cost:.6g}); stopping")
            log.warning(result.message)
            break
        decrease = cost - trial_cost
        values, est, cost = trial, trial_est, trial_cost
        result.history.append({"iteration": it, "cost": cost, "step": step,
                               "linearize_s": t_lin, "solve_s": t_solve,
                               "delta_norm": float(delta.norm()) * step})
        log.info("iteration %d: cost %.6g (-%.3g), step %.3g, |delta| %.3g, "
                 "linearize %.2f s, solve %.2f s", it, cost, decrease, step,
                 delta.norm() * step, t_lin, t_solve)
        if progress is not None:
            progress(it, cost)
        result.iterations = it
        if decrease <= config.absolute_tolerance or decrease <= config.relative_tolerance * cost:
            result.converged = True
            break
    for fam in families:
        fam.update(est)
    result.values = values
    result.custom = custom
    result.final_cost = cost
    if not result.converged and not result.message:
        result.message = f"not converged after {result.iterations} iterations"
    return result
