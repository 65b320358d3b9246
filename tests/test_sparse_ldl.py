"""Sparse L D L^T, the assembled linear system and the covariance paths against dense algebra."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import scipy.sparse as sp

from vgrav.factors.batch import FactorFamily, Linearization, RobustLoss, stack_keys
from vgrav.pipeline.joint import linear_system
from vgrav.pipeline.joint.covariance import (
    _border_rows_of_inverse,
    _path_columns,
    border_inverse,
    selected_covariance,
    selected_inverse,
)
from vgrav.pipeline.joint.linear_system import (
    ColumnLayout,
    LinearSystem,
    assemble,
    elimination_order,
    to_vector_values,
)
from vgrav.pipeline.joint.sparse_ldl import (
    NotPositiveDefinite,
    dense_border,
    inverse_permutation,
    ldl_factor,
)


def _spd(rng, n=150, density=0.03, spread=1e6):
    a = sp.random(n, n, density=density, random_state=np.random.RandomState(7))
    units = np.exp(rng.uniform(-1, 1, n) * np.log(spread))  # badly scaled variables
    m = (a @ a.T + sp.eye(n) * 0.3).tocsc()
    return (sp.diags(units) @ m @ sp.diags(units)).tocsc()


def test_ldl_solves_like_dense(rng):
    h = _spd(rng)
    n = h.shape[0]
    perm = rng.permutation(n)
    fac = ldl_factor(h, perm)
    rhs = rng.normal(size=(n, 3))
    expect = np.linalg.solve(h.toarray(), rhs)
    np.testing.assert_allclose(fac.solve(rhs), expect, rtol=1e-8,
                               atol=1e-10 * np.abs(expect).max())
    np.testing.assert_allclose(fac.solve(rhs[:, 0]), expect[:, 0], rtol=1e-8,
                               atol=1e-10 * np.abs(expect).max())
    # the factor reproduces the scaled, permuted matrix
    low = sp.csc_matrix((fac.lx, fac.li, fac.lp), shape=(n, n)) + sp.eye(n)
    rebuilt = (low @ sp.diags(fac.d) @ low.T).toarray()
    s = fac.scale[perm]
    scaled = s[:, None] * h.toarray()[np.ix_(perm, perm)] * s[None, :]
    np.testing.assert_allclose(rebuilt, scaled, atol=1e-12)
    # rows sorted within every column (the selected inverse relies on it)
    for j in range(n):
        col = fac.li[fac.lp[j]:fac.lp[j + 1]]
        assert np.all(np.diff(col) > 0)


def test_ldl_permuted_input_is_the_same(rng):
    h = _spd(rng)
    perm = rng.permutation(h.shape[0])
    inv = inverse_permutation(perm)
    hp = h[perm][:, perm]
    a = ldl_factor(h, perm)
    b = ldl_factor(hp, perm, permuted=True)
    np.testing.assert_array_equal(a.lp, b.lp)
    np.testing.assert_allclose(a.lx, b.lx, rtol=1e-12, atol=1e-14)
    assert np.all(inv[perm] == np.arange(perm.size))


def _arrow(rng, n_band=400, n_border=90, spread=1e4):
    """A banded block coupled to a dense border (the survey graph's sources and globals),
    some of the band's columns to the whole border and some to a few of its variables."""
    n = n_band + n_border
    dense = np.zeros((n, n))
    for k in range(1, 4):  # a band, cut into blocks of 10 (so that fill stays in a block)
        i = np.arange(n_band - k)
        i = i[(i // 10) == ((i + k) // 10)]
        dense[i, i + k] = rng.normal(size=i.size)
    heavy = rng.choice(n_band // 2, 30, replace=False)  # the knots: every source
    dense[np.ix_(heavy, np.arange(n_band, n))] = rng.normal(size=(30, n_border))
    # the other half: a bias epoch's few global terms
    light = n_band // 2 + rng.choice(n_band // 2, 100, replace=False)
    dense[light, n_band + rng.integers(0, n_border, light.size)] = rng.normal(size=light.size)
    a = sp.csc_matrix(dense + dense.T)
    m = (a @ a.T + sp.eye(n) * 0.5).toarray()
    units = np.exp(rng.uniform(-1, 1, n) * np.log(spread))
    return sp.csc_matrix(units[:, None] * m * units[None, :])


def test_ldl_dense_border_is_the_plain_factorisation(rng, monkeypatch):
    """The trailing dense border factorised by its Schur complement and a dense L D L^T
    gives the plain up-looking factor (same pattern, values to rounding), and a pivot of
    the border that is not positive is reported as such."""
    import vgrav.pipeline.joint.sparse_ldl as module

    h = _arrow(rng)
    n = h.shape[0]
    perm = np.arange(n)
    assert dense_border(np.diff(ldl_factor(h, perm).lp)) >= 90  # the border path is the one taken
    bordered = ldl_factor(h, perm)
    monkeypatch.setattr(module, "_BORDER_MIN", n + 1)
    plain = ldl_factor(h, perm)
    np.testing.assert_array_equal(bordered.li, plain.li)
    np.testing.assert_allclose(bordered.lx, plain.lx, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(bordered.d, plain.d, rtol=1e-9)
    rhs = rng.normal(size=n)
    np.testing.assert_allclose(bordered.solve(rhs), np.linalg.solve(h.toarray(), rhs),
                               rtol=1e-8)
    monkeypatch.undo()
    # entries held in two parts (an unsummed CSC, which the up-looking rows accept) sum
    hc = h.tocsc()
    parts = [(np.r_[hc.indices[a:b], hc.indices[a:b]], np.r_[hc.data[a:b], hc.data[a:b]] / 2)
             for a, b in zip(hc.indptr[:-1], hc.indptr[1:], strict=True)]
    split = sp.csc_matrix((np.concatenate([v for _, v in parts]),
                           np.concatenate([i for i, _ in parts]), 2 * hc.indptr), shape=h.shape)
    assert not split.has_canonical_format
    np.testing.assert_allclose(split.toarray(), h.toarray(), rtol=1e-15)
    np.testing.assert_allclose(ldl_factor(split, perm, permuted=True).d, plain.d, rtol=1e-9)
    bad = h.toarray()
    bad[n - 5, n - 5] = bad[n - 5, n - 5] * 1e-6  # pivot n - 5 (or one after it) goes negative
    bad[n - 5, n - 6] = bad[n - 6, n - 5] = np.sqrt(bad[n - 6, n - 6] * bad[n - 5, n - 5]) * 3
    with pytest.raises(NotPositiveDefinite, match=r"pivot 48[5-9]"):
        ldl_factor(sp.csc_matrix(bad), perm)


def test_ldl_rejects_indefinite_and_empty():
    h = sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(NotPositiveDefinite, match="pivot 1"):
        ldl_factor(h, np.arange(2))
    with pytest.raises(NotPositiveDefinite, match="without information"):
        ldl_factor(sp.csc_matrix(np.diag([1.0, 0.0])), np.arange(2))
    with pytest.raises(ValueError, match="permutation"):
        ldl_factor(sp.eye(3, format="csc"), np.array([0, 0, 1]))


@pytest.mark.parametrize("shape", ["random", "arrow"])
def test_selected_inverse_and_paths_on_ldl_factor(rng, shape):
    """Against the dense inverse; the arrow matrix has a dense border of 90 columns, which
    the selected inverse inverts densely (its columns with many border rows and with few)."""
    h = _spd(rng) if shape == "random" else _arrow(rng)
    n = h.shape[0]
    perm = rng.permutation(n) if shape == "random" else np.arange(n)
    if shape == "arrow":
        assert dense_border(np.diff(ldl_factor(h, perm).lp)) >= 90
    fac = ldl_factor(h, perm)
    inv_dense = np.linalg.inv(h.toarray())
    s = fac.scale
    zval, zdiag = selected_inverse(n, fac.lp, fac.li, fac.lx, fac.d)
    # diagonal and the pattern of L, unscaled and mapped back to the original indices
    np.testing.assert_allclose(zdiag * s[perm] ** 2, np.diag(inv_dense)[perm], rtol=1e-8)
    cols = np.repeat(np.arange(n), np.diff(fac.lp))
    got = zval * s[perm[fac.li]] * s[perm[cols]]
    np.testing.assert_allclose(got, inv_dense[perm[fac.li], perm[cols]], rtol=1e-7,
                               atol=1e-9 * np.abs(inv_dense).max())
    # W^T D^-1 W on the elimination-tree paths gives a full joint block
    pick = rng.choice(n, 12, replace=False)
    inv = inverse_permutation(perm)
    rows, w = _path_columns(n, fac.lp, fac.li, fac.lx, fac.parent, inv[pick])
    joint = ((w.T / fac.d[rows]) @ w) * s[pick][:, None] * s[pick][None, :]
    np.testing.assert_allclose(joint, inv_dense[np.ix_(pick, pick)], rtol=1e-7,
                               atol=1e-9 * np.abs(inv_dense).max())


def test_border_inverse_and_its_rows_in_every_column(rng):
    """The dense border's block of the inverse, and chosen border rows of the inverse in every
    column before the border (also where the factor has no entry: the light columns), against
    the dense inverse."""
    h = _arrow(rng)
    n = h.shape[0]
    perm = np.arange(n)
    fac = ldl_factor(h, perm)
    nb, zbb = border_inverse(fac.lp, fac.li, fac.lx, fac.d)
    assert nb == n - dense_border(np.diff(fac.lp)) and zbb.shape == (n - nb, n - nb)
    s = fac.scale
    inv_dense = np.linalg.inv(h.toarray())
    tol = 1e-9 * np.abs(inv_dense).max()
    np.testing.assert_allclose(zbb * s[nb:, None] * s[None, nb:], inv_dense[nb:, nb:],
                               rtol=1e-8, atol=tol)
    sel = np.array([nb, nb + 7, n - 1])
    r = _border_rows_of_inverse(nb, fac.lp, fac.li, fac.lx, zbb, sel)
    np.testing.assert_allclose(r * s[:nb, None] * s[sel][None, :], inv_dense[:nb, sel],
                               rtol=1e-7, atol=tol)
    # the light columns reach few border rows: most of these entries are off the pattern
    on = np.zeros((nb, sel.size), bool)
    for j in range(nb):
        on[j] = np.isin(sel, fac.li[fac.lp[j]:fac.lp[j + 1]])
    assert (~on).sum() > 100


def _family(keys, jac_slots, residual, loss: RobustLoss):
    lin = Linearization(residual=residual, jacobians=jac_slots)
    fam = FactorFamily("test", keys, lambda _est: lin, loss=loss)
    fam.update(None)
    return fam


def test_assembled_system_matches_gtsam_linearization(rng, monkeypatch):
    """Built-in factors plus a robust family: the same J and b as GTSAM's own linearisation
    with one CustomFactor per row, and the GN step equals GTSAM's QR step."""
    n_var = 12
    values = gtsam.Values()
    builtin = gtsam.NonlinearFactorGraph()
    for k in range(n_var):
        values.insert(k, rng.normal(size=3))
    values.insert(100, gtsam.Pose3(gtsam.Rot3.Ypr(0.3, -0.2, 0.1), rng.normal(size=3)))
    builtin.add(gtsam.PriorFactorVector(0, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 2.0)))
    builtin.add(gtsam.PriorFactorPose3(100, gtsam.Pose3(),
                                       gtsam.noiseModel.Isotropic.Sigma(6, 0.5)))
    for k in range(n_var - 1):
        builtin.add(gtsam.BetweenFactorVector(k, k + 1, rng.normal(size=3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    rows = 20
    keys = stack_keys(rng.integers(0, n_var, rows), np.full(rows, 100))
    fam = _family(keys, [rng.normal(size=(rows, 2, 3)), rng.normal(size=(rows, 2, 6))],
                  rng.normal(size=(rows, 2)) * 3, loss=RobustLoss("huber", 1.0, 5.0))
    layout = ColumnLayout.from_values(values)
    system = assemble(builtin, [fam], values, layout)
    custom = gtsam.NonlinearFactorGraph()
    for f in fam.gtsam_factors():
        custom.add(f)
    gfg = builtin.linearize(values)
    gfg.push_back(custom.linearize(values))
    ref = LinearSystem.from_gaussian_graph(gfg, layout)
    np.testing.assert_allclose(system.jacobian().toarray(), ref.jacobian().toarray(), atol=1e-12)
    np.testing.assert_allclose(system.b, ref.b, atol=1e-12)
    order = elimination_order(builtin, [fam], layout)
    assert np.array_equal(np.sort(order), np.arange(layout.n))
    hess, grad = system.normal_equations()
    np.testing.assert_allclose(system.gradient(), ref.jacobian().T @ ref.b, rtol=1e-12,
                               atol=1e-12 * np.abs(grad).max())
    x = ldl_factor(hess, order).solve(grad)
    # the order with given variables last
    last = elimination_order(builtin, [fam], layout, last_keys=[7, 3, 999])
    k = layout.columns([7, 3]).size
    np.testing.assert_array_equal(last[-k:], layout.columns([7, 3]))
    assert np.array_equal(np.sort(last), np.arange(layout.n))
    # the normal equations with those columns as their dense block: the same matrix (to the
    # rounding of the dense block's sums), exactly symmetric
    inv_last = inverse_permutation(last)
    plain, g_plain = system.normal_equations(inv_last)
    dense, g_dense = system.normal_equations(inv_last, dense_last=k)
    assert abs(plain - dense).max() <= 1e-14 * abs(plain).max()
    assert abs(dense - dense.T).max() == 0.0
    np.testing.assert_array_equal(g_plain, g_dense)
    qr = gfg.eliminateMultifrontal(None, gtsam.EliminateQR).optimize()
    mine = to_vector_values(x, layout)
    for k in layout.keys.tolist():
        np.testing.assert_allclose(mine.at(k), qr.at(k), rtol=1e-8, atol=1e-10)
    # covariances through the GTSAM graph and through the solver's system agree
    system.order = order
    a = selected_covariance(system, values, [3, 4], [7, (100, slice(3, 6))])
    b = selected_covariance(gfg, values, [3, 4], [7, (100, slice(3, 6))])
    jac = ref.jacobian().toarray()
    dense = np.linalg.inv(jac.T @ jac)
    c3 = layout.columns([3, 4])
    c7 = layout.columns([7])
    ct = layout.columns([100])[3:6]
    # what the solver keeps of a factorised system (no Jacobian) with its factor
    kept = system.factorised()
    np.testing.assert_array_equal(kept.gradient(), system.gradient())
    fac = ldl_factor(system.normal_equations(inverse_permutation(order))[0], order,
                     permuted=True)
    c = selected_covariance(kept, values, [3, 4], [7, (100, slice(3, 6))], factor=fac)
    with pytest.raises(ValueError, match="needs its factor"):
        selected_covariance(kept, values, [3, 4], [7])
    for sel in (a, b, c):
        np.testing.assert_allclose(sel.joint, dense[np.ix_(c3, c3)], rtol=1e-8)
        np.testing.assert_allclose(sel.blocks[7], dense[np.ix_(c7, c7)], rtol=1e-8)
        np.testing.assert_allclose(sel.blocks[100], dense[np.ix_(ct, ct)], rtol=1e-8)
    # releasing the triplets as J is formed gives the same matrices, bit for bit
    n_dense = layout.columns([7, 3]).size
    # the built-in factors linearised a few at a time: the same system, entry for entry
    monkeypatch.setattr(linear_system, "BUILTIN_CHUNK", 2)
    chunked = assemble(builtin, [fam], values, layout, cache={})
    for name in ("rows", "cols", "vals", "b"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(system, name))
    h_ref, g_ref = system.normal_equations(inv_last, dense_last=n_dense)
    released = assemble(builtin, [fam], values, layout)
    h_rel, g_rel = released.normal_equations(inv_last, dense_last=n_dense, release=True)
    assert released.rows is None and released.vals is None
    assert (h_rel != h_ref).nnz == 0
    np.testing.assert_array_equal(g_rel, g_ref)


def test_elimination_order_with_isolated_variables():
    """GTSAM 4.3's METIS wrapper crashes on variables that share no factor: they go first."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(30):
        values.insert(k, np.zeros(2))
    for k in range(29):
        graph.add(gtsam.BetweenFactorVector(k, k + 1, np.zeros(2), gtsam.noiseModel.Unit.Create(2)))
    values.insert(500, np.zeros(1))
    graph.add(gtsam.PriorFactorVector(500, np.zeros(1), gtsam.noiseModel.Unit.Create(1)))
    layout = ColumnLayout.from_values(values)
    order = elimination_order(graph, [], layout)
    assert np.array_equal(np.sort(order), np.arange(layout.n))
    assert order[0] == layout.columns([500])[0]
    colamd = elimination_order(graph, [], layout, method="colamd")
    assert np.array_equal(np.sort(colamd), np.arange(layout.n))


def test_grown_extends_in_place_or_copies():
    """H's leading rows grow into the whole H without a copy where their arrays are the
    memory's own (scipy's products return whole-array views), by a copy otherwise."""
    prod = sp.random(300, 40, 0.1, format="csr", random_state=2)
    prod = prod.T.tocsr() @ prod
    data = prod.data
    before = data.copy()
    del prod
    grown = linear_system._grown(data, before.size + 5)
    del data
    assert grown.size == before.size + 5 and grown.flags.owndata
    np.testing.assert_array_equal(grown[:before.size], before)
    base = np.arange(10.0)
    part = linear_system._grown(base[2:], 12)  # an offset view: copied, the base untouched
    np.testing.assert_array_equal(part[:8], np.arange(2.0, 10.0))
    np.testing.assert_array_equal(base, np.arange(10.0))
