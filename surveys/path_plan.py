"""The simulated vehicle's horizontal path: straight pieces and smooth-curvature turns in arc
length (:class:`Path`), and the turn-straight-turn connection of two lines
(:func:`plan_connection`).

A turn changes the heading with a curvature that ramps up and down with the S7 smooth step
(:mod:`vgrav.surveys.jets`), so that the yaw rate is bounded and the angular acceleration
continuous. Positions inside a turn are the integral of (sin theta, cos theta) represented by a
Chebyshev series (degree 24 per piece of at most 45 degrees, converged to rounding); velocity and
acceleration are that series' exact derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as C
from numpy.polynomial import polynomial as P
from scipy.optimize import brentq

from vgrav.surveys.errors import InputError
from vgrav.surveys.jets import S7_INT

__all__ = ["Path", "plan_connection"]

#: Heading change per Chebyshev piece of a turn (rad) and the series degree: sin/cos over 45
#: degrees are resolved to rounding by degree 24 (the coefficients fall below 1e-17).
_MAX_PIECE_ANGLE = math.pi / 4.0
_CHEB_DEGREE = 24


_GL_X, _GL_W = np.polynomial.legendre.leggauss(32)


@dataclass
class _Piece:
    s0: float
    length: float
    kind: str                 # "line" | "curve"
    e0: float
    n0: float
    theta0: float             # heading at the start (rad)
    theta_poly: np.ndarray | None = None   # theta(u) - theta0, increasing powers of u
    cheb: tuple | None = None  # (cE, cE1, cE2, cN, cN1, cN2) on u in [0, L]


class Path:
    """A horizontal path: straight pieces and smooth-curvature turns, in arc length s (m).

    East/north in the tangent plane of the area centre, heading clockwise from north (rad).
    """

    def __init__(self, e0: float, n0: float, theta0: float):
        self.pieces: list[_Piece] = []
        self._e, self._n, self._theta = float(e0), float(n0), float(theta0)
        self._s = 0.0
        self._starts: np.ndarray | None = None

    @property
    def end(self) -> tuple[float, float, float, float]:
        """(s, east, north, heading) at the current end of the path."""
        return self._s, self._e, self._n, self._theta

    def straight(self, length: float) -> None:
        if length <= 0:
            return
        self.pieces.append(_Piece(self._s, length, "line", self._e, self._n, self._theta))
        self._e += length * math.sin(self._theta)
        self._n += length * math.cos(self._theta)
        self._s += length
        self._starts = None

    def curve(self, length: float, theta_poly: np.ndarray) -> None:
        """Append a piece whose heading is theta_end + poly(u), u in [0, length]."""
        theta0 = self._theta
        def heading(x):
            u = (x + 1.0) * 0.5 * length
            return theta0 + P.polyval(u, theta_poly)
        c_sin = C.chebinterpolate(lambda x: np.sin(heading(x)), _CHEB_DEGREE)
        c_cos = C.chebinterpolate(lambda x: np.cos(heading(x)), _CHEB_DEGREE)
        half = 0.5 * length
        ce = C.chebint(c_sin, lbnd=-1.0, scl=half)
        cn = C.chebint(c_cos, lbnd=-1.0, scl=half)
        ce[0] += self._e
        cn[0] += self._n
        cheb = (ce, c_sin, C.chebder(c_sin) / half, cn, c_cos, C.chebder(c_cos) / half)
        self.pieces.append(_Piece(self._s, length, "curve", self._e, self._n, theta0,
                                  np.asarray(theta_poly, float), cheb))
        self._e = float(C.chebval(1.0, ce))
        self._n = float(C.chebval(1.0, cn))
        self._theta = theta0 + float(P.polyval(length, theta_poly))
        self._s += length
        self._starts = None

    def turn(self, delta: float, kappa_max: float, ramp: float) -> None:
        """Append a turn changing the heading by ``delta`` rad (positive: to starboard)."""
        for length, poly in _turn_pieces(delta, kappa_max, ramp):
            self.curve(length, poly)

    @property
    def length(self) -> float:
        return self._s

    def evaluate(self, s):
        """Position and heading with their s-derivatives at arc lengths ``s``.

        Returns
        -------
        dict of arrays: e, n, e_s, n_s, e_ss, n_ss, th, th_s, th_ss, th_sss.
        """
        s = np.asarray(s, dtype=float)
        if self._starts is None:
            self._starts = np.array([p.s0 for p in self.pieces])
        out = {k: np.zeros(s.shape) for k in
               ("e", "n", "e_s", "n_s", "e_ss", "n_ss", "th", "th_s", "th_ss", "th_sss")}
        if not self.pieces:
            out["e"][:] = self._e
            out["n"][:] = self._n
            out["th"][:] = self._theta
            return out
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)
        for i in np.unique(idx):
            m = idx == i
            p = self.pieces[i]
            u = np.clip(s[m] - p.s0, 0.0, p.length)
            if p.kind == "line":
                st, ct = math.sin(p.theta0), math.cos(p.theta0)
                out["e"][m] = p.e0 + u * st
                out["n"][m] = p.n0 + u * ct
                out["e_s"][m] = st
                out["n_s"][m] = ct
                out["th"][m] = p.theta0
            else:
                x = 2.0 * u / p.length - 1.0
                ce, ce1, ce2, cn, cn1, cn2 = p.cheb
                out["e"][m] = C.chebval(x, ce)
                out["e_s"][m] = C.chebval(x, ce1)
                out["e_ss"][m] = C.chebval(x, ce2)
                out["n"][m] = C.chebval(x, cn)
                out["n_s"][m] = C.chebval(x, cn1)
                out["n_ss"][m] = C.chebval(x, cn2)
                tp = p.theta_poly
                out["th"][m] = p.theta0 + P.polyval(u, tp)
                out["th_s"][m] = P.polyval(u, P.polyder(tp))
                out["th_ss"][m] = P.polyval(u, P.polyder(tp, 2))
                out["th_sss"][m] = P.polyval(u, P.polyder(tp, 3))
        # beyond the end of the path the vehicle is at rest at its end point
        beyond = s > self._s
        if np.any(beyond):
            out["e"][beyond] = self._e
            out["n"][beyond] = self._n
            out["th"][beyond] = self._theta
            for k in ("e_s", "n_s", "e_ss", "n_ss", "th_s", "th_ss", "th_sss"):
                out[k][beyond] = 0.0
        return out


def _turn_profile(delta_abs, kappa_max: float, ramp: float):
    """Peak curvature and hold length of a turn of |heading change| ``delta_abs`` (rad)."""
    delta_abs = np.asarray(delta_abs, dtype=float)
    full = delta_abs >= kappa_max * ramp
    kp = np.where(full, kappa_max, delta_abs / ramp)
    hold = np.where(full, delta_abs / kappa_max - ramp, 0.0)
    return kp, hold


def _turn_pieces(delta: float, kappa_max: float, ramp: float) -> list[tuple[float, np.ndarray]]:
    """(length, heading polynomial) pieces of a turn: ramp up, hold (split), ramp down."""
    if delta == 0.0:
        return []
    sign = 1.0 if delta > 0 else -1.0
    kp, hold = (float(v) for v in _turn_profile(abs(delta), kappa_max, ramp))
    k = sign * kp
    # ramp up: theta(u) = k L IS7(u/L) = k * sum c_j u^j / L^(j-1)
    scale = np.array([ramp ** (1 - j) for j in range(len(S7_INT))])
    up = k * S7_INT * scale
    down = -up.copy()
    down[1] += k        # k u - k L IS7(u/L)
    pieces: list[tuple[float, np.ndarray]] = [(ramp, up)]
    if hold > 0:
        n = max(1, math.ceil(kp * hold / _MAX_PIECE_ANGLE - 1e-12))
        for _ in range(n):
            pieces.append((hold / n, np.array([0.0, k])))
    pieces.append((ramp, down))
    return pieces


def _turn_displacement(delta, kappa_max: float, ramp: float):
    """Displacement (in the frame of the start heading: along-right, along-forward) and length
    of turns with heading changes ``delta`` (array, rad), by 32-point Gauss-Legendre for the
    ramps and the closed form for the constant-curvature hold."""
    delta = np.asarray(delta, dtype=float)
    sign = np.where(delta >= 0, 1.0, -1.0)
    kp, hold = _turn_profile(np.abs(delta), kappa_max, ramp)
    u = 0.5 * (_GL_X + 1.0) * ramp
    w = 0.5 * _GL_W * ramp
    ramp_phi = kp[..., None] * ramp * P.polyval(u / ramp, S7_INT)       # (..., 32)
    a = (w * np.sin(ramp_phi)).sum(-1)
    b = (w * np.cos(ramp_phi)).sum(-1)
    phi1 = kp * ramp * 0.5
    phi2 = phi1 + kp * hold
    kps = np.where(kp > 0, kp, 1.0)
    a = a + np.where(hold > 0, (np.cos(phi1) - np.cos(phi2)) / kps, 0.0)
    b = b + np.where(hold > 0, (np.sin(phi2) - np.sin(phi1)) / kps, 0.0)
    down_phi = phi2[..., None] + kp[..., None] * (u - ramp * P.polyval(u / ramp, S7_INT))
    a = a + (w * np.sin(down_phi)).sum(-1)
    b = b + (w * np.cos(down_phi)).sum(-1)
    length = np.where(delta != 0.0, 2.0 * ramp + hold, 0.0)
    a = np.where(delta != 0.0, a, 0.0)
    b = np.where(delta != 0.0, b, 0.0)
    return sign * a, b, length


def _rotate(a, b, heading):
    """(right, forward) components in a frame of ``heading`` to (east, north)."""
    s, c = np.sin(heading), np.cos(heading)
    return a * c + b * s, b * c - a * s


def plan_connection(pa, heading_a: float, pb, heading_b: float, kappa_max: float,
                    ramp: float) -> tuple[float, float, float]:
    """Shortest turn-straight-turn path from (pa, heading_a) to (pb, heading_b).

    Returns
    -------
    delta1, straight, delta2 : float
        Heading change of the first turn (rad, positive to starboard), straight length (m),
        heading change of the second turn.
    """
    de, dn = pb[0] - pa[0], pb[1] - pa[1]
    two_pi = 2.0 * math.pi
    # straight ahead (the turn-straight-turn roots sit on the wrap points of the search)
    ahead = de * math.sin(heading_a) + dn * math.cos(heading_a)
    across = de * math.cos(heading_a) - dn * math.sin(heading_a)
    if (abs(math.remainder(heading_b - heading_a, two_pi)) < 1e-12 and ahead > 0
            and abs(across) < 1e-9 * max(1.0, ahead)):
        return 0.0, ahead, 0.0
    best = None
    grid = heading_a + (np.arange(1440) + 0.5) * two_pi / 1440
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            def parts(hc, s1=s1, s2=s2):
                d1 = s1 * np.mod(s1 * (hc - heading_a), two_pi)
                d2 = s2 * np.mod(s2 * (heading_b - hc), two_pi)
                a1, b1, l1 = _turn_displacement(d1, kappa_max, ramp)
                e1, n1 = _rotate(a1, b1, heading_a)
                a2, b2, l2 = _turn_displacement(d2, kappa_max, ramp)
                e2, n2 = _rotate(a2, b2, hc)
                re, rn = de - e1 - e2, dn - n1 - n2
                perp = re * np.cos(hc) - rn * np.sin(hc)
                along = re * np.sin(hc) + rn * np.cos(hc)
                return perp, along, d1, d2, l1 + l2
            perp, _, d1, d2, _ = parts(grid)
            jump = (np.abs(np.diff(d1)) > 1.0) | (np.abs(np.diff(d2)) > 1.0)
            change = (np.sign(perp[:-1]) != np.sign(perp[1:])) & ~jump
            for i in np.nonzero(change)[0]:
                hc = brentq(lambda h: float(parts(np.array(h))[0]), grid[i], grid[i + 1],
                            xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)
                _, along, d1v, d2v, lt = parts(np.array(hc))
                if along < 0:
                    continue
                total = float(lt + along)
                if best is None or total < best[0]:
                    best = (total, float(d1v), float(along), float(d2v))
    if best is None:
        raise InputError("lines: cannot connect two lines with the allowed turn rate; "
                         "increase [lines] tack_spacing or run_in, or [motion] max_turn_rate")
    return best[1], best[2], best[3]
