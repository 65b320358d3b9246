"""Smooth functions of time with exact derivatives, the building blocks of the simulated motion.

The C^3 "septic smoothstep" S7(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7 (:func:`s7`, its integral
:func:`s7_integral`), :class:`Jet` (a value with its first and second time derivatives, carried
exactly through arithmetic) and :class:`StepProfile` (a sum of S7 steps in time: speed, depth and
the envelopes of :mod:`vgrav.surveys.trajectory`).
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as P

__all__ = ["S7_INT", "Jet", "StepProfile", "s7", "s7_integral"]

# S7 and its derivatives / integral as polynomial coefficients (increasing powers).
_S7 = np.array([0, 0, 0, 0, 35.0, -84.0, 70.0, -20.0])
_S7_D1 = P.polyder(_S7)
_S7_D2 = P.polyder(_S7, 2)
S7_INT = P.polyint(_S7)


def s7(x):
    """The C^3 smooth step S7 on [0, 1] (0 below, 1 above)."""
    x = np.clip(x, 0.0, 1.0)
    return P.polyval(x, _S7)


def s7_integral(x):
    """Integral of S7 from 0 to x for x in [0, 1] (1/2 at x = 1)."""
    x = np.clip(x, 0.0, 1.0)
    return P.polyval(x, S7_INT)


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
                val[i] += self.delta[j] * self.duration[j] * P.polyval(tau[i], S7_INT)
        return Jet(val, f.v, f.d1)

    def value_at_end(self) -> float:
        return self.base + float(self._cum_delta[-1])
