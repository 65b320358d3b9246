"""The information matrix's factor by QR of the whitened Jacobian, for stiff systems.

The sparse L D L^T of :mod:`~vgrav.pipeline.joint.sparse_ldl` works on ``H = J^T J``, whose
condition number is the square of the Jacobian's. A nearly perfect IMU declared as such (bias
terms and noise near zero) links consecutive keyframes a hundred million times tighter than the
GNSS fixes hold the track (1e-7 m against 5 m): ``cond(H)`` then exceeds 1e16 and a pivot
comes out negative in double precision although the system is well determined. GTSAM's QR
elimination works on J itself: its conditionals hold the rows of the upper-triangular R with
``R^T R = H``, which is all the selected inverse needs (``L = R^T diag(1/r_ii)``,
``D = diag(r_ii^2)``). It costs several times the L D L^T, so it is the fallback.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from vgrav.pipeline.joint.linear_system import ColumnLayout
from vgrav.pipeline.joint.sparse_ldl import LDLFactor, NotPositiveDefinite

__all__ = ["gaussian_graph", "qr_factor"]

log = logging.getLogger(__name__)


def gaussian_graph(builtin: gtsam.NonlinearFactorGraph, families, values: gtsam.Values
                   ) -> gtsam.GaussianFactorGraph:
    """The whole system linearised at ``values`` as a GTSAM graph (families as custom factors:
    GTSAM's Python API builds Jacobian factors of at most three keys, the families have more).

    The families must have been updated at ``values``.
    """
    gfg = builtin.linearize(values)
    custom = gtsam.NonlinearFactorGraph()
    for fam in families:
        for factor in fam.gtsam_factors():
            custom.add(factor)
    gfg.push_back(custom.linearize(values))
    return gfg


def qr_factor(gfg: gtsam.GaussianFactorGraph, layout: ColumnLayout, order: np.ndarray
              ) -> LDLFactor:
    """``H = J^T J`` as L D L^T from GTSAM's sequential QR on the variables' order.

    Parameters
    ----------
    gfg : GaussianFactorGraph
        The whitened, linearised system (:func:`gaussian_graph`).
    layout : ColumnLayout
        Its columns.
    order : ndarray of int
        A fill-reducing order of the scalar columns (variables' dimensions consecutive), as
        the solve's :func:`~vgrav.pipeline.joint.linear_system.elimination_order`.

    Returns
    -------
    LDLFactor
        In GTSAM's elimination order (``perm``), unit scale.
    """
    first = order[np.r_[True, np.diff(np.searchsorted(layout.offsets, order, side="right")) != 0]]
    key_pos = np.searchsorted(layout.offsets, first, side="right") - 1
    ordering = gtsam.Ordering()
    for k in layout.keys[key_pos]:
        ordering.push_back(int(k))
    bn = gfg.eliminateSequential(ordering, gtsam.EliminateQR)
    # scalar columns in elimination order
    perm = layout.columns(layout.keys[key_pos])
    inv = np.empty(perm.size, np.int64)
    inv[perm] = np.arange(perm.size)
    col_of_key = {int(k): layout.columns([k]) for k in layout.keys}
    n = perm.size
    d = np.empty(n)
    cols_l: list[np.ndarray] = [None] * n
    vals_l: list[np.ndarray] = [None] * n
    for i in range(bn.size()):
        cond = bn.at(i)
        keys = list(cond.keys())
        rmat = np.asarray(cond.R())
        smat = np.asarray(cond.S()) if len(keys) > 1 else np.zeros((rmat.shape[0], 0))
        model = cond.get_model()
        if model is not None:  # GTSAM keeps R's rows unit-scaled and their sigmas apart
            sig = np.asarray(model.sigmas(), float)
            rmat = rmat / sig[:, None]
            smat = smat / sig[:, None]
        front = inv[col_of_key[int(keys[0])]]
        parents = (np.concatenate([inv[col_of_key[int(k)]] for k in keys[1:]])
                   if len(keys) > 1 else np.zeros(0, np.int64))
        for a, row in enumerate(front):
            r_aa = rmat[a, a]
            if not abs(r_aa) > 0.0:
                raise NotPositiveDefinite(f"QR pivot {row} is zero", index=int(perm[row]))
            d[row] = r_aa * r_aa
            idx = np.r_[front[a + 1:], parents]
            val = np.r_[rmat[a, a + 1:], smat[a]] / r_aa
            srt = np.argsort(idx, kind="stable")
            cols_l[row] = idx[srt]
            vals_l[row] = val[srt]
    counts = np.array([c.size for c in cols_l], np.int64)
    lp = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=lp[1:])
    li = np.concatenate(cols_l).astype(np.int64) if n else np.zeros(0, np.int64)
    lx = np.concatenate(vals_l) if n else np.zeros(0)
    parent = np.full(n, -1, np.int64)
    has = counts > 0
    parent[has] = li[lp[:-1][has]]
    log.info("covariance: QR factor of %d columns (%d entries in R)", n, li.size + n)
    return LDLFactor(perm=perm, parent=parent, lp=lp, li=li, lx=lx, d=d, scale=np.ones(n))
