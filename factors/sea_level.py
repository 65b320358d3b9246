"""The sea level the survey does not know: tide and surge as a random process in time.

The vehicle's ellipsoidal height is ``ssh(t) - depth`` (SURVEY_FORMAT.md). What the survey
states of ``ssh`` (a number, a static surface, or a ``t, ssh`` series) is taken as its mean; the
offset ``a(t)`` from it is a stochastic damped oscillator (the covariance of a broad spectral
peak at the tidal period: bounded, smooth, with rates of the tidal size)::

    d/dt [a, r] = [[0, 1], [-w0^2, -w0 / Q]] [a, r] + [0, w],   w white

with ``w0 = 2 pi / period``, quality factor Q and stationary sigma of ``a`` ``sigma``
(stationary covariance ``diag(sigma^2, (w0 sigma)^2)``). The state ``(a, r)`` lives on knots
``w i`` every ``step`` seconds; the exact discretisation gives the rows::

    r_0 = P^-1/2 x_0,    r_i = Qd^-1/2 (x_i - Phi x_{i-1}),  Phi = expm(F step),
    Qd = P - Phi P Phi^T

and ``a(t)`` between knots is the cubic Hermite interpolant of the knots' levels and rates
(linear in the knot states, so every factor that uses it stays linear in them).

Why it matters: an unknown 1 m tide moves the vehicle's height by 1 m (0.22 mGal of dg) and its
rate (1e-4 m/s) looks, in the depth record, like a vertical velocity the DVL and the IMU's
attitude must explain: 1e-4 m/s at 1.3 m/s is 16" of pitch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import W

__all__ = ["SeaLevelModel", "hermite_weights", "sea_level_families"]


@dataclass(frozen=True)
class SeaLevelModel:
    """Knot times and the oscillator's parameters.

    Attributes
    ----------
    t_knot : (n,)
        Knot times (s), ``step`` apart, covering the survey.
    sigma : float
        Stationary sigma of the level offset (m).
    period : float
        Period of the spectral peak (s).
    quality : float
        Quality factor (dimensionless; 1/sqrt(2) and below: no peak).
    """

    t_knot: np.ndarray
    sigma: float
    period: float
    quality: float

    @classmethod
    def covering(cls, t0: float, t1: float, *, step: float, sigma: float, period: float,
                 quality: float) -> SeaLevelModel:
        n = max(int(np.ceil((t1 - t0) / step)) + 1, 2)
        return cls(t_knot=t0 + step * np.arange(n), sigma=float(sigma), period=float(period),
                   quality=float(quality))

    @property
    def n(self) -> int:
        return int(self.t_knot.size)

    @property
    def step(self) -> float:
        return float(self.t_knot[1] - self.t_knot[0])

    def stationary(self) -> np.ndarray:
        w0 = 2.0 * np.pi / self.period
        return np.diag([self.sigma**2, (w0 * self.sigma) ** 2])

    def transition(self) -> tuple[np.ndarray, np.ndarray]:
        """``Phi`` and ``Qd`` of one step."""
        w0 = 2.0 * np.pi / self.period
        f = np.array([[0.0, 1.0], [-(w0**2), -w0 / self.quality]])
        phi = expm(f * self.step)
        p = self.stationary()
        return phi, p - phi @ p @ phi.T

    def level(self, knots: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``a(t)`` (m) from the knot states (n, 2) at times ``t``."""
        i, wa, wb = self.weights(np.asarray(t, float))
        x = np.asarray(knots, float)
        return np.einsum("nk,nk->n", wa, x[i]) + np.einsum("nk,nk->n", wb, x[i + 1])

    def weights(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knot index i and the (n, 2) weights on knots i and i+1 of ``a(t)``."""
        return hermite_weights(self.t_knot, t)


def hermite_weights(t_knot: np.ndarray, t: np.ndarray):
    """Cubic Hermite interpolation of a level from knot levels and rates.

    Returns ``i`` (n,), and ``w_i``, ``w_j`` (n, 2): ``a(t) = w_i . (a_i, r_i) + w_j .
    (a_{i+1}, r_{i+1})``. Times outside the knots are clamped to the end spans.
    """
    t = np.asarray(t, float)
    step = t_knot[1] - t_knot[0]
    i = np.clip(np.floor((t - t_knot[0]) / step).astype(int), 0, t_knot.size - 2)
    u = (t - t_knot[i]) / step
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return i, np.column_stack([h00, h10 * step]), np.column_stack([h01, h11 * step])


def sea_level_families(model: SeaLevelModel) -> list[FactorFamily]:
    """The oscillator's prior rows on the knots ``w 0 .. w n-1``."""
    p = model.stationary()
    inv0 = np.linalg.cholesky(np.linalg.inv(p)).T  # r = inv0 x: whitened by P^-1/2
    phi, qd = model.transition()
    # whiten with the inverse Cholesky factor of Qd (2 x 2; Qd is positive definite for step > 0)
    lq = np.linalg.cholesky(qd)
    white = np.linalg.inv(lq)
    j0 = inv0[None]

    def eval0(est) -> Linearization:
        return Linearization(residual=(inv0 @ est.sea_level[0])[None], jacobians=[j0])

    fams = [FactorFamily(name="sea_level", keys=stack_keys([W(0)]), evaluate=eval0)]
    n = model.n
    j_i = np.broadcast_to(white, (n - 1, 2, 2))
    j_p = np.broadcast_to(-white @ phi, (n - 1, 2, 2))

    def evaluate(est) -> Linearization:
        x = est.sea_level
        r = (x[1:] - x[:-1] @ phi.T) @ white.T
        return Linearization(residual=r, jacobians=[j_i, j_p])

    idx = np.arange(1, n)
    fams.append(FactorFamily(name="sea_level", keys=stack_keys(W(idx), W(idx - 1)),
                             evaluate=evaluate))
    return fams
