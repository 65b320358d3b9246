"""The whitened linear system of the survey graph as a scipy sparse matrix.

GTSAM linearises the built-in factors (IMU preintegration, priors) in C++; the vectorised
factor families (:class:`~vgrav.factors.batch.FactorFamily`) hold their own whitened, robustly
weighted rows. Both are assembled here into one sparse Jacobian ``J`` and right-hand side ``b``
(GTSAM's convention: the linearised cost is ``||J dx - b||^2``, ``b = -whitened error``) over a
fixed column layout (the variables' keys in increasing order, each key's tangent dimensions
consecutive, as GTSAM's ``sparseJacobian_``), without a Python callback per row.

:func:`elimination_order` gives a fill-reducing order of the scalar columns from GTSAM's METIS
on the variables (the pattern of ``J^T J`` does not change between Gauss-Newton iterations, so
one order serves the whole solve and the covariances).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
import scipy.sparse as sp

from vgrav.factors.batch import FactorFamily

#: Row and column indices of the triplets: 32 bits (a system has fewer than 2^31 rows and
#: columns; tsl-reference 0.36 M columns) halve the index arrays of the 7.9 M entries of
#: tsl-reference's Jacobian, two copies of which are alive while an iteration assembles the next.
INDEX = np.int32

__all__ = ["ColumnLayout", "FactorisedSystem", "LinearSystem", "assemble", "elimination_order",
           "to_vector_values"]


@dataclass(frozen=True)
class ColumnLayout:
    """Columns of every variable: keys in increasing order, tangent dimensions consecutive."""

    keys: np.ndarray  # uint64, sorted
    dims: np.ndarray  # int
    offsets: np.ndarray  # int, first column of each key

    @property
    def n(self) -> int:
        return int(self.offsets[-1] + self.dims[-1]) if self.keys.size else 0

    @classmethod
    def from_values(cls, values: gtsam.Values) -> ColumnLayout:
        zero = values.zeroVectors()
        keys = np.array(sorted(int(k) for k in values.keys()), dtype=np.uint64)
        dims = np.array([zero.at(int(k)).size for k in keys], dtype=np.int64)
        offsets = np.zeros(keys.size, np.int64)
        np.cumsum(dims[:-1], out=offsets[1:])
        return cls(keys=keys, dims=dims, offsets=offsets)

    def index(self, keys: np.ndarray) -> np.ndarray:
        """Position of each key in the layout (KeyError-like ValueError if missing)."""
        keys = np.asarray(keys, dtype=np.uint64)
        pos = np.searchsorted(self.keys, keys)
        pos = np.minimum(pos, self.keys.size - 1)
        if not np.all(self.keys[pos] == keys):
            missing = keys[self.keys[pos] != keys][0]
            raise ValueError(f"key {gtsam.DefaultKeyFormatter(int(missing))} has no value")
        return pos

    def held(self, keys: Sequence[int]) -> np.ndarray:
        """Those of ``keys`` the layout holds, in the given order, each once (uint64)."""
        unique = np.array(list(dict.fromkeys(int(k) for k in keys)), dtype=np.uint64)
        return unique[np.isin(unique, self.keys)]

    def columns(self, keys: Sequence[int]) -> np.ndarray:
        """Scalar columns of ``keys`` (each key's dimensions consecutive)."""
        pos = self.index(np.asarray(keys, dtype=np.uint64))
        dims = self.dims[pos]
        start = np.repeat(self.offsets[pos], dims)
        within = np.arange(dims.sum()) - np.repeat(np.cumsum(dims) - dims, dims)
        return start + within


@dataclass
class LinearSystem:
    """Whitened Jacobian (COO triplets over a :class:`ColumnLayout`) and right-hand side."""

    layout: ColumnLayout
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    b: np.ndarray
    #: a fill-reducing elimination order of the columns, if one is known (``perm[i]`` = column)
    order: np.ndarray | None = None

    @classmethod
    def from_gaussian_graph(cls, gfg: gtsam.GaussianFactorGraph,
                            layout: ColumnLayout) -> LinearSystem:
        """The triplets of an already linearised GTSAM graph over ``layout``."""
        rows, cols, vals, b = _gfg_triplets(gfg, layout)
        return cls(layout=layout, rows=rows, cols=cols, vals=vals, b=b)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.b.size), self.layout.n)

    def jacobian(self, col_perm_inv: np.ndarray | None = None) -> sp.csc_matrix:
        """``J`` as CSC; with ``col_perm_inv`` its columns relabelled (column q -> inv[q])."""
        cols = (self.cols if col_perm_inv is None
                else np.asarray(col_perm_inv).astype(INDEX, copy=False)[self.cols])
        return sp.csc_matrix((self.vals, (self.rows, cols)), shape=self.shape)

    def gradient(self) -> np.ndarray:
        """``g = J^T b`` in the layout's column order (without forming ``J``)."""
        return np.bincount(self.cols, weights=self.vals * self.b[self.rows],
                           minlength=self.layout.n)

    def factorised(self, gradient: np.ndarray | None = None) -> FactorisedSystem:
        """What a factorisation of this system needs kept of it (:class:`FactorisedSystem`):
        its layout, order and gradient (``gradient``, if already computed), not its
        Jacobian."""
        return FactorisedSystem(layout=self.layout, order=self.order,
                                grad=self.gradient() if gradient is None else gradient)

    def normal_equations(self, col_perm_inv: np.ndarray | None = None, *, dense_last: int = 0,
                         release: bool = False) -> tuple[sp.csc_matrix, np.ndarray]:
        """``H = J^T J`` and ``g = J^T b`` (in the relabelled order if given).

        ``dense_last`` trailing columns (after the relabelling) are treated as dense: the rows
        that reach them (a knot's row reaches every source) give their block ``B^T B`` by one
        dense product, and the sparse product forms only the rows of ``H`` before them. A
        sparse product costs a row's entries squared: on a 28 h survey the knots' rows of
        1,150 sources made ``J^T J`` most of a Gauss-Newton iteration.

        With ``release`` the system's triplets are dropped once ``J`` is formed from them (the
        system cannot be used again; :meth:`factorised` first): on an 8 h survey they are
        0.13 GB of the peak, which falls in this product.
        """
        jac = self.jacobian(col_perm_inv)
        if release:
            self.rows = self.cols = self.vals = None
        jt = jac.T.tocsr()  # the transpose of a CSC matrix is a CSR view of the same arrays
        n = self.layout.n
        if not 0 < dense_last < n:
            hess = jt @ jac  # CSR of a symmetric matrix: the same arrays are its CSC
            hess = sp.csc_matrix((hess.data, hess.indices, hess.indptr), shape=hess.shape)
            return hess, jt @ self.b
        ns = n - dense_last
        # J^T's rows before the dense columns as views of its arrays (slicing would copy most
        # of J: 0.09 GB on an 8 h survey)
        end = jt.indptr[ns]
        jt_s = sp.csr_matrix((jt.data[:end], jt.indices[:end], jt.indptr[:ns + 1]),
                             shape=(ns, jt.shape[1]), copy=False)
        top = jt_s @ jac  # H's rows before the dense columns (all its columns), CSR
        block = jac[:, ns:]
        # H's rows of the dense columns, their sparse part: the same sums in the same order as
        # top's dense columns (H stays exactly symmetric)
        sd = (jt_s @ block).T.tocsr()
        reach, local = np.unique(block.indices, return_inverse=True)
        b_d = np.zeros((reach.size, dense_last))
        b_d[local, np.repeat(np.arange(dense_last), np.diff(block.indptr))] = block.data
        h_dd = b_d.T @ b_d
        g = jt @ self.b
        # J and its transposes are not needed below: freed before H's arrays are allocated
        # (0.28 GB of tsl-reference's peak, which fell here)
        del jac, jt, jt_s, block, b_d, reach, local
        # the dense columns' rows: their sparse part, then the dense block, one after the
        # other in arrays allocated once (np.r_ of the 21 M entries of an 8 h survey: 0.2 s)
        sd_counts = np.diff(sd.indptr)
        nnz_top = top.indptr[-1]
        indptr = np.empty(n + 1, np.int64)
        indptr[:ns + 1] = top.indptr
        indptr[ns + 1:] = nnz_top + np.cumsum(sd_counts + dense_last)
        # H's leading rows are its first entries: their arrays grow in place to the whole H
        # (a large array's realloc remaps its pages), instead of being copied into new ones
        # (both at once were 0.5 GB of an 8 h survey's peak)
        indices, data = top.indices, top.data
        del top
        indices = _grown(indices, int(indptr[-1]))
        data = _grown(data, int(indptr[-1]))
        start = indptr[ns:-1]
        pos = np.repeat(start, sd_counts) + (np.arange(sd.nnz)
                                             - np.repeat(sd.indptr[:-1], sd_counts))
        indices[pos], data[pos] = sd.indices, sd.data
        dense_pos = (start + sd_counts)[:, None] + np.arange(dense_last)
        indices[dense_pos] = ns + np.arange(dense_last)
        data[dense_pos] = h_dd
        hess = sp.csc_matrix((data, indices, indptr), shape=(n, n))
        return hess, g


