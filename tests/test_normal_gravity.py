"""Normal gravity vector and gradient against GeographicLib, boule and finite differences."""

from __future__ import annotations

import warnings

import boule
import numpy as np
import pytest

from vgrav.factors.earth.ellipsoids import ELLIPSOIDS, get_ellipsoid
from vgrav.factors.earth.geodesy import geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import (
    fixture_gravity,
    normal_gravity_ecef,
    normal_gravity_enu,
    normal_gravity_gradient_ecef,
    normal_gravity_magnitude,
)

EPS = np.finfo(float).eps

# Reference values printed in issue 2 (GeographicLib NormalGravity). The tolerance of each is
# half a unit of its last printed digit (the issue's own rounding), never looser than 1e-9 m/s^2.
ISSUE_MAGNITUDES = [
    ("WGS84", 0.0, 9.7803253359),
    ("WGS84", 90.0, 9.8321849379),
    ("GRS80", 0.0, 9.7803267715),
    ("PZ-90.11", 0.0, 9.7803283585),
    ("PZ-90.11", 90.0, 9.8321880050),
]
# (lat, h, north, up, north printed resolution, up printed resolution), WGS84
ISSUE_NORTH_UP = [
    (45.0, -100.0, 8.144617e-7, -9.80650634, 1e-13, 1e-8),
    (45.0, -3000.0, 2.444197e-5, -9.81546110, 1e-11, 1e-8),
    (27.99, 8820.0, -5.949967e-5, -9.76453906, 1e-11, 1e-8),
]

