"""Disturbance vector <-> (dg, xi, eta): hand cases, round trip, the angle interpretation."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.factors.earth.disturbance import components_to_disturbance, disturbance_to_components
from vgrav.factors.earth.ellipsoids import ARCSEC, MGAL
from vgrav.factors.earth.normal_gravity import normal_gravity_enu


def test_hand_case_vertical():
    gamma = np.array([0.0, 0.0, -10.0])
    dg, xi, eta = disturbance_to_components(np.array([0.0, 0.0, -1e-3]), gamma)
    assert dg == pytest.approx(100.0, abs=1e-9)  # 1e-3 m/s^2 stronger gravity = +100 mGal
    assert xi == 0.0
    assert eta == 0.0


def test_hand_case_horizontal_signs():
    gamma = np.array([0.0, 0.0, -10.0])
    # Gravity with a southward (north = -4e-3) and westward (east = -3e-3) disturbance: the
    # plumb-line zenith -g leans north and east, so xi > 0 and eta > 0.
    dg, xi, eta = disturbance_to_components(np.array([-3e-3, -4e-3, 0.0]), gamma)
    assert xi == pytest.approx(4e-4 / ARCSEC, rel=1e-15)  # 82.506 arcsec
    assert eta == pytest.approx(3e-4 / ARCSEC, rel=1e-15)
    # |g| = sqrt(100 + 2.5e-5): the second-order magnitude change, 1.25e-6 m/s^2 = 0.125 mGal
    assert dg == pytest.approx((np.sqrt(100 + 2.5e-5) - 10) / MGAL, rel=1e-9)
    assert dg == pytest.approx(0.125, rel=1e-5)
    back = components_to_disturbance(dg, xi, eta, gamma)
    np.testing.assert_allclose(back, [-3e-3, -4e-3, 0.0], rtol=0, atol=1e-17)


def test_one_arcsec_is_about_4_75_mgal():
    gamma = normal_gravity_enu(45.0, 0.0, -300.0, "WGS84")
    d = components_to_disturbance(0.0, 1.0, 0.0, gamma)
    assert -d[1] / MGAL == pytest.approx(4.75, abs=0.01)


def test_round_trip(rng):
    n = 10_000
    lat = rng.uniform(-80, 80, n)
    gamma = normal_gravity_enu(lat, rng.uniform(-180, 180, n), rng.uniform(-6000, 0, n), "PZ-90.11")
    dgv = rng.normal(scale=[1e-4, 1e-4, 5e-4], size=(n, 3))  # 10-50 mGal scale, 2-10 arcsec
    dg, xi, eta = disturbance_to_components(dgv, gamma)
    back = components_to_disturbance(dg, xi, eta, gamma)
    np.testing.assert_allclose(back, dgv, rtol=0, atol=1e-17)
    dg2, xi2, eta2 = disturbance_to_components(back, gamma)
    np.testing.assert_allclose(dg2, dg, rtol=0, atol=1e-11)
    np.testing.assert_allclose(xi2, xi, rtol=1e-14)
    np.testing.assert_allclose(eta2, eta, rtol=1e-14)
    # Linear relations of the contract hold exactly ...
    gmag = np.linalg.norm(gamma, axis=-1)
    np.testing.assert_allclose(dgv[:, 1], -gmag * xi * ARCSEC, rtol=1e-15)
    np.testing.assert_allclose(dgv[:, 0], -gmag * eta * ARCSEC, rtol=1e-15)
    # ... and dg is -delta_g_up to first order (the rest is second order, < 1e-3 mGal here).
    np.testing.assert_allclose(dg, -dgv[:, 2] / MGAL, rtol=0, atol=5e-3)


def test_xi_eta_are_the_plumb_line_angles_to_first_order(rng):
    gamma = normal_gravity_enu(45.0, 0.0, -3000.0, "WGS84")  # tilted: north 2.4e-5 m/s^2
    dgv = np.array([2e-4, -3e-4, 1e-4])
    _, xi, eta = disturbance_to_components(dgv, gamma)
    zen_g = -(gamma + dgv) / np.linalg.norm(gamma + dgv)
    zen_gamma = -gamma / np.linalg.norm(gamma)
    # angle of the plumb-line zenith north / east of the normal-gravity zenith
    xi_angle = np.arctan2(zen_g[1], zen_g[2]) - np.arctan2(zen_gamma[1], zen_gamma[2])
    eta_angle = np.arctan2(zen_g[0], zen_g[2]) - np.arctan2(zen_gamma[0], zen_gamma[2])
    rel = np.linalg.norm(dgv) / np.linalg.norm(gamma)  # first-order relative error bound
    assert xi * ARCSEC == pytest.approx(xi_angle, rel=3 * rel)
    assert eta * ARCSEC == pytest.approx(eta_angle, rel=3 * rel)


def test_broadcasting():
    gamma = np.array([0.0, 1e-5, -9.8])
    dg, xi, eta = disturbance_to_components(np.zeros((4, 2, 3)), gamma)
    assert dg.shape == xi.shape == eta.shape == (4, 2)
    d = components_to_disturbance(np.zeros(5), 1.0, 0.0, gamma)
    assert d.shape == (5, 3)


def test_errors():
    with pytest.raises(ValueError, match="shape"):
        disturbance_to_components(np.zeros(2), np.array([0, 0, -9.8]))
    with pytest.raises(ValueError, match="point down"):
        components_to_disturbance(0.0, 0.0, 0.0, np.array([0.0, 0.0, 9.8]))
    with pytest.raises(ValueError, match="no gravity vector"):
        components_to_disturbance(-9.8 / MGAL, 0.0, 0.0, np.array([0.0, 0.0, -9.8]))
