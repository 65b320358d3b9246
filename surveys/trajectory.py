"""The simulated vehicle's true motion: a smooth analytic trajectory from a line pattern.

Construction (everything analytic, nothing differentiated numerically):

- **Frame.** The motion is built in the tangent plane of the area centre O (on the ellipsoid):
  a Cartesian east-north-up frame fixed in ECEF, so ``r_e = r_O + R_enu(O) p`` and the ECEF
  velocity and acceleration are the same rotation of the tangent-frame derivatives. The up
  coordinate carries the ellipsoid's curvature to second order, ``U = h - E^2/(2 N0) -
  N^2/(2 M0)`` (N0, M0 the principal radii at O), so that the vehicle keeps its depth below the
  curved sea surface to about a millimetre over 10 km; the exact geodetic height follows from
  ``r_e`` wherever it is reported.
- **Path.** The horizontal path is a chain of straight pieces and turns parametrised by arc
  length s. A turn changes the heading with a curvature that ramps up and down with the C^3
  "septic smoothstep" S7(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7, so that the yaw rate is bounded
  (``max_turn_rate``) and the angular acceleration continuous. Positions inside a turn are the
  integral of (sin theta, cos theta) represented by a Chebyshev series (degree 24 per piece of
  at most 45 degrees, converged to rounding); velocity and acceleration are that series'
  exact derivatives, so position, velocity and acceleration are consistent by construction.
  Tacks are joined by turn-straight-turn connections (the shortest of the four left/right
  combinations).
- **Timing.** Speed along the path, depth and the envelopes that switch oscillations and waves
  on and off are sums of S7 steps in time; the arc length is the exact integral of the speed.
- **Depth keeping and attitude.** Depth, roll, pitch and heading carry small oscillations (two
  incommensurate sinusoids each, seeded phases); heading follows the path, roll leans out of
  turns by ``turn_roll_gain`` times the yaw rate.
- **Surfacing.** The vehicle hovers: it stops, ascends vertically, rides the waves at the
  surface for the GNSS fixes, descends and accelerates again. Waves are linear deep-water
  waves: a particle at depth d moves on circles of radius a exp(-k d), k = omega^2 / g; the
  vehicle follows the particle motion (heave and surge) and tilts with the surface slope.
- **Gravity ties.** The vehicle rests at the surface (calm: waves and oscillations are faded
  out) at the start and at the end.

Attitude angles of the model are held relative to the fixed tangent-plane NED axes of O, so the
body rate is the exact Euler-rate kinematics; the true attitude in each point's own local
frame (what truth/trajectory.csv reports) differs from them by the convergence of the meridians
and the tilt of the tangent plane (about 0.5 arcmin per km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as C
from numpy.polynomial import polynomial as P
from scipy.optimize import brentq

from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import (
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    resolve_ellipsoid,
)
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler
from vgrav.surveys.errors import InputError

__all__ = ["Jet", "StepProfile", "Path", "Phase", "Line", "TrajectorySample", "Trajectory",
           "build_trajectory", "plan_connection", "s7", "s7_integral"]

#: Heading change per Chebyshev piece of a turn (rad) and the series degree: sin/cos over 45
#: degrees are resolved to rounding by degree 24 (the coefficients fall below 1e-17).
_MAX_PIECE_ANGLE = math.pi / 4.0
_CHEB_DEGREE = 24
#: Standard gravity for the deep-water dispersion relation k = omega^2 / g.
_G_WAVES = 9.80665
#: Ratio of the second oscillation period to the first (golden ratio: never commensurate).
_PERIOD_RATIO = (1.0 + math.sqrt(5.0)) / 2.0
#: Time over which the waves fade in and out around the gravity ties (s).
_WAVE_FADE = 20.0

# S7 and its derivatives / integral as polynomial coefficients (increasing powers).
_S7 = np.array([0, 0, 0, 0, 35.0, -84.0, 70.0, -20.0])
_S7_D1 = P.polyder(_S7)
_S7_D2 = P.polyder(_S7, 2)
_S7_INT = P.polyint(_S7)


def s7(x):
    """The C^3 smooth step S7 on [0, 1] (0 below, 1 above)."""
    x = np.clip(x, 0.0, 1.0)
    return P.polyval(x, _S7)


def s7_integral(x):
    """Integral of S7 from 0 to x for x in [0, 1] (1/2 at x = 1)."""
    x = np.clip(x, 0.0, 1.0)
    return P.polyval(x, _S7_INT)


class Jet:
    """A function of time with its first and second derivatives (forward-mode, 2nd order).

    Arithmetic propagates the derivatives exactly (product and chain rules); used to build
    position, velocity and acceleration, and angles with their rates, from analytic parts.
    """

    __slots__ = ("d1", "d2", "v")

    def __init__(self, v, d1=0.0, d2=0.0):
        self.v = v
        self.d1 = d1
        self.d2 = d2

    @staticmethod
    def _lift(x) -> Jet:
        return x if isinstance(x, Jet) else Jet(x, 0.0, 0.0)

    def __add__(self, other):
        o = Jet._lift(other)
        return Jet(self.v + o.v, self.d1 + o.d1, self.d2 + o.d2)

    __radd__ = __add__

    def __sub__(self, other):
        o = Jet._lift(other)
        return Jet(self.v - o.v, self.d1 - o.d1, self.d2 - o.d2)

    def __rsub__(self, other):
        return Jet._lift(other) - self

    def __neg__(self):
        return Jet(-self.v, -self.d1, -self.d2)

    def __mul__(self, other):
        if not isinstance(other, Jet):
            return Jet(self.v * other, self.d1 * other, self.d2 * other)
        return Jet(self.v * other.v, self.d1 * other.v + self.v * other.d1,
                   self.d2 * other.v + 2.0 * self.d1 * other.d1 + self.v * other.d2)

    __rmul__ = __mul__

    def compose(self, f0, f1, f2) -> Jet:
        """f(self) given f, f', f'' evaluated at ``self.v``."""
        return Jet(f0, f1 * self.d1, f2 * self.d1 * self.d1 + f1 * self.d2)

    def sin(self) -> Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.compose(s, c, -s)

    def cos(self) -> Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.compose(c, -s, -c)

    def exp(self) -> Jet:
        e = np.exp(self.v)
        return self.compose(e, e, e)

    @staticmethod
    def zeros(t) -> Jet:
        z = np.zeros(np.shape(t))
        return Jet(z, z.copy(), z.copy())

    def _full(self) -> None:
        shape = np.shape(self.v)
        self.d1 = np.broadcast_to(self.d1, shape).copy()
        self.d2 = np.broadcast_to(self.d2, shape).copy()
        self.v = np.array(self.v, dtype=float)

    def take(self, idx) -> Jet:
        """The jet at the sample indices ``idx``."""
        self._full()
        return Jet(self.v[idx], self.d1[idx], self.d2[idx])

    def add_at(self, idx, other: Jet) -> None:
        """In place: add ``other`` (given at the indices ``idx``) to this jet."""
        self._full()
        self.v[idx] += other.v
        self.d1[idx] += other.d1
        self.d2[idx] += other.d2

    def square(self) -> Jet:
        return Jet(self.v * self.v, 2.0 * self.v * self.d1,
                   2.0 * (self.d1 * self.d1 + self.v * self.d2))


