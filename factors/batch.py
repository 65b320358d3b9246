"""Vectorised factor families for GTSAM, linearised in numpy.

A Python ``CustomFactor`` inside GTSAM's C++ optimisers is slow (DESIGN.md: the cost grows with
custom factors x variables). vgrav therefore drives the Gauss-Newton loop itself: every family of
non-built-in factors (field, depth, DVL, GNSS, bias model, map prior...) is a
:class:`FactorFamily` whose residuals and Jacobians are computed for *all* its rows at once with
numpy, from the current estimate held in :class:`~vgrav.factors.state.Estimate` arrays. The
default solver takes the rows from there straight into one sparse whitened Jacobian
(:mod:`vgrav.pipeline.joint.linear_system`, beside GTSAM's linearisation of the built-in
factors) and factorises its normal equations itself (:mod:`vgrav.pipeline.joint.sparse_ldl`).
For GTSAM's own elimination (``[solver] linear_solver`` ``"qr"``, ``"cholesky"``, ``"auto"``)
and the QR fallback, a family hands GTSAM one ``CustomFactor`` per row whose callback only
returns the cached row (:meth:`FactorFamily.gtsam_factors`), so ``graph.linearize`` produces
the ``JacobianFactor`` s in C++.

Conventions
-----------
- Residuals are returned *whitened* (divided by their sigma, rotated where the noise is given in
  another frame): the GTSAM noise model of every row is ``Unit``.
- Jacobians are with respect to GTSAM's tangent spaces: ``Pose3`` as ``[d_theta (body), d_t
  (body)]`` with ``R <- R Exp(d_theta)``, ``t <- t + R d_t``; vector variables additively.
- Robust estimation is iteratively re-weighted least squares: the family scales residual and
  Jacobian rows by ``sqrt(w)`` with ``w`` from the chosen loss of the whitened residual norm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np

__all__ = ["FactorFamily", "Linearization", "RobustLoss", "pose_jacobian", "robust_weights",
           "skew", "stack_keys"]


@dataclass(frozen=True)
class RobustLoss:
    """Robust loss of a whitened residual norm ``r``.

    Parameters
    ----------
    kind : {"none", "huber", "cauchy"}
    k : float
        Tuning constant (in sigmas).
    reject : float
        Residual norm (in sigmas) above which a measurement is *counted* as rejected in the
        reports. Its weight is the loss's own (Huber keeps a small weight, Cauchy nearly none).
    """

    kind: str = "none"
    k: float = 1.345
    reject: float = 5.0

    def weights(self, r: np.ndarray) -> np.ndarray:
        return robust_weights(r, self)

    def rho(self, r: np.ndarray) -> np.ndarray:
        """Loss value; equals ``0.5 r**2`` for small ``r``."""
        r = np.abs(r)
        if self.kind == "none":
            return 0.5 * r**2
        if self.kind == "huber":
            return np.where(r <= self.k, 0.5 * r**2, self.k * r - 0.5 * self.k**2)
        if self.kind == "cauchy":
            return 0.5 * self.k**2 * np.log1p((r / self.k) ** 2)
        raise ValueError(f"unknown robust loss {self.kind!r}")


def robust_weights(r: np.ndarray, loss: RobustLoss) -> np.ndarray:
    """IRLS weights ``w(r) = rho'(r) / r`` of whitened residual norms ``r``."""
    r = np.abs(np.asarray(r, float))
    if loss.kind == "none":
        return np.ones_like(r)
    if loss.kind == "huber":
        return np.where(r <= loss.k, 1.0, loss.k / np.maximum(r, 1e-300))
    if loss.kind == "cauchy":
        return 1.0 / (1.0 + (r / loss.k) ** 2)
    raise ValueError(f"unknown robust loss {loss.kind!r}")


@dataclass
class Linearization:
    """Whitened residuals and Jacobians of every row of a family at one estimate.

    Attributes
    ----------
    residual : ndarray, shape (n, m)
    jacobians : list of ndarray, each (n, m, d_slot)
        One per key slot, in the order of the family's ``keys`` columns.
    """

    residual: np.ndarray
    jacobians: list[np.ndarray]


