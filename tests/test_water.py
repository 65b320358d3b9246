"""Pressure to depth (TEOS-10) and the water-layer gradient against independent values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vgrav.factors.earth.ellipsoids import G_NEWTON, MGAL
from vgrav.factors.earth.water import pressure_to_depth, water_layer_dg, water_layer_gradient

# TEOS-10 check values of gsw_z_from_p (gsw_cv_v3_0, shipped with gsw's tests): p dbar, lat, z m
TEOS10_CHECK = [
    (10.0, 11.0, -9.942927523660437),
    (176.0, 9.5, -174.9335741012277),
    (6131.0, 11.0, -6010.854959777581),
    (6131.0, 9.5, -6011.145705261728),
    (101.0, 59.0, -100.03144703507563),
]


@pytest.mark.parametrize(("p", "lat", "z"), TEOS10_CHECK)
def test_teos10_check_values(p, lat, z):
    # gsw's own check tolerance for z_from_p is 2.3e-8 m
    assert pressure_to_depth(p, lat) == pytest.approx(-z, abs=2.3e-8)


def _unesco_depth(p, lat):
    """Fofonoff & Millard (1983), UNESCO Tech. Pap. Mar. Sci. 44: depth from pressure."""
    x = math.sin(math.radians(lat)) ** 2
    gr = 9.780318 * (1.0 + (5.2788e-3 + 2.36e-5 * x) * x) + 1.092e-6 * p
    return (((-1.82e-15 * p + 2.279e-10) * p - 2.2512e-5) * p + 9.72659) * p / gr


def test_against_unesco_1983():
    # UNESCO's own check value: 10000 dbar at 30 degrees is 9712.653 m.
    assert _unesco_depth(10000.0, 30.0) == pytest.approx(9712.653, abs=1e-3)
    # TEOS-10's standard ocean is a little lighter than UNESCO's (S = 35, T = 0): the depths
    # agree to 1.2e-4 of the depth over the whole range (1.08 m at 10000 dbar).
    for p in [100.0, 1000.0, 3000.0, 6000.0, 10000.0]:
        for lat in [0.0, 30.0, 60.0, 90.0]:
            assert pressure_to_depth(p, lat) == pytest.approx(_unesco_depth(p, lat), rel=1.2e-4)
    assert pressure_to_depth(1000.0, 30.0) == pytest.approx(990.8, abs=0.05)


def test_depth_vectorised_and_nan():
    d = pressure_to_depth(np.array([[0.0, np.nan, 300.0]]), 45.0)
    assert d.shape == (1, 3)
    assert d[0, 0] == 0.0
    assert np.isnan(d[0, 1])
    assert d[0, 2] == pytest.approx(297.6, abs=0.5)
    with pytest.raises(ValueError, match="latitude"):
        pressure_to_depth(10.0, 91.0)


def test_water_layer_gradient_value():
    grad = water_layer_gradient(1027.0)
    assert grad == -4 * math.pi * G_NEWTON * 1027.0
    assert grad / MGAL == pytest.approx(-0.0861, abs=5e-5)
    assert water_layer_dg(310.0, 300.0, 1027.0) == pytest.approx(10 * grad)
    for bad in [0.0, -1.0, float("nan"), float("inf")]:
        with pytest.raises(ValueError, match="water density"):
            water_layer_gradient(bad)


def _cylinder_g_down(depth, radius, thickness, rho):
    """Downward attraction on the axis of a uniform water cylinder (top at 0, bottom at
    ``thickness``) at ``depth`` inside it, from the on-axis disc formula
    dg = 2 pi G rho dz (1 - z / sqrt(z^2 + R^2)) integrated over the layer below (pulling down)
    and the layer above (pulling up)."""

    def column(t):  # attraction of a cylinder of thickness t seen from one end face
        return 2 * math.pi * G_NEWTON * rho * (t + radius - math.hypot(t, radius))

    return column(thickness - depth) - column(depth)


def test_water_layer_gradient_against_cylinder_layer():
    # Independent route: the water's own attraction inside a wide layer. Between two depths it
    # changes by -4 pi G rho per metre; a layer of radius R and thickness T departs from the
    # infinite slab by a relative T/R.
    rho = 1027.0
    radius, thickness = 1e6, 1000.0
    d0, d1 = 100.0, 400.0
    slope = (_cylinder_g_down(d1, radius, thickness, rho)
             - _cylinder_g_down(d0, radius, thickness, rho)) / (d1 - d0)
    assert slope == pytest.approx(water_layer_gradient(rho), rel=thickness / radius)
