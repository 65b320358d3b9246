"""IMU bias evolution between bias epochs: constant + Gauss-Markov + random walk + linear drift,
and the scale errors and axis misalignments of both triads.

The bias of every accelerometer and gyro axis is modelled as::

    b(t) = c + d (t - t0) + m(t),   m Gauss-Markov (correlation time tau, sigma s) + random walk (w)

with ``c`` (initial constant) and ``d`` (linear drift, referenced to the survey's first IMU
sample ``t0`` so that nothing depends on where t = 0 falls) in the global bias-model variable
``c 0``. The IMU factors of epoch j use ``b j``, the *effective* bias. A triad with scale
errors and axis misalignments measures ``(I + E) u + b`` of the true specific force or
angular rate ``u`` (``E`` 3 x 3: the scale errors on its diagonal, each axis' tilt towards
the others off it; the 9 entries in :data:`TRIAD_ERROR_INDEX` order): for the preintegration
that is the bias ``b + E u`` (first order; E u is 2e-4 m/s^2 for 20 ppm of g). The
accelerometers' E is variable ``k 0``, the gyros' ``m 0``. With ``f_j`` and ``w_j`` the
epoch's mean measured specific force and angular rate (body frame)::

    b_j = B_j - E_a f_j                (accelerometer rows)
    b_j = B_j - E_g w_j                (gyro rows)

Why the cross-axis terms matter for gravity:

- gyros: in a turn of 180 degrees an axis tilted by 20 arcsec towards the vertical one turns
  the attitude by about 60 arcsec, a horizontal specific-force error of 3e-3 m/s^2 the graph
  must explain. Left unmodelled, the equivalent sources took it as a horizontal field and,
  one potential field for all components, put several mGal into dg (tide-given seed 22: dg
  5.4 mGal; the same survey simulated without the misalignment 1.4).
- accelerometers: the vertical axis tilted by 20 arcsec towards a horizontal one reads 1e-4
  of the horizontal specific force, which a vehicle rolled by 2 degrees in a turn makes
  0.34 m/s^2: 3.4 mGal in the vertical channel, as long as the turn lasts (tide-given seed
  4: dg errors of -5.3 mGal in the turns against -1.5 on the tacks).
- the horizontal axes' tilts towards the vertical one read -g times the tilt, a constant bias
  of that axis while the vehicle is level: 20 arcsec are 100 mGal, ten times a navigation
  accelerometer's declared bias sigma. Without them as states that offset went into the
  attitude (a roll and pitch 20-26 arcsec off on seed 4), and held at zero, into the vertical
  axis' tilt towards y (41 +- 3 arcsec, true 8.7). Their split with the constant bias rests
  on the priors.

and between epochs, with ``dt = t_{j+1} - t_j``::

    r = [ (b_{j+1} - c - d (t_{j+1} - t0)) - phi (b_j - c - d (t_j - t0)) ] / q

- no random walk (``w = 0``): the exact discretisation of the Gauss-Markov process,
  ``phi = exp(-dt / tau)``, ``q**2 = s**2 (1 - phi**2)``;
- a random walk that reaches the Gauss-Markov sigma within one correlation time
  (``w**2 tau >= s**2``; ``s = 0`` included): a random walk, ``phi = 1``, whose steps hold both
  terms' increments, ``q**2 = w**2 dt + 2 s**2 (1 - exp(-dt / tau))`` (exact for one step;
  beyond ``tau`` the Gauss-Markov part then grows like a random walk, an overstatement of a
  term the random walk dominates there). A ``phi`` below 1 would hold the random walk within
  ``w sqrt(tau / 2)`` of ``c + d t``: 1.4 mGal for the default 2 mGal/sqrt(h) and 1 h, where
  the declared walk wanders 2.8 mGal in 2 h and 5.7 mGal in 8 h (the knot fit's
  ``field_prior.bias_covariance`` and the filter take the walk as such);
- a Gauss-Markov term that dominates (``w**2 tau < s**2``): its exact step with the random
  walk's increment added, ``q**2 = s**2 (1 - phi**2) + w**2 dt``.

While the
vehicle is level f_j is nearly constant (-g on z), so the vertical scale error and the constant
bias merge there; ties at other attitudes, depths or latitudes, and turns, separate them a
little.
The model is linear, so its Jacobians are constant.
"""

from __future__ import annotations

import numpy as np

