"""Ellipsoid constants against published values (Moritz 1980, NIMA TR8350.2, GeographicLib)."""

from __future__ import annotations

import math

import pytest

from vgrav.factors.earth.ellipsoids import (
    ARCSEC,
    ELLIPSOIDS,
    MGAL,
    Ellipsoid,
    get_ellipsoid,
)


def test_names():
    assert set(ELLIPSOIDS) == {"PZ-90.11", "WGS84", "GRS80"}
    for name, ell in ELLIPSOIDS.items():
        assert ell.name == name
        assert get_ellipsoid(name) is ell


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match=r"unknown ellipsoid 'WGS-84'.*PZ-90\.11, WGS84, GRS80"):
        get_ellipsoid("WGS-84")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"a": -1.0, "f": 0.003, "gm": 3.9e14, "omega": 7e-5}, "semi-major"),
        ({"a": 6.4e6, "f": 1.5, "gm": 3.9e14, "omega": 7e-5}, "flattening"),
        ({"a": 6.4e6, "f": 0.003, "gm": float("nan"), "omega": 7e-5}, "GM"),
        ({"a": 6.4e6, "f": 0.003, "gm": 3.9e14, "omega": -1.0}, "omega"),
    ],
)
def test_invalid_constants(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Ellipsoid("bad", **kwargs)


def test_units():
    assert MGAL == 1e-5
    assert math.isclose(ARCSEC * 3600 * 180, math.pi, rel_tol=1e-15)


def test_grs80_derived_constants():
    # Moritz (1980), Geodetic Reference System 1980, derived geometric and physical constants.
    ell = get_ellipsoid("GRS80")
    assert ell.inverse_flattening == pytest.approx(298.257222101, abs=1e-9)
    assert ell.b == pytest.approx(6356752.3141, abs=1e-4)
    assert ell.e2 == pytest.approx(0.00669438002290, abs=1e-14)
    assert ell.ep2 == pytest.approx(0.00673949677548, abs=1e-14)
    assert ell.linear_eccentricity == pytest.approx(521854.0097, abs=1e-4)
    assert ell.m == pytest.approx(0.00344978600308, abs=1e-14)
    assert ell.u0 == pytest.approx(62636860.850, abs=1e-3)
    assert ell.j2 == pytest.approx(108263e-8, rel=1e-13)
    assert ell.gamma_equator == pytest.approx(9.7803267715, abs=1e-10)
    assert ell.gamma_pole == pytest.approx(9.8321863685, abs=1e-10)
    assert ell.somigliana_k == pytest.approx(0.001931851353, abs=1e-12)


def test_wgs84_derived_constants():
    # NIMA TR8350.2 (2000), tables 3.3 and 3.4.
    ell = get_ellipsoid("WGS84")
    assert ell.b == pytest.approx(6356752.3142, abs=1e-4)
    assert ell.e2 == pytest.approx(6.69437999014e-3, abs=1e-14)
    assert ell.j2 == pytest.approx(1.082629821313e-3, rel=1e-11)
    assert ell.u0 == pytest.approx(62636851.7146, abs=1e-4)
    assert ell.gamma_equator == pytest.approx(9.7803253359, abs=1e-10)
    assert ell.gamma_pole == pytest.approx(9.8321849378, abs=1e-10)


def test_pz9011_defined_by_j2():
    ell = get_ellipsoid("PZ-90.11")
    assert ell.a == 6378136.0
    assert ell.j2 == pytest.approx(1.08262575e-3, rel=1e-13)
    # The derived flattening agrees with the published rounded 1/f = 298.25784.
    assert ell.inverse_flattening == pytest.approx(298.25784, abs=5e-7)
    # GeographicLib NormalGravity(a, GM, omega, J2) values quoted in issue 2.
    assert ell.gamma_equator == pytest.approx(9.7803283585, abs=1e-10)
    assert ell.gamma_pole == pytest.approx(9.8321880050, abs=1e-10)


def test_from_j2_inverts_j2():
    ell = get_ellipsoid("WGS84")
    again = Ellipsoid.from_j2("x", ell.a, ell.j2, ell.gm, ell.omega)
    assert again.f == pytest.approx(ell.f, rel=1e-12)


def test_to_boule_matches():
    ell = get_ellipsoid("PZ-90.11")
    be = ell.to_boule()
    assert be.semiminor_axis == pytest.approx(ell.b, abs=1e-9)
    # boule evaluates q0 in closed form, which cancels to 1e-4 of its terms: 1e-12 relative.
    assert be.gravity_equator == pytest.approx(ell.gamma_equator, abs=1e-11)
    assert be.gravity_pole == pytest.approx(ell.gamma_pole, abs=1e-11)