# Full-precision values from GeographicLib 2.1.2 C++ (Debian libgeographiclib-dev), printed
# with %.17g by the program listed in docs/earth_model.md: per row ellipsoid, lat, lon, h,
# Geocentric::Forward position (m), NormalGravity::U gravity vector (ECEF), NormalGravity::Gravity
# (north, up) at (lat, h), NormalGravity::V0 gravitation vector (ECEF); m/s^2.
GEOGRAPHICLIB_NORMAL_GRAVITY = [
    ("PZ-90.11", 0.0, 0.0, 0.0,
     (6378136.0, 0.0, 0.0),
     (-9.780328358471921, 0.0, 0.0),
     (0.0, -9.780328358471921),
     (-9.814244059131404, 0.0, 0.0)),
    ("PZ-90.11", 90.0, 0.0, 0.0,
     (0.0, 0.0, 6356751.361768879),
     (0.0, 0.0, -9.832188005042765),
     (0.0, -9.832188005042765),
     (0.0, 0.0, -9.832188005042765)),
    ("PZ-90.11", 45.0, 10.0, -100.0,
     (4448888.173065794, 784459.01906629, 4487277.041460139),
     (-6.828903022824344, -1.204119851565526, -6.934248707538951),
     (8.144624858985594e-07, -9.806509381532177),
     (-6.852559959513247, -1.2082912077846917, -6.934248707538951)),
    ("PZ-90.11", 45.0, 10.0, -3000.0,
     (4446868.7167688655, 784102.9344347802, 4485226.431794697),
     (-6.835155253503488, -1.2052222885238724, -6.940563974582637),
     (2.4441991208767888e-05, -9.815464145364087),
     (-6.8588014517454114, -1.2093917512651047, -6.940563974582637)),
    ("PZ-90.11", 27.99, 86.93, 8820.0,
     (302271.3849278162, 5635927.476516626, 2979665.705204379),
     (-0.4617783953676629, -8.60997658490191, -4.582722551706473),
     (-5.949973203023262e-05, -9.764542081499076),
     (-0.4633857216788515, -8.639945596103942, -4.582722551706473)),
    ("PZ-90.11", -33.4, -70.5, -6000.0,
     (1777579.353775678, -5019729.242305082, -3487776.724545996),
     (-2.7351040513745177, 7.723695574135456, 5.402677650709013),
     (-4.495737001075639e-05, -9.814539891875443),
     (-2.7445563191312936, 7.7503879548519645, 5.402677650709013)),
    ("PZ-90.11", 59.9, 30.2, 10000.0,
     (2775845.677105461, 1615580.7634273146, 5503548.845536083),
     (-4.2426306951578905, -2.4692700296547976, -8.4684218679718),
     (-7.057329453363792e-05, -9.788328694103491),
     (-4.257391238216494, -2.4778608708603818, -8.4684218679718)),
    ("PZ-90.11", 89.5, 120.0, -4000.0,
     (-27905.675666739382, 48334.04807433113, 6352507.837294501),
     (0.0429546009812994, -0.07439955131845853, -9.844154343101799),
     (5.684768788066785e-07, -9.844529197569154),
     (0.0431029892474972, -0.07465656733476017, -9.844154343101799)),
    ("PZ-90.11", -89.99, -179.0, 500.0,
     (-1116.856744784138, -19.494806995724865, -6357251.264289895),
     (0.00171550873914084, 2.9944316426628043e-05, 9.830646340139854),
     (1.4205369807968743e-09, -9.830646489868915),
     (0.0017214476183111216, 3.0047979948146147e-05, 9.830646340139854)),
    ("PZ-90.11", 12.3, 179.9, -250.0,
     (-6232422.623952352, 10877.64056143959, 1349792.696114975),
     (9.5588561662347, -0.016683368222686883, -2.084169999975933),
     (8.480997384374689e-07, -9.78344387883619),
     (9.591997036874234, -0.016741210012382688, -2.084169999975933)),
    ("WGS84", 0.0, 0.0, 0.0,
     (6378137.0, 0.0, 0.0),
     (-9.780325335903889, 0.0, 0.0),
     (0.0, -9.780325335903889),
     (-9.814241041880866, 0.0, 0.0)),
    ("WGS84", 90.0, 0.0, 0.0,
     (0.0, 0.0, 6356752.314245179),
     (0.0, 0.0, -9.832184937863401),
     (0.0, -9.832184937863401),
     (0.0, 0.0, -9.832184937863401)),
    ("WGS84", 45.0, 10.0, -100.0,
     (4448888.88600363, 784459.1447764662, 4487277.698187801),
     (-6.828900902309051, -1.2041194776614668, -6.934246554312459),
     (8.144616598926291e-07, -9.806506336409242),
     (-6.852557842788996, -1.2082908345490955, -6.934246554312459)),
    ("WGS84", 45.0, 10.0, -3000.0,
     (4446869.429706703, 784103.0601449563, 4485227.08852236),
     (-6.83515313006701, -1.2052219141047293, -6.940561818423818),
     (2.4441966395727377e-05, -9.815461096070232),
     (-6.858799332099976, -1.2093913775144247, -6.940561818423818)),
    ("WGS84", 27.99, 86.93, 8820.0,
     (302271.4327137994, 5635928.367498535, 2979666.1349025285),
     (-0.4617782525511636, -8.60997392205166, -4.582721134337904),
     (-5.949967195739703e-05, -9.764539061548472),
     (-0.4633855791164539, -8.639942937991485, -4.582721134337904)),
    ("WGS84", -33.4, -70.5, -6000.0,
     (1777579.63646567, -5019730.040596994, -3487777.2306970395),
     (-2.735103202860333, 7.723693178005316, 5.4026759746687665),
     (-4.495732427400867e-05, -9.814536847121452),
     (-2.7445554721203114, 7.750385562966738, 5.4026759746687665)),
    ("WGS84", 59.9, 30.2, 10000.0,
     (2775846.1260287506, 1615581.0247069083, 5503549.659223122),
     (-4.242629376853766, -2.469269262383475, -8.468419236498022),
     (-7.057322343761996e-05, -9.788325652510931),
     (-4.257389922299517, -2.477860104978412, -8.468419236498022)),
    ("WGS84", 89.5, 120.0, -4000.0,
     (-27905.680238697816, 48334.05599319542, 6352508.789730902),
     (0.04295458757255811, -0.07439952809383733, -9.844151270188732),
     (5.684763023094952e-07, -9.844526124539069),
     (0.043102975863067265, -0.07465654415224748, -9.844151270188732)),
    ("WGS84", -89.99, -179.0, 500.0,
     (-1116.856927637584, -19.494810187443637, -6357252.21676618),
     (0.0017155082040275407, 2.994430708619066e-05, 9.830643273691253),
     (1.4205355431447936e-09, -9.830643423420268),
     (0.0017214470841701445, 3.0047970624680712e-05, 9.830643273691253)),
    ("WGS84", 12.3, 179.9, -250.0,
     (-6232423.6030977545, 10877.642270372438, 1349792.8894151147),
     (9.558853210710982, -0.016683363064319653, -2.0841693555674485),
     (8.480988777925802e-07, -9.783440853871836),
     (9.591994086557117, -0.016741204863102696, -2.0841693555674485)),
    ("GRS80", 0.0, 0.0, 0.0,
     (6378137.0, 0.0, 0.0),
     (-9.780326771534893, 0.0, 0.0),
     (0.0, -9.780326771534893),
     (-9.81424247751187, 0.0, 0.0)),
    ("GRS80", 90.0, 0.0, 0.0,
     (0.0, 0.0, 6356752.314140347),
     (0.0, 0.0, -9.83218636851958),
     (0.0, -9.83218636851958),
     (0.0, 0.0, -9.83218636851958)),
    ("GRS80", 45.0, 10.0, -100.0,
     (4448888.886040192, 784459.1447829132, 4487277.698076672),
     (-6.828901900331494, -1.204119653639751, -6.934247567731116),
     (8.144615826211066e-07, -9.806507769599575),
     (-6.852558840811634, -1.2082910105274138, -6.934247567731116)),
    ("GRS80", 45.0, 10.0, -3000.0,
     (4446869.429743264, 784103.0601514031, 4485227.0884112315),
     (-6.835154128996068, -1.2052220902428745, -6.940562832766291),
     (2.4441964046495457e-05, -9.815462530564766),
     (-6.858800331029229, -1.209391553652604, -6.940562832766291)),
    ("GRS80", 27.99, 86.93, 8820.0,
     (302271.43271489005, 5635928.36751887, 2979666.1348151388),
     (-0.4617783202050915, -8.609975183476491, -4.5827218057241135),
     (-5.949966626683789e-05, -9.764540492117977),
     (-0.46338564677038757, -8.639944199416425, -4.5827218057241135)),
    ("GRS80", -33.4, -70.5, -6000.0,
     (1777579.63647452, -5019730.040621985, -3487777.230599258),
     (-2.735103603272575, 7.723694308734606, 5.402676765620037),
     (-4.495731994147434e-05, -9.8145382839522),
     (-2.7445558725326005, 7.750386693696161, 5.402676765620037)),
    ("GRS80", 59.9, 30.2, 10000.0,
     (2775846.1260629036, 1615581.024726786, 5503549.659109597),
     (-4.242629995571467, -2.469269622485776, -8.468420471443723),
     (-7.057321671055661e-05, -9.788327079947846),
     (-4.257390541017399, -2.4778604650808185, -8.468420471443723)),
    ("GRS80", 89.5, 120.0, -4000.0,
     (-27905.68023915827, 48334.05599399295, 6352508.789626065),
     (0.0429545938226783, -0.07439953891936307, -9.844152702580645),
     (5.68476247839178e-07, -9.844527556985526),
     (0.04310298211318991, -0.07465655497777747, -9.844152702580645)),
    ("GRS80", -89.99, -179.0, 500.0,
     (-1116.8569276560013, -19.49481018776511, -6357252.216661347),
     (0.0017155084536472497, 2.9944311443318888e-05, 9.8306447041239),
     (1.4205354067521603e-09, -9.830644853852936),
     (0.0017214473337899513, 3.0047974981810648e-05, 9.8306447041239)),
    ("GRS80", 12.3, 179.9, -250.0,
     (-6232423.603102389, 10877.642270380527, 1349792.8893715965),
     (9.55885461327576, -0.01668336551225947, -2.084169661376575),
     (8.480987960801656e-07, -9.78344228939027),
     (9.591995489121919, -0.016741207311042557, -2.084169661376575)),
]
# Our implementation agrees with these to 9e-15 m/s^2; the bound leaves room for other libms.
GEOGRAPHICLIB_TOL = 1e-12


