"""Calibrate a redundant sensor block from fixture data (the source's analytic alignment).

Usage::

    vgrav calibrate FIXTURE_DIR --out calibration.toml [--weighting ls|wls]
                    [--nonlinearity auto|estimate|fix]
    vgrav calibrate plan [--kind accel|gyro] [--alpha DEG] [--n 12 24 36] [--monte-carlo 500]
    vgrav calibrate simulate OUT_DIR [--kind accel|gyro] [--n N] [--alpha DEG] [--seed S]

The first form estimates every sensor's axis, scale factor, bias and non-linearity, prints a
short report (estimates, residuals, predicted accuracy) and writes or updates one block of
calibration.toml (the other block of an existing file is kept; the file is replaced
atomically). ``plan`` gives the design tools: the optimal spindle tilt (7), the predicted
accuracy (closed form and full covariance) and optionally a Monte Carlo of the whole procedure.
``simulate`` writes a simulated fixture folder (with truth.toml). Error options take one-sigma
values (arcsec for angles); their defaults are the source's conditions (docs/calibration.md).
Run ``vgrav calibrate plan --help`` or ``vgrav calibrate simulate --help`` for their options.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

SUBCOMMANDS = ("plan", "simulate")
#: The plan's default site-gravity error, mGal: that of a session without [site].gravity.
PLAN_GRAVITY_SIGMA_MGAL = 30.0
DEG_H = math.pi / 180.0 / 3600.0      # 1 deg/h in rad/s
G0 = 9.80665


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("target", metavar="FIXTURE_DIR|plan|simulate",
                        help="a fixture folder to calibrate, or 'plan' / 'simulate'")
    parser.add_argument("args", nargs=argparse.REMAINDER,
                        help="options of the chosen form (see above)")


# --------------------------------------------------------------------------------------------
# Parsers of the three forms
# --------------------------------------------------------------------------------------------
def _error_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("fixture and sensor errors (one sigma; default: the source's)")
    g.add_argument("--theta-x", type=float, help="levelling error about x, arcsec")
    g.add_argument("--theta-y", type=float, help="levelling error about y, arcsec")
    g.add_argument("--delta-alpha", type=float, help="spindle tilt error, arcsec")
    g.add_argument("--delta-beta", type=float, help="turn angle setting error, arcsec")
    g.add_argument("--meridian", type=float, help="gyro: meridian alignment error, arcsec")
    g.add_argument("--latitude-error", type=float, help="gyro: site latitude error, arcsec")
    g.add_argument("--zero-signal", type=float,
                   help="zero-signal variation per reading: 1e-5 g (accel) or deg/h (gyro)")
    g.add_argument("--quantum", type=float,
                   help="output pulse weight: m/s (accel) or arcsec (gyro)")
    g.add_argument("--readout", type=float,
                   help="readout noise per reading: 1e-5 g (accel) or deg/h (gyro)")
    g.add_argument("--timing", type=float, help="reading duration error, s")
    g.add_argument("--gravity-sigma", type=float, metavar="MGAL",
                   help="accel: error of the site gravity, mGal (plan: 30 by default, a "
                   "session that relies on formula (9) as vgrav calibrate assumes without "
                   "[site].gravity; simulate: 0 by default)")
    g.add_argument("--convention", choices=("3sigma", "1sigma"), default="3sigma",
                   help="read the source's sensor error bounds as 3 sigma (default) or 1 sigma")


def _design_options(p: argparse.ArgumentParser, *, n_many: bool) -> None:
    p.add_argument("--kind", choices=("accel", "gyro"), default="accel")
    p.add_argument("--alpha", type=float, help="spindle tilt, deg (default: optimal (7))")
    if n_many:
        p.add_argument("--n", type=int, nargs="+", default=[12, 24, 36],
                       help="numbers of turn angles N")
    else:
        p.add_argument("--n", type=int, default=12, help="number of turn angles N")
    p.add_argument("--lat", type=float, default=None, help="site latitude, deg")
    p.add_argument("--height", type=float, default=None, help="site height, m")
    p.add_argument("--duration", type=float, default=None,
                   help="reading duration, s (default 10 accel, 100 gyro)")


def _nonlinearity_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nonlinearity", choices=("auto", "estimate", "fix"), default="auto",
                   help="estimate a3, or fix it at 0 (smaller bias error); auto: estimate for "
                   "accelerometers, fix for gyros (a3 is not observable at Earth rate)")
    p.add_argument("--weighting", choices=("ls", "wls"), default="ls",
                   help="least squares (6) or weighted least squares (3) (needs the errors)")


def _calibrate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate", description="Calibrate a sensor block "
                                "from a fixture folder.")
    p.add_argument("fixture", metavar="FIXTURE_DIR")
    p.add_argument("--out", required=True, type=Path,
                   help="calibration.toml to write; an existing file keeps its other block")
    _nonlinearity_option(p)
    p.add_argument("--max-condition", type=float, default=1e10,
                   help="largest accepted condition number of the column-scaled B^T B")
    g = p.add_argument_group("plausibility checks (docs/calibration.md)")
    g.add_argument("--normal-gravity-sigma", type=float, default=30.0, metavar="MGAL",
                   help="one-sigma error of formula (9) as the site gravity when fixture.toml "
                   "has no [site].gravity (the local anomaly) [30]")
    g.add_argument("--gravity-warn", type=float, default=5.0, metavar="MGAL",
                   help="warn when [site].gravity differs from normal gravity by more [5]")
    g.add_argument("--scale-tolerance", type=float, default=0.05,
                   help="largest relative departure of a scale factor from the output unit [0.05]")
    g.add_argument("--a3-p", type=float, default=1e-3,
                   help="with a3 fixed: probability of rejecting a block with a3 = 0 [1e-3]")
    return p


def _plan_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate plan",
                                description="Fixture design: optimal tilt (7), predicted "
                                "accuracy (26)-(29), Monte Carlo of the full procedure.")
    _design_options(p, n_many=True)
    _error_options(p)
    _nonlinearity_option(p)
    p.add_argument("--monte-carlo", type=int, default=0, metavar="TRIALS",
                   help="also run this many simulated calibrations per N")
    p.add_argument("--seed", type=int, default=1)
    return p


def _simulate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate simulate",
                                description="Write a simulated fixture folder (with truth.toml).")
    p.add_argument("out_dir", metavar="OUT_DIR", type=Path)
    _design_options(p, n_many=False)
    _error_options(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-free", action="store_true", help="no instrument or sensor errors")
    p.add_argument("--gravity-anomaly", type=float, metavar="MGAL",
                   help="accel: the fixture's true gravity minus formula (9), mGal (the header "
                   "states no [site].gravity unless --site-gravity)")
    p.add_argument("--site-gravity", type=float, metavar="M/S2",
                   help="accel: write this [site].gravity, m/s^2 (the estimator's reference)")
    return p


def _errors_from_args(args, kind: str, magnitude: float, gravity_default: float):
    from vgrav.surveys.fixture_model import ARCSEC, source_errors

    base = source_errors(kind, bounds_are=args.convention)
    unit = 1e-5 * G0 if kind == "accel" else DEG_H
    kw = {}
    for opt, name, factor in (("theta_x", "theta_x", ARCSEC),
                              ("theta_y", "theta_y", ARCSEC),
                              ("delta_alpha", "delta_alpha", ARCSEC),
                              ("delta_beta", "delta_beta", ARCSEC),
                              ("meridian", "delta_psi", ARCSEC),
                              ("latitude_error", "delta_phi", ARCSEC),
                              ("zero_signal", "zero_signal", unit),
                              ("readout", "readout", unit),
                              ("quantum", "quantum", 1.0 if kind == "accel" else ARCSEC),
                              ("timing", "timing", 1.0)):
        v = getattr(args, opt)
        if v is not None:
            if not (math.isfinite(v) and v >= 0):
                from vgrav.surveys.errors import InputError
                raise InputError(f"--{opt.replace('_', '-')} {v!r}: expected a sigma >= 0")
            kw[name] = v * factor
    gs = args.gravity_sigma if args.gravity_sigma is not None else gravity_default
    if not (math.isfinite(gs) and gs >= 0):
        from vgrav.surveys.errors import InputError
        raise InputError(f"--gravity-sigma {gs!r}: expected a sigma >= 0 (mGal)")
    if kind == "accel":
        kw["magnitude"] = gs * 1e-5 / magnitude
    from dataclasses import replace
    return replace(base, **kw)


# --------------------------------------------------------------------------------------------
# Report helpers
# --------------------------------------------------------------------------------------------
def _units(kind: str):
    """(factor, label) to show biases, and the label of the input unit."""
    if kind == "accel":
        return 1e-5 * G0, "1e-5 g"
    return DEG_H, "deg/h"


def _print_accuracy_line(label, kind, bias95, scale95, align95, file=None):
    from vgrav.surveys.fixture_model import ARCSEC

    f, unit = _units(kind)
    print(f"  {label:<34s} bias {bias95 / f:9.4g} {unit:<6s} scale {scale95 * 100:9.3g} %"
          f"   alignment {align95 / ARCSEC:8.3g} arcsec", file=file or sys.stdout)


# --------------------------------------------------------------------------------------------
# The three forms
# --------------------------------------------------------------------------------------------
def _checks_from_args(args):
    from vgrav.surveys.errors import InputError
    from vgrav.surveys.fixture_checks import FixtureChecks

    for opt in ("normal_gravity_sigma", "gravity_warn", "scale_tolerance", "a3_p"):
        v = getattr(args, opt)
        if not (math.isfinite(v) and v >= 0) or (opt == "a3_p" and not 0 < v < 1):
            raise InputError(f"--{opt.replace('_', '-')} {v!r}: expected a number >= 0"
                             + (" and < 1" if opt == "a3_p" else ""))
    return FixtureChecks(normal_gravity_sigma_mgal=args.normal_gravity_sigma,
                         gravity_warn_mgal=args.gravity_warn,
                         scale_tolerance=args.scale_tolerance, a3_p=args.a3_p)


def _merge_blocks(out: Path, kind: str, block, sensors, checks, warnings: list[str]):
    """The blocks of the file to write: the other one kept (or a placeholder), checked."""
    import numpy as np

    from vgrav.surveys import calibration_file as cf
    from vgrav.surveys.errors import InputError

    other = "gyro" if kind == "accel" else "accel"
    m = len(block.scale)
    if not out.exists():
        blocks = {other: cf.SensorBlockCalibration(axes=block.axes, scale=np.ones(m),
                                                   bias=np.zeros(m), nonlinearity=np.zeros(m))}
        note = (f"WARNING: new file: the [{other}] block is a NOMINAL placeholder (the {kind} "
                f"axes, unit scale, zero bias); calibrate the {other} block into the same file")
        blocks[kind] = block
        return blocks, note
    old = cf.read_calibration(out)
    blocks = {"accel": old.accel, "gyro": old.gyro}
    kept = blocks[other]
    if len(kept) != m:
        raise InputError(f"{out}: its [{other}] block has {len(kept)} sensors and this [{kind}] "
                         f"block {m}: the two blocks of one calibration.toml describe one IMU "
                         "(a redundant IMU needs at least 4 sensors in each block, a triad 3); "
                         "write to another file")
    prev = blocks[kind]
    if len(prev) == m:
        ang = np.degrees(np.arccos(np.clip(np.sum(prev.axes * block.axes, axis=1), -1, 1)))
        dk = np.abs(block.scale / prev.scale - 1.0)
        for i in np.flatnonzero(ang > checks.axis_change_warn_deg):
            warnings.append(f"{out}: [{kind}] sensor {sensors[i]}: the axis moved {ang[i]:.3g} "
                            f"deg from the existing calibration (limit "
                            f"{checks.axis_change_warn_deg:g}): mirrored or shifted turn "
                            "angles, or the block mounted differently?")
        for i in np.flatnonzero(dk > checks.scale_change_warn):
            warnings.append(f"{out}: [{kind}] sensor {sensors[i]}: the scale factor changed by "
                            f"{dk[i] * 100:.3g} % from the existing calibration")
    blocks[kind] = block
    return blocks, f"kept the [{other}] block of the existing file"


def _run_calibrate(argv: list[str]) -> int:
    import numpy as np

    from vgrav.pipeline.calibration.accuracy import accuracy_summary
    from vgrav.pipeline.calibration.session import calibrate_session
    from vgrav.surveys import calibration_file as cf
    from vgrav.surveys.fixture import TRUTH_FILE, read_fixture, read_truth
    from vgrav.surveys.fixture_model import ARCSEC

    args = _calibrate_parser().parse_args(argv)
    checks = _checks_from_args(args)
    data = read_fixture(args.fixture, checks=checks)
    est, warnings = calibrate_session(data, nonlinearity=args.nonlinearity,
                                      weighting=args.weighting, max_condition=args.max_condition,
                                      checks=checks)
    warnings = [*data.warnings, *warnings]
    nonlin = est.nonlinearity
    p = est.params
    d = data.design
    f, unit = _units(d.kind)
    block = cf.SensorBlockCalibration(axes=p.axes, scale=p.scale, bias=p.bias,
                                      nonlinearity=p.nonlinearity)
    blocks, note = _merge_blocks(args.out, d.kind, block, data.sensors, checks, warnings)
    print(f"vgrav calibrate: {data.path} ({d.kind}, {len(data.sensors)} sensors, "
          f"N = {d.n_turns}, alpha = {math.degrees(d.alpha):.4g} deg, "
          f"{'a3 estimated' if nonlin else 'a3 fixed at 0'}, {args.weighting.upper()})")
    sigma = (f", sigma {data.site['gravity_sigma_mgal']:.3g} mGal "
             f"({data.site['gravity_sigma_from']})" if d.kind == "accel" else "")
    print(f"  reference |n| = {d.magnitude:.9g} {data.input_unit} "
          f"({data.site['magnitude_from']}{sigma}); condition numbers of B^T B: "
          f"{est.condition[0]:.3g} (18), {est.condition[1]:.3g} (20)")
    print(f"  {'sensor':<10s} {'axis (body frame)':<32s} {'scale':>12s} "
          f"{'bias ' + unit:>14s} {'a3':>11s} {'rms resid':>10s}")
    for i, name in enumerate(data.sensors):
        ax = ", ".join(f"{v:+.6f}" for v in p.axes[i])
        print(f"  {name:<10s} [{ax}] {p.scale[i]:12.8f} {p.bias[i] / f:14.5g} "
              f"{p.nonlinearity[i]:11.3g} {est.rms_residual[i]:10.3g}")
    print(f"  residuals in {data.output_unit}; a3 per {data.input_unit}")
    if est.covariance is not None:
        acc = accuracy_summary(est.covariance, p, d)
        print("  predicted accuracy from the [errors] table (95 %, pooled over sensors):")
        _print_accuracy_line("this session", d.kind, acc["bias_95"], acc["scale_95"],
                             acc["align_95"])
    else:
        print("  (no [errors] table in fixture.toml: no predicted accuracy)")
    truth_path = Path(args.fixture) / TRUTH_FILE
    if truth_path.is_file():
        t = read_truth(truth_path)
        if t.n_sensors == p.n_sensors:
            ang = np.arctan2(np.linalg.norm(np.cross(p.axes, t.axes), axis=1),
                             np.sum(p.axes * t.axes, axis=1))
            print(f"  vs {TRUTH_FILE}: max |bias error| {np.max(np.abs(p.bias - t.bias)) / f:.3g} "
                  f"{unit}, max |scale error| {np.max(np.abs(p.scale / t.scale - 1)) * 100:.3g} "
                  f"%, max axis error {np.max(ang) / ARCSEC:.3g} arcsec")
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    cf.write_calibration(args.out, cf.Calibration(accel=blocks["accel"], gyro=blocks["gyro"]))
    print(f"  wrote [{d.kind}] to {args.out} ({note})")
    if warnings:
        print(f"  {len(warnings)} warning(s): see above (stderr)")
    return 0


def _run_plan(argv: list[str]) -> int:
    import numpy as np

    from vgrav.factors.earth.normal_gravity import fixture_gravity
    from vgrav.pipeline.calibration.accuracy import (
        accuracy_summary,
        closed_form_accuracy,
        quantile_95,
        source_accuracy,
    )
    from vgrav.pipeline.calibration.covariance import predicted_covariance
    from vgrav.pipeline.calibration.estimator import resolve_nonlinearity
    from vgrav.pipeline.calibration.monte_carlo import monte_carlo
    from vgrav.pipeline.calibration.planning import optimal_alpha, optimal_alpha_numeric
    from vgrav.surveys.fixture_model import (
        EARTH_RATE,
        SOURCE_HEIGHT_M,
        SOURCE_LATITUDE_DEG,
        BlockParameters,
        FixtureDesign,
        cone_axes,
    )

    args = _plan_parser().parse_args(argv)
    kind = args.kind
    lat = SOURCE_LATITUDE_DEG if args.lat is None else args.lat
    h = SOURCE_HEIGHT_M if args.height is None else args.height
    duration = args.duration or (10.0 if kind == "accel" else 100.0)
    mag = float(fixture_gravity(lat, h)) if kind == "accel" else EARTH_RATE
    errors = _errors_from_args(args, kind, mag, PLAN_GRAVITY_SIGMA_MGAL)
    nonlin = resolve_nonlinearity(args.nonlinearity, kind)
    weighting = args.weighting
    truth = BlockParameters(axes=cone_axes(), scale=1.0, bias=0.0, nonlinearity=0.0)
    rng = np.random.default_rng(args.seed)
    print(f"vgrav calibrate plan: {kind}, six-sensor 54.7 deg cone, latitude {lat:g} deg, "
          f"{duration:g} s readings, a3 {'estimated' if nonlin else 'fixed at 0'} "
          f"(--nonlinearity {args.nonlinearity}), {weighting.upper()}"
          + (f", site gravity error {errors.magnitude * mag / 1e-5:.3g} mGal (--gravity-sigma)"
             if kind == "accel" else ""))
    for n in args.n:
        if n < 5:
            from vgrav.surveys.errors import InputError
            raise InputError(f"--n {n}: the method needs at least 5 turn angles")
        try:
            a_opt = optimal_alpha(errors, n, kind=kind, latitude=math.radians(lat))
        except ValueError:
            a_opt = None
        if args.alpha is None and a_opt is None:
            from vgrav.surveys.errors import InputError
            raise InputError("(7) needs non-zero fixture angle errors (--theta-x, --theta-y, "
                             "--delta-alpha, --delta-beta): give them or --alpha")
        alpha = math.radians(args.alpha) if args.alpha is not None else a_opt
        if not 0.0 < alpha < math.pi / 2:
            from vgrav.surveys.errors import InputError
            raise InputError(f"--alpha {args.alpha}: expected 0 < alpha < 90 deg")
        design = FixtureDesign.uniform(kind, alpha, n, mag, latitude=math.radians(lat),
                                       duration=duration)
        a_num = optimal_alpha_numeric(design, errors, truth, nonlinearity=nonlin)
        a7 = f"{math.degrees(a_opt):.2f} deg" if a_opt is not None else "undefined"
        print(f"N = {n}: optimal alpha (7) {a7}; minimum mean "
              f"alignment variance of the full covariance at {math.degrees(a_num):.2f} deg; "
              f"using alpha = {math.degrees(alpha):.2f} deg")
        axis_p = truth.axes @ design.block_to_fixture.T
        cov = predicted_covariance(design, truth, errors, nonlinearity=nonlin,
                                   weighting=weighting)
        acc = accuracy_summary(cov, truth, design)
        _print_accuracy_line("full first-order covariance, 95 %", kind, acc["bias_95"],
                             acc["scale_95"], acc["align_95"])
        for label, fn in (("our closed form (26)-(28), a3=0, 95%", closed_form_accuracy),
                          ("source's (26)-(28) read, a3=0, 95%", source_accuracy)):
            v = fn(design, errors, axis_p)
            _print_accuracy_line(label, kind, quantile_95("scalar", v["bias"]),
                                 quantile_95("scalar", v["scale"]),
                                 quantile_95("angle", np.column_stack([v["align"] / 2] * 2)))
        if args.monte_carlo > 0:
            mc = monte_carlo(design, truth, errors, n_trials=args.monte_carlo, rng=rng,
                             nonlinearity=nonlin, weighting=weighting)
            _print_accuracy_line(f"Monte Carlo, {args.monte_carlo} trials, 95 %", kind,
                                 mc.p95("bias"), mc.p95("scale"), mc.p95("align"))
    return 0


def _run_simulate(argv: list[str]) -> int:
    from vgrav.factors.earth.normal_gravity import fixture_gravity
    from vgrav.surveys.errors import InputError
    from vgrav.surveys.fixture_model import (
        EARTH_RATE,
        SOURCE_HEIGHT_M,
        SOURCE_LATITUDE_DEG,
        FixtureErrors,
    )
    from vgrav.surveys.fixture_simulate import simulate_fixture

    args = _simulate_parser().parse_args(argv)
    if args.n < 1:
        raise InputError(f"--n {args.n}: expected a positive number of turn angles")
    if args.alpha is not None and not 0.0 < args.alpha < 90.0:
        raise InputError(f"--alpha {args.alpha}: expected 0 < alpha < 90 deg")
    lat = SOURCE_LATITUDE_DEG if args.lat is None else args.lat
    h = SOURCE_HEIGHT_M if args.height is None else args.height
    mag = float(fixture_gravity(lat, h)) if args.kind == "accel" else EARTH_RATE
    errors = FixtureErrors() if args.noise_free else _errors_from_args(args, args.kind, mag, 0.0)
    for opt in ("gravity_anomaly", "site_gravity"):
        v = getattr(args, opt)
        if v is not None and not math.isfinite(v):
            raise InputError(f"--{opt.replace('_', '-')} {v!r}: expected a number")
    data, truth = simulate_fixture(args.out_dir, kind=args.kind, n_turns=args.n,
                                   alpha_deg=args.alpha, latitude_deg=lat, height_m=h,
                                   duration=args.duration, errors=errors, seed=args.seed,
                                   gravity_anomaly_mgal=args.gravity_anomaly or 0.0,
                                   site_gravity=args.site_gravity)
    print(f"vgrav calibrate simulate: wrote {args.out_dir} ({args.kind}, "
          f"{truth.n_sensors} sensors, N = {data.design.n_turns}, alpha = "
          f"{math.degrees(data.design.alpha):.4g} deg, seed {args.seed})")
    return 0


def main(args: argparse.Namespace) -> int:
    rest = list(args.args or [])
    if args.target == "plan":
        return _run_plan(rest)
    if args.target == "simulate":
        return _run_simulate(rest)
    return _run_calibrate([args.target, *rest])
