"""Information on the field from elsewhere, as one linear factor: a campaign's other surveys.

A campaign (:mod:`vgrav.pipeline.campaign`) sums each survey's information on the field's
sources and level. To update one survey's trajectory and sensors from the merged map
(back-substitution), that survey's graph is solved again with the *other* surveys'
information ``(H, eta)`` added as the cost ``1/2 x^T H x - eta^T x`` on ``x = [sources;
level]``. ``H`` is symmetric positive semi-definite; with its eigen-decomposition
``H = V diag(lam) V^T`` restricted to the eigenvalues above ``rel_tol * max(lam)``, the factor
is the whitened linear row block::

    r = R x - y,    R = diag(sqrt(lam)) V^T,    y = diag(1 / sqrt(lam)) V^T eta

whose ``1/2 |r|^2`` equals the cost up to a constant (``eta`` projected on the range of ``H``;
the dropped directions carry no information). The rows are linear, so the Jacobians are
exact and constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import L, Q

__all__ = ["FieldInformation", "field_information_family"]


@dataclass(frozen=True)
class FieldInformation:
    """The square-root form of an information ``(H, eta)`` on ``[sources; level]``.

    Attributes
    ----------
    root : (k, n)
        ``R`` (k eigenvalues kept of n).
    target : (k,)
        ``y``.
    dropped_negative : float
        The largest negative eigenvalue dropped, relative to the largest (round-off of a sum
        of Schur complements; 0 if none).
    """

    root: np.ndarray
    target: np.ndarray
    dropped_negative: float

    @classmethod
    def from_information(cls, info: np.ndarray, eta: np.ndarray, *,
                         rel_tol: float = 1e-12) -> FieldInformation:
        info = 0.5 * (np.asarray(info, float) + np.asarray(info, float).T)
        lam, vec = np.linalg.eigh(info)
        top = float(lam.max()) if lam.size else 0.0
        if top <= 0.0:
            n = info.shape[0]
            return cls(root=np.zeros((0, n)), target=np.zeros(0), dropped_negative=0.0)
        keep = lam > rel_tol * top
        neg = float(-lam.min() / top) if lam.min() < 0 else 0.0
        sq = np.sqrt(lam[keep])
        root = sq[:, None] * vec[:, keep].T
        target = (vec[:, keep].T @ np.asarray(eta, float)) / sq
        return cls(root=root, target=target, dropped_negative=neg)

    @property
    def information(self) -> np.ndarray:
        """``R^T R``: the information actually added."""
        return self.root.T @ self.root

    @property
    def vector(self) -> np.ndarray:
        """``R^T y``: the information vector actually added."""
        return self.root.T @ self.target


def field_information_family(fi: FieldInformation, n_src: int, *,
                             name: str = "campaign_information") -> FactorFamily:
    """One row block ``r = R [sources; level] - y`` on the keys ``q0, l0``."""
    root, target = fi.root, fi.target
    j_q = root[None, :, :n_src]
    j_l = root[None, :, n_src:]

    def evaluate(est) -> Linearization:
        x = np.r_[est.sources, est.level]
        return Linearization(residual=(root @ x - target)[None], jacobians=[j_q, j_l])

    return FactorFamily(name=name, keys=stack_keys([Q(0)], [L(0)]), evaluate=evaluate)
