"""Marginal covariances of selected variables from the linearised system.

The information matrix ``H = J^T J`` of the whitened Jacobian at the solution is factorised
once, Jacobi-scaled, by the sparse ``L D L^T`` of :mod:`vgrav.pipeline.joint.sparse_ldl` on the
solve's fill-reducing order (METIS on the variables). Two queries use that factorisation:

- the joint covariance of the map nodes ``C = E^T H^-1 E = W^T D^-1 W`` with ``W = L^-1 E``:
  a column of W is non-zero only on the elimination-tree path from its variable to the root
  (Gilbert 1994), and the map nodes sit near the root of a nested-dissection order, so W is
  computed densely on the union of those paths only;
- the marginal blocks of every other requested variable (keyframe positions, bias epochs...):
  the selected inverse on the sparsity pattern of L (Takahashi et al. 1973; Erisman & Tinney
  1975), computed backwards column by column in a compiled loop, which costs about
  sum(column count^2) instead of one solve per variable.

On tsl-reference this replaced SuperLU (minimum degree) with 630 dense right-hand sides
(440 s of solves and 8 GB of right-hand-side arrays) by a few seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import gtsam
import numba
import numpy as np
from scipy.linalg import solve_triangular

from vgrav.pipeline.joint.linear_system import (
    ColumnLayout,
    FactorisedSystem,
    LinearSystem,
    elimination_order,
)
from vgrav.pipeline.joint.sparse_ldl import (
    HEAVY_MIN,
    LDLFactor,
    NotPositiveDefinite,
    border_rows,
    dense_border,
    inverse_permutation,
    ldl_factor,
    trailing_block,
)

__all__ = ["IndeterminateSystem", "SelectedCovariance", "selected_covariance"]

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


def border_inverse(indptr, indices, lval, d) -> tuple[int, np.ndarray]:
    """The dense trailing border of a factor (:func:`~vgrav.pipeline.joint.sparse_ldl.dense_border`)
    and its part of the inverse, ``Z_BB = L_BB^-T D_B^-1 L_BB^-1`` (the border's rows and
    columns of ``A^-1``); returns (its first column, ``Z_BB``), (n, an empty array) if none."""
    counts = np.diff(indptr)
    m = dense_border(counts)
    nb = counts.size - m
    zbb = np.zeros((m, m))
    if m:
        inv_l = solve_triangular(trailing_block(indptr, indices, lval, m), np.eye(m),
                                 lower=True, unit_diagonal=True)
        zbb = (inv_l.T / d[nb:]) @ inv_l
    return nb, zbb


def selected_inverse(n, indptr, indices, lval, d, border=None):
    """Entries of A^-1 on the pattern of L, for A = L D L^T (L unit lower, CSC, sorted).

    Returns the values on L's strict lower pattern (same layout as ``lval``) and the diagonal.
    The pattern of a Cholesky factor is chordal: for rows r_u < r_t of column i, Z[r_t, r_u]
    is on the pattern of column r_u, so every entry the recursion needs is there. Column i
    needs ``y = Z[P, P] l`` (P its pattern, l its values); each column r_u of Z is walked once
    against the sorted tail of P (a merge: in a supernode the two lists are the same), with a
    binary search instead when column r_u is much longer than that tail.

    A dense trailing border of the factor (``border``: :func:`border_inverse`'s result, computed
    here if not given) is inverted densely first, and for the columns with many border rows
    (the knots and what the elimination passes them to) the border's part of ``y`` is dense
    algebra: ``Z_BB l_B`` for all of them as one matrix product, and each of the column's other
    rows ``r_u`` against the border part of column ``r_u`` of Z (kept as a dense vector once
    computed) as a dot product and an update of the border's length, instead of a merge per
    pair of rows. On a 28 h survey (1293 border rows reaching 17 000 columns) the merges were
    most of the work.
    """
    nb, zbb = border if border is not None else border_inverse(indptr, indices, lval, d)
    m = n - nb
    first, heavy_col, w = _border_columns(n, nb, indptr, indices, lval, max(HEAVY_MIN, m // 4))
    # (heavy columns, border rows): y's border part of each; w becomes Z's (see below)
    yh = w @ zbb if w.shape[0] else w
    return _selected_inverse(n, nb, indptr, indices, lval, d, zbb, first, heavy_col, yh, w)


@numba.njit(cache=True)
def _border_columns(n, nb, indptr, indices, lval, heavy):
    """:func:`~vgrav.pipeline.joint.sparse_ldl.border_rows` (each column's first border row;
    for the columns with ``heavy`` or more border rows their index in ``W``, else -1) and the
    dense ``W`` (those columns x border rows: L's values on the border rows)."""
    first, index, k = border_rows(nb, indptr, indices, heavy)
    w = np.zeros((k, n - nb))
    for j in range(nb):
        if index[j] >= 0:
            for p in range(first[j], indptr[j + 1]):
                w[index[j], indices[p] - nb] = lval[p]
    return first, index, w


@numba.njit(cache=True)
def _selected_inverse(n, nb, indptr, indices, lval, d, zbb, first, heavy_col, yh, zb):
    """The backward recursion; ``zb`` (heavy columns x border rows, L's values on input) is
    overwritten with Z's border rows of each heavy column as it is computed."""
    zval = np.zeros(lval.size)
    zdiag = np.zeros(n)
    y = np.zeros(n)
    m = n - nb
    lb = np.zeros(max(m, 1))  # a heavy column's L on the border rows, dense
    yb = np.zeros(max(m, 1))  # and its y there
    for i in range(n - 1, -1, -1):
        s, e = indptr[i], indptr[i + 1]
        c = e - s
        if i >= nb:  # the border: Z_BB
            for t in range(c):
                zval[s + t] = zbb[indices[s + t] - nb, i - nb]
            zdiag[i] = zbb[i - nb, i - nb]
            continue
        cb = first[i] - s  # the column's first border row
        h = heavy_col[i]
        for t in range(cb if h < 0 else c):
            y[t] = 0.0
        if h >= 0:
            for a in range(m):
                yb[a] = yh[h, a]
            for t in range(cb, c):
                lb[indices[s + t] - nb] = lval[s + t]
        else:
            for t in range(cb, c):
                rt = indices[s + t] - nb
                acc = 0.0
                for u in range(cb, c):
                    acc += zbb[rt, indices[s + u] - nb] * lval[s + u]
                y[t] = acc
        for u in range(cb):  # pairs of two border rows are in Z_BB l_B above
            ru = indices[s + u]
            lu = lval[s + u]
            y[u] += zdiag[ru] * lu
            # column ru's border rows hold those of column i (ru is i's ancestor), so a
            # heavy column's ru is heavy too: its border part of Z is the dense zb[hu]
            hu = heavy_col[ru] if h >= 0 else -1
            stop = cb if hu >= 0 else c
            cs, ce = indptr[ru], indptr[ru + 1]
            tail = stop - u - 1
            if tail > 0:
                if ce - cs > 8 * tail:
                    for t in range(u + 1, stop):
                        p = _find(indices, cs, ce, indices[s + t])
                        z = zval[p]
                        y[t] += z * lu
                        y[u] += z * lval[s + t]
                else:
                    p = cs
                    for t in range(u + 1, stop):
                        rt = indices[s + t]
                        while p < ce and indices[p] < rt:
                            p += 1
                        z = zval[p] if p < ce and indices[p] == rt else np.nan
                        y[t] += z * lu
                        y[u] += z * lval[s + t]
            if hu >= 0:
                acc = 0.0
                for a in range(m):
                    z = zb[hu, a]
                    yb[a] += z * lu
                    acc += z * lb[a]
                y[u] += acc
        if h >= 0:
            for t in range(cb, c):
                a = indices[s + t] - nb
                y[t] += yb[a]
                lb[a] = 0.0
        acc = 0.0
        for t in range(c):
            zval[s + t] = -y[t]
            acc += lval[s + t] * y[t]
        zdiag[i] = 1.0 / d[i] + acc
        if h >= 0:
            for a in range(m):
                zb[h, a] = 0.0
            for t in range(cb, c):
                zb[h, indices[s + t] - nb] = -y[t]
    return zval, zdiag


@numba.njit(cache=True)
def _border_rows_of_inverse(nb, lp, li, lx, zbb, sel):
    """Rows ``sel`` (positions in the dense trailing border, which starts at ``nb``) of the
    inverse, in every column before the border: ``R[:, j] = Z[sel, j]``, shape (sel.size,
    nb). Backwards from the border's ``Z_BB``: ``Z L = L^-T D^-1`` is upper triangular, so
    below the diagonal ``Z[b, j] = -sum over t in pattern(j) of Z[b, t] L[t, j]``."""
    k = sel.size
    r = np.zeros((nb, k))
    for j in range(nb - 1, -1, -1):
        for p in range(lp[j], lp[j + 1]):
            t = li[p]
            v = lx[p]
            if t >= nb:
                for c in range(k):
                    r[j, c] -= zbb[sel[c] - nb, t - nb] * v
            else:
                for c in range(k):
                    r[j, c] -= r[t, c] * v
    return r


@numba.njit(cache=True)
def _gather(indptr, indices, zval, zdiag, pa, pb):
    out = np.empty(pa.size)
    for t in range(pa.size):
        out[t] = _entry(indptr, indices, zval, zdiag, pa[t], pb[t])
    return out


@numba.njit(cache=True)
def _path_columns(n, lp, li, lx, parent, starts):
    """``W = L^-1 E`` on the union of the elimination-tree paths of ``starts``.

    ``starts`` are positions (elimination order) of the unit vectors E. Returns the sorted
    union of the paths ``rows`` and W restricted to them, shape (rows.size, starts.size).
    """
    on = np.zeros(n, np.bool_)
    for s in starts:
        i = s
        while i != -1 and not on[i]:
            on[i] = True
            i = parent[i]
    rows = np.flatnonzero(on)
    where = np.full(n, -1, np.int64)
    for t in range(rows.size):
        where[rows[t]] = t
    k = starts.size
    w = np.zeros((rows.size, k))
    for c in range(k):
        w[where[starts[c]], c] = 1.0
    for t in range(rows.size):
        i = rows[t]
        for p in range(lp[i], lp[i + 1]):
            r = where[li[p]]
            v = lx[p]
            for c in range(k):
                w[r, c] -= v * w[t, c]
    return rows, w


def _as_system(gfg, values: gtsam.Values) -> LinearSystem | FactorisedSystem:
    if isinstance(gfg, LinearSystem | FactorisedSystem):
        return gfg
    layout = ColumnLayout.from_values(values)
    system = LinearSystem.from_gaussian_graph(gfg, layout)
    system.order = elimination_order(gfg, [], layout)
    return system


def _as_group(item) -> list[tuple[int, slice]]:
    """A block request as a list of (key, slice): a key, a (key, slice) pair, or a list of
    either (their joint block)."""
    if isinstance(item, list):
        return [g for sub in item for g in _as_group(sub)]
    if isinstance(item, tuple):
        return [(int(item[0]), item[1])]
    return [(int(item), slice(None))]


class IndeterminateSystem(RuntimeError):
    """The information matrix is singular: some direction has no information.

    ``key`` and ``component`` name the variable and tangent component at which the
    factorisation found it (None when unknown); the direction itself may involve others.
    """

    def __init__(self, message: str, key: int | None = None, component: int | None = None):
        super().__init__(message)
        self.key = key
        self.component = component


def _from_border_rows(off_pattern, blocks, border, inv, scale, fac):
    """Fill the entries of ``off_pattern`` blocks that pair a column with the dense border
    (and two border columns) from the border's rows of the inverse
    (:func:`_border_rows_of_inverse`, for the border columns these blocks hold); returns the
    blocks still incomplete."""
    nb, zbb = border
    if not off_pattern or not zbb.size:
        return off_pattern
    at_border = np.unique(np.concatenate([inv[ii][inv[ii] >= nb] for _, ii in off_pattern]))
    if not at_border.size:
        return off_pattern
    r = _border_rows_of_inverse(nb, fac.lp, fac.li, fac.lx, zbb, at_border)
    where = np.full(zbb.shape[0], -1, np.int64)
    where[at_border - nb] = np.arange(at_border.size)
    left = []
    for name, ii in off_pattern:
        pos = inv[ii]
        block = blocks[name]
        a, b = np.nonzero(np.isnan(block))
        pa, pb = pos[a], pos[b]
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        ok = hi >= nb
        both = ok & (lo >= nb)
        one = ok & ~both
        vals = np.empty(a.size)
        vals[both] = zbb[lo[both] - nb, hi[both] - nb]
        vals[one] = r[lo[one], where[hi[one] - nb]]
        block[a[ok], b[ok]] = vals[ok] * scale[ii[a[ok]]] * scale[ii[b[ok]]]
        if not ok.all():
            left.append((name, ii))
    return left


def selected_covariance(gfg: gtsam.GaussianFactorGraph | LinearSystem | FactorisedSystem,
                        values: gtsam.Values,
                        joint_keys: Sequence[int], block_keys: Sequence[int], *,
                        fallback=None, factor: LDLFactor | None = None) -> SelectedCovariance:
    """Joint covariance of ``joint_keys`` and marginal blocks of ``block_keys``.

    ``block_keys`` entries are keys, ``(key, slice)`` pairs selecting some of the key's
    tangent dimensions (e.g. the translation of a pose: ``slice(3, 6)``), or lists of either,
    whose joint block is returned under the tuple of their keys.

    Parameters
    ----------
    gfg : GaussianFactorGraph, LinearSystem or FactorisedSystem
        Linearisation at the solution (whitened, so ``J^T J`` is the information matrix), as
        a GTSAM graph or as the solver's :class:`~vgrav.pipeline.joint.linear_system.LinearSystem`
        (which brings its elimination order), or what the solver kept of its last system
        (:class:`~vgrav.pipeline.joint.linear_system.FactorisedSystem`, with ``factor``).
    values : Values
        The solution (for the variables' dimensions).
    fallback : callable, optional
        ``fallback(layout, order) -> LDLFactor``: a factorisation to use when the L D L^T of
        the normal equations meets a pivot that is not positive (a stiff but determined
        system: :func:`vgrav.pipeline.joint.qr_factor.qr_factor`); it must eliminate in
        ``order``.
    factor : LDLFactor, optional
        The L D L^T of this system's normal equations in its order, if the caller has it (the
        solver's last iteration): it is used instead of factorising again.

    Raises
    ------
    IndeterminateSystem
        If the information matrix is not positive definite (and the fallback, if any, fails
        too).
    """
    system = _as_system(gfg, values)
    layout = system.layout
    n = layout.n
    order = system.order
    if order is None:
        raise ValueError("the linear system has no elimination order")
    inv = inverse_permutation(order)
    if factor is not None and not np.array_equal(factor.perm, order):
        raise ValueError("the given factor must eliminate in the system's order")
    if factor is None and not isinstance(system, LinearSystem):
        raise ValueError("a factorised system (no Jacobian) needs its factor")
    try:
        try:
            fac = factor if factor is not None else ldl_factor(
                system.normal_equations(inv)[0], order, permuted=True)
        except NotPositiveDefinite as exc:
            if fallback is None:
                raise
            log.warning("covariance: the L D L^T of the normal equations failed (%s); QR of "
                        "the Jacobian instead", exc)
            fac = fallback(layout, order)
            if not np.array_equal(fac.perm, order):
                raise ValueError("the fallback factor must eliminate in the given order") from exc
    except NotPositiveDefinite as exc:
        key, component = None, None
        if exc.index is not None:
            j = int(np.searchsorted(layout.offsets, exc.index, side="right") - 1)
            key, component = int(layout.keys[j]), int(exc.index - layout.offsets[j])
        raise IndeterminateSystem(f"the information matrix is not positive definite: {exc}; "
                                  "the system is indeterminate", key, component) from exc
    scale = fac.scale

    joint_idx = layout.columns(joint_keys) if len(joint_keys) else np.zeros(0, np.int64)
    joint = np.zeros((joint_idx.size, joint_idx.size))
    groups = [_as_group(b) for b in block_keys]
    border = border_inverse(fac.lp, fac.li, fac.lx, fac.d) if joint_idx.size or groups else None
    if joint_idx.size:
        # Sigma = S (L D L^T)^-1 S with S the scale
        at = inv[joint_idx]
        if border[1].size and at.min() >= border[0]:
            # the field block of a survey graph is the factor's dense border: its inverse
            joint = border[1][np.ix_(at - border[0], at - border[0])]
            log.info("covariance: joint block of %d columns from the factor's dense border "
                     "of %d", joint_idx.size, border[1].shape[0])
        else:  # W^T D^-1 W on the union of the paths
            path_rows, w = _path_columns(n, fac.lp, fac.li, fac.lx, fac.parent, at)
            joint = (w.T / fac.d[path_rows]) @ w
            log.info("covariance: joint block of %d columns from %d elimination-tree rows",
                     joint_idx.size, path_rows.size)
        joint *= scale[joint_idx][:, None] * scale[joint_idx][None, :]

    blocks = {}
    if groups:
        zval, zdiag = selected_inverse(n, fac.lp, fac.li, fac.lx, fac.d, border)
        # columns of every key at once (one vectorised look-up for 30 k keys)
        flat = [k for g in groups for k, _ in g]
        cols_all = layout.columns(flat)
        dims = layout.dims[layout.index(np.array(flat, np.uint64))]
        starts = np.r_[0, np.cumsum(dims)[:-1]]
        sel, pos = [], 0
        for g in groups:
            parts = []
            for (_, sl), s0, d in zip(g, starts[pos:pos + len(g)].tolist(),
                                      dims[pos:pos + len(g)].tolist(), strict=True):
                parts.append(cols_all[s0:s0 + d][sl])
            pos += len(g)
            sel.append(np.concatenate(parts))
        rows = np.concatenate([np.repeat(ii, ii.size) for ii in sel])
        cols = np.concatenate([np.tile(ii, ii.size) for ii in sel])
        vals = _gather(fac.lp, fac.li, zval, zdiag, inv[rows], inv[cols]) * (
            scale[rows] * scale[cols])
        pos = 0
        off_pattern = []
        for g, ii in zip(groups, sel, strict=True):
            m = ii.size * ii.size
            name = g[0][0] if len(g) == 1 else tuple(k for k, _ in g)
            blocks[name] = vals[pos:pos + m].reshape(ii.size, ii.size)
            pos += m
            if np.isnan(blocks[name]).any():
                off_pattern.append((name, ii))
        # Entries outside the factor's pattern (a variable whose information block is not
        # dense, e.g. diagonal; a bias epoch's with the triads' terms in the border): between
        # a column and the dense border from the border's rows of the inverse, the others by
        # the path method, usually a handful.
        off_pattern = _from_border_rows(off_pattern, blocks, border, inv, scale, fac)
        for name, ii in off_pattern:
            path_rows, w = _path_columns(n, fac.lp, fac.li, fac.lx, fac.parent, inv[ii])
            blocks[name] = ((w.T / fac.d[path_rows]) @ w) * (scale[ii][:, None] * scale[ii])
        if off_pattern:
            log.debug("covariance: %d blocks off the factor pattern by paths", len(off_pattern))
    joint = 0.5 * (joint + joint.T)
    log.info("covariance: %d variables; joint block of %d, %d marginal blocks; factor nnz %d",
             n, joint_idx.size, len(groups), fac.nnz)
    return SelectedCovariance(joint=joint, blocks=blocks)
