"""The field along the track: knots, their tie to the sources, and the gravitation per interval.

Knots ``f i`` hold the disturbance (O-frame east, north, up; mGal) at points ``spacing`` metres
of 3-D path apart along the trajectory (a stationary period is one point). Two families:

- *knot-source* rows: the part of the field the sources and the level do not represent,
  ``z_i = f_i - K_i s - B_i c`` (``B_i`` the level and gradient basis; short wavelengths
  of bodies shallower than the sources), is a
  first-order Gauss-Markov process in path length with correlation length ``L`` and sigma
  ``sigma_i``::

      r_0 = z_0 / sigma_0,   r_i = (z_i - phi_i rho_i z_{i-1}) / (sigma_i sqrt(1 - phi_i^2))
      phi_i = exp(-(s_i - s_{i-1}) / L),   rho_i = sigma_i / sigma_{i-1}

  It is defined per metre of path: it does not depend on the keyframe interval.
- *gravitation* rows, one per IMU interval k, at the interval's midpoint p::

      g_k = gamma_grav(p) + R_eo MGAL ((1 - u) f_i + u f_{i+1})
            + up(p) (water max(ssh - h(p), 0) + water / 2 (tide_k + a(t)) + earth_k) + w_k

  ``u`` is the midpoint's path position between knots i and i+1 (fixed by the trajectory the
  knots were placed on); ``water`` = 4 pi G rho_w: the water layer, which the harmonic sources
  cannot hold. Below the static surface ``ssh`` each metre of depth adds 4 pi G rho_w to the
  up component (a Bouguer slab above that pulls up and one no longer below that pulled down);
  a tide that raises the surface over a point at a fixed height adds the slab above only, 2 pi
  G rho_w per metre: ``tide_k`` the survey's known tide (a ``t, ssh`` series minus its mean)
  and ``a(t)`` the sea-level offset process (:mod:`vgrav.factors.sea_level`) where there is
  one. ``earth_k`` the solid-Earth tide, and ``w_k`` white with a density (``sigma`` sqrt(s))
  so that its information per second does not depend on the keyframe interval: the linear
  interpolation between knots and numerical slack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.earth.ellipsoids import MGAL, Ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef, normal_gravity_gradient_ecef
from vgrav.factors.state import F, G, L, Q, W, X

__all__ = ["Knots", "knot_gravitation_family", "knot_source_families", "place_knots"]


@dataclass(frozen=True)
class Knots:
    """Knot points along the path and each keyframe interval's place between them.

    Attributes
    ----------
    s : (n,)
        Path length of each knot (m), ``spacing`` apart.
    t : (n,)
        Time the trajectory first reaches each knot (s).
    pos_e : (n, 3)
        ECEF positions of the knots on that trajectory (m).
    interval_knot, interval_u : (K-1,)
        Knot i (the interval interpolates i and i+1) and the path fraction u in [0, 1] of each
        keyframe interval's midpoint.
    key_s : (K,)
        Path length of each keyframe on the trajectory the knots were placed on (m).
    """

    s: np.ndarray
    t: np.ndarray
    pos_e: np.ndarray
    interval_knot: np.ndarray
    interval_u: np.ndarray
    key_s: np.ndarray

    @property
    def n(self) -> int:
        return int(self.s.size)

    @property
    def spacing(self) -> float:
        return float(self.s[1] - self.s[0])

    def at_path(self, s_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Knot i and fraction u of path lengths ``s_query`` (m)."""
        i = np.clip(np.floor(s_query / self.spacing).astype(int), 0, self.n - 2)
        u = np.clip((s_query - self.s[i]) / self.spacing, 0.0, 1.0)
        return i, u

    def moved(self, pos_e: np.ndarray) -> Knots:
        """The same knots (path lengths, times, interval weights) at new positions."""
        return Knots(s=self.s, t=self.t, pos_e=np.asarray(pos_e, float),
                     interval_knot=self.interval_knot, interval_u=self.interval_u,
                     key_s=self.key_s)


def _normal_turn(rot_en: np.ndarray, lat: np.ndarray, h: np.ndarray, ell) -> np.ndarray:
    """(n, 3, 3) derivative of the ellipsoid normal with respect to the ECEF position."""
    e2 = ell.f * (2.0 - ell.f)
    w = 1.0 - e2 * np.sin(np.radians(lat)) ** 2
    n_rad = ell.a / np.sqrt(w)
    m_rad = ell.a * (1.0 - e2) / w**1.5
    east, north = rot_en[:, :, 0], rot_en[:, :, 1]
    return (east[:, :, None] * east[:, None, :] / (n_rad + h)[:, None, None]
            + north[:, :, None] * north[:, None, :] / (m_rad + h)[:, None, None])


