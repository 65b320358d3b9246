"""Geodetic <-> ECEF, ENU rotation and product CRS, cross-checked against pygeodesy (Karney)."""

from __future__ import annotations

import numpy as np
import pygeodesy
import pyproj
import pytest

from vgrav.factors.earth.ellipsoids import ELLIPSOIDS, get_ellipsoid
from vgrav.factors.earth.geodesy import (
    ecef_to_enu,
    ecef_to_geodetic,
    enu_to_ecef,
    enu_to_ecef_matrix,
    enu_to_ned,
    geodetic_to_ecef,
    ned_to_enu,
    product_crs,
    utm_epsg,
)

# Double precision floor of a coordinate of Earth-radius size: one unit in the last place of
# numbers in [2^22, 2^23) m is 2^-30 m = 9.3e-10 m, and a longitude near 180 degrees carries
# 1 ulp = 2.8e-14 deg = 3.2e-9 m on the equator. A round trip passes through several roundings
# (GeographicLib's own Geocentric round trip shows 4.8e-9 m maximum on the same points), so the
# bound on the maximum is 6 ulp; the rms must stay at the 1e-9 m the issue asks for.
ULP_EARTH = 2.0**-30
MAX_ROUNDTRIP = 6 * ULP_EARTH
RMS_ROUNDTRIP = 1e-9


def _random_geodetic(rng, n):
    lat = rng.uniform(-90.0, 90.0, n)
    lat[:4] = [90.0, -90.0, 0.0, 89.9999999]
    lon = rng.uniform(-180.0, 180.0, n)
    h = rng.uniform(-6000.0, 10000.0, n)
    h[4:6] = [-6000.0, 10000.0]
    return lat, lon, h


@pytest.mark.parametrize("name", list(ELLIPSOIDS))
def test_roundtrip_geodetic_ecef(name, rng):
    ell = get_ellipsoid(name)
    lat, lon, h = _random_geodetic(rng, 200_000)
    r_e = geodetic_to_ecef(lat, lon, h, ell)
    lat2, lon2, h2 = ecef_to_geodetic(r_e, ell)
    r2_e = geodetic_to_ecef(lat2, lon2, h2, ell)
    err = np.linalg.norm(r2_e - r_e, axis=-1)
    assert err.max() < MAX_ROUNDTRIP
    assert np.sqrt(np.mean(err**2)) < RMS_ROUNDTRIP
    assert np.abs(h2 - h).max() < MAX_ROUNDTRIP
    # latitude error converted to metres along the meridian
    assert (np.abs(lat2 - lat) * np.pi / 180 * ell.a).max() < MAX_ROUNDTRIP


def test_known_points():
    ell = get_ellipsoid("WGS84")
    r_e = geodetic_to_ecef([0.0, 90.0, 0.0], [0.0, 0.0, 90.0], [0.0, 0.0, 100.0], ell)
    np.testing.assert_allclose(r_e[0], [ell.a, 0, 0], atol=1e-9)
    np.testing.assert_allclose(r_e[1], [0, 0, ell.b], atol=1e-9)
    np.testing.assert_allclose(r_e[2], [0, ell.a + 100.0, 0], atol=1e-9)
    lat, lon, h = ecef_to_geodetic(r_e, ell)
    np.testing.assert_allclose(lat, [0, 90, 0], atol=1e-14)
    np.testing.assert_allclose(h, [0, 0, 100], atol=1e-9)
    assert lon[2] == pytest.approx(90.0, abs=1e-14)


@pytest.mark.parametrize("name", ["PZ-90.11", "WGS84"])
def test_against_pygeodesy_karney(name, rng):
    ell = get_ellipsoid(name)
    ecef = pygeodesy.EcefKarney(pygeodesy.Ellipsoid(ell.a, ell.b, name=f"vgrav-{name}"))
    lat, lon, h = _random_geodetic(rng, 300)
    r_e = geodetic_to_ecef(lat, lon, h, ell)
    r_k = np.array([ecef.forward(a, b, c).xyz for a, b, c in zip(lat, lon, h, strict=True)])
    assert np.abs(r_k - r_e).max() < 4 * ULP_EARTH
    back = [ecef.reverse(*p) for p in r_e]
    lat_k = np.array([g.lat for g in back])
    h_k = np.array([g.height for g in back])
    lat2, _, h2 = ecef_to_geodetic(r_e, ell)
    assert np.abs(h_k - h2).max() < 4 * ULP_EARTH
    assert (np.abs(lat_k - lat2) * np.pi / 180 * ell.a).max() < 4 * ULP_EARTH


