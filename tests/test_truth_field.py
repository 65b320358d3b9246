"""The truth field: choclo kernels, potential-field properties, signs, frames, water layer."""

from __future__ import annotations

import math

import choclo
import numpy as np
import pytest

from vgrav.factors.earth.ellipsoids import G_NEWTON, MGAL
from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.water import water_layer_gradient
from vgrav.surveys.truth_field import TruthField, prism_gravity_tangent

ELL = "PZ-90.11"
LAT0, LON0 = 43.5, 39.5
PRISMS = [[-800.0, 300.0, -500.0, 700.0, 600.0, 1500.0, 400.0],
          [500.0, 1400.0, -900.0, 100.0, 500.0, 900.0, -300.0]]
SPHERES = [[200.0, -300.0, 900.0, 250.0, 600.0]]


def _field(**kw) -> TruthField:
    args = {"ellipsoid": ELL, "lat0": LAT0, "lon0": LON0, "ssh": 0.0, "water_density": 1027.0,
            "prisms": PRISMS, "spheres": SPHERES}
    args.update(kw)
    return TruthField(**args)


def test_prism_kernel_matches_choclo():
    rng = np.random.default_rng(3)
    pts = rng.uniform([-2000, -2000, -400], [2000, 2000, -50], (20, 3))
    prism = [-300.0, 500.0, -200.0, 400.0, -1500.0, -600.0]
    g = prism_gravity_tangent(pts[:, 0], pts[:, 1], pts[:, 2], [prism], [350.0])
    for p, gi in zip(pts, g, strict=True):
        ref = [f(*p, *prism, 350.0) for f in
               (choclo.prism.gravity_e, choclo.prism.gravity_n, choclo.prism.gravity_u)]
        assert np.allclose(gi, ref, rtol=1e-12, atol=1e-20)


def test_far_prism_is_a_point_mass():
    # 100 m cube 5 km away: multipole terms ~ (a/r)^2 / 10 -> relative 1e-5
    g = prism_gravity_tangent(5000.0, 3000.0, 0.0, [[-50, 50, -50, 50, -1050, -950]], [1000.0])
    d = -np.array([5000.0, 3000.0, 1000.0])
    point = G_NEWTON * 1e6 * 1000.0 * d / np.linalg.norm(d) ** 3
    assert np.allclose(g, point, rtol=1e-5)


def _fd_bound(fld: TruthField, p: np.ndarray, step: float, order: int) -> float:
    """Bound on the central-difference truncation error of a derivative of the field.

    Every body lies at distance >= D from the stencil; superposing point masses, the k-th
    derivative of the potential of a mass M is bounded by k! G M / D^(k+1). The central
    difference of f' has error <= step^2 / 6 max|f'''| -> for order (1: V -> g, 2: g -> grad g)
    the bound is step^2 / 6 * (order + 2)! G M_total / D^(order + 3), plus rounding.
    """
    pr = fld.prisms
    vol = (pr[:, 1] - pr[:, 0]) * (pr[:, 3] - pr[:, 2]) * (pr[:, 5] - pr[:, 4])
    gm = G_NEWTON * np.sum(np.abs(fld.prism_density) * vol) + np.sum(np.abs(fld.sphere_gm))
    # distance to the nearest body (prism boxes, sphere surfaces), minus the stencil
    dmin = np.inf
    for b in pr:
        q = np.clip(p, [b[0], b[2], b[4]], [b[1], b[3], b[5]])
        dmin = min(dmin, np.linalg.norm(p - q))
    for c, r in zip(fld.sphere_centres, fld.sphere_radius, strict=True):
        dmin = min(dmin, np.linalg.norm(p - c) - r)
    dmin -= step
    return step ** 2 / 6.0 * math.factorial(order + 2) * gm / dmin ** (order + 3)


@pytest.mark.parametrize("point", [(0.0, 0.0, -300.0), (1200.0, -700.0, -350.0),
                                   (-1500.0, 900.0, -100.0)])
def test_potential_field_properties(point):
    """g = grad V, curl-free and divergence-free, within derived bounds."""
    fld = _field()
    p = np.array(point)
    h = 0.5
    eye = np.eye(3) * h
    g = fld.bodies_tangent(p)
    vals = fld.potential_tangent(np.array([p + s * e for e in eye for s in (1, -1)]))
    grad_v = (vals[0::2] - vals[1::2]) / (2 * h)
    bound1 = _fd_bound(fld, p, h, 1) + 4e-16 * np.max(np.abs(vals)) / h
    assert np.all(np.abs(grad_v - g) <= bound1), (grad_v - g, bound1)
    gp = fld.bodies_tangent(np.array([p + s * e for e in eye for s in (1, -1)]))
    jac = ((gp[0::2] - gp[1::2]) / (2 * h)).T      # jac[i, j] = d g_i / d x_j
    bound2 = _fd_bound(fld, p, h, 2) + 4e-16 * np.max(np.abs(gp)) / h
    assert abs(np.trace(jac)) <= 3 * bound2, (np.trace(jac), bound2)      # Laplace
    asym = jac - jac.T
    assert np.all(np.abs(asym) <= 2 * bound2), (asym, bound2)              # curl-free
    # the checks are not vacuous: the gradient is many times the bound
    assert np.max(np.abs(jac)) > 20 * bound2