def path_length(pos_e: np.ndarray) -> np.ndarray:
    """Cumulative 3-D path length (m) of a sequence of positions."""
    step = np.linalg.norm(np.diff(pos_e, axis=0), axis=1)
    return np.r_[0.0, np.cumsum(step)]


def place_knots(t_key: np.ndarray, pos_e_key: np.ndarray, spacing: float) -> Knots:
    """Knots every ``spacing`` metres of 3-D path along the keyframe positions."""
    s_key = path_length(pos_e_key)
    n = max(int(np.ceil(s_key[-1] / spacing)) + 1, 2)
    s = np.arange(n) * spacing
    # the first keyframe at or beyond each knot's path length, and the fraction between it and
    # its predecessor (stationary keyframes share one s: the first of them is taken)
    k = np.clip(np.searchsorted(s_key, s, side="left"), 1, s_key.size - 1)
    ds = s_key[k] - s_key[k - 1]
    frac = np.where(ds > 0, (s - s_key[k - 1]) / np.where(ds > 0, ds, 1.0), 1.0)
    frac = np.clip(frac, 0.0, 1.0)
    pos = pos_e_key[k - 1] + frac[:, None] * (pos_e_key[k] - pos_e_key[k - 1])
    t = t_key[k - 1] + frac * (t_key[k] - t_key[k - 1])
    knots = Knots(s=s, t=t, pos_e=pos, interval_knot=np.zeros(0, int),
                  interval_u=np.zeros(0), key_s=s_key)
    i, u = knots.at_path(0.5 * (s_key[:-1] + s_key[1:]))
    return Knots(s=s, t=t, pos_e=pos, interval_knot=i, interval_u=u, key_s=s_key)


def knot_source_families(knots: Knots, kernel: np.ndarray, basis: np.ndarray,
                         sigma: np.ndarray, length: float) -> list[FactorFamily]:
    """The Gauss-Markov rows tying the knots to the sources and the level.

    Parameters
    ----------
    kernel : (n, 3, n_src)
        :func:`~vgrav.factors.field_sources.source_kernel` at the knots.
    basis : (n, 3, n_level)
        :func:`~vgrav.factors.field_sources.level_basis` at the knots.
    sigma : (n, 3)
        Stationary sigma of the unrepresented field at each knot (mGal).
    length : float
        Correlation length in path length (m).
    """
    n = knots.n
    sigma = np.asarray(sigma, float)
    eye = np.eye(3)
    inv0 = 1.0 / sigma[0]
    j_f0 = (inv0[:, None] * eye)[None]
    j_q0 = -(inv0[:, None] * kernel[0])[None]
    j_l0 = -(inv0[:, None] * basis[0])[None]

    def eval0(est) -> Linearization:
        z = est.knots[0] - kernel[0] @ est.sources - basis[0] @ est.level
        return Linearization(residual=(z * inv0)[None], jacobians=[j_f0, j_q0, j_l0])

    fams = [FactorFamily(name="knot_source", keys=stack_keys([F(0)], [Q(0)], [L(0)]),
                         evaluate=eval0)]
    ds = np.diff(knots.s)
    phi = np.exp(-ds / length)[:, None] * (sigma[1:] / sigma[:-1])  # phi * rho, (n-1, 3)
    inv = 1.0 / (sigma[1:] * np.sqrt(-np.expm1(-2.0 * ds / length))[:, None])
    j_fi = inv[:, :, None] * eye
    j_fp = -(phi * inv)[:, :, None] * eye
    j_q = -inv[:, :, None] * (kernel[1:] - phi[:, :, None] * kernel[:-1])
    j_l = -inv[:, :, None] * (basis[1:] - phi[:, :, None] * basis[:-1])

    def evaluate(est) -> Linearization:
        z = (est.knots - np.einsum("nij,j->ni", kernel, est.sources)
             - np.einsum("nij,j->ni", basis, est.level))
        r = (z[1:] - phi * z[:-1]) * inv
        return Linearization(residual=r, jacobians=[j_fi, j_fp, j_q, j_l])

    idx = np.arange(1, n)
    keys = stack_keys(F(idx), F(idx - 1), np.full(n - 1, Q(0), np.uint64),
                      np.full(n - 1, L(0), np.uint64))
    fams.append(FactorFamily(name="knot_source", keys=keys, evaluate=evaluate))
    return fams


