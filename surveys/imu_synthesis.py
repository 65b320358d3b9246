"""Exact IMU synthesis in ECEF: what an ideal strapdown IMU outputs along the true trajectory.

For the true motion (r_e, v_e, a_e, R_eb, w_eb_b) of :mod:`vgrav.surveys.trajectory` and the
true gravity g_e(r) (normal gravity + disturbance, centrifugal included) the continuous-time
body-frame signals are

    f_b(t)    = R_be (a_e + 2 Omega x v_e - g_e(r_e))      specific force,
    w_ib_b(t) = w_eb_b + R_be Omega                         angular rate,   Omega = (0, 0, omega_ie)

(the ECEF form of Newton's law r_i'' = gravitation + f, with g = gravitation - Omega x (Omega x r)).
A real IMU integrates them over each sample interval; the increments here are

    dtheta_k = integral of w_ib_b dt,   dvel_k = integral of f_b dt   over (t_(k-1), t_k]

in the instantaneous body frame (the raw integrals, as the sensors deliver them: coning and
sculling are in the data, not compensated). The integrals are computed by a composite
Newton-Cotes-type rule on the uniform sample grid: the interval's integral is the exact
integral of the degree-(p-1) polynomial through the p samples centred on it (p = 8 by default,
weights from the Lagrange basis). Its error is O(dt^(p+1)) times the p-th derivative of the
signal; for AUV motion (angular frequencies below 2 rad/s) it is below 1e-15 relative at
100-200 Hz, and where the motion's profiles join (C^3 smooth steps) below 1e-16 rad or m/s per
increment. One evaluation of the motion per sample makes this three times cheaper than
3-node Gauss-Legendre per interval, at higher order.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P

__all__ = ["TrueIncrements", "stencil_weights", "body_signals", "synthesize"]


def stencil_weights(points: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (in samples) and weights of the rule for the interval [t_k, t_(k+1)].

    The integral over the interval is ``dt * sum(w_i * f(t_(k + off_i)))`` with
    ``off = -points/2 + 1 .. points/2``. For 6 points: (11, -93, 802, 802, -93, 11) / 1440.
    """
    if points % 2 or points < 2:
        raise ValueError(f"points must be even and >= 2, got {points!r}")
    half = points // 2
    offsets = np.arange(-half + 1, half + 1)
    xs = offsets.astype(float)
    weights = np.empty(points)
    for i, xi in enumerate(xs):
        others = np.delete(xs, i)
        basis = P.polyfromroots(others) / np.prod(xi - others)
        integral = P.polyint(basis)
        weights[i] = P.polyval(1.0, integral) - P.polyval(0.0, integral)
    return offsets, weights


@dataclass
class TrueIncrements:
    """Error-free IMU increments of N intervals (row k: interval (t_k, t_(k+1)]).

    Attributes
    ----------
    dt : float
        Sample interval, s.
    dtheta_b, dvel_b : ndarray, shape (N, 3)
        Angle (rad) and velocity (m/s) increments in body axes.
    accel_sq : ndarray, shape (N, M) or None
        Integral of (a_i . f_b)^2 dt for the M accelerometer axes a_i, (m/s^2)^2 s (for the
        second-order non-linearity).
    """

    dt: float
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    accel_sq: np.ndarray | None


def body_signals(trajectory, gravity: Callable, t, omega: float):
    """True angular rate w_ib_b (rad/s) and specific force f_b (m/s^2) at times ``t``.

    ``gravity(r_e, t)`` returns the true gravity vector (m/s^2, ECEF, centrifugal included).
    """
    smp = trajectory.evaluate(t)
    g_e = gravity(smp.r_e, smp.t)
    v = smp.v_e
    f_e = smp.a_e - g_e
    f_e[:, 0] -= 2.0 * omega * v[:, 1]
    f_e[:, 1] += 2.0 * omega * v[:, 0]
    rot = smp.rot_eb
    f_b = np.einsum("nji,nj->ni", rot, f_e)
    # R_be Omega = omega * (third row of R_eb)
    w_ib = smp.w_eb_b + omega * rot[:, 2, :]
    return w_ib, f_b


def synthesize(trajectory, gravity: Callable, *, rate: float, n_intervals: int, omega: float,
               points: int = 8, accel_axes: np.ndarray | None = None, chunk: int = 1 << 18,
               progress: Callable[[float], None] | None = None) -> TrueIncrements:
    """Error-free increments over the intervals (k/rate, (k+1)/rate], k = 0 .. n_intervals-1.

    Parameters
    ----------
    trajectory : Trajectory
    gravity : callable
        ``gravity(r_e, t)``: true gravity at ECEF points (N, 3) and times (N,), m/s^2.
    rate : float
        Sample rate, Hz.
    n_intervals : int
    omega : float
        Earth rotation rate of the ellipsoid, rad/s.
    points : int
        Samples per integral (see :func:`stencil_weights`).
    accel_axes : ndarray, shape (M, 3), optional
        Accelerometer sensitive axes (body frame) for the squared-signal integrals.
    chunk : int
        Intervals per vectorised block (memory ~ 1 kB per interval in flight).
    progress : callable, optional
        Called with the completed fraction after each block.
    """
    dt = 1.0 / rate
    offsets, weights = stencil_weights(points)
    lo, hi = int(offsets[0]), int(offsets[-1])
    dtheta = np.empty((n_intervals, 3))
    dvel = np.empty((n_intervals, 3))
    sq = None if accel_axes is None else np.empty((n_intervals, len(accel_axes)))
    for k0 in range(0, n_intervals, chunk):
        k1 = min(k0 + chunk, n_intervals)
        j = np.arange(k0 + lo, k1 + hi)          # sample indices needed by this block
        t = j * dt
        w_ib, f_b = body_signals(trajectory, gravity, t, omega)
        m = k1 - k0
        acc_w = np.zeros((m, 3))
        acc_f = np.zeros((m, 3))
        acc_q = None if sq is None else np.zeros((m, len(accel_axes)))
        proj_sq = None if sq is None else np.einsum("ij,nj->ni", np.asarray(accel_axes, float),
                                                    f_b) ** 2
        for off, wgt in zip(offsets, weights, strict=True):
            s = slice(off - lo, off - lo + m)
            acc_w += wgt * w_ib[s]
            acc_f += wgt * f_b[s]
            if acc_q is not None:
                acc_q += wgt * proj_sq[s]
        dtheta[k0:k1] = acc_w * dt
        dvel[k0:k1] = acc_f * dt
        if sq is not None:
            sq[k0:k1] = acc_q * dt
        if progress is not None:
            progress(k1 / n_intervals)
    return TrueIncrements(dt, dtheta, dvel, sq)