class StepProfile:
    """f(t) = base + sum_j delta_j S7((t - start_j) / duration_j): smooth steps, disjoint windows.

    Parameters
    ----------
    base : float
        Value before the first step.
    steps : list of (start, duration, delta)
        Sorted, with non-overlapping windows.
    """

    def __init__(self, base: float, steps: list[tuple[float, float, float]]):
        self.base = float(base)
        arr = np.array(steps, dtype=float).reshape(-1, 3)
        self.start, self.duration, self.delta = arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy()
        self.end = self.start + self.duration
        if np.any(self.duration <= 0):
            raise ValueError("step durations must be positive")
        if np.any(self.start[1:] < self.end[:-1] - 1e-9):
            raise ValueError("step windows overlap")
        # cumulative sums over completed steps (index k = number of completed steps)
        self._cum_delta = np.concatenate([[0.0], np.cumsum(self.delta)])
        self._cum_moment = np.concatenate(
            [[0.0], np.cumsum(self.delta * (self.start + 0.5 * self.duration))])

    def _active(self, t):
        k = np.searchsorted(self.end, t, side="right")  # steps completed at t
        kk = np.minimum(k, max(len(self.start) - 1, 0))
        if len(self.start) == 0:
            return k, np.zeros(np.shape(t), bool), np.zeros(np.shape(t)), kk
        tau = (t - self.start[kk]) / self.duration[kk]
        active = (k < len(self.start)) & (tau > 0.0)
        return k, active, np.where(active, tau, 0.0), kk

    def jet(self, t) -> Jet:
        """Value, first and second time derivatives at ``t``."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            j = self.jet(t[None])
            return Jet(j.v[0], j.d1[0], j.d2[0])
        k, active, tau, kk = self._active(t)
        v = self.base + self._cum_delta[k] + 0.0 * t
        d1 = np.zeros(t.shape)
        d2 = np.zeros(t.shape)
        if len(self.start):
            i = np.nonzero(active)[0]
            if i.size:
                j = kk[i]
                x, dl, dur = tau[i], self.delta[j], self.duration[j]
                v[i] += dl * P.polyval(x, _S7)
                d1[i] = dl * P.polyval(x, _S7_D1) / dur
                d2[i] = dl * P.polyval(x, _S7_D2) / (dur * dur)
        return Jet(v, d1, d2)

    def integral_jet(self, t) -> Jet:
        """F(t) = integral of f from 0 to t (t >= 0, no step before 0), with F' = f, F'' = f'."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            j = self.integral_jet(t[None])
            return Jet(j.v[0], j.d1[0], j.d2[0])
        f = self.jet(t)
        k, active, tau, kk = self._active(t)
        val = self.base * t + self._cum_delta[k] * t - self._cum_moment[k]
        if len(self.start):
            i = np.nonzero(active)[0]
            if i.size:
                j = kk[i]
                val[i] += self.delta[j] * self.duration[j] * P.polyval(tau[i], _S7_INT)
        return Jet(val, f.v, f.d1)

    def value_at_end(self) -> float:
        return self.base + float(self._cum_delta[-1])