def _grown(a: np.ndarray, size: int) -> np.ndarray:
    """``a`` (1-D) extended to ``size`` entries, in place where its memory is its own or that
    of a base array it spans exactly (scipy's sparse products return such views), else a copy;
    the new entries are unset. The caller must drop its references to ``a``: in place, ``a``
    no longer points at the array's memory."""
    buf = a if a.base is None else a.base
    whole = (isinstance(buf, np.ndarray) and buf.flags.owndata and buf.flags.c_contiguous
             and buf.ndim == 1 and buf.dtype == a.dtype and buf.size == a.size
             and (buf is a or buf.ctypes.data == a.ctypes.data))
    if whole:
        try:
            buf.resize(size, refcheck=False)
            return buf
        except (ValueError, SystemError):  # pragma: no cover - a buffer numpy cannot resize
            pass
    out = np.empty(size, a.dtype)
    out[:a.size] = a
    return out


@dataclass
class FactorisedSystem:
    """A linear system once factorised: its column layout, elimination order and gradient.

    The solver keeps its last factorisation for the covariances and for a step near the
    solution; with it this record of the system, not the system's Jacobian: the triplets of an
    8 h survey (7.9 M entries, 0.13 GB) would otherwise stay alive beside the next
    iteration's assembly.
    """

    layout: ColumnLayout
    order: np.ndarray | None
    grad: np.ndarray

    def gradient(self) -> np.ndarray:
        """``g = J^T b`` of the system that was factorised (layout's column order)."""
        return self.grad


