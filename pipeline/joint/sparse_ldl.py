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
  (:func:`vgrav.pipeline.joint.covariance.selected_inverse`) needs;
- a dense trailing border (the factor's last columns, each with every row after it: on a
  survey graph the field's sources and level and the triads' error terms, which the whole
  track reaches) is not eliminated row by row: the rows before it are, then the border's
  Schur complement is formed, its update by the columns with many border rows as one dense
  matrix product (BLAS), and factorised densely. Up-looking, each of the border's rows would
  otherwise revisit every earlier border row of every knot's column: on tsl-reference (430
  border columns) that was 60 % of the work, and the factorisation takes 1.8 s instead of 2.6.
  The border rows' entries in the other columns are computed column by column (left-looking,
  each column's as soon as its pivot is known) rather than row by row: on a 28 h survey a
  factorisation took 14-16 s row by row and 5.1-5.2 s so (tsl-reference: 1.5-2.0 and 0.9-1.0
  s). The pattern and the values of L are the plain factorisation's (to rounding).

On tsl-reference (360 k variables, 17.7 M entries in L) the numeric factorisation takes
0.9-1.0 s (2026-12-25; 1.8 s on 2026-12-24) against 12-18 s for SuperLU with its own order
and 6-8 s for GTSAM's multifrontal QR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

__all__ = ["HEAVY_MIN", "LDLFactor", "NotPositiveDefinite", "border_rows", "dense_border",
           "inverse_permutation", "ldl_factor", "trailing_block"]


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
def _border_pattern(n, nb, indptr, indices, parent, lp, li):
    """The rows ``k >= nb`` of L's pattern (a dense trailing border's), written at the end of
    each column's entries in ascending order; returns how many each column has.

    Row ``k``'s pattern is the union of the elimination tree's paths from the rows of
    ``A[:k, k]`` (Davis's ``ereach``); the rows are taken from the last down, each placed
    before the ones already there.
    """
    flag = np.full(n, -1, np.int64)
    bcount = np.zeros(n, np.int64)
    for k in range(n - 1, nb - 1, -1):
        flag[k] = k
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if i > k:
                continue
            while flag[i] != k:
                bcount[i] += 1
                li[lp[i + 1] - bcount[i]] = k
                flag[i] = k
                i = parent[i]
    return bcount


@numba.njit(cache=True)
def _numeric(n, nb, indptr, indices, data, scale, parent, lp):
    """Up-looking L D L^T of ``diag(scale) A diag(scale)``; returns (li, lx, d, failed row).

    Rows ``k >= nb`` (a dense trailing border) are only half done here: their pattern
    (:func:`_border_pattern`) and their entries of L in the columns before ``nb``, which are
    computed column by column (left-looking) as each column's pivot is known::

        L[b, k] d[k] = A[b, k] - sum over i < k of L[b, i] d[i] L[k, i]

    the ``d[i] L[k, i]`` being row ``k``'s triangular solve (``y``) of the up-looking step.
    What the border's rows give one another, their pivots and their entries in the border's
    columns are left to :func:`_border_schur` and :func:`_border_finish`. Row by row, as the
    other rows, each border row would visit every column it reaches and scatter into ``y``
    once per border row: on a 28 h survey (1293 border rows reaching 17 000 columns each)
    that was 60 % of the factorisation; column by column each column's border entries are
    read once per row of L it has, contiguously, into a vector of the border's length.
    """
    # row indices below n < 2^31: 32-bit (tsl-reference's 17.8 M entries of L: 71 MB less)
    li = np.empty(lp[n], np.int32)
    lx = np.empty(lp[n])
    d = np.empty(n)
    y = np.zeros(n)
    acc = np.zeros(max(n - nb, 1))  # the border entries of the column being finished
    flag = np.empty(n, np.int64)
    pattern = np.empty(n, np.int64)
    lnz = np.zeros(n, np.int64)
    bcount = _border_pattern(n, nb, indptr, indices, parent, lp, li)
    # the border columns' entries above it (A[k, b], k < nb), by row: A[b, k] for column k
    bp = np.zeros(nb + 1, np.int64)
    for b in range(nb, n):
        for p in range(indptr[b], indptr[b + 1]):
            if indices[p] < nb:
                bp[indices[p] + 1] += 1
    bp = np.cumsum(bp)
    b_row = np.empty(bp[nb], np.int64)
    b_val = np.empty(bp[nb])
    fill = bp[:nb].copy()
    for b in range(nb, n):
        for p in range(indptr[b], indptr[b + 1]):
            i = indices[p]
            if i < nb:
                b_row[fill[i]] = b - nb
                b_val[fill[i]] = data[p] * scale[i] * scale[b]
                fill[i] += 1
    for k in range(nb):
        top = n
        flag[k] = k
        sk = scale[k]
        for p in range(bp[k], bp[k + 1]):  # summed: an entry may come in parts (duplicates)
            acc[b_row[p]] += b_val[p]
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
            p2 = lp[i] + lnz[i]
            li[p2] = k
            lnz[i] += 1
            yi = y[i]
            y[i] = 0.0
            for p in range(lp[i], p2):
                y[li[p]] -= lx[p] * yi
            lki = yi / d[i]
            dk -= lki * yi
            lx[p2] = lki
            for q in range(lp[i + 1] - bcount[i], lp[i + 1]):  # L[b, i] d[i] L[k, i]
                acc[li[q] - nb] -= lx[q] * yi
        if not dk > 0.0:
            return li, lx, d, k
        d[k] = dk
        for q in range(lp[k + 1] - bcount[k], lp[k + 1]):
            a = li[q] - nb
            lx[q] = acc[a] / dk
            acc[a] = 0.0
    return li, lx, d, -1