@pytest.mark.parametrize(("name", "lat", "ref"), ISSUE_MAGNITUDES)
def test_issue_magnitudes(name, lat, ref):
    got = normal_gravity_magnitude(lat, 0.0, name)
    assert abs(got - ref) <= 0.5e-10 + 1e-15


@pytest.mark.parametrize(("lat", "h", "north", "up", "res_n", "res_u"), ISSUE_NORTH_UP)
def test_issue_north_up(lat, h, north, up, res_n, res_u):
    g = normal_gravity_enu(lat, 33.0, h, "WGS84")
    assert abs(g[0]) < 1e-14
    assert abs(g[1] - north) <= 0.5 * res_n
    assert abs(g[2] - up) <= 0.5 * res_u


@pytest.mark.parametrize("row", GEOGRAPHICLIB_NORMAL_GRAVITY, ids=lambda r: f"{r[0]}-{r[1]}-{r[3]}")
def test_against_geographiclib_full_precision(row):
    name, lat, lon, h, r_ref, g_ref, north_up_ref, grav_ref = row
    r_e = np.array(r_ref)
    np.testing.assert_allclose(normal_gravity_ecef(r_e, name), g_ref, rtol=0,
                               atol=GEOGRAPHICLIB_TOL)
    np.testing.assert_allclose(normal_gravity_ecef(r_e, name, centrifugal=False), grav_ref,
                               rtol=0, atol=GEOGRAPHICLIB_TOL)
    g_enu = normal_gravity_enu(lat, lon, h, name)
    np.testing.assert_allclose(g_enu[1:], north_up_ref, rtol=0, atol=GEOGRAPHICLIB_TOL)
    # Geocentric::Forward agrees to one ulp of an Earth-size coordinate.
    np.testing.assert_allclose(geodetic_to_ecef(lat, lon, h, name), r_ref, rtol=0,
                               atol=2.0**-29)


