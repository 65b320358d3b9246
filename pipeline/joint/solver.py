"""Gauss-Newton with step control, driven from Python.

Each iteration re-linearises the vectorised factor families in numpy, linearises the built-in
factors (IMU preintegration, priors) in C++, and solves the joint linear system. A step that
does not lower the total robust cost is halved until it does (a damped Gauss-Newton); robust
weights are refreshed at every linearisation (IRLS).

Linear solvers (``[solver] linear_solver``):

- ``"ldl"`` (default): the whitened Jacobian is assembled as a scipy sparse matrix
  (:mod:`vgrav.pipeline.joint.linear_system`, no Python callback per row) and the Jacobi-scaled
  normal equations are factorised by the compiled sparse L D L^T of
  :mod:`vgrav.pipeline.joint.sparse_ldl` on a METIS order computed once per solve. If a pivot is not
  positive the iteration falls back to GTSAM's QR.
- ``"cholesky"``, ``"qr"``, ``"auto"``: GTSAM's multifrontal elimination (COLAMD) of the graph
  with one ``CustomFactor`` per family row (``"auto"``: Cholesky, QR from the first failure on).

On tsl-reference one ``ldl`` iteration costs about 4-5 s (assembly 1-1.7, normal equations 1,
factorisation 1.6; 2026-12-24) against 10-13 s for GTSAM's QR. Near the solution a step is first
computed with the previous iteration's factor from the new gradient alone; if it predicts a
decrease below ``[solver] reuse_factor_fraction`` of the tolerance it is taken without new
normal equations or a factorisation (the convergence test is unchanged).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

from vgrav.factors.batch import FactorFamily
from vgrav.pipeline.joint.linear_system import (
    ColumnLayout,
    FactorisedSystem,
    LinearSystem,
    assemble,
    elimination_order,
    to_vector_values,
)
from vgrav.pipeline.joint.sparse_ldl import NotPositiveDefinite, inverse_permutation, ldl_factor

__all__ = ["SolveResult", "SolverConfig", "solve"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SolverConfig:
    """Convergence criteria (configuration ``[solver]``).

    Parameters
    ----------
    max_iterations : int
        Gauss-Newton iterations before the solve is declared not converged (exit 1). A
        survey converges in 5-10; a gap in the IMU during a turn, held only by the loose gap
        links, creeps for about 30 (tests/input/test_check_implies_run.py).
    relative_tolerance : float
        Stop when the cost decreases by less than this fraction. The default 1e-4 stops when
        an iteration lowers the cost (half chi-square) of an 8 h survey, about 7e4, by less
        than 7: a step of Mahalanobis length about 4 over 3.5e5 unknowns, far inside every
        variable's sigma; the robust reweighting makes the last iterations converge linearly
        (the decrease halves each time), and on tsl-reference 1e-5 cost three more iterations
        for map changes below 0.03 mGal.
    absolute_tolerance : float
        Stop when the cost decreases by less than this amount.
    max_step_halvings : int
        Step halvings tried before an iteration is declared failed.
    linear_solver : {"ldl", "auto", "cholesky", "qr"}
        Factorisation of the linearised system (see the module docstring).
    reuse_factor_fraction : float
        With ``ldl``: an iteration whose step, computed with the previous iteration's factor,
        lowers the cost by less than this fraction of the convergence tolerance takes that
        step without factorising again (near the solution: the normal equations and one
        factorisation, about 3 s, saved on an 8 h survey). 0 factorises at every iteration.
    """

    max_iterations: int = 50
    relative_tolerance: float = 1e-4
    absolute_tolerance: float = 1e-3
    max_step_halvings: int = 8
    linear_solver: str = "ldl"  # ldl | cholesky | qr | auto (GTSAM Cholesky, QR when it fails)
    reuse_factor_fraction: float = 0.25


@dataclass
class SolveResult:
    values: gtsam.Values
    converged: bool
    iterations: int
    initial_cost: float
    final_cost: float
    history: list[dict] = field(default_factory=list)
    message: str = ""
    #: an iteration found no step that lowered the cost (not merely out of iterations)
    failed: bool = False
    #: the factor families, updated (linearised) at ``values``
    families: list[FactorFamily] = field(default_factory=list)
    #: the fill-reducing elimination order of the scalar columns used by the solve
    order: np.ndarray | None = None
    #: what the last iteration's factorisation kept of its linear system (layout, order,
    #: gradient) and its L D L^T (at the values before the last, converged, step): the
    #: covariances reuse them instead of factorising again
    last_system: FactorisedSystem | None = None
    last_factor: object | None = None
    #: the values ``last_system`` was linearised at
    last_values: gtsam.Values | None = None

    def linearize(self, builtin: gtsam.NonlinearFactorGraph) -> LinearSystem:
        """The whole system (built-in plus vectorised rows) linearised at the solution.

        The result carries the solve's elimination order for the covariances
        (:func:`vgrav.pipeline.joint.covariance.selected_covariance`).
        """
        layout = ColumnLayout.from_values(self.values)
        system = assemble(builtin, self.families, self.values, layout)
        system.order = self.order
        return system


def _custom_graph(families: list[FactorFamily]) -> gtsam.NonlinearFactorGraph:
    custom = gtsam.NonlinearFactorGraph()
    for fam in families:
        for factor in fam.gtsam_factors():
            custom.add(factor)
    return custom


def _solve_gtsam(gfg: gtsam.GaussianFactorGraph, method: str) -> tuple[gtsam.VectorValues, str]:
    """Multifrontal elimination (COLAMD); QR when GTSAM's Cholesky gives up.

    GTSAM's partial Cholesky of a frontal block reports an indeterminate system when the
    binary exponents of the last two diagonal entries of its factor differ by 12 or more
    (``choleskyPartial``'s underconstrained check, GTSAM 4.x), not only for a non-positive
    pivot: the scale spread of a navigation-grade IMU (relative rotations known to 1e-7 rad,
    absolute heading to 1e-3, positions to metres) trips it although the system is determined.
    QR works on the Jacobian itself and has no such check.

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
        log.info("GTSAM's Cholesky reported an indeterminate system (its underconstrained "
                 "check on the factor's diagonal); eliminating with QR from now on")
        return gfg.eliminateMultifrontal(None, gtsam.EliminateQR).optimize(), "qr"


class _LdlStepper:
    """Gauss-Newton steps by the sparse L D L^T of the Jacobi-scaled normal equations."""

    def __init__(self, builtin, families, values, order=None, last_keys=()):
        self.builtin = builtin
        self.families = families
        self.layout = ColumnLayout.from_values(values)
        t0 = time.perf_counter()
        if order is not None and np.asarray(order).size == self.layout.n:
            self.order = np.asarray(order)
        else:
            self.order = elimination_order(builtin, families, self.layout,
                                           last_keys=last_keys)
            log.info("solve: METIS order of %d columns in %.2f s", self.layout.n,
                     time.perf_counter() - t0)
        self.inv = inverse_permutation(self.order)
        # the last keys' columns, if the order ends with them, are the normal equations'
        # dense block (LinearSystem.normal_equations)
        held = self.layout.held(last_keys)
        last = self.layout.columns(held) if held.size else np.zeros(0, np.int64)
        self.dense_last = (last.size if last.size and np.array_equal(self.order[-last.size:], last)
                           else 0)
        self.cache: dict = {}
        self.last: tuple | None = None
        #: the cost decrease the last convergence test predicted
        self.predicted: float | None = None

    def step(self, values, stop_below: float | None = None
             ) -> tuple[gtsam.VectorValues, bool]:
        """The Gauss-Newton step at ``values``, and whether the previous factor gave it.

        With ``stop_below``, the step is first computed with the previous iteration's factor;
        if it would lower the cost by less than ``stop_below`` (``g^T H^-1 g / 2``), it is
        returned as it is: that close to the solution the linearisation point and the robust
        weights have barely moved, a new factorisation would mostly confirm convergence, and
        the previous factor stays the one the covariances reuse.
        """
        system = assemble(self.builtin, self.families, values, self.layout, cache=self.cache)
        system.order = self.order
        g = None
        if stop_below is not None and self.last is not None:
            g = system.gradient()
            x = self.last[1].solve(g)
            self.predicted = 0.5 * float(g @ x)
            if self.predicted <= stop_below:
                # the new normal equations are not needed (1 s on an 8 h survey)
                return to_vector_values(x, self.layout), True
        self.last = None
        # the system's triplets are released as soon as J is formed from them, and J once H
        # is; the gradient J^T b comes with H (in the elimination order) unless computed above
        hess, g_order = system.normal_equations(self.inv, dense_last=self.dense_last,
                                                release=True)
        if g is None:
            g = g_order[self.inv]
        kept = system.factorised(g)  # what the factorisation keeps of the system
        del system, g_order
        factor = ldl_factor(hess, self.order, permuted=True)
        del hess
        self.last = (kept, factor, values)
        return to_vector_values(factor.solve(g), self.layout), False


def _cost(builtin: gtsam.NonlinearFactorGraph, families: list[FactorFamily], values, est):
    return builtin.error(values) + sum(f.error(est) for f in families)


def solve(builtin: gtsam.NonlinearFactorGraph, families: list[FactorFamily],
          values: gtsam.Values, to_estimate: Callable[[gtsam.Values], object], *,
          config: SolverConfig = SolverConfig(),
          progress: Callable[[int, float], None] | None = None,
          order: np.ndarray | None = None, last_keys: Sequence[int] = ()) -> SolveResult:
    """Minimise the total cost of ``builtin`` plus ``families`` starting from ``values``.

    Parameters
    ----------
    to_estimate : callable
        Converts GTSAM values to the numpy estimate the families evaluate.
    progress : callable, optional
        Called as ``progress(iteration, cost)`` after every iteration.
    order : ndarray, optional
        An elimination order of the scalar columns to use (an earlier solve's of the same
        variables); by default METIS computes one.
    last_keys : sequence of int, optional
        Variables the computed order eliminates last (the field block, whose Schur
        complement is then the trailing block of ``last_factor``).
    """
    if config.linear_solver not in ("ldl", "auto", "cholesky", "qr"):
        raise ValueError(f"unknown linear solver {config.linear_solver!r}")
    est = to_estimate(values)
    for fam in families:
        fam.update(est)
    cost = _cost(builtin, families, values, est)
    linear_solver = config.linear_solver
    ldl = (_LdlStepper(builtin, families, values, order, last_keys)
           if linear_solver == "ldl" else None)
    custom = None
    why = ""  # what the sparse L D L^T found, for the message if QR fails too
    result = SolveResult(values=values, converged=False, iterations=0, initial_cost=cost,
                         final_cost=cost, families=families)
    log.info("solve: %d built-in factors, %d vectorised rows in %d families, cost %.6g",
             builtin.size(), sum(f.size for f in families), len(families), cost)
    for it in range(1, config.max_iterations + 1):
        t0 = time.perf_counter()
        for fam in families:
            fam.update(est)
        t_lin = time.perf_counter() - t0
        delta = None
        reused = False
        if linear_solver == "ldl":
            # from the second iteration on, a step that the previous factor predicts to lower
            # the cost by well below the tolerance is taken without a new factorisation; the
            # convergence test is the same, on the decrease it brings
            stop_below = (config.reuse_factor_fraction * max(
                config.absolute_tolerance, config.relative_tolerance * cost)
                if it > 1 and config.reuse_factor_fraction > 0 else None)
            try:
                delta, reused = ldl.step(values, stop_below=stop_below)
                if reused:
                    log.info("iteration %d: step with the previous factor (it predicts a "
                             "decrease of %.3g, below %.3g)", it, ldl.predicted, stop_below)
            except NotPositiveDefinite as exc:
                log.warning("sparse L D L^T failed (%s); eliminating with GTSAM's QR from now "
                            "on", exc)
                linear_solver = "qr"
                why = f" ({exc})"
        if delta is None:
            if custom is None:
                custom = _custom_graph(families)
            gfg = builtin.linearize(values)
            gfg.push_back(custom.linearize(values))
            try:
                delta, linear_solver = _solve_gtsam(gfg, linear_solver)
            except RuntimeError as exc:  # GTSAM's QR too: a processing failure, no traceback
                if "Indeterminate" not in str(exc):
                    raise
                result.message = (f"iteration {it}: the linear system is indeterminate"
                                  f"{why}; stopping")
                log.warning(result.message)
                break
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
            if reused:  # a predicted decrease below the tolerance that rounding undid
                result.converged = True
                break
            result.message = (f"iteration {it}: no step lowered the cost "
                              f"({cost:.6g}); stopping")
            log.warning(result.message)
            result.failed = True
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
    result.order = ldl.order if ldl is not None else None
    if ldl is not None and linear_solver == "ldl" and ldl.last is not None:
        result.last_system, result.last_factor, result.last_values = ldl.last
    result.final_cost = cost
    if not result.converged and not result.message:
        result.message = f"not converged after {result.iterations} iterations"
    return result
