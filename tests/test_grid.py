import numpy as np
import pyproj
import pytest

from vgrav.factors.grid import MapGrid

CRS = pyproj.CRS.from_epsg(32636)


def test_bilinear_reproduces_linear_field_and_derivatives(rng):
    grid = MapGrid(CRS, x0=300000.0, y0=6650000.0, spacing=250.0, nx=12, ny=9)
    xn, yn = grid.node_xy()
    field = 3.0 + 0.01 * (xn - grid.x0) - 0.02 * (yn - grid.y0)
    x = grid.x0 + rng.uniform(0, 11 * 250.0, 200)
    y = grid.y0 + rng.uniform(0, 8 * 250.0, 200)
    w = grid.bilinear(x, y)
    assert w.inside.all()
    np.testing.assert_allclose(w.weights.sum(axis=1), 1.0)
    np.testing.assert_allclose(w.interpolate(field), 3.0 + 0.01 * (x - grid.x0)
                               - 0.02 * (y - grid.y0), atol=1e-9)
    np.testing.assert_allclose(np.sum(w.dweights_dx * field[w.nodes], axis=1), 0.01, atol=1e-12)
    np.testing.assert_allclose(np.sum(w.dweights_dy * field[w.nodes], axis=1), -0.02, atol=1e-12)


def test_weight_derivatives_match_finite_differences(rng):
    grid = MapGrid(CRS, x0=0.0, y0=0.0, spacing=100.0, nx=5, ny=5)
    x, y = rng.uniform(10, 390, 50), rng.uniform(10, 390, 50)
    w = grid.bilinear(x, y)
    eps = 1e-4
    wx = grid.bilinear(x + eps, y)
    keep = (wx.nodes == w.nodes).all(axis=1)
    np.testing.assert_allclose(((wx.weights - w.weights) / eps)[keep], w.dweights_dx[keep],
                               atol=1e-8)


def test_covering_and_projection_round_trip():
    lon, lat = np.array([32.9, 33.1]), np.array([60.0, 60.05])
    grid0 = MapGrid(CRS, 0, 0, 1, 2, 2)
    x, y = grid0.to_xy(lon, lat)
    grid = MapGrid.covering(CRS, x, y, spacing=250.0, margin=500.0)
    assert grid.x0 <= x.min() - 500 and grid.x[-1] >= x.max() + 500
    assert grid.x0 % 250.0 == 0
    lon2, lat2 = grid.to_lonlat(x, y)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)
    np.testing.assert_allclose(lat2, lat, atol=1e-10)


def test_xy_jacobian_matches_projection_numerically():
    grid = MapGrid(CRS, 0, 0, 1, 2, 2)
    lon, lat = np.array([31.0, 34.5]), np.array([59.5, 61.0])
    jac = grid.xy_jacobian_en(lon, lat)
    # 1 m east and north on the sphere-of-curvature approximation (ample for a 1e-5 check)
    a, e2 = 6378137.0, 0.00669438
    s = np.sin(np.radians(lat))
    n_rad = a / np.sqrt(1 - e2 * s**2)
    m_rad = a * (1 - e2) / (1 - e2 * s**2) ** 1.5
    dlon = np.degrees(1.0 / (n_rad * np.cos(np.radians(lat))))
    dlat = np.degrees(1.0 / m_rad)
    x0, y0 = grid.to_xy(lon, lat)
    xe, ye = grid.to_xy(lon + dlon, lat)
    xn, yn = grid.to_xy(lon, lat + dlat)
    num = np.stack([np.stack([xe - x0, xn - x0], -1), np.stack([ye - y0, yn - y0], -1)], -2)
    np.testing.assert_allclose(jac, num, atol=2e-5)
    assert jac[0, 0, 1] == pytest.approx(num[0, 0, 1], abs=2e-5)
