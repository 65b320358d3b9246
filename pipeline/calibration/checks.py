"""Plausibility checks after a fixture calibration: what a perfect fit cannot show.

The estimator fits a wrong tilt, a wrong unit or a fixed non-linearity without a visible
residual in most cases (a wrong alpha is absorbed exactly into the scale factors and axes), so
the checks look where the mistakes do show:

* **scale factors** against the declared output unit (K is output per input unit, about 1 for
  readings in the input unit): a wrong ``alpha_deg`` makes them depart from 1 by
  ``sin(alpha_true)/sin(alpha)`` or ``cos(alpha_true)/cos(alpha)``, and the tilt that brings
  them back is searched for and named;
* **the non-linearity** when it is fixed at 0: the same readings are fitted with a3 and the
  estimate tested against its sigma (a3 != 0 fixed at 0 biases every bias);
* **the residuals per test** against their prediction (the ``[errors]`` table, else a robust
  scale of the residuals themselves): a turn angle, test label or orientation that disagrees
  with the readings leaves all sensors off at that test.

Thresholds are :class:`vgrav.surveys.fixture_checks.FixtureChecks`; the checks on the readings
before the estimation are :func:`vgrav.surveys.fixture_checks.check_readings`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from vgrav.pipeline.calibration.covariance import predicted_covariance, row_weights
from vgrav.pipeline.calibration.estimator import BlockEstimate, estimate_block
from vgrav.pipeline.calibration.systems import ConditioningError, fixture_systems
from vgrav.surveys.errors import ErrorCollector
from vgrav.surveys.fixture_checks import FixtureChecks, unit_factor
from vgrav.surveys.fixture_model import FixtureErrors

__all__ = ["check_estimate", "check_nonlinearity", "check_residuals", "check_scale"]


def _where(data, name: str | None = None) -> str:
    """The folder (or one of its files) for a message; in-memory sessions have no folder."""
    root = data.path if data.path is not None else "fixture session"
    return f"{root}/{name}" if name else str(root)


def _input_unit(kind: str) -> str:
    return "m/s^2" if kind == "accel" else "rad/s"


def _scale_departure(data, est_nonlinearity, alpha_deg, factor):
    """Largest relative departure of the scale factors from ``factor`` (or, None, from their
    median) when the same readings are calibrated with the tilt ``alpha_deg``."""
    try:
        e = estimate_block(replace(data.design, alpha=math.radians(alpha_deg)), data.u0,
                           data.u180, nonlinearity=est_nonlinearity, max_condition=math.inf)
    except (ConditioningError, ValueError, np.linalg.LinAlgError):
        return math.inf
    k = e.params.scale
    ref = factor if factor is not None else float(np.median(k))
    c = float(np.max(np.abs(k / ref - 1.0)))
    return c if math.isfinite(c) else math.inf


def _best_alpha(data, est_nonlinearity, factor) -> tuple[float, float]:
    """The tilt (deg) at which the scale factors depart least from the unit, and that
    departure: a coarse grid, then a bounded search around its best."""
    from scipy.optimize import minimize_scalar

    grid = np.arange(2.0, 88.5, 2.0)
    costs = [_scale_departure(data, est_nonlinearity, a, factor) for a in grid]
    best = float(grid[int(np.argmin(costs))])
    res = minimize_scalar(lambda a: _scale_departure(data, est_nonlinearity, a, factor),
                          bounds=(max(best - 2.0, 0.5), min(best + 2.0, 89.5)),
                          method="bounded", options={"xatol": 1e-4})
    return float(res.x), float(res.fun)


def check_scale(data, est: BlockEstimate, checks: FixtureChecks, errors: ErrorCollector,
                warnings: list[str]) -> None:
    """Scale factors against the declared output unit (or their median for an unknown unit),
    and the tilt at which they would fit: a wrong ``alpha_deg`` is absorbed exactly into the
    scale factors and axes, with a perfect fit."""
    d = data.design
    factor = unit_factor(d.kind, data.output_unit)
    ref = factor if factor is not None else float(np.median(est.params.scale))
    rel = est.params.scale / ref - 1.0
    c0 = float(np.max(np.abs(rel)))
    if not c0 > checks.alpha_warn_scale:
        return
    alpha = math.degrees(d.alpha)
    a_best, c_best = _best_alpha(data, est.nonlinearity, factor)
    fits = abs(a_best - alpha) > 0.1 and c0 > checks.alpha_warn_ratio * max(c_best, 1e-6)
    hint = (f"; the readings fit alpha_deg = {a_best:.2f} (header {alpha:g}), where every "
            f"scale factor is within {c_best:.2g} of {ref:.6g}" if fits else "")
    bad = np.flatnonzero(np.abs(rel) > checks.scale_tolerance)
    if factor is not None and bad.size:
        names = ", ".join(f"{data.sensors[i]} {est.params.scale[i]:.5g}" for i in bad)
        errors.add(f"{_where(data)}: scale factor(s) {names} ({data.output_unit} per "
                   f"{_input_unit(d.kind)}) differ from {factor:.6g} (output_unit = "
                   f"{data.output_unit!r}) by more than {checks.scale_tolerance:.3g} "
                   "(relative): a wrong [fixture].alpha_deg, readings in another unit than "
                   f"output_unit, or mislabelled turn angles{hint}")
    elif fits:
        warnings.append(f"{_where(data)}: the scale factors depart from {ref:.6g} by up to "
                        f"{c0:.2g} at the header's alpha_deg = {alpha:g}, by {c_best:.2g} at "
                        f"{a_best:.2f}: check [fixture].alpha_deg (a wrong tilt turns the axes "
                        "by about as much and leaves the fit perfect)")


def _fixed_a3_variance(data, est: BlockEstimate, full: BlockEstimate) -> tuple:
    """Variances (M,) of a3 and a1 (full model) and of a1 (a3 fixed), from the [errors] table
    or, without one, from the white reading noise of the full model's residuals."""
    d = data.design
    if full.covariance is not None and est.covariance is not None:
        return full.covariance[:, 5, 5], full.covariance[:, 4, 4], est.covariance[:, 4, 4]
    # U rows have half the reading variance; 2N rows, 8 coefficients.
    dof = max(2 * d.n_turns - 8, 1)
    s2 = 2.0 * (np.sum(full.residual_sum**2, axis=0)
                + np.sum(full.residual_difference**2, axis=0)) / dof
    unit = FixtureErrors(readout=1.0)
    c_full = predicted_covariance(d, full.params, unit, nonlinearity=True)
    c_fix = predicted_covariance(d, est.params, unit, nonlinearity=False)
    return c_full[:, 5, 5] * s2, c_full[:, 4, 4] * s2, c_fix[:, 4, 4] * s2


