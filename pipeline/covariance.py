"""Marginal covariances of selected variables from the linearised system, in batches.

The whitened Jacobian of the solution's linearisation is taken from GTSAM as a sparse matrix;
the information matrix is Jacobi-scaled (``D H D`` with ``D = diag(H)^-1/2``: the variables
span many orders of magnitude, from rotations known to 1e-7 rad to map nodes known to 1 mGal)
and factorised once with SuperLU (minimum degree on A^T + A, symmetric mode, so that
``A = L D L^T``). Two queries use that one factorisation:

- the joint covariance of the map nodes: batched solves for blocks of unit vectors;
- the marginal blocks of every other requested variable (keyframe positions, bias epochs...):
  the selected inverse on the sparsity pattern of L (Takahashi et al. 1973; Erisman & Tinney
  1975), computed backwards column by column in a compiled loop, which costs about
  sum(column count^2) instead of one solve per variable.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import gtsam
import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["SelectedCovariance", "selected_covariance"]

log = logging.getLogger(__name__)


class SelectedCovariance:
    """Result of :func:`selected_covariance`.

    Attributes
    ----------
    joint : ndarray
        Joint covariance of the ``joint_keys`` (in their order, each key's dims consecutive).
    blocks : dict
        ``key -> covariance block`` of every ``block_keys`` entry.
    """

    def __init__(self, joint: np.ndarray, blocks: dict[int, np.ndarray]):
        self.joint = joint
        self.blocks = blocks


@numba.njit(cache=True)
def _find(indices, start, end, row):
    lo, hi = start, end
    while lo < hi:
        mid = (lo + hi) // 2
        if indices[mid] < row:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(cache=True)
def _entry(indptr, indices, zval, zdiag, a, b):
    if a == b:
        return zdiag[a]
    if a < b:
        a, b = b, a
    p = _find(indices, indptr[b], indptr[b + 1], a)
    if p < indptr[b + 1] and indices[p] == a:
        return zval[p]
    return np.nan


@numba.njit(cache=True)
def selected_inverse(n, indptr, indices, lval, d):
    """Entries of A^-1 on the pattern of L, for A = L D L^T (L unit lower, CSC, sorted).

    Returns the values on L's strict lower pattern (same layout as ``lval``) and the diagonal.
    The pattern of a Cholesky factor is chordal, so every entry the recursion needs is on it.
    """
    zval = np.zeros(lval.size)
    zdiag = np.zeros(n)
    for i in range(n - 1, -1, -1):
        s, e = indptr[i], indptr[i + 1]
        for a in range(s, e):
            j = indices[a]
            acc = 0.0
            for b in range(s, e):
                acc += lval[b] * _entry(indptr, indices, zval, zdiag, indices[b], j)
            zval[a] = -acc
        acc = 0.0
        for b in range(s, e):
            acc += lval[b] * zval[b]
        zdiag[i] = 1.0 / d[i] - acc
    return zval, zdiag


@numba.njit(cache=True)
def _gather(indptr, indices, zval, zdiag, pa, pb):
    out = np.empty(pa.size)
    for t in range(pa.size):
        out[t] = _entry(indptr, indices, zval, zdiag, pa[t], pb[t])
    return out


def _layout(values: gtsam.Values) -> tuple[dict[int, int], dict[int, int], int]:
    zero = values.zeroVectors()
    keys = sorted(int(k) for k in values.keys())
    offset, dims, col = {}, {}, 0
    for k in keys:
        d = zero.at(k).size
        offset[k], dims[k] = col, d
        col += d
    return offset, dims, col


def selected_covariance(gfg: gtsam.GaussianFactorGraph, values: gtsam.Values,
                        joint_keys: Sequence[int], block_keys: Sequence[int], *,
                        batch: int = 1024) -> SelectedCovariance:
    """Joint covariance of ``joint_keys`` and marginal blocks of ``block_keys``.

    ``block_keys`` entries are keys or ``(key, slice)`` pairs selecting some of the key's
    tangent dimensions (e.g. the translation of a pose: ``slice(3, 6)``).

    Parameters
    ----------
    gfg : GaussianFactorGraph
        Linearisation at the solution (whitened, so ``A^T A`` is the information matrix).
    values : Values
        The solution (for the variables' dimensions).
    """
    offset, dims, n = _layout(values)
    trip = gfg.sparseJacobian_()
    rows = trip[0].astype(np.int64) - 1
    cols = trip[1].astype(np.int64) - 1
    keep = cols < n  # the last column holds the right-hand side b
    jac = sp.csc_matrix((trip[2][keep], (rows[keep], cols[keep])),
                        shape=(int(rows.max()) + 1, n))
    info = (jac.T @ jac).tocsc()
    diag = info.diagonal()
    if np.any(diag <= 0):
        raise RuntimeError("a variable has no information: the system is indeterminate")
    scale = 1.0 / np.sqrt(diag)
    scaled = sp.diags(scale) @ info @ sp.diags(scale)
    # symmetric matrix: a minimum-degree ordering on A^T + A keeps the fill low
    lu = spla.splu(scaled.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})

    def idx(key):
        return np.arange(offset[key], offset[key] + dims[key])

    joint_idx = np.concatenate([idx(int(k)) for k in joint_keys]) if len(joint_keys) else (
        np.zeros(0, int))
    joint = np.zeros((joint_idx.size, joint_idx.size))
    for start in range(0, joint_idx.size, batch):
        cols_b = joint_idx[start:start + batch]
        rhs = np.zeros((n, cols_b.size))
        rhs[cols_b, np.arange(cols_b.size)] = 1.0
        # Sigma[:, j] = D (DHD)^-1 D e_j
        sol = lu.solve(rhs * scale[:, None]) * scale[:, None]
        joint[:, start:start + cols_b.size] = sol[joint_idx]

    block_list = [(int(b[0]), b[1]) if isinstance(b, tuple) else (int(b), slice(None))
                  for b in block_keys]
    blocks = {}
    if block_list:
        low = sp.tril(lu.L, -1).tocsc()
        low.sort_indices()
        indptr = low.indptr.astype(np.int64)
        indices = low.indices.astype(np.int64)
        zval, zdiag = selected_inverse(n, indptr, indices, low.data, lu.U.diagonal())
        perm = lu.perm_c  # original index q sits at position perm[q] of the factor
        sel = [idx(k)[sl] for k, sl in block_list]
        rows = np.concatenate([np.repeat(ii, ii.size) for ii in sel])
        cols = np.concatenate([np.tile(ii, ii.size) for ii in sel])
        vals = _gather(indptr, indices, zval, zdiag, perm[rows].astype(np.int64),
                       perm[cols].astype(np.int64)) * scale[rows] * scale[cols]
        pos = 0
        off_pattern = []
        for (k, _), ii in zip(block_list, sel, strict=True):
            m = ii.size * ii.size
            blocks[k] = vals[pos:pos + m].reshape(ii.size, ii.size)
            pos += m
            if np.isnan(blocks[k]).any():
                off_pattern.append((k, ii))
        # Entries outside the factor's pattern (a variable whose information block is not
        # dense, e.g. diagonal): their columns by solves, usually a handful.
        for k, ii in off_pattern:
            rhs = np.zeros((n, ii.size))
            rhs[ii, np.arange(ii.size)] = 1.0
            sol = lu.solve(rhs * scale[:, None]) * scale[:, None]
            blocks[k] = 0.5 * (sol[ii] + sol[ii].T)
        if off_pattern:
            log.debug("covariance: %d blocks off the factor pattern solved directly",
                      len(off_pattern))
    joint = 0.5 * (joint + joint.T)
    log.info("covariance: %d variables; joint block of %d, %d marginal blocks; factor nnz %d",
             n, joint_idx.size, len(block_list), lu.L.nnz + lu.U.nnz)
    return SelectedCovariance(joint=joint, blocks=blocks)
