"""IMU bias evolution between keyframes: constant + Gauss-Markov + random walk + linear drift.

The bias of every accelerometer and gyro axis is modelled as::

    b(t) = c + d t + m(t),   m Gauss-Markov (correlation time tau, sigma s) + random walk (w)

with ``c`` (initial constant) and ``d`` (linear drift) in the global bias-model variable
``c 0`` and ``b k`` the keyframe biases used by the IMU factors. Between keyframes (exact
discretisation of the first-order Gauss-Markov process)::

    r = [ (b_{k+1} - c - d t_{k+1}) - phi (b_k - c - d t_k) ] / q,
    phi = exp(-(t_{k+1} - t_k) / tau),   q**2 = s**2 (1 - phi**2) + w**2 (t_{k+1} - t_k)

With ``w = 0`` this is the exact discretisation of the first-order Gauss-Markov process, with
``s = 0`` that of the random walk; with both, the random walk's increment is added to the
Gauss-Markov step's (the two are not separated into two states: the sum is what the IMU
factors see, and over a 60 s epoch the difference is below 1e-3 of q for tau >= 1 h). The model
is linear, so its Jacobians are constant.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import B, C

__all__ = ["bias_chain_family", "bias_initial_family"]


def _phi_q(dt: np.ndarray, tau: np.ndarray, sigma: np.ndarray, random_walk: np.ndarray):
    phi = np.exp(-dt[:, None] / tau[None, :])
    # 1 - phi^2 via expm1 keeps precision when dt << tau
    q2 = sigma[None, :] ** 2 * -np.expm1(-2.0 * dt[:, None] / tau[None, :])
    q = np.sqrt(q2 + random_walk[None, :] ** 2 * dt[:, None])
    return phi, q


def bias_chain_family(t_key: np.ndarray, pairs: np.ndarray, tau: np.ndarray,
                      sigma: np.ndarray, random_walk: np.ndarray | None = None) -> FactorFamily:
    """Gauss-Markov rows between keyframe pairs ``(k, k+1)``.

    Parameters
    ----------
    t_key : array (K,)
        Keyframe times (s).
    pairs : int array (n, 2)
        Keyframe index pairs (usually consecutive; across an IMU gap too).
    tau : array (6,)
        Correlation times (s) of [accel xyz, gyro xyz].
    sigma : array (6,)
        Stationary sigmas of the Gauss-Markov part (m/s^2, rad/s).
    random_walk : array (6,), optional
        Random-walk densities (m/s^2/sqrt(s), rad/s/sqrt(s)); default zero.
    """
    pairs = np.asarray(pairs, int)
    n = pairs.shape[0]
    ti, tj = t_key[pairs[:, 0]], t_key[pairs[:, 1]]
    rw = np.zeros(6) if random_walk is None else np.asarray(random_walk, float)
    phi, q = _phi_q(tj - ti, np.asarray(tau, float), np.asarray(sigma, float), rw)
    inv_q = 1.0 / q
    eye = np.eye(6)
    j_bi = -(phi * inv_q)[:, :, None] * eye
    j_bj = inv_q[:, :, None] * eye
    j_c = np.zeros((n, 6, 12))
    j_c[:, :, :6] = (-(1.0 - phi) * inv_q)[:, :, None] * eye
    j_c[:, :, 6:] = (-(tj[:, None] - phi * ti[:, None]) * inv_q)[:, :, None] * eye

    def evaluate(est) -> Linearization:
        c, d = est.bias_model[:6], est.bias_model[6:]
        mi = est.bias[pairs[:, 0]] - c - d * ti[:, None]
        mj = est.bias[pairs[:, 1]] - c - d * tj[:, None]
        r = (mj - phi * mi) * inv_q
        return Linearization(residual=r, jacobians=[j_bi, j_bj, j_c])

    keys = stack_keys(B(pairs[:, 0]), B(pairs[:, 1]), np.full(n, C(0), dtype=np.uint64))
    return FactorFamily(name="bias_model", keys=keys, evaluate=evaluate, times=tj)


def bias_initial_family(t0: float, sigma: np.ndarray, key_index: int = 0) -> FactorFamily:
    """The Gauss-Markov part at the first keyframe: ``b_0 - c - d t_0 ~ N(0, sigma^2)``."""
    inv = 1.0 / np.asarray(sigma, float)
    j_b = (inv[:, None] * np.eye(6))[None]
    j_c = np.zeros((1, 6, 12))
    j_c[0, :, :6] = -inv[:, None] * np.eye(6)
    j_c[0, :, 6:] = -(t0 * inv)[:, None] * np.eye(6)

    def evaluate(est) -> Linearization:
        c, d = est.bias_model[:6], est.bias_model[6:]
        r = ((est.bias[key_index] - c - d * t0) * inv)[None]
        return Linearization(residual=r, jacobians=[j_b, j_c])

    keys = stack_keys([B(key_index)], [C(0)])
    return FactorFamily(name="bias_initial", keys=keys, evaluate=evaluate)