def check_nonlinearity(data, est: BlockEstimate, checks: FixtureChecks, errors: ErrorCollector,
                       warnings: list[str]) -> bool:
    """With a3 fixed at 0: fit it anyway and test it; True if an error was recorded.

    The data reject a3 = 0 when the estimate exceeds its sigma times the two-sided
    ``checks.a3_p / M`` quantile: an error. For
    accelerometers a3 that the data cannot see still moves the bias (``K a3 (e2^2 n2^2 + e3^2
    |n|^2 cos^2 alpha)``, about 30 a3 m^2/s^4), so a warning says how far, against the fixed
    model's bias sigma (which assumes a3 = 0 exactly).
    """
    if est.nonlinearity:
        return False
    d = data.design
    try:
        full = estimate_block(d, data.u0, data.u180, nonlinearity=True, weighting=est.weighting,
                              errors=data.errors, max_condition=math.inf)
    except (ConditioningError, ValueError, np.linalg.LinAlgError):
        return False    # a3 not identifiable on this design (axis along the spindle)
    a3 = full.params.nonlinearity
    var_a3, var_full, var_fix = _fixed_a3_variance(data, est, full)
    from scipy.stats import norm

    z = np.abs(a3) / np.sqrt(np.maximum(var_a3, 1e-300))
    z_max = float(norm.isf(checks.a3_p / (2 * a3.size)))
    f = 1e-5 * 9.80665 if d.kind == "accel" else math.radians(1.0) / 3600.0
    unit = "1e-5 g" if d.kind == "accel" else "deg/h"
    shift = full.params.bias - est.params.bias
    bad = np.flatnonzero(z > z_max)
    for i in bad:
        errors.add(f"{_where(data)}: sensor {data.sensors[i]}: the non-linearity is fixed at 0 but "
                   f"the readings give a3 = {a3[i]:.3g} per {_input_unit(d.kind)} at "
                   f"{z[i]:.1f} sigma (limit {z_max:.2f}): the fixed model shifts its "
                   f"bias by {shift[i] / f:+.3g} {unit}; calibrate with --nonlinearity estimate")
    if bad.size or d.kind != "accel":
        return bool(bad.size)
    sig_d = np.sqrt(np.maximum(var_full - var_fix, 0.0))
    reach = np.abs(shift) + 2.0 * sig_d                       # 95 % bound of the bias shift
    ratio = reach / np.sqrt(np.maximum(var_fix, 1e-300))
    i = int(np.argmax(ratio))
    coupling = np.abs(shift[i] / a3[i]) if a3[i] != 0 else 30.0
    warnings.append(
        f"{_where(data)}: a3 fixed at 0: the bias sigmas assume a3 = 0 exactly; these readings "
        f"give a3 consistent with 0 (largest |z| {np.max(z):.2g}) but allow one that moves a "
        f"bias by up to {reach[i] / f:.3g} {unit} (95 %, sensor {data.sensors[i]}), "
        f"{ratio[i]:.3g} times its predicted sigma; fix a3 only for accelerometers known to be "
        f"linear to better than {np.sqrt(var_fix[i]) / coupling:.2g} per m/s^2 "
        f"({np.sqrt(var_fix[i]) / coupling * 9.80665e6:.2g} ug/g^2)")
    return False


