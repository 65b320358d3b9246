"""Reproduce the source's Tables 1 and 2 (fixture calibration accuracy, 95 %) and print ours beside.

For each block (accelerometers, gyros) and N = 12, 24, 36 turn angles, under the source's stated
conditions (:func:`vgrav.surveys.fixture_model.source_errors`, alpha_opt 40 / 39 deg, six-sensor
54.7 deg cone), the pooled 95 % error over the six sensors of

* a Monte Carlo of the full procedure (simulated readings -> LS estimator -> recovery),
* the full first-order covariance of the estimator (all error sources),
* our closed form (26)-(28) (derived for this estimator, a3 not estimated),
* our reading of the source's printed (26)-(28),

each with a3 estimated (the source's model) and fixed at 0, and with the source's sensor error
bounds read as 3 sigma (our main reading) or 1 sigma. Also the "instrument errors alone" line
of the source (3 sigma). Run: ``.venv/bin/python benchmarks/bench_calibration_tables.py
[--trials 2000] [--seed 1]``; the output is markdown (docs/calibration.md, docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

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
    ARCSEC,
    EARTH_RATE,
    SOURCE_HEIGHT_M,
    SOURCE_LATITUDE_DEG,
    BlockParameters,
    FixtureDesign,
    cone_axes,
    source_errors,
)

G0 = 9.80665
DEG_H = math.radians(1.0) / 3600.0
SOURCE = {
    "accel": {12: (1.2, 0.0028, 7.4), 24: (0.89, 0.0020, 5.4), 36: (0.34, 0.0008, 2.3)},
    "gyro": {12: (0.0056, 0.036, 36), 24: (0.0038, 0.025, 26), 36: (0.0016, 0.010, 10)},
}
UNITS = {"accel": (1e-5 * G0, "1e-5 g"), "gyro": (DEG_H, "deg/h")}
ALPHA = {"accel": 40.0, "gyro": 39.0}


def _design(kind: str, n: int) -> FixtureDesign:
    lat = math.radians(SOURCE_LATITUDE_DEG)
    if kind == "accel":
        g = float(fixture_gravity(SOURCE_LATITUDE_DEG, SOURCE_HEIGHT_M))
        return FixtureDesign.uniform("accel", math.radians(ALPHA[kind]), n, g, latitude=lat,
                                     duration=10.0)
    return FixtureDesign.uniform("gyro", math.radians(ALPHA[kind]), n, EARTH_RATE,
                                 latitude=lat, duration=100.0)


def _fmt(kind, values):
    f, _ = UNITS[kind]
    b, k, a = values
    return f"{b / f:.3g} | {k * 100:.2g} | {a / ARCSEC:.3g}"


def _closed(fn, design, errors, axis_p):
    v = fn(design, errors, axis_p)
    return (quantile_95("scalar", v["bias"]), quantile_95("scalar", v["scale"]),
            quantile_95("angle", np.column_stack([v["align"] / 2] * 2)))


def run(trials: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = BlockParameters(axes=cone_axes(), scale=1.0, bias=0.0, nonlinearity=0.0)
    t0 = time.perf_counter()
    for kind, title in (("accel", "Table 1, accelerometers"), ("gyro", "Table 2, gyros")):
        unit = UNITS[kind][1]
        print(f"\n### {title} (95 %; bias {unit} | scale-factor % | alignment arcsec)\n")
        print("| N | convention | a3 | source | Monte Carlo | full covariance | our closed form "
              "| source's (26)-(28) as read |")
        print("|---|---|---|---|---|---|---|---|")
        for n in (12, 24, 36):
            d = _design(kind, n)
            axis_p = truth.axes @ d.block_to_fixture.T
            src = SOURCE[kind][n]
            src_txt = f"{src[0]:.3g} | {src[1]:.2g} | {src[2]:.3g}"
            for conv in ("3sigma", "1sigma"):
                errors = source_errors(kind, bounds_are=conv)
                for nonlin in (True, False):
                    mc = monte_carlo(d, truth, errors, n_trials=trials, rng=rng,
                                     nonlinearity=nonlin)
                    mcv = (mc.p95("bias"), mc.p95("scale"), mc.p95("align"))
                    cov = predicted_covariance(d, truth, errors, nonlinearity=nonlin)
                    acc = accuracy_summary(cov, truth, d)
                    lin = (acc["bias_95"], acc["scale_95"], acc["align_95"])
                    ours = _closed(closed_form_accuracy, d, errors, axis_p)
                    srcf = _closed(source_accuracy, d, errors, axis_p)
                    cf_txt = _fmt(kind, ours) if not nonlin else "(a3 fixed only)"
                    print(f"| {n} | {conv} | {'est.' if nonlin else '0'} | "
                          f"{src_txt.replace(' | ', ' / ')} | "
                          f"{_fmt(kind, mcv).replace(' | ', ' / ')} | "
                          f"{_fmt(kind, lin).replace(' | ', ' / ')} | "
                          f"{cf_txt.replace(' | ', ' / ')} | "
                          f"{_fmt(kind, srcf).replace(' | ', ' / ')} |")
    # The source's "instrument errors alone" (accelerometers, alpha 40 deg, 3 sigma).
    print("\n### Instrument (fixture) errors alone, accelerometers, 3 sigma\n")
    print("| N | a3 | bias 1e-5 g | scale % | alignment arcsec |")
    print("|---|---|---|---|---|")
    print("| source | - | 1.5 | 0.0003 | 4 |")
    base = source_errors("accel")
    only = replace(base, zero_signal=0.0)
    for n in (12, 24, 36):
        d = _design("accel", n)
        for nonlin in (True, False):
            cov = predicted_covariance(d, truth, only, nonlinearity=nonlin)
            s = accuracy_summary(cov, truth, d)
            bias3 = 3 * s["sigma_bias"].max() / (1e-5 * G0)
            print(f"| {n} | {'est.' if nonlin else '0'} | {bias3:.3g}"
                  f" | {3 * s['sigma_scale'].max() * 100:.2g} | "
                  f"{3 * s['sigma_align'].max() / ARCSEC:.3g} |")
    # Optimal tilt (7) and the minimum of the full covariance.
    print("\n### Optimal spindle tilt, deg\n")
    print("| block | N | (7) as read | min. mean alignment variance | min. mean scale variance "
          "| source |")
    print("|---|---|---|---|---|---|")
    for kind in ("accel", "gyro"):
        errors = source_errors(kind)
        for n in (12, 24, 36):
            d = _design(kind, n)
            a7 = math.degrees(optimal_alpha(errors, n, kind=kind, latitude=d.latitude))
            aa = math.degrees(optimal_alpha_numeric(d, errors, truth, quantity="align"))
            ak = math.degrees(optimal_alpha_numeric(d, errors, truth, quantity="scale"))
            print(f"| {kind} | {n} | {a7:.2f} | {aa:.1f} | {ak:.1f} | {ALPHA[kind]:.0f} |")
    print("\nGyro alpha_opt (7) against the unstated meridian error (N = 12, latitude "
          f"{SOURCE_LATITUDE_DEG} deg):",
          ", ".join(f"{m:g}\" -> {math.degrees(optimal_alpha(replace(source_errors('gyro'), delta_psi=m / 3 * ARCSEC), 12, kind='gyro', latitude=math.radians(SOURCE_LATITUDE_DEG))):.2f}"  # noqa: E501
                    for m in (0, 1, 3, 5, 10)), "(3 sigma -> deg)")
    print(f"\n({trials} Monte Carlo trials per row, seed {seed}, "
          f"{time.perf_counter() - t0:.0f} s)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    run(a.trials, a.seed)


if __name__ == "__main__":
    main()
