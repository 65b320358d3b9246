"""The simulator's true gravity field: normal gravity + buried bodies + water layer + background.

True gravity at an ECEF point r is

    g(r) = gamma(r) + delta_g(r),    delta_g = delta_g_bodies + delta_g_background + delta_g_water

- ``gamma``: the exact normal gravity vector of the survey ellipsoid
  (:func:`vgrav.factors.earth.normal_gravity.normal_gravity_ecef`, centrifugal included).
- ``delta_g_bodies``: the Newtonian attraction of buried rectangular prisms (choclo's prism
  kernels, Nagy et al. 2000 with Fukushima's safe functions) and homogeneous spheres (exact point
  masses outside them), with their density contrasts. Bodies are placed in the tangent plane of
  the area centre O (axis-aligned boxes; a body's depths are below the mean sea surface above
  its centre), the field is evaluated in that Cartesian frame at the exact position of each
  point and rotated into ECEF, so every point gets the east, north and up components of one
  and the same vector field (the local frame of the point is applied only when components
  are reported). It is a potential field: curl-free and harmonic outside the bodies.
- ``delta_g_background``: an optional constant vector (given as dg, xi, eta at O).
- ``delta_g_water``: the water-layer term. Normal gravity under water is the harmonic
  continuation of the exterior field, but true gravity at depth d below the mean sea surface
  lacks the attraction of the water above the point: the disturbance changes by
  ``-4 pi G rho_w`` (about -0.0861 mGal/m) per metre of depth relative to free air
  (:func:`vgrav.factors.earth.water.water_layer_gradient`). It is modelled as a plane layer down
  from the mean sea surface: ``delta_g_water = -water_layer_gradient(rho_w) * max(d, 0) * up``
  with ``d = ssh - h`` and ``up`` the ellipsoid normal at the point, i.e. a vertical-only term
  that makes dg smaller by 0.0861 mGal per metre of depth and leaves xi and eta unchanged.
  The truth map (at the reference depth) contains it at the reference depth; a vehicle at
  depth d sees ``map + water_layer_gradient * (d - d_ref)`` plus the (small) vertical change of
  the bodies' own field. The processor uses the same slab model.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from choclo.prism import kernel_e, kernel_n, kernel_pot, kernel_u

from vgrav.factors.earth.disturbance import disturbance_to_components
from vgrav.factors.earth.ellipsoids import G_NEWTON, MGAL, Ellipsoid
from vgrav.factors.earth.geodesy import (
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    resolve_ellipsoid,
)
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.earth.water import water_layer_gradient
from vgrav.surveys.scenario_sections import Prism

__all__ = ["TruthField", "prism_gravity_tangent", "prism_potential_tangent", "random_prisms"]


@numba.njit(cache=True)
def _prism_loop(e, n, u, prisms, density, out):  # pragma: no cover - compiled
    # One pass over the 8 vertices per prism: the three kernels share the shifted coordinates.
    for i in range(e.size):
        ge = 0.0
        gn = 0.0
        gu = 0.0
        for j in range(prisms.shape[0]):
            se = 0.0
            sn = 0.0
            su = 0.0
            for a in range(2):
                x = (prisms[j, 1] if a == 0 else prisms[j, 0]) - e[i]
                for b in range(2):
                    y = (prisms[j, 3] if b == 0 else prisms[j, 2]) - n[i]
                    for c in range(2):
                        z = (prisms[j, 5] if c == 0 else prisms[j, 4]) - u[i]
                        r = math.sqrt(x * x + y * y + z * z)
                        sgn = 1.0 if (a + b + c) % 2 == 0 else -1.0
                        se += sgn * kernel_e(x, y, z, r)
                        sn += sgn * kernel_n(x, y, z, r)
                        su += sgn * kernel_u(x, y, z, r)
            ge += density[j] * se
            gn += density[j] * sn
            gu += density[j] * su
        out[i, 0] = ge
        out[i, 1] = gn
        out[i, 2] = gu


@numba.njit(cache=True)
def _prism_pot_loop(e, n, u, prisms, density, out):  # pragma: no cover - compiled
    for i in range(e.size):
        acc = 0.0
        for j in range(prisms.shape[0]):
            s = 0.0
            for a in range(2):
                x = (prisms[j, 1] if a == 0 else prisms[j, 0]) - e[i]
                for b in range(2):
                    y = (prisms[j, 3] if b == 0 else prisms[j, 2]) - n[i]
                    for c in range(2):
                        z = (prisms[j, 5] if c == 0 else prisms[j, 4]) - u[i]
                        r = math.sqrt(x * x + y * y + z * z)
                        sgn = 1.0 if (a + b + c) % 2 == 0 else -1.0
                        s += sgn * kernel_pot(x, y, z, r)
            acc += density[j] * s
        out[i] = acc


def _points(e, n, u):
    e, n, u = np.broadcast_arrays(np.asarray(e, float), np.asarray(n, float),
                                  np.asarray(u, float))
    return np.ascontiguousarray(e.ravel()), np.ascontiguousarray(n.ravel()), \
        np.ascontiguousarray(u.ravel()), e.shape


def prism_gravity_tangent(e, n, u, prisms, density) -> np.ndarray:
    """Gravitational acceleration of prisms in a Cartesian east-north-up frame.

    Parameters
    ----------
    e, n, u : array_like
        Observation points, m.
    prisms : array_like, shape (M, 6)
        west, east, south, north, bottom, top (m, up positive), as in choclo/harmonica.
    density : array_like, shape (M,)
        Density contrasts, kg/m^3.

    Returns
    -------
    g : ndarray, shape (..., 3)
        (east, north, up) components, m/s^2 (up is negative above a positive mass).
    """
    e, n, u, shape = _points(e, n, u)
    prisms = np.ascontiguousarray(np.asarray(prisms, float).reshape(-1, 6))
    density = np.ascontiguousarray(np.asarray(density, float).ravel())
    out = np.zeros((e.size, 3))
    if prisms.shape[0]:
        _prism_loop(e, n, u, prisms, density, out)
    return (G_NEWTON * out).reshape((*shape, 3))


def prism_potential_tangent(e, n, u, prisms, density) -> np.ndarray:
    """Gravitational potential of prisms (J/kg, positive, g = grad V)."""
    e, n, u, shape = _points(e, n, u)
    prisms = np.ascontiguousarray(np.asarray(prisms, float).reshape(-1, 6))
    density = np.ascontiguousarray(np.asarray(density, float).ravel())
    out = np.zeros(e.size)
    if prisms.shape[0]:
        _prism_pot_loop(e, n, u, prisms, density, out)
    return (G_NEWTON * out).reshape(shape)


def random_prisms(sc, rng: np.random.Generator, extent=None) -> list[Prism]:
    """The ``[field.random]`` prisms of scenario ``sc``, drawn by ``rng``.

    Centres uniform within ``extent`` = (east_min, east_max, north_min, north_max) (m, the
    tangent plane of the area centre; the line pattern) widened by ``[field.random] extent``;
    sides, top depth below the sea floor and density contrast as the table says.

    Returns
    -------
    list of Prism
        As ``[[field.prism]]`` tables: depths below the mean sea surface (m), density
        contrast (kg/m^3).
    """
    r = sc.field.random
    e0, e1, n0, n1 = extent if extent is not None else (0.0, 0.0, 0.0, 0.0)
    out = []
    for _ in range(r.count):
        ce = rng.uniform(e0 - r.extent, e1 + r.extent)
        cn = rng.uniform(n0 - r.extent, n1 + r.extent)
        we, wn, th = rng.uniform(r.size_min, r.size_max, 3)
        top = sc.area.water_depth + rng.uniform(r.depth_min, r.depth_max)
        out.append(Prism(east_min=float(ce - we / 2), east_max=float(ce + we / 2),
                         north_min=float(cn - wn / 2), north_max=float(cn + wn / 2),
                         top=float(top), bottom=float(top + th),
                         density=float(rng.normal(0.0, r.density_sigma))))
    return out


class TruthField:
    """The true gravity field of a simulated survey (see the module docstring).

    Parameters
    ----------
    ellipsoid : Ellipsoid or str
    lat0, lon0 : float
        Area centre O (degrees): origin of the tangent frame the bodies are placed in.
    ssh : float
        Mean sea surface height above the ellipsoid, m.
    water_density : float
        kg/m^3.
    prisms : array_like, shape (M, 7)
        east_min, east_max, north_min, north_max, top depth, bottom depth (m below the mean
        sea surface), density contrast (kg/m^3).
    spheres : array_like, shape (K, 5)
        east, north, centre depth, radius (m), density contrast (kg/m^3).
    background : (dg, xi, eta)
        Constant disturbance at O (mGal, arcsec, arcsec), applied as a constant vector.
    """

    def __init__(self, *, ellipsoid: Ellipsoid | str, lat0: float, lon0: float, ssh: float,
                 water_density: float, prisms=(), spheres=(), background=(0.0, 0.0, 0.0)):
        self.ellipsoid = resolve_ellipsoid(ellipsoid)
        self.lat0, self.lon0, self.ssh = float(lat0), float(lon0), float(ssh)
        self.water_density = float(water_density)
        self.water_gradient = water_layer_gradient(water_density)
        ell = self.ellipsoid
        self.r0_e = geodetic_to_ecef(lat0, lon0, 0.0, ell)
        self.rot_e_enu0 = enu_to_ecef_matrix(lat0, lon0)
        w2 = 1.0 - ell.e2 * math.sin(math.radians(lat0)) ** 2
        self.radius_n0 = ell.a / math.sqrt(w2)
        self.radius_m0 = ell.a * (1.0 - ell.e2) / w2 ** 1.5
        pr = np.asarray(prisms, float).reshape(-1, 7)
        # depths below the mean sea surface at the body's centre -> tangent-frame up
        ce, cn = 0.5 * (pr[:, 0] + pr[:, 1]), 0.5 * (pr[:, 2] + pr[:, 3])
        drop = self._drop(ce, cn)
        self.prisms = np.column_stack([pr[:, 0], pr[:, 1], pr[:, 2], pr[:, 3],
                                       ssh - pr[:, 5] - drop, ssh - pr[:, 4] - drop])
        self.prism_density = pr[:, 6].copy()
        sp = np.asarray(spheres, float).reshape(-1, 5)
        self.sphere_centres = np.column_stack([sp[:, 0], sp[:, 1],
                                               ssh - sp[:, 2] - self._drop(sp[:, 0], sp[:, 1])])
        self.sphere_gm = G_NEWTON * 4.0 / 3.0 * math.pi * sp[:, 3] ** 3 * sp[:, 4]
        self.sphere_radius = sp[:, 3].copy()
        g0 = float(np.linalg.norm(normal_gravity_ecef(self.r0_e, ell)))
        dg, xi, eta = background
        arcsec = math.pi / 648000.0
        self.background_enu0 = np.array([-g0 * eta * arcsec, -g0 * xi * arcsec, -dg * MGAL])

    @classmethod
    def from_scenario(cls, sc, rng: np.random.Generator, extent=None) -> TruthField:
        """The field of scenario ``sc``; ``rng`` draws the ``[field.random]`` prisms inside
        ``extent`` = (east_min, east_max, north_min, north_max) of the line pattern."""
        f = sc.field
        prisms = [[p.east_min, p.east_max, p.north_min, p.north_max, p.top, p.bottom,
                   p.density] for p in (*f.prism, *random_prisms(sc, rng, extent))]
        spheres = [[m.east, m.north, m.depth, m.radius, m.density] for m in f.point_mass]
        return cls(ellipsoid=sc.scenario.ellipsoid, lat0=sc.area.lat, lon0=sc.area.lon,
                   ssh=sc.scenario.sea_surface_height, water_density=sc.scenario.water_density,
                   prisms=prisms, spheres=spheres,
                   background=(f.background_dg, f.background_xi, f.background_eta))

    def _drop(self, e, n):
        return e * e * (0.5 / self.radius_n0) + n * n * (0.5 / self.radius_m0)

    @property
    def body_table(self) -> np.ndarray:
        """Prisms as (M, 7) rows in the input convention (for reports)."""
        pr = self.prisms
        ce, cn = 0.5 * (pr[:, 0] + pr[:, 1]), 0.5 * (pr[:, 2] + pr[:, 3])
        drop = self._drop(ce, cn)
        return np.column_stack([pr[:, :4], self.ssh - pr[:, 5] - drop,
                                self.ssh - pr[:, 4] - drop, self.prism_density])

    def tangent(self, r_e) -> np.ndarray:
        """ECEF points (..., 3) in the tangent frame of O: (east, north, up), m."""
        r_e = np.asarray(r_e, float)
        return np.einsum("ji,...j->...i", self.rot_e_enu0, r_e - self.r0_e)

    def bodies_tangent(self, p) -> np.ndarray:
        """Attraction of the bodies plus the background at tangent-frame points (..., 3)."""
        p = np.asarray(p, float)
        g = prism_gravity_tangent(p[..., 0], p[..., 1], p[..., 2], self.prisms,
                                  self.prism_density)
        for c, gm in zip(self.sphere_centres, self.sphere_gm, strict=True):
            d = c - p
            r2 = np.einsum("...i,...i->...", d, d)
            g = g + (gm / (r2 * np.sqrt(r2)))[..., None] * d
        return g + self.background_enu0

    def bodies_ecef(self, r_e) -> np.ndarray:
        """Bodies + background disturbance at ECEF points, ECEF axes, m/s^2."""
        return np.einsum("ij,...j->...i", self.rot_e_enu0, self.bodies_tangent(self.tangent(r_e)))

    def water_ecef(self, r_e, geodetic=None) -> np.ndarray:
        """The water-layer term at ECEF points (ECEF axes, m/s^2); ``geodetic`` = (lat, lon, h)
        of the points if already known."""
        lat, lon, h = geodetic if geodetic is not None else ecef_to_geodetic(r_e, self.ellipsoid)
        up = enu_to_ecef_matrix(lat, lon)[..., :, 2]
        return (-self.water_gradient * np.maximum(self.ssh - h, 0.0))[..., None] * up

    def disturbance_ecef(self, r_e, geodetic=None) -> np.ndarray:
        """delta_g = g - gamma at ECEF points, ECEF axes, m/s^2."""
        return self.bodies_ecef(r_e) + self.water_ecef(r_e, geodetic)

    def gravity_ecef(self, r_e) -> np.ndarray:
        """True gravity g = gamma + delta_g (centrifugal included), ECEF axes, m/s^2."""
        return normal_gravity_ecef(r_e, self.ellipsoid) + self.disturbance_ecef(r_e)

    def components(self, r_e, geodetic=None):
        """(dg mGal, xi arcsec, eta arcsec) of the true disturbance at ECEF points."""
        r_e = np.asarray(r_e, float)
        if geodetic is None:
            geodetic = ecef_to_geodetic(r_e, self.ellipsoid)
        lat, lon, _ = geodetic
        rot = enu_to_ecef_matrix(lat, lon)
        dgv = np.einsum("...ji,...j->...i", rot, self.disturbance_ecef(r_e, geodetic))
        gam = np.einsum("...ji,...j->...i", rot, normal_gravity_ecef(r_e, self.ellipsoid))
        return disturbance_to_components(dgv, gam)

    def potential_tangent(self, p) -> np.ndarray:
        """Gravitational potential of the bodies (J/kg, g = grad V) at tangent-frame points."""
        p = np.asarray(p, float)
        v = prism_potential_tangent(p[..., 0], p[..., 1], p[..., 2], self.prisms,
                                    self.prism_density)
        for c, gm in zip(self.sphere_centres, self.sphere_gm, strict=True):
            v = v + gm / np.linalg.norm(p - c, axis=-1)
        return v + np.einsum("...i,i->...", p, self.background_enu0)
