"""The field statistics by the data's marginal likelihood (pipeline/joint/marginal_likelihood):
the evidence against a brute-force Gaussian density, its gradient against a numerical one, and
the recovery of known sigmas."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from vgrav.pipeline.joint.marginal_likelihood import _evidence, fit_by_evidence

LEVEL = np.array([5.0, 5.0, 5.0])


def _world(rng, n_src=9, n_nuis=5, n_obs=60):
    layer = np.repeat([0, 1, 1], n_src // 3)
    nf = n_src + 8
    jac_f = rng.normal(size=(n_obs, nf))
    jac_n = rng.normal(size=(n_obs, n_nuis))
    nuis_var = np.full(n_nuis, 3.0)
    noise_var = 0.5
    return layer, jac_f, jac_n, nuis_var, noise_var


def _information(jac_f, jac_n, nuis_var, noise_var, y):
    """The data's information on the field with the nuisance (and its prior) eliminated."""
    a_ff = jac_f.T @ jac_f / noise_var
    a_fn = jac_f.T @ jac_n / noise_var
    a_nn = jac_n.T @ jac_n / noise_var + np.diag(1.0 / nuis_var)
    b_f, b_n = jac_f.T @ y / noise_var, jac_n.T @ y / noise_var
    info = a_ff - a_fn @ np.linalg.solve(a_nn, a_fn.T)
    eta = b_f - a_fn @ np.linalg.solve(a_nn, b_n)
    return info, eta


def _prior_var(theta, layer):
    return np.r_[np.exp(2 * theta[:-1])[layer], LEVEL**2, np.full(5, np.exp(2 * theta[-1]))]


def test_evidence_differences_equal_the_data_density():
    """log p(y | theta1) - log p(y | theta2) from (info, eta) equals that of the explicit
    Gaussian density of the data, y ~ N(0, J_f C_f J_f^T + J_n C_n J_n^T + R)."""
    rng = np.random.default_rng(2)
    layer, jac_f, jac_n, nuis_var, noise_var = _world(rng)
    y = rng.normal(size=jac_f.shape[0]) * 3.0
    info, eta = _information(jac_f, jac_n, nuis_var, noise_var, y)

    def brute(theta):
        c = (jac_f @ np.diag(_prior_var(theta, layer)) @ jac_f.T
             + jac_n @ np.diag(nuis_var) @ jac_n.T + noise_var * np.eye(y.size))
        return multivariate_normal(np.zeros(y.size), c).logpdf(y)

    t1, t2 = np.log([0.8, 2.5, 0.3]), np.log([2.0, 1.1, 1.7])
    mine = _evidence(t1, info, eta, layer, LEVEL)[0] - _evidence(t2, info, eta, layer, LEVEL)[0]
    assert mine == pytest.approx(brute(t1) - brute(t2), rel=1e-9, abs=1e-9)


def test_evidence_gradient_is_its_derivative():
    rng = np.random.default_rng(4)
    layer, jac_f, jac_n, nuis_var, noise_var = _world(rng)
    info, eta = _information(jac_f, jac_n, nuis_var, noise_var, rng.normal(size=60))
    theta = np.log([1.3, 0.6, 0.9])
    _, grad = _evidence(theta, info, eta, layer, LEVEL)
    h = 1e-6
    numeric = [(_evidence(theta + h * e, info, eta, layer, LEVEL)[0]
                - _evidence(theta - h * e, info, eta, layer, LEVEL)[0]) / (2 * h)
               for e in np.eye(3)]
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)


def test_fit_recovers_the_sigmas_the_field_was_drawn_with():
    """Sources of two layers (1.5 and 4 mGal) and a gradient (0.7) drawn from their prior and
    seen through a random design with nuisance terms: the fit finds them within its own
    uncertainty (and that uncertainty is of the size a few hundred draws allow)."""
    rng = np.random.default_rng(9)
    n_src, n_nuis, n_obs = 240, 10, 900
    layer = np.repeat([0, 1], n_src // 2)
    truth = np.log([1.5, 4.0, 0.7])
    x_f = rng.normal(size=n_src + 8) * np.sqrt(_prior_var(truth, layer))
    jac_f = rng.normal(size=(n_obs, n_src + 8)) / np.sqrt(n_src)
    jac_f[:, n_src + 3:] *= 20.0  # the gradient seen as clearly as a layer
    jac_n = rng.normal(size=(n_obs, n_nuis))
    nuis_var = np.full(n_nuis, 2.0)
    noise_var = 0.04
    x_n = rng.normal(size=n_nuis) * np.sqrt(nuis_var)
    y = jac_f @ x_f + jac_n @ x_n + rng.normal(size=n_obs) * np.sqrt(noise_var)
    info, eta = _information(jac_f, jac_n, nuis_var, noise_var, y)
    fit = fit_by_evidence(info, eta, layer, LEVEL, (10.0, 10.0, 1.0),
                          centre=(10.0, 10.0, 1.0), hyper_log_sigma=1.5)
    found = np.log([*fit.source_sigma, fit.gradient_sigma])
    sd = np.sqrt(np.diag(fit.log_sigma_covariance))
    assert np.all(np.abs(found - truth) < 3.0 * sd), (np.exp(found), sd)
    # 120 sources per layer: log sigma to about 1/sqrt(2 * 120) = 0.065 each
    assert np.all(sd[:2] < 0.15) and np.all(sd[:2] > 0.03)


def test_an_evidence_without_a_maximum_is_flagged():
    """Data asking for a field far louder than six prior widths allow (a linearisation far
    from the solution): the optimum sits on the bound and says so; a quiet, informative
    block does not."""
    layer = np.repeat([0, 1], 4)
    n = layer.size + 8
    info = np.eye(n)
    loud = fit_by_evidence(info, np.full(n, 1e7), layer, LEVEL, (10.0, 10.0, 1.0),
                           centre=(10.0, 10.0, 1.0))
    assert loud.at_bound
    rng = np.random.default_rng(1)
    quiet = fit_by_evidence(100.0 * info, 100.0 * rng.normal(size=n) * 2.0, layer, LEVEL,
                            (10.0, 10.0, 1.0), centre=(10.0, 10.0, 1.0))
    assert not quiet.at_bound