#: Built-in factors linearised and converted to triplets this many at a time: GTSAM's sparse
#: Jacobian of a whole 8 h survey's built-in factors is a dense 3 x 5 M matrix of doubles,
#: which with the linearised graph and the conversion was 0.25 GB of the solve's peak.
BUILTIN_CHUNK = 4096


def _gfg_triplets(gfg: gtsam.GaussianFactorGraph, layout: ColumnLayout,
                  n_rows: int | None = None):
    """Rows (from 0), layout columns, values and right-hand side of a linearised graph
    (``n_rows``: its row count, if known; else up to its last entry)."""
    trip = gfg.sparseJacobian_()
    rows = trip[0].astype(INDEX) - 1
    cols = trip[1].astype(INDEX) - 1
    vals = trip[2]
    del trip
    # sparseJacobian_ numbers the columns over the graph's own keys in increasing order
    local_keys = np.array(sorted(int(k) for k in gfg.keyVector()), dtype=np.uint64)
    colmap = layout.columns(local_keys)
    n_local = colmap.size
    is_b = cols >= n_local
    if n_rows is None:
        n_rows = int(rows.max()) + 1 if rows.size else 0
    elif rows.size and rows.max() >= n_rows:
        raise ValueError(f"the linearised graph has rows beyond its factors' {n_rows}")
    b = np.zeros(n_rows)
    np.add.at(b, rows[is_b], vals[is_b])
    keep = ~is_b
    return rows[keep], colmap.astype(INDEX)[cols[keep]], vals[keep], b