from vgrav.factors.batch import FactorFamily, Linearization, stack_keys
from vgrav.factors.state import B, C, K, M

__all__ = ["TRIAD_ERROR_INDEX", "bias_chain_family", "bias_initial_family", "error_matrix",
           "error_rows", "physical_bias", "triad_rows"]

#: (row, column) of E of each entry of a triad's error variable (``k 0`` accelerometers,
#: ``m 0`` gyros): the three scale errors, then the six cross-axis terms (rad)
TRIAD_ERROR_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def _random_walk_dominant(tau: np.ndarray, sigma: np.ndarray,
                         random_walk: np.ndarray) -> np.ndarray:
    """Per axis: the random walk reaches the Gauss-Markov sigma within one correlation time
    (``w**2 tau >= s**2``, ``w > 0``), so the chain is a random walk (module docstring)."""
    return (random_walk > 0) & (random_walk**2 * tau >= sigma**2)


def _phi_q(dt: np.ndarray, tau: np.ndarray, sigma: np.ndarray, random_walk: np.ndarray):
    walk = _random_walk_dominant(tau, sigma, random_walk)[None, :]
    x = dt[:, None] / tau[None, :]
    # 1 - exp(-x) via expm1 keeps precision when dt << tau
    gm_step = sigma[None, :] ** 2 * np.where(walk, -2.0 * np.expm1(-x), -np.expm1(-2.0 * x))
    phi = np.where(walk, 1.0, np.exp(-x))
    q = np.sqrt(gm_step + random_walk[None, :] ** 2 * dt[:, None])
    return phi, q


def triad_rows(signal_b: np.ndarray, offset: int) -> np.ndarray:
    """(n, 6, 9): d b_j / d e = -d (E u_j) / d e on the rows ``offset .. offset + 2`` (0: the
    accelerometers with ``u`` the specific force, 3: the gyros with the angular rate)."""
    signal_b = np.asarray(signal_b, float).reshape(-1, 3)
    out = np.zeros((signal_b.shape[0], 6, 9))
    for k, (row, col) in enumerate(TRIAD_ERROR_INDEX):
        out[:, offset + row, k] = -signal_b[:, col]
    return out


def error_rows(force_b: np.ndarray | None, rate_b: np.ndarray | None) -> list[tuple]:
    """The modelled scale and misalignment terms: ``(rows, key)`` per triad, ``rows``
    (n_epoch, 6, 9) = d b_j / d term (the accelerometers' ``k 0`` from the epochs' specific
    force, the gyros' ``m 0`` from their angular rate); a None input: no term."""
    out = []
    if force_b is not None:
        out.append((triad_rows(force_b, 0), K(0)))
    if rate_b is not None:
        out.append((triad_rows(rate_b, 3), M(0)))
    return out


def error_matrix(error: np.ndarray) -> np.ndarray:
    """E (3, 3) from the 9 entries of a triad's error variable."""
    e = np.zeros((3, 3))
    for k, (row, col) in enumerate(TRIAD_ERROR_INDEX):
        e[row, col] = error[k]
    return e


def physical_bias(bias_eff: np.ndarray, force_b: np.ndarray | None, accel_error: np.ndarray,
                  rate_b: np.ndarray | None = None, gyro_error: np.ndarray | None = None
                  ) -> np.ndarray:
    """b_j = B_j - E_a f_j (accelerometers), B_j - E_g w_j (gyros): the bias without the
    scale-error and misalignment parts (n, 6). ``force_b`` or ``rate_b`` None: that part
    is not modelled."""
    out = np.array(bias_eff, float, copy=True)
    if force_b is not None:
        out[:, :3] -= np.asarray(force_b, float) @ error_matrix(accel_error).T
    if rate_b is not None and gyro_error is not None:
        out[:, 3:] -= np.asarray(rate_b, float) @ error_matrix(gyro_error).T
    return out