@dataclass
class FactorFamily:
    """A batch of factors of one kind, evaluated together.

    Parameters
    ----------
    name : str
        Family name used in logs and reports (e.g. ``"dvl"``).
    keys : ndarray of uint64, shape (n, n_slots)
        GTSAM keys of each row.
    evaluate : callable
        ``evaluate(estimate) -> Linearization`` (unweighted, whitened).
    loss : RobustLoss
        Robust loss applied to the whitened residual norm of each row.
    labels : ndarray, optional
        Per-row label (e.g. line id) for the rejection report.
    times : ndarray, optional
        Per-row time (s) for residual reports.
    sigma : ndarray (n, m), optional
        Per-row 1-sigma of each residual component in the sensor's unit (the whitening is
        diagonal): residuals in sensor units are the whitened ones times this.
    """

    name: str
    keys: np.ndarray
    evaluate: Callable[[object], Linearization]
    loss: RobustLoss = field(default_factory=RobustLoss)
    labels: np.ndarray | None = None
    times: np.ndarray | None = None
    sigma: np.ndarray | None = None
    _lin: Linearization | None = field(default=None, init=False, repr=False)
    _sqrt_w: np.ndarray | None = field(default=None, init=False, repr=False)

    @property
    def size(self) -> int:
        return int(self.keys.shape[0])

    def update(self, estimate) -> None:
        """Re-linearise every row at ``estimate`` and refresh the robust weights."""
        lin = self.evaluate(estimate)
        norm = np.linalg.norm(lin.residual, axis=1)
        self._sqrt_w = np.sqrt(self.loss.weights(norm))
        self._lin = lin

    def residual_norms(self, estimate=None) -> np.ndarray:
        """Whitened residual norm of each row (at ``estimate``, or at the last update)."""
        lin = self.evaluate(estimate) if estimate is not None else self._lin
        return np.linalg.norm(lin.residual, axis=1)

    def error(self, estimate) -> float:
        """Total robust cost of the family at ``estimate``."""
        return float(np.sum(self.loss.rho(self.residual_norms(estimate))))

    def residuals(self, estimate=None) -> np.ndarray:
        """Whitened residual components of each row, (n, m) (at ``estimate`` or the last update)."""
        lin = self.evaluate(estimate) if estimate is not None else self._lin
        return lin.residual

    def rejected(self, estimate=None) -> np.ndarray:
        """Mask of rows whose whitened residual exceeds the loss's reject threshold."""
        if self.loss.kind == "none":
            return np.zeros(self.size, bool)
        return self.residual_norms(estimate) > self.loss.reject

    def gtsam_factors(self) -> list[gtsam.CustomFactor]:
        """One GTSAM ``CustomFactor`` per row, returning the cached (weighted) linearisation.

        Call :meth:`update` before every ``graph.linearize``; the callbacks never evaluate
        anything themselves.
        """
        m = None
        factors = []
        for i in range(self.size):
            if m is None:
                m = self._row_dim()
            noise = gtsam.noiseModel.Unit.Create(m)
            factors.append(gtsam.CustomFactor(noise, [int(k) for k in self.keys[i]],
                                              self._callback(i)))
        return factors

    def _row_dim(self) -> int:
        if self._lin is None:
            raise RuntimeError(f"family {self.name}: update() before gtsam_factors()")
        return int(self._lin.residual.shape[1])

    def _callback(self, i: int):
        def cb(_this, _values, jacobians):
            s = self._sqrt_w[i]
            if jacobians is not None:
                for slot, jac in enumerate(self._lin.jacobians):
                    jacobians[slot] = s * jac[i]
            return s * self._lin.residual[i]

        return cb


def stack_keys(*columns: Sequence[int]) -> np.ndarray:
    """Stack key columns into an (n, n_slots) uint64 array."""
    return np.stack([np.asarray(c, dtype=np.uint64) for c in columns], axis=1)


def skew(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``[v]x`` of vectors ``v`` (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def pose_jacobian(d_point_d_theta: np.ndarray | None, d_point_d_t: np.ndarray | None,
                  n: int, m: int) -> np.ndarray:
    """Assemble an (n, m, 6) Jacobian w.r.t. a Pose3 tangent ``[d_theta, d_t]``."""
    jac = np.zeros((n, m, 6))
    if d_point_d_theta is not None:
        jac[:, :, :3] = d_point_d_theta
    if d_point_d_t is not None:
        jac[:, :, 3:] = d_point_d_t
    return jac