def _residual_variance(data, est: BlockEstimate) -> tuple[np.ndarray, ...]:
    """Variances (N, M) of the half-sum and half-difference residuals, and the leverages.

    From the [errors] table (white and turn-angle errors per row); without it from a robust
    scale of the residuals themselves (a bad test is an outlier of it).
    """
    d = data.design
    b1, _, b2, _ = fixture_systems(d, est.nonlinearity)
    n, m = est.residual_sum.shape
    if data.errors is not None:
        v = 1.0 / row_weights(d, data.errors, est.params.scale, est.axes_fixture,
                              est.nonlinearity)
    else:
        p = b1.shape[1]
        r = np.vstack([est.residual_sum, est.residual_difference])
        mad = np.median(np.abs(r), axis=0) * 1.4826
        v = np.broadcast_to(mad**2 / max(1.0 - p / n, 0.1), (n, m))
    out = []
    for b in (b1, b2):
        var = np.empty((n, m))
        lev = np.empty((n, m))
        for i in range(m):
            w = 1.0 / v[:, i] if est.weighting == "wls" else np.ones(n)
            hat = b @ np.linalg.solve(b.T @ (b * w[:, None]), (b * w[:, None]).T)
            q = np.eye(n) - hat
            var[:, i] = np.einsum("jk,k,jk->j", q, v[:, i], q)
            lev[:, i] = np.diag(hat)
        out += [var, lev]
    return tuple(out)


def _deleted_statistic(data, est: BlockEstimate) -> np.ndarray:
    """Per test: sum over sensors and both systems of the squared deleted residuals (each
    test's residual from the fit without it, ``r / (1 - h)``) over their variance."""
    d = data.design
    var1, h1, var2, h2 = _residual_variance(data, est)
    floor = (1e-9 * est.params.scale * d.magnitude) ** 2
    z2 = (est.residual_sum**2 / np.maximum(var1, floor)
          + est.residual_difference**2 / np.maximum(var2, floor))
    del h1, h2   # r / (1 - h) over var / (1 - h)^2: the leverage cancels
    return np.sum(z2, axis=1)


def _subset(data, keep: np.ndarray):
    d = data.design
    return replace(data, design=replace(d, beta=d.beta[keep]), u0=data.u0[keep],
                   u180=data.u180[keep])


