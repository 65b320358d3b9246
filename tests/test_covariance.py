"""Selected inverse and batched covariance against a dense inverse."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from vgrav.pipeline.joint.covariance import (
    IndeterminateSystem,
    selected_covariance,
    selected_inverse,
)


def test_selected_inverse_matches_dense_inverse():
    n = 120
    a = sp.random(n, n, density=0.03, random_state=5)
    spd = (a @ a.T + sp.eye(n) * 0.2).tocsc()
    lu = spla.splu(spd, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    low = sp.tril(lu.L, -1).tocsc()
    low.sort_indices()
    zval, zdiag = selected_inverse(n, low.indptr.astype(np.int64),
                                   low.indices.astype(np.int64), low.data, lu.U.diagonal())
    inv = np.linalg.inv(spd.toarray())
    perm = lu.perm_c
    np.testing.assert_allclose(zdiag[perm], np.diag(inv), rtol=1e-10, atol=1e-12)
    rows = low.indices
    cols = np.repeat(np.arange(n), np.diff(low.indptr))
    inv_perm = np.argsort(perm)  # factor position -> original index
    np.testing.assert_allclose(zval, inv[inv_perm[rows], inv_perm[cols]], rtol=1e-9, atol=1e-12)


def test_selected_covariance_of_a_small_graph(rng):
    # a chain of 3-vectors with relative measurements and a prior on the first; the variables'
    # units differ by 1e4 (what the Jacobi scaling is for), the scaled system is well posed
    n = 40
    graph = gtsam.GaussianFactorGraph()
    values = gtsam.Values()
    for k in range(n):
        values.insert(k, np.zeros(3))
    graph.add(gtsam.JacobianFactor(0, np.eye(3) * 1e3, np.zeros(3),
                                   gtsam.noiseModel.Unit.Create(3)))
    for k in range(n - 1):
        unit_k, unit_k1 = (1e2 if k % 2 else 1e-2), (1e-2 if k % 2 else 1e2)
        a1 = (np.eye(3) + 0.3 * rng.normal(size=(3, 3))) * unit_k
        graph.add(gtsam.JacobianFactor(k, a1, k + 1, -np.eye(3) * unit_k1, np.zeros(3),
                                       gtsam.noiseModel.Unit.Create(3)))
    jac, _ = graph.jacobian()
    info = jac.T @ jac
    d = 1.0 / np.sqrt(np.diag(info))
    dense = d[:, None] * np.linalg.inv(d[:, None] * info * d[None, :]) * d[None, :]
    sel = selected_covariance(graph, values, [3, 4], [7, (12, slice(1, 3)), 39])
    np.testing.assert_allclose(sel.joint, dense[9:15, 9:15], rtol=1e-6)
    np.testing.assert_allclose(sel.blocks[7], dense[21:24, 21:24], rtol=1e-6)
    np.testing.assert_allclose(sel.blocks[12], dense[37:39, 37:39], rtol=1e-6)
    np.testing.assert_allclose(sel.blocks[39], dense[117:120, 117:120], rtol=1e-6)


def test_an_indeterminate_system_names_a_variable_of_the_free_direction():
    # two chains of 3-vectors; the second (3, 4, 5) has relative measurements only: it
    # floats, and the error names one of its variables
    graph = gtsam.GaussianFactorGraph()
    values = gtsam.Values()
    for k in range(6):
        values.insert(k, np.zeros(3))
    unit = gtsam.noiseModel.Unit.Create(3)
    graph.add(gtsam.JacobianFactor(0, np.eye(3), np.zeros(3), unit))
    for k in (0, 1, 3, 4):
        graph.add(gtsam.JacobianFactor(k, np.eye(3), k + 1, -np.eye(3), np.zeros(3), unit))
    with pytest.raises(IndeterminateSystem, match="not positive definite") as info:
        selected_covariance(graph, values, [0], [5])
    assert info.value.key in (3, 4, 5)
    assert info.value.component in (0, 1, 2)


def test_qr_fallback_matches_the_ldl_covariance(rng, monkeypatch):
    """The QR factor of the Jacobian (GTSAM's sequential elimination, its conditionals'
    sigmas folded back into R) gives the same joint and marginal blocks as the L D L^T of the
    normal equations, on a graph with a 3-key factor and variables whose units differ by 1e6."""
    import vgrav.pipeline.joint.covariance as cov_mod
    from vgrav.pipeline.joint.qr_factor import qr_factor
    from vgrav.pipeline.joint.sparse_ldl import NotPositiveDefinite

    n = 30
    graph = gtsam.GaussianFactorGraph()
    values = gtsam.Values()
    for k in range(n):
        values.insert(k, np.zeros(3))
    graph.add(gtsam.JacobianFactor(0, np.eye(3), np.zeros(3),
                                   gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1.0, 1e3]))))
    for k in range(n - 1):
        a1 = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
        graph.add(gtsam.JacobianFactor(k, a1, k + 1, -np.eye(3), np.zeros(3),
                                       gtsam.noiseModel.Isotropic.Sigma(3, 1e-3 if k % 2 else 1.0)))
    graph.add(gtsam.JacobianFactor(3, rng.normal(size=(3, 3)), 20, rng.normal(size=(3, 3)), 9,
                                   rng.normal(size=(3, 3)), np.zeros(3),
                                   gtsam.noiseModel.Unit.Create(3)))
    keys, blocks = [3, 4], [7, 12, (29, slice(0, 2)), 20, [5, 6]]
    ref = selected_covariance(graph, values, keys, blocks)

    def forced(*args, **kwargs):
        raise NotPositiveDefinite("forced")

    monkeypatch.setattr(cov_mod, "ldl_factor", forced)
    with pytest.raises(IndeterminateSystem):
        selected_covariance(graph, values, keys, blocks)
    qr = selected_covariance(graph, values, keys, blocks,
                             fallback=lambda layout, order: qr_factor(graph, layout, order))
    # the reference: the dense inverse through numpy's QR of the whitened Jacobian
    jac, _ = graph.jacobian()
    r = np.linalg.qr(jac, mode="r")
    r_inv = np.linalg.inv(r)
    dense = r_inv @ r_inv.T
    np.testing.assert_allclose(qr.joint, dense[9:15, 9:15], rtol=1e-9)
    np.testing.assert_allclose(qr.blocks[7], dense[21:24, 21:24], rtol=1e-9)
    np.testing.assert_allclose(qr.blocks[29], dense[87:89, 87:89], rtol=1e-9)
    np.testing.assert_allclose(qr.blocks[(5, 6)], dense[15:21, 15:21], rtol=1e-9)
    # the normal equations square the condition number (1e6 here): agreement to 1e-5
    for k, block in ref.blocks.items():
        np.testing.assert_allclose(qr.blocks[k], block, rtol=1e-5)