def knot_gravitation_family(ellipsoid: Ellipsoid, knots: Knots, rot_eo: np.ndarray,
                            intervals: np.ndarray, t_mid: np.ndarray, span: np.ndarray,
                            tide_up: np.ndarray, ssh: np.ndarray, water: float,
                            density: float, *, sea_level=None,
                            sea_tide: np.ndarray | None = None) -> FactorFamily:
    """Gravitation rows of the given intervals (see the module docstring).

    Parameters
    ----------
    rot_eo : (3, 3)
        The O frame (columns east, north, up) in ECEF.
    t_mid, span : (n,)
        Mid time and length (s) of each interval.
    tide_up, ssh : (n,)
        Solid-Earth tide (m/s^2, up) and the survey's static sea-surface height (m above the
        ellipsoid) at each interval.
    water : float
        4 pi G rho_w (s^-2): the up component of the disturbance grows by this per metre of
        water above the point.
    density : float
        White-noise density of each component (m/s^2 sqrt(s)); a row's sigma is
        ``density / sqrt(span)``.
    sea_level : SeaLevelModel, optional
        The sea-level offset process; its knots enter the water term.
    sea_tide : (n,), optional
        The survey's known tide at each interval (m; a series minus its mean).
    """
    ell = ellipsoid
    intervals = np.asarray(intervals, int)
    n = intervals.size
    i = knots.interval_knot[intervals]
    u = knots.interval_u[intervals]
    inv = np.sqrt(np.asarray(span, float)) / float(density)  # (n,)
    cols = [G(intervals), X(intervals), X(intervals + 1), F(i), F(i + 1)]
    j_g = inv[:, None, None] * np.eye(3)
    base = -(MGAL * inv)[:, None, None] * rot_eo
    j_fi = base * (1.0 - u)[:, None, None]
    j_fj = base * u[:, None, None]
    tide_up = np.asarray(tide_up, float)
    ssh = np.asarray(ssh, float)
    sea_tide = np.zeros(n) if sea_tide is None else np.asarray(sea_tide, float)
    if sea_level is not None:
        w_i, wa, wb = sea_level.weights(np.asarray(t_mid, float))
        cols += [W(w_i), W(w_i + 1)]

    def evaluate(est) -> Linearization:
        p = 0.5 * (est.pos_e[intervals] + est.pos_e[intervals + 1])
        lat, lon, h = ecef_to_geodetic(p, ell)
        rot_en = enu_to_ecef_matrix(lat, lon)
        up = rot_en[:, :, 2]
        gamma = normal_gravity_ecef(p, ell, centrifugal=False)
        f = (1.0 - u)[:, None] * est.knots[i] + u[:, None] * est.knots[i + 1]
        moving = sea_tide.copy()
        if sea_level is not None:
            x = est.sea_level
            moving += np.einsum("nk,nk->n", wa, x[w_i]) + np.einsum("nk,nk->n", wb, x[w_i + 1])
        column = ssh - h
        wet = column > 0.0
        up_term = water * (np.where(wet, column, 0.0) + 0.5 * wet * moving) + tide_up
        pred = gamma + MGAL * f @ rot_eo.T + up * up_term[:, None]
        resid = (est.grav_e[intervals] - pred) * inv[:, None]
        # d pred / d p: the normal gradient, the water column (dh/dp = up^T) and the turn of
        # the normal along which it acts (d up / dp = e e^T / (N + h) + n n^T / (M + h))
        d_pred = normal_gravity_gradient_ecef(p, ell, centrifugal=False)
        d_pred = d_pred - (water * wet)[:, None, None] * up[:, :, None] * up[:, None, :]
        d_pred = d_pred + up_term[:, None, None] * _normal_turn(rot_en, lat, h, ell)
        half = -0.5 * inv[:, None, None] * d_pred
        j_k = np.zeros((n, 3, 6))
        j_k1 = np.zeros((n, 3, 6))
        j_k[:, :, 3:] = half @ est.rot_eb[intervals]
        j_k1[:, :, 3:] = half @ est.rot_eb[intervals + 1]
        jacs = [j_g, j_k, j_k1, j_fi, j_fj]
        if sea_level is not None:
            d_w = -(inv * 0.5 * water * wet)[:, None, None] * up[:, :, None]  # (n, 3, 1)
            jacs += [d_w * wa[:, None, :], d_w * wb[:, None, :]]
        return Linearization(residual=resid, jacobians=jacs)

    return FactorFamily(name="field", keys=stack_keys(*cols), evaluate=evaluate)
