"""The predicted covariance of a fixture calibration: first order, every error source.

The sensitivities of the readings to each fixture and sensor error (:func:`sensitivities`),
propagated through the least-squares systems and the parameter recovery
(:mod:`vgrav.pipeline.calibration.systems`) to ``[K, e1, e2, e3, a1, a3]``
(:func:`predicted_covariance`); the same variances weight the rows of WLS (3)
(:func:`row_weights`).
"""

from __future__ import annotations

import numpy as np

from vgrav.pipeline.calibration.systems import fixture_systems, recovery_jacobian, solve_fixture
from vgrav.surveys.fixture_model import (
    REVERSAL,
    BlockParameters,
    FixtureDesign,
    FixtureErrors,
    reference_inputs,
)

__all__ = ["predicted_covariance", "row_weights", "sensitivities"]

def row_weights(design, errors, scale, axis_p, nonlinearity):
    """Inverse variances of the half-sum and half-difference rows for WLS (3), per sensor."""
    sens = sensitivities(design, scale, axis_p, np.zeros_like(scale), errors)
    var0 = sens["white"][0] + sens["beta"][0] ** 2 * errors.delta_beta**2
    var1 = sens["white"][1] + sens["beta"][1] ** 2 * errors.delta_beta**2
    v = (var0 + var1) / 4.0                        # both U1 and U2: (var0 + var1) / 4
    floor = 1e-30 + 1e-12 * np.max(v, axis=0, keepdims=True)
    return 1.0 / np.maximum(v, floor)


def sensitivities(design, scale, axis_p, nonlin, errors, *, step: float = 1e-6):
    """d(readings)/d(error), per orientation: common angles, each beta, and the white variance.

    Returns a dict: ``common`` {name: (2, N, M)}, ``beta`` (2, N, M), ``white`` (2, N, M).
    """
    n0 = reference_inputs(design)
    scale = np.asarray(scale, dtype=float)
    axes = [axis_p, axis_p @ REVERSAL.T]   # e and e* = R e, one row per sensor

    def readings(n, e):
        x = n @ e.T
        return scale * (x + nonlin * x * x)

    names = ["theta_x", "theta_y", "d_alpha", "d_mag"]
    if design.kind == "gyro":
        names += ["d_psi", "d_phi"]
    common = {}
    for name in names:
        kp = reference_inputs(design, **{name: step})
        km = reference_inputs(design, **{name: -step})
        common[name] = np.stack([(readings(kp, e) - readings(km, e)) / (2 * step) for e in axes])
    bp = reference_inputs(design, d_beta=step)
    bm = reference_inputs(design, d_beta=-step)
    beta = np.stack([(readings(bp, e) - readings(bm, e)) / (2 * step) for e in axes])
    white_one = errors.reading_variance(scale, design.duration)
    timing = np.stack([(readings(n0, e) / design.duration * errors.timing) ** 2 for e in axes])
    white = white_one[None, None, :] + timing
    return {"common": common, "beta": beta, "white": white}


_COMMON_SIGMA = {"theta_x": "theta_x", "theta_y": "theta_y", "d_alpha": "delta_alpha",
                 "d_psi": "delta_psi", "d_phi": "delta_phi", "d_mag": "magnitude"}


def predicted_covariance(design: FixtureDesign, params: BlockParameters, errors: FixtureErrors,
                         *, nonlinearity: bool = True, weighting: str = "ls",
                         max_condition: float = 1e10) -> np.ndarray:
    """First-order covariance of the estimates ``[K, e1, e2, e3, a1, a3]`` (fixture frame e).

    Every error source of :class:`FixtureErrors` is propagated through the same linear systems
    and recovery as :func:`estimate_block` (with weights for "wls"), evaluated at ``params``.

    Returns
    -------
    ndarray, shape (M, 6, 6)
    """
    axis_p = params.axes @ design.block_to_fixture.T
    n = reference_inputs(design)
    sens = sensitivities(design, params.scale, axis_p, params.nonlinearity, errors)
    b1, f1, b2, f2 = fixture_systems(design, nonlinearity)
    m = params.n_sensors
    n_turns = design.n_turns
    # Noise-free readings at params give the coefficients for the recovery Jacobian.
    u = [params.scale * (n @ e.T + params.bias
                         + params.nonlinearity * (n @ e.T) ** 2)
         for e in (axis_p, axis_p @ REVERSAL.T)]
    if weighting == "wls":
        w = row_weights(design, errors, params.scale, axis_p, nonlinearity)
    out = np.empty((m, 6, 6))
    for i in range(m):
        wi = None if weighting == "ls" else w[:, i]
        s1 = solve_fixture(b1, f1, 0.5 * (u[0][:, i] + u[1][:, i]), weights=wi,
                           max_condition=max_condition, name="half-sum system (18)")
        s2 = solve_fixture(b2, f2, 0.5 * (u[0][:, i] - u[1][:, i]), weights=wi,
                           max_condition=max_condition, name="half-difference system (20)")
        # q = G (U0; U180)
        g = np.block([[0.5 * s1.operator, 0.5 * s1.operator],
                      [0.5 * s2.operator, -0.5 * s2.operator]])
        cov_u = np.zeros((2 * n_turns, 2 * n_turns))
        for name, d in sens["common"].items():
            sigma = getattr(errors, _COMMON_SIGMA[name])
            v = np.concatenate([d[0][:, i], d[1][:, i]])
            cov_u += sigma**2 * np.outer(v, v)
        diag = np.concatenate([sens["beta"][0][:, i], sens["beta"][1][:, i]]) ** 2 \
            * errors.delta_beta**2 \
            + np.concatenate([sens["white"][0][:, i], sens["white"][1][:, i]])
        cov_u[np.diag_indices_from(cov_u)] += diag
        cov_q = g @ cov_u @ g.T
        jac = recovery_jacobian(s1.coef, s2.coef, design, nonlinearity)
        out[i] = jac @ cov_q @ jac.T
    return out