def check_residuals(data, est: BlockEstimate, checks: FixtureChecks, errors: ErrorCollector,
                    warnings: list[str]) -> None:
    """Per-test residuals against their prediction: turn angles that disagree with readings.

    The worst test by its deleted residual is set aside and the rest refitted until the rest
    is consistent (at most a quarter of the tests); the tests set aside are reported, or, when
    that does not make the rest consistent, the whole session.
    """
    from scipy.stats import chi2

    d = data.design
    n, m = est.residual_sum.shape
    thr = chi2.isf(checks.residual_p / n, 2 * m)
    source = "the [errors] table" if data.errors is not None else \
        "the robust scale of the residuals"
    keep = np.ones(n, dtype=bool)
    bad: list[int] = []
    cur, sub = est, data
    consistent = False
    while True:
        stat = _deleted_statistic(sub, cur)
        j = int(np.argmax(stat))
        if stat[j] <= thr:
            consistent = True
            break
        if len(bad) >= max(1, n // 4) or keep.sum() <= 6:
            break
        idx = np.flatnonzero(keep)[j]
        bad.append(int(idx))
        keep[idx] = False
        sub = _subset(data, keep)
        try:
            cur = estimate_block(sub.design, sub.u0, sub.u180, nonlinearity=est.nonlinearity,
                                 weighting=est.weighting, errors=data.errors,
                                 max_condition=math.inf)
        except (ConditioningError, ValueError, np.linalg.LinAlgError):
            break
    beta_deg = np.degrees(d.beta)
    limit = math.sqrt(thr / (2 * m))
    if not consistent:
        errors.add(f"{_where(data, 'readings.csv')}: the readings disagree with the fixture model "
                   "at most turn "
                   f"angles (normalised residual rms up to {math.sqrt(np.max(stat) / (2 * m)):.3g} "
                   f"against {source}; limit {limit:.3g}): wrong turn angles (direction, order "
                   "or zero), test labels or orientations, or a wrong model")
        return
    for j in bad:
        errors.add(f"{_where(data, 'readings.csv')}: test {j + 1} (beta_deg "
                   f"{beta_deg[j]:.6g}): the readings of the {m} sensors disagree with the "
                   "fixture model at this turn angle (set aside, the other tests fit within "
                   f"{limit:.3g} sigma against {source}): a wrong turn angle, test label or "
                   "orientation for this test")
    if data.errors is not None and not bad:
        var1, _, var2, _ = _residual_variance(data, est)
        z2 = est.residual_sum**2 / var1 + est.residual_difference**2 / var2
        ratio = math.sqrt(float(np.mean(z2)))
        if ratio > checks.residual_ratio:
            warnings.append(f"{_where(data)}: the residuals are {ratio:.3g} times what the "
                            f"[errors] table predicts (limit {checks.residual_ratio:g}): the "
                            "table is too optimistic, so the predicted accuracy is too")


def check_spindle_rotation(data, est: BlockEstimate, checks: FixtureChecks,
                           errors: ErrorCollector, warnings: list[str]) -> None:
    """The rotation about the spindle that the first-harmonic nuisance terms imply.

    If the block is turned about the spindle by ``psi0`` in both programs and by ``psi1``
    more in the reversed one (a test numbering shifted in one orientation, a wrong turn-angle
    zero), the half-sum and half-difference coefficients obey exactly
    ``q12 / q13 = -q23 / q22 = tan(psi0 + psi1 / 2)`` (a3 terms aside). The estimator cancels
    the rotation to first order only (errors ~ psi^2 / 2), and a levelling error gives
    arcseconds: degrees mean mislabelled turn angles.
    """
    q12, q13 = est.q1[1], est.q1[2]
    q22, q23 = est.q2[1], est.q2[2]
    t = (q12 * q13 - q23 * q22) / (q13**2 + q22**2)
    psi = np.degrees(2.0 * np.arctan(t))
    med = float(np.median(psi))
    what = (f"{_where(data, 'readings.csv')}: the readings imply that the block is turned about "
            f"the spindle by {med:+.3g} deg (median over the sensors; per sensor "
            f"{', '.join(f'{v:+.3g}' for v in psi)}) between the two orientation programs or "
            "against the turn-angle zero: a test numbering shifted in one orientation, a wrong "
            "turn-angle zero, or the block mounted at another clock angle; the method cancels "
            f"such a rotation to first order only (errors of order psi^2/2 = "
            f"{math.radians(med) ** 2 / 2 * 1e6:.3g} ppm)")
    if abs(med) > checks.max_spindle_rotation_deg:
        errors.add(what + f" (limit {checks.max_spindle_rotation_deg:g} deg)")
    elif abs(med) > checks.spindle_rotation_warn_deg:
        warnings.append(what)


def check_estimate(data, est: BlockEstimate, checks: FixtureChecks, errors: ErrorCollector,
                   warnings: list[str]) -> None:
    """All checks after the estimation (errors into ``errors``, the rest into ``warnings``)."""
    p = est.params
    vals = np.column_stack([p.scale, p.axes, p.bias, p.nonlinearity])
    bad = np.flatnonzero(~np.all(np.isfinite(vals), axis=1) | ~(p.scale > 0))
    for i in bad:
        errors.add(f"{_where(data)}: sensor {data.sensors[i]}: the estimation gives no finite "
                   f"positive scale factor ({p.scale[i]!r}): its readings do not follow the "
                   "turn angles (a dead, disconnected or swapped channel)")
    if bad.size:
        return
    check_scale(data, est, checks, errors, warnings)
    check_spindle_rotation(data, est, checks, errors, warnings)
    # Turn angles are tested with the general model (a3 estimated, when it is identifiable), so
    # that a non-linearity fixed at 0 does not pose as a bad test, and a bad test not as a3.
    general = est
    if not est.nonlinearity:
        try:
            general = estimate_block(data.design, data.u0, data.u180, nonlinearity=True,
                                     weighting=est.weighting, errors=data.errors,
                                     max_condition=math.inf)
        except (ConditioningError, ValueError, np.linalg.LinAlgError):
            general = est
    n_before = len(errors.messages)
    check_residuals(data, general, checks, errors, warnings)
    if len(errors.messages) == n_before:
        check_nonlinearity(data, est, checks, errors, warnings)