def test_signs_on_a_single_point_mass():
    """A mass excess below: dg > 0; deflections point away from it (SURVEY_FORMAT signs).

    The plumb line tilts towards the mass, so the zenith (opposite g) tilts away from it: a
    mass to the north-east gives a zenith south-west of the normal: xi < 0 and eta < 0.
    Points above the sea surface (h > 0) have no water term.
    """
    fld = _field(prisms=(), spheres=[[0.0, 0.0, 1000.0, 200.0, 500.0]])
    ell = fld.ellipsoid
    above = geodetic_to_ecef(LAT0, LON0, 10.0, ell)
    dg, xi, eta = fld.components(above[None])
    gm = fld.sphere_gm[0]
    assert dg[0] == pytest.approx(gm / 1010.0 ** 2 / MGAL, rel=2e-3)   # up ~ normal here
    assert abs(xi[0]) < 1e-6 and abs(eta[0]) < 1e-6
    # the observer south-west of the mass: the mass is to the north-east
    sw = geodetic_to_ecef(LAT0 - 0.003, LON0 - 0.004, 10.0, ell)
    dg, xi, eta = fld.components(sw[None])
    assert dg[0] > 0 and xi[0] < 0 and eta[0] < 0
    ne = geodetic_to_ecef(LAT0 + 0.003, LON0 + 0.004, 10.0, ell)
    _, xi2, eta2 = fld.components(ne[None])
    assert xi2[0] > 0 and eta2[0] > 0
    # a mass deficit reverses everything
    neg = _field(prisms=(), spheres=[[0.0, 0.0, 1000.0, 200.0, -500.0]])
    dgn, xin, etan = neg.components(sw[None])
    assert dgn[0] < 0 and xin[0] > 0 and etan[0] > 0


def test_components_in_each_points_local_frame():
    """Far from the centre the vector is the same ECEF vector, expressed in the local frame:
    compare with a point mass written directly in ECEF."""
    fld = _field(prisms=(), spheres=[[6000.0, -4000.0, 1200.0, 300.0, 800.0]])
    ell = fld.ellipsoid
    # the sphere centre in ECEF, from the tangent frame
    c_e = fld.r0_e + fld.rot_e_enu0 @ fld.sphere_centres[0]
    lat, lon = 43.56, 39.58
    r = geodetic_to_ecef(lat, lon, 5.0, ell)
    d = c_e - r
    g_e = fld.sphere_gm[0] * d / np.linalg.norm(d) ** 3
    g_enu = enu_to_ecef_matrix(lat, lon).T @ g_e
    dgv_e = fld.disturbance_ecef(r[None])[0]
    assert np.allclose(dgv_e, g_e, rtol=1e-12, atol=1e-18)
    # the local frame is 0.07 deg from the centre's: using the centre's frame would be wrong
    wrong = enu_to_ecef_matrix(LAT0, LON0).T @ g_e
    assert np.abs(wrong - g_enu).max() > 1e-3 * np.abs(g_enu).max()
    from vgrav.factors.earth.normal_gravity import normal_gravity_enu
    _, xi, eta = fld.components(r[None])
    gam = np.linalg.norm(normal_gravity_enu(lat, lon, 5.0, ell))
    arcsec = math.pi / 648000
    assert xi[0] == pytest.approx(-g_enu[1] / gam / arcsec, rel=1e-9)
    assert eta[0] == pytest.approx(-g_enu[0] / gam / arcsec, rel=1e-9)


def test_water_layer_term():
    fld = _field(prisms=(), spheres=())
    grad = water_layer_gradient(1027.0) / MGAL
    assert grad == pytest.approx(-0.0861, abs=2e-4)
    depths = np.array([0.0, 10.0, 300.0, 1000.0])
    r = geodetic_to_ecef(LAT0, LON0, -depths, fld.ellipsoid)
    dg, xi, eta = fld.components(r)
    # atol: the geodetic round trip of the points leaves ~1e-9 m of height
    assert np.allclose(dg, grad * depths, rtol=1e-9, atol=1e-8)
    assert np.all(np.abs(xi) < 1e-12) and np.all(np.abs(eta) < 1e-12)
    # in the air above the mean sea surface the term vanishes (free air)
    up = geodetic_to_ecef(LAT0, LON0, 50.0, fld.ellipsoid)
    assert fld.components(up[None])[0][0] == 0.0
    # with a sea surface height the depth is measured from it
    raised = _field(prisms=(), spheres=(), ssh=2.0)
    dg2 = raised.components(geodetic_to_ecef(LAT0, LON0, -8.0, raised.ellipsoid)[None])[0]
    assert dg2[0] == pytest.approx(grad * 10.0, rel=1e-9)


def test_background_and_scenario_bodies():
    from vgrav.surveys.scenario import parse_scenario

    sc = parse_scenario({
        "area": {"lat": LAT0, "lon": LON0},
        "field": {"background_dg": 10.0, "background_xi": 3.0, "background_eta": -2.0,
                  "random": {"count": 4, "depth_min": 200.0, "depth_max": 800.0}}})
    fld = TruthField.from_scenario(sc, np.random.default_rng(5), extent=(-1000, 1000, -500, 500))
    assert fld.prisms.shape == (4, 6)
    assert np.all(fld.body_table[:, 4] >= sc.area.water_depth + 200.0 - 1e-9)
    assert np.all(fld.body_table[:, 4] <= sc.area.water_depth + 800.0 + 1e-9)
    only_bg = TruthField.from_scenario(parse_scenario({
        "area": {"lat": LAT0, "lon": LON0},
        "field": {"background_dg": 10.0, "background_xi": 3.0, "background_eta": -2.0}}),
        np.random.default_rng(0))
    r = geodetic_to_ecef(LAT0, LON0, 1.0, ELL)
    dg, xi, eta = only_bg.components(r[None])
    # dg is exact: it includes |dg_h|^2 / (2 gamma) of the 17 mGal horizontal part (1.5e-4)
    assert dg[0] == pytest.approx(10.0 + (17.15 ** 2) / (2 * 980400.0), abs=2e-6)
    assert (xi[0], eta[0]) == pytest.approx((3.0, -2.0), rel=1e-6)
