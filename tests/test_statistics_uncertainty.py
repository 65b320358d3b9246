"""The fitted field statistics' own uncertainty: the Fisher information of the knot fit and the
Kackar-Harville addition to the field covariance, each against an independent computation."""

import numpy as np
import pytest

from vgrav.pipeline.joint.field_prior import (
    MAX_LOG_RANGE,
    _fisher_information,
    fit_field_statistics,
    minimise_with_log_prior,
)
from vgrav.pipeline.joint.statistics_uncertainty import statistics_covariance


def _spd(rng, n, rank=None):
    a = rng.normal(size=(n, rank or n))
    return a @ a.T / (rank or n)


def test_fisher_information_is_the_hessian_of_the_expected_negative_log_likelihood():
    """For a zero-mean Gaussian, I(theta0) is the Hessian at theta0 of
    E[nll(theta)] = 1/2 tr(C(theta)^-1 C(theta0)) + 1/2 log det C(theta), theta = log sigma."""
    rng = np.random.default_rng(3)
    n = 30
    parts = [_spd(rng, n, 4), _spd(rng, n, 10), np.exp(-np.abs(np.subtract.outer(
        np.arange(n), np.arange(n))) / 5.0)]
    base = 0.1 * np.eye(n)
    theta0 = np.log([0.7, 1.9, 0.4])

    def cov(theta):
        return base + sum(np.exp(2 * t) * p for t, p in zip(theta, parts, strict=True))

    c0 = cov(theta0)

    def expected_nll(theta):
        c = cov(theta)
        return 0.5 * np.trace(np.linalg.solve(c, c0)) + 0.5 * np.linalg.slogdet(c)[1]

    h = 1e-3
    m = theta0.size
    hess = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            ei, ej = np.eye(m)[i] * h, np.eye(m)[j] * h
            hess[i, j] = (expected_nll(theta0 + ei + ej) - expected_nll(theta0 + ei - ej)
                          - expected_nll(theta0 - ei + ej) + expected_nll(theta0 - ei - ej)
                          ) / (4 * h * h)
    info = _fisher_information(base, parts, np.exp(2 * theta0))
    np.testing.assert_allclose(info, hess, rtol=1e-4, atol=1e-7)


def test_fit_reports_how_well_the_knots_determine_the_statistics():
    """The fit's log-sigma covariance: more knots of the same field, smaller; the weak prior
    bounds a parameter the data do not see (the gradient here) at its own width."""
    rng = np.random.default_rng(5)

    def fit(n):
        s = np.linspace(0.0, 60.0 * n, n)
        kernel = rng.normal(size=(n, 12)) * np.exp(-np.abs(np.subtract.outer(
            s, np.linspace(0, s[-1], 12))) / 400.0)
        layer = np.repeat([0, 1], 6)
        basis = np.zeros((n, 8))
        basis[:, 2] = 1.0
        f = kernel @ rng.normal(scale=np.where(layer == 0, 1.5, 3.0)) + rng.normal(
            scale=0.2, size=n)
        return fit_field_statistics(f, kernel, basis, s, 200.0, layer, level_var=100.0,
                                    noise_sigma=0.2, initial=(2.0, 2.0, 0.5, 1.0),
                                    hyper_log_sigma=1.5)

    few, many = fit(60), fit(480)
    sd_few = np.sqrt(np.diag(few.log_sigma_covariance))
    sd_many = np.sqrt(np.diag(many.log_sigma_covariance))
    assert np.all(sd_many[:2] < sd_few[:2])
    # the gradient basis is zero: only the prior speaks, log sigma +- 1.5
    assert sd_many[-1] == pytest.approx(1.5, rel=1e-6)


