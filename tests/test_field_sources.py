"""The equivalent-source field against harmonica, and its potential-field properties."""

from __future__ import annotations

import harmonica as hm
import numpy as np
import pyproj
import pytest

from vgrav.factors.earth.ellipsoids import G_NEWTON, get_ellipsoid
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.factors.field_sources import SourceLayer, level_basis, source_kernel
from vgrav.factors.grid import MapGrid

ELL = get_ellipsoid("WGS84")
LAT0, LON0 = 43.5, 39.5


def _grid():
    crs = pyproj.CRS.from_epsg(32637)
    x, y = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True).transform(LON0,
                                                                                         LAT0)
    return MapGrid(crs, x0=x - 400.0, y0=y - 300.0, spacing=200.0, nx=5, ny=4)


def _layer():
    grid = _grid()
    x, y = grid.node_xy()
    return SourceLayer.build(grid, x, y, -300.0, [(200.0, 250.0), (600.0, 700.0)],
                             margin_factor=0.5, origin_lonlat=(LON0, LAT0), origin_h=-300.0,
                             ellipsoid=ELL)


def test_kernel_matches_harmonica_point_masses():
    """Sources as point masses M = s D^2 / G; harmonica's point_gravity in the O frame."""
    layer = _layer()
    rng = np.random.default_rng(4)
    strengths = rng.normal(size=layer.n) * 3.0
    lat = LAT0 + rng.uniform(-0.003, 0.003, 25)
    lon = LON0 + rng.uniform(-0.004, 0.004, 25)
    h = rng.uniform(-320.0, 0.0, 25)
    pts = geodetic_to_ecef(lat, lon, h, ELL)
    ours = source_kernel(pts, layer) @ strengths  # (n, 3) O frame, mGal
    q = layer.local(layer.pos_e)
    p = layer.local(pts)
    masses = strengths * 1e-5 * layer.depth**2 / G_NEWTON  # mGal -> m/s^2, then kg
    coords = (p[:, 0], p[:, 1], p[:, 2])
    points = (q[:, 0], q[:, 1], q[:, 2])
    # harmonica: g_z positive downward, g_e and g_n the eastward and northward attraction
    g_e = hm.point_gravity(coords, points, masses, field="g_e", parallel=False)
    g_n = hm.point_gravity(coords, points, masses, field="g_n", parallel=False)
    g_z = hm.point_gravity(coords, points, masses, field="g_z", parallel=False)
    np.testing.assert_allclose(ours[:, 0], g_e, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours[:, 1], g_n, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours[:, 2], -g_z, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("what", ["sources", "level"])
def test_field_is_curl_free_and_divergence_free(what):
    """Central differences of the model field in the O frame: symmetric, trace-free gradient
    (a potential field outside its sources), for the sources and for the regional part."""
    layer = _layer()
    rng = np.random.default_rng(8)
    coef = rng.normal(size=layer.n if what == "sources" else 8)
    p0 = geodetic_to_ecef(np.array([LAT0 + 0.001]), np.array([LON0 - 0.001]),
                          np.array([-150.0]), ELL)[0]

    def field(p):
        if what == "sources":
            return source_kernel(p[None], layer)[0] @ coef
        return level_basis(p[None], layer)[0] @ coef

    step = 0.05  # m: truncation (step / D)^2 ~ 4e-8, rounding of ECEF 1e-16 * 6e6 / step
    grad = np.zeros((3, 3))
    for j in range(3):
        d = layer.rot_eo[:, j] * step  # along the O frame's axis j, in ECEF
        grad[:, j] = (field(p0 + d) - field(p0 - d)) / (2 * step)
    scale = np.abs(grad).max()
    np.testing.assert_allclose(grad, grad.T, atol=1e-6 * scale)
    assert abs(np.trace(grad)) < 1e-6 * scale, (np.trace(grad), scale)


def test_layers_lie_below_the_deepest_data():
    layer = _layer()
    from vgrav.factors.earth.geodesy import ecef_to_geodetic

    _, _, h = ecef_to_geodetic(layer.pos_e, ELL)
    np.testing.assert_allclose(np.sort(np.unique(np.round(h))), [-1000.0, -550.0])
    assert set(np.unique(layer.layer)) == {0, 1}
