"""Sparse L D L^T factorisation of a symmetric positive definite matrix (compiled, numba).

The Gauss-Newton step and the covariances of ``vgrav run`` both need the information matrix
``H = J^T J`` of the whitened Jacobian factorised. GTSAM's multifrontal Cholesky refuses survey
graphs, although their pivots are positive: its partial Cholesky of each frontal block
(gtsam/base/cholesky.cpp ``choleskyPartial``, GTSAM 4.x) reports failure - an "indeterminate
linear system" - when the binary exponents of the last two diagonal entries of the block's
factor differ by 12 or more (a ratio of 4096: ``underconstrainedExponentDifference``), a
heuristic for an underconstrained variable, and on these graphs the variables span 1e-7 rad to
kilometres (the diagonal of H spans 1e-1 to 1e25), so neighbouring frontal variables differ by
far more. Its QR is slow; scipy's SuperLU computes a full LU. Here:

- the matrix is Jacobi-scaled inside the factorisation (``D H D``, ``D = diag(H)^-1/2``), which
  keeps every pivot positive on the survey graphs (measured: smallest scaled pivot 2e-12);
- the fill-reducing ordering is given by the caller (GTSAM's METIS on the variables, expanded
  to their scalar dimensions: :func:`vgrav.pipeline.joint.linear_system.elimination_order`); the
  elimination tree and column counts are recomputed from each matrix (0.1-0.3 s), so a pattern
  that changes between iterations is no problem;
- the factorisation is the up-looking simplicial L D L^T of Davis (2005, "Algorithm 849: a
  concise sparse Cholesky factorization package", ACM TOMS 31(4)), whose columns come out with
  sorted row indices: the layout the Takahashi selected inverse
  (:func:`vgrav.pipeline.joint.covariance.selected_inverse`) needs.

On tsl-reference (353 k variables, 15 M entries in L) the numeric factorisation takes 1.3 s
against 12-18 s for SuperLU and 6-8 s for GTSAM's multifrontal QR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

__all__ = ["LDLFactor", "NotPositiveDefinite", "inverse_permutation", "ldl_factor"]


class NotPositiveDefinite(RuntimeError):
    """A pivot of the (scaled) factorisation was not positive.

    ``index`` is the original (unpermuted) column of the first such pivot.
    """

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


@numba.njit(cache=True)
def _etree_counts(n, indptr, indices):
    """Elimination tree and column counts of L from the pattern of a permuted symmetric matrix.

    Only the entries above the diagonal (row < column) are used; rows need not be sorted.
    """
    parent = np.full(n, -1, np.int64)
    flag = np.empty(n, np.int64)
    counts = np.zeros(n, np.int64)
    for k in range(n):
        flag[k] = k
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if i < k:
                while flag[i] != k:
                    if parent[i] == -1:
                        parent[i] = k
                    counts[i] += 1
                    flag[i] = k
                    i = parent[i]
    return parent, counts


@numba.njit(cache=True)
def _numeric(n, indptr, indices, data, scale, parent, lp):
    """Up-looking L D L^T of ``diag(scale) A diag(scale)``; returns (li, lx, d, failed row)."""
    li = np.empty(lp[n], np.int64)
    lx = np.empty(lp[n])
    d = np.empty(n)
    y = np.zeros(n)
    flag = np.empty(n, np.int64)
    pattern = np.empty(n, np.int64)
    lnz = np.zeros(n, np.int64)
    for k in range(n):
        top = n
        flag[k] = k
        sk = scale[k]
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if i > k:
                continue
            y[i] += data[p] * scale[i] * sk
            length = 0
            while flag[i] != k:  # the path of i up the elimination tree: row k's pattern
                pattern[length] = i
                length += 1
                flag[i] = k
                i = parent[i]
            while length > 0:
                top -= 1
                length -= 1
                pattern[top] = pattern[length]
        dk = y[k]
        y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            p2 = lp[i] + lnz[i]
            for p in range(lp[i], p2):
                y[li[p]] -= lx[p] * yi
            lki = yi / d[i]
            dk -= lki * yi
            li[p2] = k
            lx[p2] = lki
            lnz[i] += 1
        if not dk > 0.0:
            return li, lx, d, k
        d[k] = dk
    return li, lx, d, -1


@numba.njit(cache=True)
def _solve_in_place(n, lp, li, lx, d, x):
    """x <- (L D L^T)^-1 x for a unit lower L in CSC (x of shape (n, nrhs))."""
    nrhs = x.shape[1]
    for j in range(n):
        for p in range(lp[j], lp[j + 1]):
            i = li[p]
            v = lx[p]
            for c in range(nrhs):
                x[i, c] -= v * x[j, c]
    for j in range(n):
        inv = 1.0 / d[j]
        for c in range(nrhs):
            x[j, c] *= inv
    for j in range(n - 1, -1, -1):
        for p in range(lp[j], lp[j + 1]):
            i = li[p]
            v = lx[p]
            for c in range(nrhs):
                x[j, c] -= v * x[i, c]


@dataclass(frozen=True)
class LDLFactor:
    """``diag(s) P A P^T diag(s) = L D L^T`` with ``s = diag(P A P^T)^-1/2``.

    Attributes
    ----------
    perm : ndarray of int
        ``perm[i]`` is the original index of the i-th eliminated variable.
    parent : ndarray of int
        Elimination tree (in elimination order); -1 at a root.
    lp, li, lx : ndarray
        Strict lower triangle of the unit lower L in CSC: column pointers, row indices (sorted
        within each column) and values, in elimination order.
    d : ndarray
        Pivots (all positive), in elimination order.
    scale : ndarray
        Jacobi scale ``diag(A)^-1/2`` in the *original* order.
    """

    perm: np.ndarray
    parent: np.ndarray
    lp: np.ndarray
    li: np.ndarray
    lx: np.ndarray
    d: np.ndarray
    scale: np.ndarray

    @property
    def n(self) -> int:
        return int(self.perm.size)

    @property
    def nnz(self) -> int:
        return int(self.li.size)

    @property
    def inv_perm(self) -> np.ndarray:
        """Position of each original index in the elimination order."""
        inv = np.empty(self.n, np.int64)
        inv[self.perm] = np.arange(self.n)
        return inv

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``A^-1 rhs`` for a vector or an (n, k) array, in the original order."""
        rhs = np.asarray(rhs, float)
        vec = rhs.ndim == 1
        b = rhs.reshape(rhs.shape[0], -1)
        x = np.ascontiguousarray((b * self.scale[:, None])[self.perm])
        _solve_in_place(self.n, self.lp, self.li, self.lx, self.d, x)
        out = np.empty_like(x)
        out[self.perm] = x
        out *= self.scale[:, None]
        return out[:, 0] if vec else out


