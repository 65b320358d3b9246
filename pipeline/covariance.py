"""Marginal covariances of selected variables from the linearised system, in batches.

The whitened Jacobian of the solution's linearisation is taken from GTSAM as a sparse matrix;
the information matrix is Jacobi-scaled (``D H D`` with ``D = diag(H)^-1/2``: the variables
span many orders of magnitude, from rotations known to 1e-7 rad to map nodes known to 1 mGal)
and factorised once with SuperLU (COLAMD ordering). The covariance columns of all queried
variables are then obtained by solving for blocks of unit vectors at once, and only the requested
blocks are kept: the joint covariance of the map nodes and the marginal blocks of the keyframe
positions, bias epochs and other small variables. This is one factorisation and a few batched
solves, not one marginal query per variable.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import gtsam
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
    block_list = [(int(b[0]), b[1]) if isinstance(b, tuple) else (int(b), slice(None))
                  for b in block_keys]
    block_sel = [idx(k)[sl] for k, sl in block_list]
    block_idx = np.concatenate(block_sel) if block_list else np.zeros(0, int)
    wanted = np.concatenate([joint_idx, block_idx])
    joint = np.zeros((joint_idx.size, joint_idx.size))
    diag_cols = {}
    for start in range(0, wanted.size, batch):
        cols_b = wanted[start:start + batch]
        rhs = np.zeros((n, cols_b.size))
        rhs[cols_b, np.arange(cols_b.size)] = 1.0
        # Sigma[:, j] = D (DHD)^-1 D e_j
        sol = lu.solve(rhs * scale[:, None]) * scale[:, None]
        n_joint = max(0, min(joint_idx.size - start, cols_b.size))
        if n_joint:
            joint[:, start:start + n_joint] = sol[joint_idx, :n_joint]
        for c in range(n_joint, cols_b.size):
            diag_cols[int(cols_b[c])] = sol[:, c]
    blocks = {}
    for (k, _), ii in zip(block_list, block_sel, strict=True):
        blocks[k] = np.stack([diag_cols[i][ii] for i in ii], axis=1)
    joint = 0.5 * (joint + joint.T)
    log.info("covariance: %d variables, %d queried columns, factor nnz %d", n, wanted.size,
             lu.L.nnz + lu.U.nnz)
    return SelectedCovariance(joint=joint, blocks=blocks)