# --------------------------------------------------------------------------------------------
# Horizontal path in arc length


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
    scale = np.array([ramp ** (1 - j) for j in range(len(_S7_INT))])
    up = k * _S7_INT * scale
    down = -up.copy()
    down[1] += k        # k u - k L IS7(u/L)
    pieces: list[tuple[float, np.ndarray]] = [(ramp, up)]
    if hold > 0:
        n = max(1, math.ceil(kp * hold / _MAX_PIECE_ANGLE - 1e-12))
        for _ in range(n):
            pieces.append((hold / n, np.array([0.0, k])))
    pieces.append((ramp, down))
    return pieces


_GL_X, _GL_W = np.polynomial.legendre.leggauss(32)


def _turn_displacement(delta, kappa_max: float, ramp: float):
    """Displacement (in the frame of the start heading: along-right, along-forward) and length
    of turns with heading changes ``delta`` (array, rad), by 32-point Gauss-Legendre for the
    ramps and the closed form for the constant-curvature hold."""
    delta = np.asarray(delta, dtype=float)
    sign = np.where(delta >= 0, 1.0, -1.0)
    kp, hold = _turn_profile(np.abs(delta), kappa_max, ramp)
    u = 0.5 * (_GL_X + 1.0) * ramp
    w = 0.5 * _GL_W * ramp
    ramp_phi = kp[..., None] * ramp * P.polyval(u / ramp, _S7_INT)       # (..., 32)
    a = (w * np.sin(ramp_phi)).sum(-1)
    b = (w * np.cos(ramp_phi)).sum(-1)
    phi1 = kp * ramp * 0.5
    phi2 = phi1 + kp * hold
    kps = np.where(kp > 0, kp, 1.0)
    a = a + np.where(hold > 0, (np.cos(phi1) - np.cos(phi2)) / kps, 0.0)
    b = b + np.where(hold > 0, (np.sin(phi2) - np.sin(phi1)) / kps, 0.0)
    down_phi = phi2[..., None] + kp[..., None] * (u - ramp * P.polyval(u / ramp, _S7_INT))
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


# --------------------------------------------------------------------------------------------
# Mission


@dataclass(frozen=True)
class Phase:
    """A time range of lines.csv: ``line_id``, ``kind`` (tack|tie|turn|transit|surface)."""

    line_id: str
    kind: str
    t_start: float
    t_end: float


@dataclass(frozen=True)
class Line:
    """A planned survey line in the tangent plane (m, rad)."""

    line_id: str
    kind: str
    start: tuple[float, float]
    heading: float
    length: float

    @property
    def end(self) -> tuple[float, float]:
        return (self.start[0] + self.length * math.sin(self.heading),
                self.start[1] + self.length * math.cos(self.heading))