def test_search_range_does_not_grow_with_a_wide_prior():
    """A likelihood that keeps rising as a sigma goes to zero: the search stops at the bound
    and says so. With a wide prior the bound stays MAX_LOG_RANGE from the centre (six widths
    of 6 would reach e^-36 of it: a prior precision of 1e31 in the graph)."""
    def nll(theta):  # decreasing without end as log sigma falls
        return float(np.sum(theta)), np.ones_like(theta)

    centre = np.log([10.0, 1.0])
    # the prior's pull (theta - centre) / width^2 balances the slope 1 at centre - width^2
    theta, _, at_bound = minimise_with_log_prior(nll, centre, centre, 1.5)
    assert not at_bound
    np.testing.assert_allclose(theta, centre - 2.25, atol=1e-4)
    # beyond the range: stopped at it, not at six widths (24 and 36)
    for width in (4.0, 6.0):
        theta, _, at_bound = minimise_with_log_prior(nll, centre, centre, width)
        assert at_bound, width
        np.testing.assert_allclose(theta, centre - MAX_LOG_RANGE, atol=1e-6)


def test_kackar_harville_addition_matches_a_brute_force_derivative_over_the_data():
    """A linear-Gaussian world with a field block (two source layers, level and gradient) and
    nuisance variables: the estimate x(theta) = G(theta) y is differentiated numerically in
    each log sigma, its covariance over the data taken from the data's own prior covariance,
    and sum_ij S_ij Cov(dx_i, dx_j) compared with the closed form on the field block."""
    rng = np.random.default_rng(11)
    n_src, n_lvl, n_nuis, n_obs = 7, 8, 4, 40
    layer = np.array([0, 0, 0, 0, 1, 1, 1])
    level_prior = np.r_[np.full(3, 5.0), np.full(5, 0.8)]
    nuis_sigma = np.full(n_nuis, 2.0)
    jac = rng.normal(size=(n_obs, n_src + n_lvl + n_nuis))
    # theta: layer 0, layer 1, residual (no effect on this block), gradient
    theta0 = np.log([1.3, 2.4, 0.1, 0.8])

    def prior_var(theta):
        src = np.exp(2 * theta[layer])
        lvl = np.r_[level_prior[:3] ** 2, np.full(5, np.exp(2 * theta[3]))]
        return np.r_[src, lvl, nuis_sigma**2]

    def gain(theta):
        h = jac.T @ jac + np.diag(1.0 / prior_var(theta))
        return np.linalg.solve(h, jac.T)

    nf = n_src + n_lvl
    h0 = jac.T @ jac + np.diag(1.0 / prior_var(theta0))
    post = np.linalg.inv(h0)[:nf, :nf]
    cov_y = jac @ np.diag(prior_var(theta0)) @ jac.T + np.eye(n_obs)
    step = 1e-5
    dgain = []
    for i in range(theta0.size):
        e = np.eye(theta0.size)[i] * step
        dgain.append(((gain(theta0 + e) - gain(theta0 - e)) / (2 * step))[:nf])
    s_theta = _spd(rng, 4) * 0.3
    brute = sum(s_theta[i, j] * dgain[i] @ cov_y @ dgain[j].T
                for i in range(4) for j in range(4))
    source_sigma = np.exp(theta0[layer])
    level_sigma = np.r_[level_prior[:3], np.full(5, np.exp(theta0[3]))]
    closed = statistics_covariance(post, source_sigma, layer, level_sigma, s_theta)
    np.testing.assert_allclose(closed, brute, rtol=1e-5, atol=1e-8 * np.abs(brute).max())
    # positive semi-definite for a positive definite S
    assert np.linalg.eigvalsh(closed).min() > -1e-10 * np.abs(closed).max()


def test_sigma_groups_name_each_sigmas_parameters():
    """Layers by their sources, then the gradient after the three level parameters."""
    from vgrav.pipeline.joint.field_block import sigma_groups

    groups = sigma_groups(np.array([0, 1, 0]))
    assert [g.tolist() for g in groups] == [[0, 2], [1], [6, 7, 8, 9, 10]]
    # a layer without sources keeps its place
    assert [g.tolist() for g in sigma_groups(np.array([0, 0]), 2)] == [[0, 1], [], [5, 6, 7, 8, 9]]