def _u_direction(r_e, ell):
    """Unit normal of the confocal ellipsoid through r_e (direction of grad u)."""
    e2 = ell.linear_eccentricity**2
    t = np.sum(r_e**2, axis=-1) - e2
    s = 0.5 * (t + np.sqrt(t * t + 4 * e2 * r_e[..., 2] ** 2))
    n = np.stack([r_e[..., 0] / (s + e2), r_e[..., 1] / (s + e2), r_e[..., 2] / s], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize("name", list(ELLIPSOIDS))
def test_against_boule(name, rng):
    ell = get_ellipsoid(name)
    be = {"WGS84": boule.WGS84, "GRS80": boule.GRS80}.get(name) or ell.to_boule()
    lat = rng.uniform(-90, 90, 2000)
    h = rng.uniform(-6000, 10000, 2000)
    with warnings.catch_warnings():
        # boule warns below the ellipsoid; its closed form is the same continuation there.
        warnings.simplefilter("ignore", UserWarning)
        g_boule = be.normal_gravity((None, lat, h), si_units=True)
    r_e = geodetic_to_ecef(lat, 0.0, h, ell)
    g_e = normal_gravity_ecef(r_e, ell)
    # boule returns |gamma_u| only (Lakshmanan 1991 / Li & Gotze 2001): compare that component
    # exactly. boule's GRS80 uses the rounded 1/f = 298.257222101 (4e-13 relative): 1e-11.
    gamma_u = -np.sum(g_e * _u_direction(r_e, ell), axis=-1)
    np.testing.assert_allclose(gamma_u, g_boule, rtol=0, atol=1e-11)
    # The full magnitude exceeds it by gamma_beta^2 / (2 gamma), below 1e-9 m/s^2 up to 10 km.
    excess = np.linalg.norm(g_e, axis=-1) - g_boule
    assert excess.min() > -1e-11
    assert excess.max() < 1e-9


def test_gravity_minus_gravitation_is_centrifugal(rng):
    ell = get_ellipsoid("PZ-90.11")
    r_e = geodetic_to_ecef(rng.uniform(-90, 90, 50), rng.uniform(-180, 180, 50),
                           rng.uniform(-6000, 1e4, 50), ell)
    d = normal_gravity_ecef(r_e, ell) - normal_gravity_ecef(r_e, ell, centrifugal=False)
    expected = ell.omega**2 * r_e * np.array([1.0, 1.0, 0.0])
    np.testing.assert_allclose(d, expected, rtol=0, atol=1e-15)


def test_on_surface_gravity_is_normal_to_ellipsoid(rng):
    lat = rng.uniform(-90, 90, 200)
    g = normal_gravity_enu(lat, rng.uniform(-180, 180, 200), 0.0, "GRS80")
    assert np.abs(g[:, :2]).max() < 1e-14
    # Somigliana's closed formula on the surface.
    ell = get_ellipsoid("GRS80")
    s2 = np.sin(np.radians(lat)) ** 2
    somigliana = ell.gamma_equator * (1 + ell.somigliana_k * s2) / np.sqrt(1 - ell.e2 * s2)
    np.testing.assert_allclose(-g[:, 2], somigliana, rtol=0, atol=1e-14 * 10)


def _points(rng, ell, n):
    lat = np.concatenate([[0.0, 90.0, -89.999, 45.0], rng.uniform(-90, 90, n - 4)])
    lon = rng.uniform(-180, 180, n)
    h = np.concatenate([[-6000.0, 1e4, 0.0, -300.0], rng.uniform(-6000, 1e4, n - 4)])
    return geodetic_to_ecef(lat, lon, h, ell)


@pytest.mark.parametrize("centrifugal", [True, False])
@pytest.mark.parametrize("name", ["PZ-90.11", "WGS84"])
def test_gradient_against_central_differences(name, centrifugal, rng):
    ell = get_ellipsoid(name)
    r_e = _points(rng, ell, 40)
    hess = normal_gravity_gradient_ecef(r_e, ell, centrifugal=centrifugal)
    # Error bound of a central difference with step d: truncation d^2/6 |g'''| with
    # |g'''| <= 24 GM / r^5 (point mass; J2 adds < 1 %), plus rounding 2 eps |g| / (2 d) of the
    # two evaluations; a factor 4 margin. d = 20 m balances the two (about 2e-16 s^-2).
    step = 20.0
    r_min = np.linalg.norm(r_e, axis=-1).min()
    g_max = 9.9
    bound = 4 * (step**2 / 6 * 24 * ell.gm / r_min**5 + 2 * EPS * g_max / (2 * step))
    for j in range(3):
        d = np.zeros(3)
        d[j] = step
        fd = (normal_gravity_ecef(r_e + d, ell, centrifugal=centrifugal)
              - normal_gravity_ecef(r_e - d, ell, centrifugal=centrifugal)) / (2 * step)
        np.testing.assert_allclose(hess[:, :, j], fd, rtol=0, atol=bound)


def test_gradient_laplace_poisson_symmetry(rng):
    ell = get_ellipsoid("WGS84")
    r_e = _points(rng, ell, 500)
    for centrifugal, trace in [(True, 2 * ell.omega**2), (False, 0.0)]:
        hess = normal_gravity_gradient_ecef(r_e, ell, centrifugal=centrifugal)
        # entries are ~3e-6 s^-2: rounding of a three-term sum is ~1e-21
        np.testing.assert_allclose(np.trace(hess, axis1=-2, axis2=-1), trace, rtol=0,
                                   atol=1e-20)
        np.testing.assert_allclose(hess, np.swapaxes(hess, -1, -2), rtol=0, atol=1e-21)
    # The vertical gradient is the familiar free-air gradient, about 0.3086 mGal/m.
    lat, lon = 45.0, 10.0
    r0 = geodetic_to_ecef(lat, lon, 0.0, ell)
    up = geodetic_to_ecef(lat, lon, 1.0, ell) - r0
    # d(g_up)/dh: g_up = -|g| grows towards zero upwards, so |g| falls by this much per metre.
    dg_up_dh = up @ normal_gravity_gradient_ecef(r0, ell) @ up
    assert dg_up_dh == pytest.approx(3.086e-6, rel=2e-3)


def test_far_and_deep_points():
    ell = get_ellipsoid("WGS84")
    # Far away the field tends to point mass + J2; the next term (J4 (a/r)^4) is below 1e-8.
    r_far = np.array([0.0, 4.2e7, 1.0e7])
    g = normal_gravity_ecef(r_far, ell, centrifugal=False)
    r = np.linalg.norm(r_far)
    c = 1.5 * ell.j2 * (ell.a / r) ** 2
    zr2 = (r_far[2] / r) ** 2
    g_j2 = -ell.gm * r_far / r**3 * np.array(
        [1 + c * (1 - 5 * zr2), 1 + c * (1 - 5 * zr2), 1 + c * (3 - 5 * zr2)]
    )
    np.testing.assert_allclose(g, g_j2, rtol=1e-8)
    # Deep inside (E/u > 0.5: closed forms for q) the field stays continuous across the switch.
    e = ell.linear_eccentricity
    r_a = np.array([[0.0, 0.0, 2 * e * (1 - 1e-12)], [0.0, 0.0, 2 * e * (1 + 1e-12)]])
    g_a = normal_gravity_gradient_ecef(r_a, ell)
    np.testing.assert_allclose(g_a[0], g_a[1], rtol=1e-8)
    with pytest.raises(ValueError, match="focal disc"):
        normal_gravity_ecef(np.array([1000.0, 0.0, 0.0]), ell)


def test_bad_shape():
    with pytest.raises(ValueError, match="shape"):
        normal_gravity_ecef(np.zeros(4), "WGS84")


def test_fixture_gravity_hand_values():
    # Formula (9) by hand: at 45 deg sin^2 = 1/2, sin^2(90 deg) = 1.
    assert fixture_gravity(0.0, 0.0) == pytest.approx(9.78030, abs=1e-15)
    assert fixture_gravity(90.0, 0.0) == pytest.approx(9.78030 * 1.005302, abs=1e-14)
    expected = 9.78030 * (1 + 0.005302 / 2 - 0.000007) - 2 * 1.543e-6 * 100.0
    assert fixture_gravity(45.0, 100.0) == pytest.approx(expected, abs=1e-14)
    assert fixture_gravity(45.0, 100.0, w0_squared=0.0) == pytest.approx(expected + 3.086e-4)
    # Helmert's 1901 formula: within 4.1 mGal of GRS80 on the ellipsoid at every latitude.
    lat = np.linspace(-90, 90, 181)
    diff = fixture_gravity(lat, 0.0) - normal_gravity_magnitude(lat, 0.0, "GRS80")
    assert np.abs(diff).max() < 4.1e-5


def test_shapes_broadcast(rng):
    ell = get_ellipsoid("WGS84")
    r_e = _points(rng, ell, 8).reshape(2, 4, 3)
    g = normal_gravity_ecef(r_e, ell)
    hess = normal_gravity_gradient_ecef(r_e, ell)
    assert g.shape == (2, 4, 3)
    assert hess.shape == (2, 4, 3, 3)
    np.testing.assert_array_equal(g[1, 2], normal_gravity_ecef(r_e[1, 2], ell))
    np.testing.assert_array_equal(hess[1, 2], normal_gravity_gradient_ecef(r_e[1, 2], ell))
    assert normal_gravity_enu(np.zeros((3, 1)), np.zeros(5), 0.0, ell).shape == (3, 5, 3)
    assert normal_gravity_magnitude(45.0, 0.0, ell).shape == ()


def test_nan_propagates():
    r_e = np.array([[np.nan, 0.0, 0.0], [6.4e6, 0.0, 0.0]])
    g = normal_gravity_ecef(r_e, "WGS84")
    hess = normal_gravity_gradient_ecef(r_e, "WGS84")
    assert np.all(np.isnan(g[0])) and np.all(np.isnan(hess[0]))
    assert np.all(np.isfinite(g[1])) and np.all(np.isfinite(hess[1]))