def bias_chain_family(t_epoch: np.ndarray, pairs: np.ndarray, tau: np.ndarray,
                      sigma: np.ndarray, random_walk: np.ndarray | None = None, *,
                      t0: float = 0.0, force_b: np.ndarray | None = None,
                      rate_b: np.ndarray | None = None) -> FactorFamily:
    """Gauss-Markov rows between epoch pairs ``(i, j)``.

    Parameters
    ----------
    t_epoch : array (n_epoch,)
        Epoch times (s).
    pairs : int array (n, 2)
        Epoch index pairs (usually consecutive).
    tau : array (6,)
        Correlation times (s) of [accel xyz, gyro xyz].
    sigma : array (6,)
        Stationary sigmas of the Gauss-Markov part (m/s^2, rad/s).
    random_walk : array (6,), optional
        Random-walk densities (m/s^2/sqrt(s), rad/s/sqrt(s)); default zero.
    t0 : float
        Reference time of the drift (s): the first IMU sample.
    force_b : array (n_epoch, 3), optional
        Mean measured specific force of each epoch (m/s^2, body frame); with it the rows use
        the physical bias and depend on the accelerometer errors ``k 0``.
    rate_b : array (n_epoch, 3), optional
        Mean measured angular rate of each epoch (rad/s, body frame); with it the gyro rows
        depend on the gyro errors ``m 0``.
    """
    pairs = np.asarray(pairs, int)
    n = pairs.shape[0]
    ti, tj = t_epoch[pairs[:, 0]] - t0, t_epoch[pairs[:, 1]] - t0
    rw = np.zeros(6) if random_walk is None else np.asarray(random_walk, float)
    phi, q = _phi_q(tj - ti, np.asarray(tau, float), np.asarray(sigma, float), rw)
    inv_q = 1.0 / q
    eye = np.eye(6)
    j_bi = -(phi * inv_q)[:, :, None] * eye
    j_bj = inv_q[:, :, None] * eye
    j_c = np.zeros((n, 6, 12))
    j_c[:, :, :6] = (-(1.0 - phi) * inv_q)[:, :, None] * eye
    j_c[:, :, 6:] = (-(tj[:, None] - phi * ti[:, None]) * inv_q)[:, :, None] * eye
    keys = [B(pairs[:, 0]), B(pairs[:, 1]), np.full(n, C(0), dtype=np.uint64)]
    jacs = [j_bi, j_bj, j_c]
    for rows, key in error_rows(force_b, rate_b):
        jacs.append(inv_q[:, :, None] * (rows[pairs[:, 1]] - phi[:, :, None] * rows[pairs[:, 0]]))
        keys.append(np.full(n, key, dtype=np.uint64))

    def evaluate(est) -> Linearization:
        c, d = est.bias_model[:6], est.bias_model[6:]
        b = physical_bias(est.bias, force_b, est.accel_error, rate_b, est.gyro_error)
        mi = b[pairs[:, 0]] - c - d * ti[:, None]
        mj = b[pairs[:, 1]] - c - d * tj[:, None]
        r = (mj - phi * mi) * inv_q
        return Linearization(residual=r, jacobians=jacs)

    return FactorFamily(name="bias_model", keys=stack_keys(*keys), evaluate=evaluate,
                        times=tj + t0)


def bias_initial_family(t_first: float, sigma: np.ndarray, *, t0: float = 0.0,
                        key_index: int = 0, force_b: np.ndarray | None = None,
                        rate_b: np.ndarray | None = None) -> FactorFamily:
    """The Gauss-Markov part at the first epoch: ``b_0 - c - d (t_first - t0) ~ N(0, sigma^2)``.

    ``force_b`` and ``rate_b`` (3,) are the first epoch's mean specific force and angular rate
    (see :func:`bias_chain_family`).
    """
    inv = 1.0 / np.asarray(sigma, float)
    dt = float(t_first) - float(t0)
    j_b = (inv[:, None] * np.eye(6))[None]
    j_c = np.zeros((1, 6, 12))
    j_c[0, :, :6] = -inv[:, None] * np.eye(6)
    j_c[0, :, 6:] = -(dt * inv)[:, None] * np.eye(6)
    keys = [[B(key_index)], [C(0)]]
    jacs = [j_b, j_c]
    force_b = None if force_b is None else np.asarray(force_b, float).reshape(1, 3)
    rate_b = None if rate_b is None else np.asarray(rate_b, float).reshape(1, 3)
    for rows, key in error_rows(force_b, rate_b):
        jacs.append(inv[None, :, None] * rows)
        keys.append([key])

    def evaluate(est) -> Linearization:
        c, d = est.bias_model[:6], est.bias_model[6:]
        b = physical_bias(est.bias[key_index:key_index + 1], force_b, est.accel_error,
                          rate_b, est.gyro_error)
        r = (b[0] - c - d * dt) * inv
        return Linearization(residual=r[None], jacobians=jacs)

    return FactorFamily(name="bias_initial", keys=stack_keys(*keys), evaluate=evaluate)
