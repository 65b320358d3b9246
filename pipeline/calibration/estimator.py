"""The fixture calibration of a sensor block: :func:`estimate_block`.

From the readings of the two fixture programs (:mod:`vgrav.surveys.fixture_model`): the half-sum
and half-difference systems by least squares (6) or weighted least squares (3)
(:mod:`vgrav.pipeline.calibration.systems`), the recovery (22)-(25) of the scale factor, axis,
bias and non-linearity, and their predicted covariance
(:mod:`vgrav.pipeline.calibration.covariance`) when the error statistics are known.

Angles are radians throughout; the file formats and the CLI use degrees/arcsec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgrav.pipeline.calibration.covariance import predicted_covariance, row_weights
from vgrav.pipeline.calibration.systems import (
    ConditioningError,
    fixture_systems,
    recover_parameters,
    solve_fixture,
)
from vgrav.surveys.fixture_model import BlockParameters, FixtureDesign, FixtureErrors

__all__ = ["NONLINEARITY_OPTIONS", "BlockEstimate", "estimate_block", "resolve_nonlinearity"]

#: How the non-linearity a3 is treated: one option for ``vgrav calibrate`` and its ``plan``.
NONLINEARITY_OPTIONS = ("auto", "estimate", "fix")


def resolve_nonlinearity(option: str, kind: str) -> bool:
    """Whether a3 is estimated: ``"auto"`` estimates it for accelerometers and fixes it at 0
    for gyros (``a3 Omega^2`` is far below the reading noise at Earth rate, so estimating it
    only adds its noise to the bias: 0.021 instead of 0.0054 deg/h, 95 %, N = 12)."""
    if option not in NONLINEARITY_OPTIONS:
        raise ValueError(f"nonlinearity must be one of {NONLINEARITY_OPTIONS}, got {option!r}")
    return {"estimate": True, "fix": False, "auto": kind == "accel"}[option]


@dataclass(frozen=True, eq=False)
class BlockEstimate:
    """Result of :func:`estimate_block` for M sensors.

    ``axes_fixture`` (M, 3) e in P, ``params`` the estimated :class:`BlockParameters` (axes in the
    block frame), ``q1`` (p1, M) and ``q2`` (p2, M) the coefficients, ``residual_sum`` and
    ``residual_difference`` (N, M) the residuals of (18) and (20), ``rms_residual`` (M,) (output
    units, both systems), ``condition`` of the two normal matrices, ``covariance`` (M, 6, 6) the
    predicted covariance of ``[K, e1, e2, e3, a1, a3]`` (None without error statistics).
    """

    design: FixtureDesign
    params: BlockParameters
    axes_fixture: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    residual_sum: np.ndarray
    residual_difference: np.ndarray
    rms_residual: np.ndarray
    condition: tuple[float, float]
    nonlinearity: bool
    weighting: str
    covariance: np.ndarray | None = None


def _design_hint(design: FixtureDesign) -> str:
    deg = math.degrees(design.alpha)
    return (f"N = {design.n_turns} turn angles, alpha = {deg:.6g} deg; the method needs "
            "N >= 5 turn angles spread over the full circle, 0 < alpha < 90 deg, and both block "
            "orientations (0 and 180 deg)")


def estimate_block(design: FixtureDesign, u0: np.ndarray, u180: np.ndarray, *,
                   nonlinearity: bool = True, weighting: str = "ls",
                   errors: FixtureErrors | None = None, form: str = "identifiable",
                   max_condition: float = 1e10) -> BlockEstimate:
    """Calibrate a sensor block from its two fixture programs.

    Parameters
    ----------
    design : FixtureDesign
    u0, u180 : ndarray, shape (N, M)
        Readings (output units) of the M sensors at the N turn angles, block in orientation 0
        and turned by 180 deg.
    nonlinearity : bool
        Estimate a3 (the source's model); False fixes a3 = 0 (smaller bias error, see docs).
    weighting : {"ls", "wls"}
        (6), or (3) with weights from ``errors`` and a first LS pass for the axes.
    errors : FixtureErrors, optional
        Error statistics: needed for "wls" and for the predicted covariance.
    form : {"identifiable", "source"}
        Half-sum system columns (see :func:`half_sum_design`).
    max_condition : float
        Largest accepted condition number of the column-scaled ``B^T P B``.
    """
    u0 = np.atleast_2d(np.asarray(u0, dtype=float))
    u180 = np.atleast_2d(np.asarray(u180, dtype=float))
    n_turns = design.n_turns
    if u0.shape != u180.shape or u0.shape[0] != n_turns:
        raise ValueError(f"readings must be (N={n_turns}, M) for both orientations, got "
                         f"{u0.shape} and {u180.shape}")
    if weighting not in ("ls", "wls"):
        raise ValueError(f"weighting must be 'ls' or 'wls', got {weighting!r}")
    if weighting == "wls" and errors is None:
        raise ValueError("weighting='wls' needs the error statistics (errors=...)")
    b1, f1, b2, f2 = fixture_systems(design, nonlinearity, form)
    u1, u2 = 0.5 * (u0 + u180), 0.5 * (u0 - u180)
    hint = _design_hint(design)
    if form == "source" and nonlinearity:
        hint = ("the printed columns n1^2 and n3^2 of (18) are collinear with the constant "
                "(n1^2 + n3^2 = G^2 cos^2 alpha at every turn angle); use form='identifiable'")
    s1 = solve_fixture(b1, f1, u1, max_condition=max_condition, name="half-sum system (18)",
                       hint=hint)
    s2 = solve_fixture(b2, f2, u2, max_condition=max_condition,
                       name="half-difference system (20)", hint=hint)
    q1, q2 = s1.coef, s2.coef
    rec = recover_parameters(q1, q2, design, nonlinearity=nonlinearity)
    _check_recovery(rec, nonlinearity)
    if weighting == "wls":
        w = row_weights(design, errors, rec["scale"], rec["axis"].T, nonlinearity)
        q1 = np.empty_like(s1.coef)
        q2 = np.empty_like(s2.coef)
        r1 = np.empty_like(u1)
        r2 = np.empty_like(u2)
        for i in range(u1.shape[1]):
            a = solve_fixture(b1, f1, u1[:, i], weights=w[:, i], max_condition=max_condition,
                              name="half-sum system (18), WLS", hint=hint)
            c = solve_fixture(b2, f2, u2[:, i], weights=w[:, i], max_condition=max_condition,
                              name="half-difference system (20), WLS", hint=hint)
            q1[:, i], q2[:, i], r1[:, i], r2[:, i] = a.coef, c.coef, a.residual, c.residual
        rec = recover_parameters(q1, q2, design, nonlinearity=nonlinearity)
        _check_recovery(rec, nonlinearity)
    else:
        r1, r2 = s1.residual, s2.residual
    axis_p = rec["axis"].T
    axes_o = axis_p @ design.block_to_fixture          # e_O = A^T e_P, row-wise
    params = BlockParameters(axes=axes_o, scale=rec["scale"], bias=rec["bias"],
                             nonlinearity=rec["nonlinearity"])
    rms = np.sqrt(0.5 * (np.mean(r1**2, axis=0) + np.mean(r2**2, axis=0)))
    cov = None
    if errors is not None:
        cov = predicted_covariance(design, params, errors, nonlinearity=nonlinearity,
                                   weighting=weighting)
    return BlockEstimate(design=design, params=params, axes_fixture=axis_p, q1=q1, q2=q2,
                         residual_sum=r1, residual_difference=r2, rms_residual=rms,
                         condition=(s1.condition, s2.condition), nonlinearity=nonlinearity,
                         weighting=weighting, covariance=cov)


def _check_recovery(rec, nonlinearity):
    e = rec["axis"]
    if nonlinearity:
        rho = np.sqrt(e[0] ** 2 + e[2] ** 2)
        bad = np.flatnonzero(rho < 1e-3)
        if bad.size:
            raise ConditioningError(
                "non-linearity a3 is not identifiable for sensor(s) "
                + ", ".join(str(i + 1) for i in bad)
                + ": the axis is within 0.06 deg of the spindle, so its input does not vary "
                "with the turn angle; mount the block differently or fix a3 = 0")