def inverse_permutation(perm: np.ndarray) -> np.ndarray:
    """``inv`` with ``inv[perm[i]] = i``."""
    perm = np.asarray(perm, np.int64)
    inv = np.empty(perm.size, np.int64)
    inv[perm] = np.arange(perm.size)
    return inv


def ldl_factor(matrix: sp.spmatrix, perm: np.ndarray, *, permuted: bool = False) -> LDLFactor:
    """L D L^T of the Jacobi-scaled symmetric positive definite ``matrix``.

    Parameters
    ----------
    matrix : sparse matrix (n, n)
        Symmetric (both triangles stored; only the upper one is read). With ``permuted`` it is
        already ``P A P^T`` (rows and columns in elimination order).
    perm : ndarray of int
        Elimination order: ``perm[i]`` is the original index eliminated i-th.

    Raises
    ------
    NotPositiveDefinite
        If a diagonal entry or a pivot is not positive.
    """
    perm = np.asarray(perm, np.int64)
    n = matrix.shape[0]
    if perm.size != n or not np.all(np.bincount(perm, minlength=n) == 1):
        raise ValueError(f"perm is not a permutation of {n} indices")
    if permuted:
        a = matrix.tocsc()
    else:
        inv = inverse_permutation(perm)
        coo = matrix.tocoo()
        a = sp.csc_matrix((coo.data, (inv[coo.row], inv[coo.col])), shape=coo.shape)
    diag = a.diagonal()
    if not np.all(diag > 0):
        bad = np.flatnonzero(~(diag > 0))
        raise NotPositiveDefinite(f"{bad.size} variable(s) without information "
                                  f"(first at original index {int(perm[bad[0]])})",
                                  index=int(perm[bad[0]]))
    scale_p = 1.0 / np.sqrt(diag)
    indptr = a.indptr.astype(np.int64)
    indices = a.indices.astype(np.int64)
    parent, counts = _etree_counts(n, indptr, indices)
    lp = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=lp[1:])
    li, lx, d, failed = _numeric(n, indptr, indices, a.data, scale_p, parent, lp)
    if failed >= 0:
        raise NotPositiveDefinite(
            f"pivot {failed} (original index {int(perm[failed])}) is not positive",
            index=int(perm[failed]))
    scale = np.empty(n)
    scale[perm] = scale_p
    return LDLFactor(perm=perm, parent=parent, lp=lp, li=li, lx=lx, d=d, scale=scale)