def test_broadcast_and_shapes():
    ell = "GRS80"
    r_e = geodetic_to_ecef(np.zeros((2, 3)), 10.0, 0.0, ell)
    assert r_e.shape == (2, 3, 3)
    lat, lon, h = ecef_to_geodetic(r_e, ell)
    assert lat.shape == lon.shape == h.shape == (2, 3)
    assert geodetic_to_ecef(45.0, 45.0, 0.0, ell).shape == (3,)
    with pytest.raises(ValueError, match="shape"):
        ecef_to_geodetic(np.zeros((4, 2)), ell)


def test_latitude_out_of_range():
    with pytest.raises(ValueError, match=r"\[-90, 90\].*first 95"):
        geodetic_to_ecef([10.0, 95.0], 0.0, 0.0, "WGS84")


def test_unknown_ellipsoid_name():
    with pytest.raises(ValueError, match="valid names"):
        geodetic_to_ecef(0.0, 0.0, 0.0, "Krassowsky")


def test_enu_matrix_is_the_frame_of_the_normal(rng):
    ell = get_ellipsoid("WGS84")
    lat = rng.uniform(-89, 89, 50)
    lon = rng.uniform(-180, 180, 50)
    rot = enu_to_ecef_matrix(lat, lon)
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), eye, atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-14)
    # Columns by finite differences of the geodetic -> ECEF map: up along dh, north along dlat,
    # east along dlon.
    step = 1e-6
    r0 = geodetic_to_ecef(lat, lon, 0.0, ell)
    for col, (dlat, dlon, dh) in enumerate([(0, step, 0), (step, 0, 0), (0, 0, 1.0)]):
        d = geodetic_to_ecef(lat + dlat, lon + dlon, dh, ell) - r0
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        np.testing.assert_allclose(d, rot[..., :, col], atol=1e-6)
    v_enu = rng.normal(size=(50, 3))
    np.testing.assert_allclose(ecef_to_enu(enu_to_ecef(v_enu, lat, lon), lat, lon), v_enu,
                               atol=1e-14)


def test_ned_enu():
    v = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(ned_to_enu(v), [[2.0, 1.0, -3.0]])
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(v)), v)


@pytest.mark.parametrize(
    ("lon", "lat", "epsg"),
    [
        (30.2, 59.9, 32636),
        (-70.5, -33.4, 32719),
        (179.99, 0.0, 32660),
        (-180.0, 10.0, 32601),
        (180.0, 10.0, 32601),
        (5.0, 60.0, 32632),  # Norway exception
        (15.0, 78.0, 32633),  # Svalbard exception
        (0.0, 85.0, 32661),
        (0.0, -81.0, 32761),
    ],
)
def test_utm_epsg(lon, lat, epsg):
    assert utm_epsg(lon, lat) == epsg


def test_utm_epsg_agrees_with_pyproj_query(rng):
    for lon, lat in zip(rng.uniform(-179, 179, 8), rng.uniform(-79, 55, 8), strict=True):
        info = pyproj.database.query_utm_crs_info(
            datum_name="WGS 84",
            area_of_interest=pyproj.aoi.AreaOfInterest(lon, lat, lon, lat),
        )
        codes = {int(i.code) for i in info}
        assert utm_epsg(lon, lat) in codes


def test_product_crs():
    assert product_crs("auto", 30.2, 59.9).to_epsg() == 32636
    assert product_crs("AUTO", 30.2, -59.9).to_epsg() == 32736
    assert product_crs(3857, 0, 0).to_epsg() == 3857
    assert product_crs(np.int64(32636), 0, 0).to_epsg() == 32636
    assert product_crs("EPSG:32636", 0, 0).to_epsg() == 32636
    assert product_crs("32636", 0, 0).to_epsg() == 32636


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("EPSG:4326", "not a projected CRS"),
        ("EPSG:999999", "unknown EPSG code"),
        ("utm", "must be 'auto' or an EPSG code"),
        (True, "must be 'auto' or an EPSG code"),
        (2.5, "must be 'auto' or an EPSG code"),
        ("EPSG:2249", "not metres"),  # NAD83 Massachusetts, US survey feet
    ],
)
def test_product_crs_errors(spec, match):
    with pytest.raises(ValueError, match=match):
        product_crs(spec, 30.0, 60.0)


def test_utm_epsg_invalid_centre():
    with pytest.raises(ValueError, match="not a valid position"):
        utm_epsg(float("nan"), 10.0)