def _family_indices(fam: FactorFamily, layout: ColumnLayout, shapes):
    """Row (from 0) and column index of every Jacobian entry of a family, slot by slot."""
    n, m = fam.size, shapes[0][1]
    row_ids = np.arange(n * m, dtype=INDEX).reshape(n, m)
    rows, cols = [], []
    for slot, (_, _, d) in enumerate(shapes):
        pos = layout.index(fam.keys[:, slot])
        if not np.all(layout.dims[pos] == d):
            raise ValueError(f"family {fam.name}: slot {slot} has {d} columns, the variable "
                             f"{layout.dims[pos][layout.dims[pos] != d][0]}")
        c = (layout.offsets[pos][:, None, None] + np.arange(d)[None, None, :]).astype(INDEX)
        rows.append(np.broadcast_to(row_ids[:, :, None], (n, m, d)).ravel())
        cols.append(np.broadcast_to(c, (n, m, d)).ravel())
    return np.concatenate(rows), np.concatenate(cols)


def _family_triplets(fam: FactorFamily, layout: ColumnLayout, row0: int, cache: dict | None):
    """A family's rows (numbered from 0 within it: the caller adds ``row0``, its first row in
    the system), columns, values and right-hand side."""
    lin = fam._lin
    if lin is None:
        raise RuntimeError(f"family {fam.name}: update() before assembling")
    sw = fam._sqrt_w
    shapes = tuple(j.shape for j in lin.jacobians)
    hit = cache.get(id(fam)) if cache is not None else None
    if hit is None or hit[0] is not fam or hit[1] != shapes:
        hit = (fam, shapes, *_family_indices(fam, layout, shapes))
        if cache is not None:
            cache[id(fam)] = hit
    rows, cols = hit[2], hit[3]
    vals = np.concatenate([(jac * sw[:, None, None]).ravel() for jac in lin.jacobians])
    b = -(lin.residual * sw[:, None]).ravel()
    if row0 + b.size > np.iinfo(INDEX).max:  # its rows' offset sum would wrap around
        raise ValueError(f"family {fam.name}: {row0 + b.size} rows, beyond {INDEX.__name__} "
                         "indices")
    return rows, cols, vals, b


def _builtin_chunks(builtin: gtsam.NonlinearFactorGraph, cache: dict | None
                    ) -> list[tuple[gtsam.NonlinearFactorGraph, int]]:
    """``builtin`` as consecutive graphs of :data:`BUILTIN_CHUNK` factors with their row
    counts (kept in ``cache`` between iterations; the factors are shared, not copied)."""
    hit = cache.get("builtin_chunks") if cache is not None else None
    if hit is not None and hit[0] is builtin and hit[1] == builtin.size():
        return hit[2]
    chunks = []
    for start in range(0, builtin.size(), BUILTIN_CHUNK):
        chunk = gtsam.NonlinearFactorGraph()
        n_rows = 0
        for i in range(start, min(start + BUILTIN_CHUNK, builtin.size())):
            factor = builtin.at(i)
            if factor is not None:
                chunk.push_back(factor)
                n_rows += int(factor.dim())
        chunks.append((chunk, n_rows))
    if cache is not None:
        cache["builtin_chunks"] = (builtin, builtin.size(), chunks)
    return chunks


def assemble(builtin: gtsam.NonlinearFactorGraph, families: Sequence[FactorFamily],
             values: gtsam.Values, layout: ColumnLayout, *,
             cache: dict | None = None) -> LinearSystem:
    """The whole system linearised at ``values``.

    The families must have been updated (:meth:`FactorFamily.update`) at the same estimate;
    their cached, robustly weighted rows are used as they are. ``cache`` (a dict kept by the
    caller between iterations) keeps the families' row and column indices.
    """
    parts, parts_b = [], []
    row0 = 0
    for chunk, n_rows in _builtin_chunks(builtin, cache):
        gfg = chunk.linearize(values)
        rows, cols, vals, b = _gfg_triplets(gfg, layout, n_rows)
        del gfg
        parts.append((rows, cols, vals, row0))
        parts_b.append(b)
        row0 += b.size
    for fam in families:
        if fam.size == 0:
            continue
        r, c, v, bb = _family_triplets(fam, layout, row0, cache)
        parts.append((r, c, v, row0))
        parts_b.append(bb)
        row0 += bb.size
    # each part's structural zeros (e.g. absent components) dropped as it is copied into the
    # arrays of the whole system, allocated once: no concatenation of all the entries before
    # the mask (150 MB at the peak of an 8 h survey)
    masks = [v != 0.0 for _, _, v, _ in parts]
    counts = [int(m.sum()) for m in masks]
    n_nz = sum(counts)
    out_r, out_c, out_v = np.empty(n_nz, INDEX), np.empty(n_nz, INDEX), np.empty(n_nz)
    pos = 0
    for (r, c, v, r0), m, k in zip(parts, masks, counts, strict=True):
        np.add(r[m], r0, out=out_r[pos:pos + k])
        out_c[pos:pos + k] = c[m]
        out_v[pos:pos + k] = v[m]
        pos += k
    return LinearSystem(layout=layout, rows=out_r, cols=out_c, vals=out_v,
                        b=np.concatenate(parts_b) if parts_b else np.zeros(0))


