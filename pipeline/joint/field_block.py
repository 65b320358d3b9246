"""The data's information on the field block: the Schur complement of the linearised graph.

At a solution the whitened system is linearised and its information matrix ``H = J^T J``
factorised by the sparse ``L D L^T`` of :mod:`vgrav.pipeline.joint.sparse_ldl` in the solve's
METIS order with the field's columns (sources ``q 0``, level ``l 0``) moved last. The trailing
block of that factor is the Schur complement ``H_S = H_qq - H_qn H_nn^-1 H_nq``: every other
variable (trajectory, biases, knots, sea level, DVL terms) eliminated. With ``g = J^T b`` the
gradient, ``g_S = g_q - H_qn H_nn^-1 g_n = H_S x_q`` with ``x = H^-1 g``.

The field's prior (built-in factors, zero mean, diagonal ``P``) is taken out, which leaves what
the data say about the field, linearised at the solution ``q_hat``::

    H_d = H_S - P,   eta = H_d q_hat + g_S + P q_hat

its cost in the field being ``1/2 q^T H_d q - eta^T q + const``. Two users: a campaign sums the
surveys' ``(H_d, eta)`` (:mod:`vgrav.pipeline.campaign`), and the field statistics maximise the
data's marginal likelihood under it (:mod:`vgrav.pipeline.joint.marginal_likelihood`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.field_sources import N_LEVEL
from vgrav.factors.state import L, Q
from vgrav.pipeline.joint.linear_system import LinearSystem
from vgrav.pipeline.joint.sparse_ldl import (
    LDLFactor,
    inverse_permutation,
    ldl_factor,
    trailing_block,
)

__all__ = ["FieldBlockInformation", "data_information", "field_columns", "schur_complement",
           "sigma_groups", "trailing_schur"]


@dataclass(frozen=True)
class FieldBlockInformation:
    """The data's information on (sources, level) at a solution.

    Attributes
    ----------
    info, eta : (n, n), (n,)
        ``H_d`` and ``eta`` (mGal and mGal/km units of the block).
    theta : (n,)
        The solution's field block.
    prior_sigma : (n,)
        The prior that was taken out.
    gradient : (n,)
        ``g_S``.
    """

    info: np.ndarray
    eta: np.ndarray
    theta: np.ndarray
    prior_sigma: np.ndarray
    gradient: np.ndarray


def schur_complement(system: LinearSystem, keep: np.ndarray, order: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``H_S`` and ``g_S`` of the normal equations of ``system`` on the columns ``keep``.

    Parameters
    ----------
    keep : (k,) int
        The columns kept (in the order of the result).
    order : (n,) int
        A fill-reducing elimination order of all columns; ``keep`` is moved to its end.
    """
    n = system.layout.n
    keep = np.asarray(keep, np.int64)
    is_keep = np.zeros(n, bool)
    is_keep[keep] = True
    order = np.asarray(order, np.int64)
    perm = np.r_[order[~is_keep[order]], keep]
    inv = inverse_permutation(perm)
    hess, grad = system.normal_equations(inv, dense_last=keep.size)
    fac = ldl_factor(hess, perm, permuted=True)
    return trailing_schur(fac, grad[inv], keep.size)


def trailing_schur(fac: LDLFactor, grad: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``H_S`` and ``g_S`` on the last ``k`` columns of ``fac``'s elimination order.

    Parameters
    ----------
    fac : LDLFactor
        ``L D L^T`` of the normal equations, the kept columns eliminated last.
    grad : (n,)
        ``g = J^T b`` in the original column order.
    """
    m = fac.n - k
    l_kk = trailing_block(fac.lp, fac.li, fac.lx, k)
    keep = fac.perm[m:]
    s = fac.scale[keep]
    h_s = ((l_kk * fac.d[m:]) @ l_kk.T) / np.outer(s, s)
    h_s = 0.5 * (h_s + h_s.T)
    x = fac.solve(grad)
    return h_s, h_s @ x[keep]


def sigma_groups(layer: np.ndarray, n_layer: int | None = None) -> list[np.ndarray]:
    """Indices in the field block (sources, level (3), regional gradient (5)) that each fitted
    sigma sets: one group per source layer (its sources), then the gradient's five. The
    level's sigma is fixed and sets none.

    Parameters
    ----------
    layer : (n_src,) int
        Layer index of each source.
    n_layer : int, optional
        Number of layers (default: the highest index plus one; a layer without sources gets
        an empty group).
    """
    layer = np.asarray(layer)
    n_src = layer.size
    if n_layer is None:
        n_layer = int(layer.max()) + 1 if n_src else 0
    groups = [np.flatnonzero(layer == i) for i in range(n_layer)]
    groups.append(n_src + 3 + np.arange(N_LEVEL - 3))
    return groups


def field_columns(system: LinearSystem) -> np.ndarray:
    """The sources' then the level's columns."""
    return system.layout.columns([int(Q(0)), int(L(0))])


def data_information(graph, result, fs, *, at_last_factor: bool = False
                     ) -> FieldBlockInformation:
    """The data's information on the field block of ``graph`` at ``result``'s values.

    ``fs`` is the graph's :class:`~vgrav.pipeline.joint.field_setup.FieldSetup` (the prior
    taken out is its sources' and level's). With ``at_last_factor``, and a solve whose order
    eliminated the field block last (``solve(..., last_keys=...)``), the information is that
    of the solve's last factorisation, at the values before its last step (``last_values``),
    instead of a new linearisation and factorisation at the solution: the same quadratic
    model of the cost where the last step was computed from it (``eta`` does not depend on the
    point a quadratic is expanded at; ``H_d`` moves only with the nonlinearity and the robust
    weights over that step)."""
    fac, system = result.last_factor, result.last_system
    cols = field_columns(system) if at_last_factor and fac is not None else None
    if cols is not None and np.array_equal(fac.perm[-cols.size:], cols):
        h_s, g_s = trailing_schur(fac, system.gradient(), cols.size)
        est = graph.to_estimate(result.last_values)
    else:
        system = result.linearize(graph.builtin)
        h_s, g_s = schur_complement(system, field_columns(system), result.order)
        est = graph.to_estimate(result.values)
    theta = np.r_[est.sources, est.level]
    prior_sigma = np.r_[fs.source_sigma, fs.config.level_prior_sigma()]
    p = 1.0 / prior_sigma**2
    info = h_s - np.diag(p)
    eta = info @ theta + g_s + p * theta
    return FieldBlockInformation(info=info, eta=eta, theta=theta, prior_sigma=prior_sigma,
                                 gradient=g_s)