@dataclass
class TrajectorySample:
    """True state at times ``t``: ECEF position, velocity, acceleration (m, m/s, m/s^2),
    body-to-ECEF rotation, body rate relative to ECEF in body axes (rad/s), and the wave
    displacement of the water particles the vehicle rides (``heave``, m, up) and the surface
    elevation above the mean sea surface at the vehicle (``surface``, m)."""

    t: np.ndarray
    r_e: np.ndarray
    v_e: np.ndarray
    a_e: np.ndarray
    rot_eb: np.ndarray
    w_eb_b: np.ndarray
    heave: np.ndarray
    surface: np.ndarray


class Trajectory:
    """The vehicle's true motion for a scenario (see the module docstring).

    Use :func:`build_trajectory`. :meth:`evaluate` gives the state at any times in
    [0, duration]; :meth:`truth` the geodetic quantities of truth/trajectory.csv.
    """

    def __init__(self, *, ellipsoid: Ellipsoid, lat0: float, lon0: float, ssh: float,
                 path: Path, speed: StepProfile, depth: StepProfile, osc_env: StepProfile,
                 wave_env: StepProfile, oscillations: dict, waves: np.ndarray,
                 phases: list[Phase], lines: list[Line], ties: list[tuple[float, float]],
                 duration: float, roll_gain: float, trim_pitch: float, tilt_factor: float):
        self.ellipsoid = ellipsoid
        self.lat0, self.lon0, self.ssh = lat0, lon0, ssh
        self.path, self.speed, self.depth = path, speed, depth
        self.osc_env, self.wave_env = osc_env, wave_env
        self.oscillations = oscillations
        self.waves = waves  # rows: amplitude, omega, k, direction(rad), phase
        self.phases, self.lines, self.ties = phases, lines, ties
        self.duration = duration
        self.roll_gain, self.trim_pitch, self.tilt_factor = roll_gain, trim_pitch, tilt_factor
        self.r0_e = geodetic_to_ecef(lat0, lon0, 0.0, ellipsoid)
        self.rot_e_enu0 = enu_to_ecef_matrix(lat0, lon0)
        self.rot_e_ned0 = rot_e_ned(lat0, lon0)
        e2 = ellipsoid.e2
        w2 = 1.0 - e2 * math.sin(math.radians(lat0)) ** 2
        self.radius_n0 = ellipsoid.a / math.sqrt(w2)
        self.radius_m0 = ellipsoid.a * (1.0 - e2) / w2 ** 1.5

    # -- pieces -------------------------------------------------------------------------------
    def _osc(self, name: str, t) -> Jet:
        amp, periods, phases = self.oscillations[name]
        out = Jet(np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
        if amp == 0.0:
            return out
        for period, phase in zip(periods, phases, strict=True):
            w = 2.0 * math.pi / period
            s, c = np.sin(w * t + phase), np.cos(w * t + phase)
            out = out + Jet(amp * s, amp * w * c, -amp * w * w * s)
        return out

    def _wave_terms(self, t, depth: Jet, env: Jet, psi: Jet):
        """Wave heave, surge (east, north) and the roll and pitch (deg) from the surface slope,
        as jets, and the surface elevation at the vehicle, on the times ``t``."""
        zero = np.zeros_like(t)
        heave, surge_e, surge_n = Jet.zeros(t), Jet.zeros(t), Jet.zeros(t)
        roll, pitch = Jet.zeros(t), Jet.zeros(t)
        surface = zero.copy()
        rad2deg = 180.0 / math.pi * self.tilt_factor
        for amp, w, k, direction, phase in self.waves:
            if amp == 0.0:
                continue
            decay = (depth * (-k)).exp() * env * amp
            s, c = np.sin(w * t + phase), np.cos(w * t + phase)
            sin_j = Jet(s, w * c, -w * w * s)
            cos_j = Jet(c, -w * s, -w * w * c)
            heave = heave + decay * sin_j
            horiz = decay * cos_j
            surge_e = surge_e - horiz * math.sin(direction)
            surge_n = surge_n - horiz * math.cos(direction)
            # slope of the particle surface along the wave direction: d eta / dx = -k a cos(.)
            slope = horiz * (-k * rad2deg)
            rel = (psi * -1.0) + direction                       # wave direction - heading
            pitch = pitch + slope * rel.cos()
            roll = roll - slope * rel.sin()
            surface = surface + env.v * amp * s
        return heave, surge_e, surge_n, roll, pitch, surface

    def _local(self, t):
        """Tangent-plane position jets and Euler-angle jets (deg) at times t."""
        t = np.asarray(t, dtype=float)
        s = self.speed.integral_jet(t)
        speed = self.speed.jet(t)
        pe = self.path.evaluate(s.v)
        e = s.compose(pe["e"], pe["e_s"], pe["e_ss"])
        n = s.compose(pe["n"], pe["n_s"], pe["n_ss"])
        theta = s.compose(pe["th"], pe["th_s"], pe["th_ss"])
        # path curvature as a function of time, for the roll into turns
        kappa = s.compose(pe["th_s"], pe["th_ss"], pe["th_sss"])
        yaw_rate = kappa * speed                                 # rad/s, with 2 derivatives
        depth = self.depth.jet(t)
        heading = theta * (180.0 / math.pi)
        pitch = Jet.zeros(t) + self.trim_pitch
        roll = yaw_rate * (-self.roll_gain * 180.0 / math.pi)
        # oscillations only where their envelope is not identically zero
        env = self.osc_env.jet(t)
        idx = np.nonzero((env.v != 0.0) | (env.d1 != 0.0) | (env.d2 != 0.0))[0]
        if idx.size:
            ts, es = t[idx], env.take(idx)
            depth.add_at(idx, es * self._osc("depth", ts))
            heading.add_at(idx, es * self._osc("heading", ts))
            pitch.add_at(idx, es * self._osc("pitch", ts))
            roll.add_at(idx, es * self._osc("roll", ts))
        up = self.ssh - depth
        surface = np.zeros_like(t)
        heave = np.zeros_like(t)
        wenv = self.wave_env.jet(t)
        idx = np.nonzero((wenv.v != 0.0) | (wenv.d1 != 0.0) | (wenv.d2 != 0.0))[0]
        if idx.size:
            ts = t[idx]
            # waves decay with the nominal depth (without the small depth-keeping oscillation)
            base = self.depth.jet(ts)
            psi = heading.take(idx) * (math.pi / 180.0)
            hv, se, sn, wr, wp, surf = self._wave_terms(ts, base, wenv.take(idx), psi)
            e.add_at(idx, se)
            n.add_at(idx, sn)
            up.add_at(idx, hv)
            roll.add_at(idx, wr)
            pitch.add_at(idx, wp)
            surface[idx] = surf
            heave[idx] = hv.v
        up = up - e.square() * (0.5 / self.radius_n0) - n.square() * (0.5 / self.radius_m0)
        return e, n, up, roll, pitch, heading, heave, surface

    def evaluate(self, t) -> TrajectorySample:
        """The true state at times ``t`` (s, 1-d array)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        e, n, up, roll, pitch, heading, heave, surface = self._local(t)
        rot = self.rot_e_enu0
        p = np.stack([e.v, n.v, up.v], axis=-1)
        v = np.stack([e.d1, n.d1, up.d1], axis=-1)
        a = np.stack([e.d2, n.d2, up.d2], axis=-1)
        # einsum: numpy's matmul is slow for (N, 3) x (3, 3)
        r_e = self.r0_e + np.einsum("ij,nj->ni", rot, p)
        v_e = np.einsum("ij,nj->ni", rot, v)
        a_e = np.einsum("ij,nj->ni", rot, a)
        rot_nb = rot_nb_from_euler(roll.v, pitch.v, heading.v)
        rot_eb = np.matmul(self.rot_e_ned0, rot_nb)
        d2r = math.pi / 180.0
        phi, th = roll.v * d2r, pitch.v * d2r
        dphi, dth, dpsi = roll.d1 * d2r, pitch.d1 * d2r, heading.d1 * d2r
        sphi, cphi, sth, cth = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
        w = np.stack([dphi - dpsi * sth,
                      dth * cphi + dpsi * sphi * cth,
                      -dth * sphi + dpsi * cphi * cth], axis=-1)
        return TrajectorySample(t, r_e, v_e, a_e, rot_eb, w, heave, surface)

    def truth(self, t, sample: TrajectorySample | None = None,
              geodetic=None) -> dict[str, np.ndarray]:
        """truth/trajectory.csv columns at ``t``: lat, lon, h, v_east, v_north, v_up (local
        geodetic frame of each point), roll, pitch, heading (deg, relative to local NED).
        ``sample`` (and its ``geodetic`` lat, lon, h) may be passed if already evaluated."""
        smp = self.evaluate(t) if sample is None else sample
        lat, lon, h = (ecef_to_geodetic(smp.r_e, self.ellipsoid) if geodetic is None
                       else geodetic)
        rot_en = enu_to_ecef_matrix(lat, lon)
        v_enu = np.einsum("nji,nj->ni", rot_en, smp.v_e)
        rot_nb = np.einsum("nji,njk->nik", rot_e_ned(lat, lon), smp.rot_eb)
        roll, pitch, heading = euler_from_rot_nb(rot_nb)
        return {"t": smp.t, "lat": lat, "lon": lon, "h": h, "v_east": v_enu[:, 0],
                "v_north": v_enu[:, 1], "v_up": v_enu[:, 2], "roll": roll, "pitch": pitch,
                "heading": heading}

    def line_extent(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """(east_min, east_max, north_min, north_max) of the planned lines plus ``margin``."""
        pts = np.array([p for ln in self.lines for p in (ln.start, ln.end)])
        return (pts[:, 0].min() - margin, pts[:, 0].max() + margin,
                pts[:, 1].min() - margin, pts[:, 1].max() + margin)

    def tangent_to_geodetic(self, east, north, h):
        """Geodetic lat, lon of tangent-plane points (east, north) at ellipsoidal height h."""
        east, north, h = np.broadcast_arrays(np.asarray(east, float), np.asarray(north, float),
                                             np.asarray(h, float))
        up = h - east ** 2 * (0.5 / self.radius_n0) - north ** 2 * (0.5 / self.radius_m0)
        p = np.stack([east, north, up], axis=-1)
        lat, lon, _ = ecef_to_geodetic(self.r0_e + np.einsum("ij,...j->...i", self.rot_e_enu0, p),
                                     self.ellipsoid)
        return lat, lon


def _plan_lines(sc) -> list[Line]:
    """Tacks (boustrophedon) and tie lines, in the order they are run."""
    ln = sc.lines
    h_t = math.radians(ln.tack_heading)
    fwd = np.array([math.sin(h_t), math.cos(h_t)])
    right = np.array([math.cos(h_t), -math.sin(h_t)])
    tacks = []
    for i in range(ln.tack_count):
        centre = (i - (ln.tack_count - 1) / 2.0) * ln.tack_spacing * right
        heading = h_t if i % 2 == 0 else h_t + math.pi
        u = fwd if i % 2 == 0 else -fwd
        start = centre - 0.5 * ln.tack_length * u
        tacks.append(Line(f"T{i + 1:02d}", "tack", (float(start[0]), float(start[1])),
                          heading % (2 * math.pi), ln.tack_length))
    ties = []
    for j in range(ln.tie_count):
        centre = (j - (ln.tie_count - 1) / 2.0) * ln.tie_spacing * fwd
        ties.append((centre, j))

    def tie_lines(from_point, first_dir: int | None = None):
        # run the ties from the end nearest to ``from_point``, alternating direction
        if not ties:
            return []
        order = list(ties)
        if np.linalg.norm(order[-1][0] - from_point) < np.linalg.norm(order[0][0] - from_point):
            order.reverse()
        first = order[0][0]
        d_right = np.linalg.norm(first + 0.5 * ln.tie_length * right - from_point)
        d_left = np.linalg.norm(first - 0.5 * ln.tie_length * right - from_point)
        direction = 1 if d_left <= d_right else -1     # start at the nearer end
        out = []
        for k, (centre, j) in enumerate(order):
            sgn = direction if k % 2 == 0 else -direction
            u = sgn * right
            start = centre - 0.5 * ln.tie_length * u
            heading = math.atan2(u[0], u[1]) % (2 * math.pi)
            out.append(Line(f"X{j + 1:02d}", "tie", (float(start[0]), float(start[1])),
                            heading, ln.tie_length))
        return out

    if ln.order == "tacks-first":
        return tacks + tie_lines(np.array(tacks[-1].end))
    xs = tie_lines(np.array(tacks[0].start))
    # then the tacks, starting from the tack end nearest to the last tie's end
    last = np.array(xs[-1].end) if xs else np.array(tacks[0].start)
    if np.linalg.norm(np.array(tacks[-1].start) - last) < np.linalg.norm(
            np.array(tacks[0].start) - last):
        tacks = [Line(t.line_id, t.kind, t.end, (t.heading + math.pi) % (2 * math.pi), t.length)
                 for t in reversed(tacks)]
    return xs + tacks


def build_trajectory(sc, rng: np.random.Generator) -> Trajectory:
    """Plan the mission of scenario ``sc`` and return its :class:`Trajectory`.

    ``rng`` draws the phases of the oscillations and waves.
    """
    ell = resolve_ellipsoid(sc.scenario.ellipsoid)
    mo = sc.motion
    v0 = mo.speed
    t_acc = mo.acceleration_time
    d_acc = 0.5 * v0 * t_acc
    kappa_max = math.radians(mo.max_turn_rate) / v0
    ramp = v0 * mo.turn_ramp_time
    lines = _plan_lines(sc)
    run_in, run_out = sc.lines.run_in, sc.lines.run_out
    tie_depth = sc.tie_depth
    float_depth = mo.float_depth
    survey_depth = mo.depth

    first = lines[0]
    u0 = (math.sin(first.heading), math.cos(first.heading))
    lead = run_in + d_acc
    path = Path(first.start[0] - lead * u0[0], first.start[1] - lead * u0[1], first.heading)

    speed_steps: list[tuple[float, float, float]] = []
    depth_steps: list[tuple[float, float, float]] = []
    osc_steps: list[tuple[float, float, float]] = []
    wave_steps: list[tuple[float, float, float]] = []
    phases: list[Phase] = []
    ties: list[tuple[float, float]] = []
    counters = {"turn": 0, "transit": 0, "surface": 0}
    t = 0.0
    depth_now = tie_depth if sc.gravity_ties.start else float_depth

    def phase(line_id: str, kind: str, t0: float, t1: float) -> None:
        if t1 <= t0:
            return
        if phases and phases[-1].line_id == line_id and phases[-1].kind == kind:
            phases[-1] = Phase(line_id, kind, phases[-1].t_start, t1)
        else:
            phases.append(Phase(line_id, kind, t0, t1))

    def new_id(kind: str) -> str:
        counters[kind] += 1
        return f"{kind}-{counters[kind]:02d}"

    # Waves are switched off (by a smooth step while the vehicle is deep) between surfacings
    # when they are negligible at the survey depth: exp(-k d) < 1e-6 for the longest component.
    k_min = (2.0 * math.pi / (sc.waves.period * 1.25)) ** 2 / _G_WAVES
    deep_off = k_min * survey_depth > 14.0

    def vertical(target: float, line_id: str) -> None:
        nonlocal t, depth_now
        dz = target - depth_now
        if abs(dz) < 1e-9:
            return
        # S7' peaks at 35/16: the duration that keeps |dz/dt| within vertical_speed
        dur = abs(dz) * (35.0 / 16.0) / mo.vertical_speed
        fade = min(_WAVE_FADE, 0.5 * dur)
        if deep_off and target == survey_depth:
            wave_steps.append((t + dur - fade, fade, -1.0))
        elif deep_off and depth_now == survey_depth:
            wave_steps.append((t, fade, 1.0))
        depth_steps.append((t, dur, dz))
        phase(line_id, "transit", t, t + dur)
        t += dur
        depth_now = target

    def hold(dur: float, line_id: str, kind: str) -> None:
        nonlocal t
        phase(line_id, kind, t, t + dur)
        t += dur

    if sc.gravity_ties.start:
        ties.append((t, t + sc.gravity_ties.duration))
        hold(sc.gravity_ties.duration, "gravity-tie-start", "surface")
        fade = _WAVE_FADE
        if deep_off:
            fade = min(fade, 0.5 * abs(survey_depth - depth_now) * (35.0 / 16.0)
                       / mo.vertical_speed)
        wave_steps.append((t, fade, 1.0))
    transit_id = new_id("transit")
    vertical(survey_depth, transit_id)
    speed_steps.append((t, t_acc, v0))
    osc_steps.append((t, t_acc, 1.0))
    path.straight(lead)
    phase(transit_id, "transit", t, t + t_acc + run_in / v0)
    t += t_acc + run_in / v0

    n_tacks_done = 0
    for i, line in enumerate(lines):
        last = i == len(lines) - 1
        path.straight(line.length)
        phase(line.line_id, line.kind, t, t + line.length / v0)
        t += line.length / v0
        if line.kind == "tack":
            n_tacks_done += 1
        every = sc.surfacing.every_tacks
        surface_here = last or (line.kind == "tack" and every > 0 and n_tacks_done % every == 0)
        turn_id = new_id("turn") if not last else None
        if surface_here:
            tid = new_id("transit")
            path.straight(run_out + d_acc)
            phase(tid, "transit", t, t + run_out / v0 + t_acc)
            t += run_out / v0
            speed_steps.append((t, t_acc, -v0))
            osc_steps.append((t, t_acc, -1.0))
            t += t_acc
            vertical(float_depth, tid)
            sid = new_id("surface")
            if last and sc.gravity_ties.end:
                dur = max(sc.surfacing.duration, _WAVE_FADE)
                wave_steps.append((t + dur - _WAVE_FADE, _WAVE_FADE, -1.0))
                hold(dur, sid, "surface")
                vertical(tie_depth, new_id("transit"))
                ties.append((t, t + sc.gravity_ties.duration))
                hold(sc.gravity_ties.duration, "gravity-tie-end", "surface")
            else:
                hold(sc.surfacing.duration, sid, "surface")
            if last:
                break
            vertical(survey_depth, new_id("transit"))
            speed_steps.append((t, t_acc, v0))
            osc_steps.append((t, t_acc, 1.0))
            accelerating = True
        else:
            path.straight(run_out)
            phase(turn_id, "turn", t, t + run_out / v0)
            t += run_out / v0
            accelerating = False
        # connection to the next line's lead-in
        nxt = lines[i + 1]
        s_before, e_a, n_a, h_a = path.end
        u_n = (math.sin(nxt.heading), math.cos(nxt.heading))
        target = (nxt.start[0] - run_in * u_n[0], nxt.start[1] - run_in * u_n[1])
        d1, straight, d2 = plan_connection((e_a, n_a), h_a, target, nxt.heading, kappa_max, ramp)
        path.turn(d1, kappa_max, ramp)
        path.straight(straight)
        path.turn(d2, kappa_max, ramp)
        # heading bookkeeping: keep the planned heading of the next line exactly
        path.straight(run_in)
        dist = path.length - s_before
        if accelerating:
            if dist < d_acc:
                raise InputError(f"{sc.source}: [motion] acceleration_time = {t_acc!r}: the "
                                 "vehicle cannot reach cruise speed before the next line")
            dur = t_acc + (dist - d_acc) / v0
        else:
            dur = dist / v0
        phase(turn_id, "turn", t, t + dur)
        t += dur

    duration = t
    # one clock, but sums of durations round differently: make the phases exactly contiguous
    for i in range(1, len(phases)):
        p = phases[i]
        phases[i] = Phase(p.line_id, p.kind, phases[i - 1].t_end, p.t_end)
    rng_osc = rng
    def osc(amp: float, period: float) -> tuple:
        return (float(amp), (period, period * _PERIOD_RATIO),
                tuple(rng_osc.uniform(0.0, 2.0 * math.pi, 2)))
    oscillations = {
        "depth": osc(mo.depth_oscillation, mo.depth_oscillation_period),
        "roll": osc(mo.roll_oscillation, mo.attitude_oscillation_period),
        "pitch": osc(mo.pitch_oscillation, mo.attitude_oscillation_period * 1.3),
        "heading": osc(mo.heading_oscillation, mo.attitude_oscillation_period * 1.7),
    }
    wv = sc.waves
    n = wv.components
    periods = wv.period * np.geomspace(0.8, 1.25, n) if n > 1 else np.array([wv.period])
    amps = np.full(n, math.sqrt(2.0 / n) * wv.height / 4.0)
    spread = np.radians(np.linspace(-20.0, 20.0, n)) if n > 1 else np.zeros(1)
    omegas = 2.0 * math.pi / periods
    waves = np.stack([amps, omegas, omegas ** 2 / _G_WAVES,
                      math.radians(wv.direction) + spread,
                      rng.uniform(0.0, 2.0 * math.pi, n)], axis=-1)
    wave_base = 0.0 if sc.gravity_ties.start else 1.0
    return Trajectory(
        ellipsoid=ell, lat0=sc.area.lat, lon0=sc.area.lon, ssh=sc.scenario.sea_surface_height,
        path=path, speed=StepProfile(0.0, speed_steps),
        depth=StepProfile(tie_depth if sc.gravity_ties.start else float_depth, depth_steps),
        osc_env=StepProfile(0.0, osc_steps), wave_env=StepProfile(wave_base, wave_steps),
        oscillations=oscillations, waves=waves, phases=phases, lines=lines, ties=ties,
        duration=duration, roll_gain=mo.turn_roll_gain, trim_pitch=mo.trim_pitch,
        tilt_factor=wv.tilt_factor)