@numba.njit(cache=True)
def border_rows(nb, lp, li, heavy):
    """The border rows of the columns before ``nb`` of a factor (CSC, rows sorted).

    Returns ``first`` (the position in ``li`` of each column's first border row: its border
    rows are ``li[first[j]:lp[j + 1]]``), ``index`` (each column's place among those with
    ``heavy`` or more border rows, -1 for the others) and how many there are of those.
    """
    first = np.empty(nb, np.int64)
    index = np.full(nb, -1, np.int64)
    k = 0
    for j in range(nb):
        q = lp[j + 1]
        while q > lp[j] and li[q - 1] >= nb:
            q -= 1
        first[j] = q
        if lp[j + 1] - q >= heavy:
            index[j] = k
            k += 1
    return first, index, k


@numba.njit(cache=True)
def _border_schur(n, nb, indptr, indices, data, scale, lp, li, lx, d, heavy):
    """The border's Schur complement ``S = A_bb - L_b D L_b^T`` over the columns before ``nb``,
    but for the columns with ``heavy`` or more border rows, which are returned as the dense
    ``W`` (border rows x heavy columns, ``L sqrt(d)``) for ``S -= W W^T`` by BLAS."""
    m = n - nb
    s = np.zeros((m, m))
    for k in range(nb, n):
        sk = scale[k]
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            if nb <= i <= k:  # summed: a matrix may hold an entry in parts (duplicates)
                v = data[p] * scale[i] * sk
                s[k - nb, i - nb] += v
                if i < k:
                    s[i - nb, k - nb] += v
    first, index, n_heavy = border_rows(nb, lp, li, heavy)
    w = np.zeros((m, n_heavy))
    for j in range(nb):
        q0, q1 = first[j], lp[j + 1]
        if index[j] >= 0:
            sd = np.sqrt(d[j])
            for p in range(q0, q1):
                w[li[p] - nb, index[j]] = lx[p] * sd
        else:
            dj = d[j]
            for p in range(q0, q1):
                a = li[p] - nb
                v = lx[p] * dj
                for p2 in range(q0, p + 1):
                    s[a, li[p2] - nb] -= v * lx[p2]
    return s, w


def _border_finish(n, nb, s, lp, li, lx, d):
    """Dense factorisation of the border's Schur complement (its lower triangle; LAPACK's
    Cholesky ``dpotrf``) into the border's pivots and its columns of L; returns the first
    border row whose pivot is not positive (-1 if none)."""
    m = n - nb
    chol, info = lapack.dpotrf(s, lower=1, clean=1, overwrite_a=1)
    if info > 0:  # the leading minor of order info is not positive definite
        return nb + info - 1
    if info < 0:
        raise ValueError(f"dpotrf: argument {-info} is invalid")
    root = np.diag(chol).copy()
    d[nb:] = root**2
    rows, cols = _trailing_index(lp, li, m)
    lx[lp[nb]:lp[n]] = chol[rows, cols] / root[cols]
    return -1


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


#: the dense trailing border is factorised densely only when it has this many columns or more
#: (and at most the maximum: its Schur complement is an m x m array)
_BORDER_MIN, _BORDER_MAX = 64, 4000
#: a column with this many rows in the border (at least) joins the border's update by BLAS
HEAVY_MIN = 32


def dense_border(counts: np.ndarray) -> int:
    """Columns of the factor's dense trailing triangle (0 if outside the bounds above).

    Column ``j`` is in it when L's column ``j`` has every row after ``j`` (its count is
    ``n - 1 - j``): on a survey graph the field's sources, its level and the triads' error
    terms, which every part of the track reaches, end the order that way.
    """
    n = counts.size
    tail = counts[::-1] == np.arange(n)
    m = n if tail.all() else int(np.argmin(tail))
    return m if _BORDER_MIN <= m <= _BORDER_MAX else 0


def trailing_block(lp: np.ndarray, li: np.ndarray, lx: np.ndarray, k: int) -> np.ndarray:
    """The unit lower L's last ``k`` columns and rows as a dense (k, k) array (CSC with
    ``lp``, ``li``, ``lx``; those columns have rows in the last ``k`` only)."""
    n = lp.size - 1
    out = np.eye(k)
    out[_trailing_index(lp, li, k)] = lx[lp[n - k]:lp[n]]
    return out


def _trailing_index(lp: np.ndarray, li: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) within the last ``k`` of each entry of L's last ``k`` columns (their
    entries ``lp[n - k]:lp[n]``)."""
    n = lp.size - 1
    m = n - k
    return li[lp[m]:lp[n]] - m, np.repeat(np.arange(k), np.diff(lp[m:]))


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
    # scipy's own index arrays (int32 below 2^31 entries), not copies: 0.2 s a factorisation
    indptr, indices = a.indptr, a.indices
    parent, counts = _etree_counts(n, indptr, indices)
    lp = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=lp[1:])
    nb = n - dense_border(counts)
    data = np.asarray(a.data, float)
    li, lx, d, failed = _numeric(n, nb, indptr, indices, data, scale_p, parent, lp)
    if failed < 0 and nb < n:
        s, w = _border_schur(n, nb, indptr, indices, data, scale_p, lp, li, lx, d,
                             max(HEAVY_MIN, (n - nb) // 4))
        if w.shape[1]:
            s -= w @ w.T
        failed = _border_finish(n, nb, s, lp, li, lx, d)
    if failed >= 0:
        raise NotPositiveDefinite(
            f"pivot {failed} (original index {int(perm[failed])}) is not positive",
            index=int(perm[failed]))
    scale = np.empty(n)
    scale[perm] = scale_p
    return LDLFactor(perm=perm, parent=parent, lp=lp, li=li, lx=lx, d=d, scale=scale)
