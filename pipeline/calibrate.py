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


def _calibrate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate", description="Calibrate a sensor block "
                                "from a fixture folder.")
    p.add_argument("fixture", metavar="FIXTURE_DIR")
    p.add_argument("--out", required=True, type=Path,
                   help="calibration.toml to write; an existing file keeps its other block")
    p.add_argument("--weighting", choices=("ls", "wls"), default="ls",
                   help="least squares (6) or weighted least squares (3) (needs [errors])")
    p.add_argument("--nonlinearity", choices=("auto", "estimate", "fix"), default="auto",
                   help="estimate a3, or fix it at 0 (smaller bias error); auto: estimate for "
                   "accelerometers, fix for gyros (a3 is not observable at Earth rate)")
    p.add_argument("--max-condition", type=float, default=1e10,
                   help="largest accepted condition number of the column-scaled B^T B")
    return p


def _plan_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate plan",
                                description="Fixture design: optimal tilt (7), predicted "
                                "accuracy (26)-(29), Monte Carlo of the full procedure.")
    _design_options(p, n_many=True)
    _error_options(p)
    p.add_argument("--monte-carlo", type=int, default=0, metavar="TRIALS",
                   help="also run this many simulated calibrations per N")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-nonlinearity", action="store_true", help="fix a3 = 0")
    return p


def _simulate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vgrav calibrate simulate",
                                description="Write a simulated fixture folder (with truth.toml).")
    p.add_argument("out_dir", metavar="OUT_DIR", type=Path)
    _design_options(p, n_many=False)
    _error_options(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise-free", action="store_true", help="no instrument or sensor errors")
    return p


def _errors_from_args(args, kind: str):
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
def _run_calibrate(argv: list[str]) -> int:
    import numpy as np

    from vgrav.pipeline.calibration.accuracy import accuracy_summary
    from vgrav.pipeline.calibration.estimator import estimate_block
    from vgrav.pipeline.calibration.systems import ConditioningError
    from vgrav.surveys import calibration_file as cf
    from vgrav.surveys.errors import InputError
    from vgrav.surveys.fixture import TRUTH_FILE, read_fixture, read_truth
    from vgrav.surveys.fixture_model import ARCSEC

    args = _calibrate_parser().parse_args(argv)
    data = read_fixture(args.fixture)
    if args.weighting == "wls" and data.errors is None:
        raise InputError(f"{Path(args.fixture) / 'fixture.toml'}: --weighting wls needs the "
                         "error statistics: add an [errors] table")
    nonlin = {"estimate": True, "fix": False, "auto": data.kind == "accel"}[args.nonlinearity]
    try:
        est = estimate_block(data.design, data.u0, data.u180, nonlinearity=nonlin,
                             weighting=args.weighting, errors=data.errors,
                             max_condition=args.max_condition)
    except ConditioningError as exc:
        raise InputError(f"{args.fixture}: {exc}") from None
    p = est.params
    d = data.design
    f, unit = _units(d.kind)
    print(f"vgrav calibrate: {data.path} ({d.kind}, {len(data.sensors)} sensors, "
          f"N = {d.n_turns}, alpha = {math.degrees(d.alpha):.4g} deg, "
          f"{'a3 estimated' if nonlin else 'a3 fixed at 0'}, {args.weighting.upper()})")
    print(f"  reference |n| = {d.magnitude:.9g} {data.input_unit} "
          f"({data.site['magnitude_from']}); condition numbers of B^T B: "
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
    block = cf.SensorBlockCalibration(axes=p.axes, scale=p.scale, bias=p.bias,
                                      nonlinearity=p.nonlinearity)
    other = "gyro" if d.kind == "accel" else "accel"
    if args.out.exists():
        old = cf.read_calibration(args.out)
        blocks = {"accel": old.accel, "gyro": old.gyro}
        note = f"kept the [{other}] block of the existing file"
    else:
        blocks = {other: cf.SensorBlockCalibration(
            axes=p.axes, scale=np.ones(p.n_sensors), bias=np.zeros(p.n_sensors),
            nonlinearity=np.zeros(p.n_sensors))}
        note = (f"WARNING: new file: the [{other}] block is a NOMINAL placeholder (the {d.kind} "
                f"axes, unit scale, zero bias); calibrate the {other} block into the same file")
    blocks[d.kind] = block
    cf.write_calibration(args.out, cf.Calibration(accel=blocks["accel"], gyro=blocks["gyro"]))
    print(f"  wrote [{d.kind}] to {args.out} ({note})")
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
    errors = _errors_from_args(args, kind)
    lat = SOURCE_LATITUDE_DEG if args.lat is None else args.lat
    h = SOURCE_HEIGHT_M if args.height is None else args.height
    duration = args.duration or (10.0 if kind == "accel" else 100.0)
    mag = float(fixture_gravity(lat, h)) if kind == "accel" else EARTH_RATE
    nonlin = not args.no_nonlinearity
    truth = BlockParameters(axes=cone_axes(), scale=1.0, bias=0.0, nonlinearity=0.0)
    rng = np.random.default_rng(args.seed)
    print(f"vgrav calibrate plan: {kind}, six-sensor 54.7 deg cone, latitude {lat:g} deg, "
          f"{duration:g} s readings, a3 {'estimated' if nonlin else 'fixed at 0'}")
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
        cov = predicted_covariance(design, truth, errors, nonlinearity=nonlin)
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
                             nonlinearity=nonlin)
            _print_accuracy_line(f"Monte Carlo, {args.monte_carlo} trials, 95 %", kind,
                                 mc.p95("bias"), mc.p95("scale"), mc.p95("align"))
    return 0


def _run_simulate(argv: list[str]) -> int:
    from vgrav.surveys.errors import InputError
    from vgrav.surveys.fixture import simulate_fixture
    from vgrav.surveys.fixture_model import SOURCE_HEIGHT_M, SOURCE_LATITUDE_DEG, FixtureErrors

    args = _simulate_parser().parse_args(argv)
    if args.n < 1:
        raise InputError(f"--n {args.n}: expected a positive number of turn angles")
    if args.alpha is not None and not 0.0 < args.alpha < 90.0:
        raise InputError(f"--alpha {args.alpha}: expected 0 < alpha < 90 deg")
    errors = FixtureErrors() if args.noise_free else _errors_from_args(args, args.kind)
    lat = SOURCE_LATITUDE_DEG if args.lat is None else args.lat
    h = SOURCE_HEIGHT_M if args.height is None else args.height
    data, truth = simulate_fixture(args.out_dir, kind=args.kind, n_turns=args.n,
                                   alpha_deg=args.alpha, latitude_deg=lat, height_m=h,
                                   duration=args.duration, errors=errors, seed=args.seed)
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