def _key_rows(builtin: gtsam.NonlinearFactorGraph | gtsam.GaussianFactorGraph,
              families: Sequence[FactorFamily]):
    for i in range(builtin.size()):
        f = builtin.at(i)
        if f is not None:
            yield [int(k) for k in f.keys()]
    for fam in families:
        if fam.size:
            yield from np.unique(fam.keys, axis=0).tolist()


def elimination_order(builtin: gtsam.NonlinearFactorGraph | gtsam.GaussianFactorGraph,
                      families: Sequence[FactorFamily], layout: ColumnLayout, *,
                      method: str = "metis", last_keys: Sequence[int] = ()) -> np.ndarray:
    """Fill-reducing elimination order of the scalar columns (``perm[i]`` = column).

    GTSAM's METIS (nested dissection; or COLAMD) on the variables' factor graph; a variable's
    dimensions stay together, in their own order. Variables that share no factor with another
    are eliminated first (they create no fill; GTSAM 4.3's METIS wrapper crashes on them).
    ``last_keys`` (those of them the values hold) are moved to the end, in the given order:
    the trailing block of the factor is then their Schur complement
    (:func:`vgrav.pipeline.joint.field_block.trailing_schur`).
    """
    sfg = gtsam.SymbolicFactorGraph()
    linked = set()
    for row in _key_rows(builtin, families):
        keys = list(dict.fromkeys(row))  # a repeated key adds nothing to the pattern
        if len(keys) > 1:
            sfg.push_back(gtsam.SymbolicFactor.FromKeys(gtsam.KeyVector(keys)))
            linked.update(keys)
    isolated = [int(k) for k in layout.keys if int(k) not in linked]
    key_order = np.array(isolated, dtype=np.uint64)
    if linked:
        if method == "metis":
            ordering = gtsam.Ordering.MetisSymbolicFactorGraph(sfg)
        elif method == "colamd":
            ordering = gtsam.Ordering.ColamdSymbolicFactorGraph(sfg)
        else:
            raise ValueError(f"unknown ordering {method!r}")
        ordered = np.array([ordering.at(i) for i in range(ordering.size())], dtype=np.uint64)
        if ordered.size != len(linked) and method == "metis":
            # seen on tiny graphs: METIS returns an incomplete order
            ordering = gtsam.Ordering.ColamdSymbolicFactorGraph(sfg)
            ordered = np.array([ordering.at(i) for i in range(ordering.size())],
                               dtype=np.uint64)
        key_order = np.r_[key_order, ordered]
    if key_order.size != layout.keys.size:
        raise ValueError(f"the factors name {key_order.size} variables, the values "
                         f"{layout.keys.size}")
    last = layout.held(last_keys)
    if last.size:
        key_order = np.r_[key_order[~np.isin(key_order, last)], last]
    return layout.columns(key_order)


def to_vector_values(x: np.ndarray, layout: ColumnLayout) -> gtsam.VectorValues:
    """A tangent vector over ``layout`` as GTSAM ``VectorValues``."""
    out = gtsam.VectorValues()
    for k, o, d in zip(layout.keys.tolist(), layout.offsets.tolist(), layout.dims.tolist(),
                       strict=True):
        out.insert(k, x[o:o + d])
    return out
