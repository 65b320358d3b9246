"""Benchmark: fault detection and isolation of the redundant IMU (docs/calibration.md section 9).

The six-gyro and six-accelerometer cone blocks are simulated with the survey simulator's own
sensor models (:mod:`vgrav.surveys.sensor_models`: per-sensor axis and scale errors against the
nominal calibration, turn-on bias, Gauss-Markov instability, bias random walk and drift, white
noise; the scenario defaults of ``[imu]``) on a survey-like motion (180 deg turns every 20
minutes, roll and pitch oscillations, Earth rate, gravity through the attitude). The detector
gets what ``vgrav run`` gives it: the declared noise, random walk and drift figures
(:func:`vgrav.pipeline.preprocess.redundant.declared_noise`) and the nominal axes.

Measured:

* false alarms per hour on clean data, at the default design rate and at higher design rates
  where alarms do occur (so that the measured rate can be compared with the design);
* detection rate, wrong isolations, latency and onset error against step size (in sigma of a
  sensor's white noise over one window) and ramp rate, gyro and accelerometer, with the onset
  an hour or more into the record; the fault size reached at detection; whether the exclusion
  began before the true onset (so that no faulty data entered the combination).

Usage::

    .venv/bin/python benchmarks/bench_fdi.py                  # about 30 min; -> docs/calibration.md
    .venv/bin/python benchmarks/bench_fdi.py --seeds 2 --no-write --quick
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from docs_section import replace_section

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "calibration.md"
SECTION = "## 9. Fault detection benchmark"

DEG_H = math.pi / 180.0 / 3600.0
MGAL = 1e-5
G = 9.81
FS = 50.0                       # Hz: the detector works on 1 s window sums

STEP_SIGMAS = (2.0, 3.0, 4.0, 6.0)
RAMPS = {"gyro": (0.01, 0.03, 0.1, 0.3, 1.0), "accel": (5.0, 10.0, 20.0, 50.0, 100.0)}
DESIGN_RATES = (1.0, 10.0, 100.0, 1000.0)


def motion(seconds: float, rng: np.random.Generator):
    """Body rate (rad/s) and specific force (m/s^2) at the sample times, FRD body frame."""
    t = np.arange(int(seconds * FS) + 1) / FS
    ph = rng.uniform(0, 2 * np.pi, 4)
    turning = (t % 1200.0) > 1140.0                       # 180 deg in 60 s every 20 min
    w_z = np.where(turning, math.pi / 60.0, 0.0)
    roll = 0.004 * np.sin(2 * np.pi * t / 8.0 + ph[0])
    pitch = 0.003 * np.sin(2 * np.pi * t / 11.0 + ph[1])
    w_b = np.column_stack([np.gradient(roll, t), np.gradient(pitch, t),
                           np.full(t.size, 6e-5)]) + np.column_stack([0 * t, 0 * t, w_z])
    surge = 0.02 * np.sin(2 * np.pi * t / 300.0 + ph[2])
    f_b = np.column_stack([G * np.sin(pitch) + surge,
                           -G * np.sin(roll) * np.cos(pitch) + 1.3 * w_z,
                           -G * np.cos(roll) * np.cos(pitch)])
    return t, w_b, f_b


def simulate_block(kind: str, seconds: float, seed: int):
    """Sensor increments (n, 6) of one block, nominal axes, the spec and the time."""
    from vgrav.surveys.scenario_sections import ImuSpec
    from vgrav.surveys.sensor_models import cone_axes, imu_block, measure_block

    spec = ImuSpec(kind="redundant", rate=FS, gyro_misalignment_sigma=30.0,
                   accel_misalignment_sigma=10.0, gyro_scale_sigma=20.0)
    rng = np.random.default_rng([seed, 0 if kind == "gyro" else 1])
    t, w_b, f_b = motion(seconds, rng)
    dt = 1.0 / FS
    block = imu_block(spec, kind, True, t.size, dt, rng)
    x = w_b if kind == "gyro" else f_b
    incr = 0.5 * (x[1:] + x[:-1]) * dt
    out = np.vstack([np.zeros((1, 6)), measure_block(block, incr, None, rng)])
    return t, out, cone_axes(spec.cone_half_angle), spec


def run_case(kind, seconds, seed, fault=None, config=None):
    """Combine one block with the detector; ``fault`` = (sensor, kind, t0, size in SI)."""
    from vgrav.pipeline.preprocess.fdi import FdiConfig
    from vgrav.pipeline.preprocess.redundant import combine_redundant, declared_noise, inject_fault

    cfg = config or FdiConfig()
    t, inc, axes, spec = simulate_block(kind, seconds, seed)
    if fault is not None:
        sensor, fkind, t0, size = fault
        inc = inject_fault(t, inc, sensor, kind=fkind, t0=t0, size=size)
    density, walk, drift, inst = declared_noise(spec, kind, cfg)
    return combine_redundant(t, inc, axes, noise_density=density, bias_walk=walk,
                             bias_drift=drift, bias_instability=inst, config=cfg), density


def count_alarms(stat, sensor, threshold, confirm):
    """Confirmed alarm episodes in a statistic series at a given threshold."""
    alarm = stat > threshold
    n, run, inside = 0, 0, False
    for k in range(stat.size):
        if alarm[k]:
            run = run + 1 if (k > 0 and alarm[k - 1] and sensor[k] == sensor[k - 1]) else 1
            if run >= confirm and not inside:
                n += 1
                inside = True
        else:
            run, inside = 0, False
    return n


def clean(seeds, hours, lines):
    from scipy.stats import chi2

    from vgrav.pipeline.preprocess.fdi import FdiConfig, onset_lags

    cfg = FdiConfig()
    rows = []
    for kind in ("gyro", "accel"):
        events, total_h, maxima = 0, 0.0, []
        by_rate = dict.fromkeys(DESIGN_RATES, 0)
        for seed in seeds:
            res, _ = run_case(kind, hours * 3600.0, seed)
            tested = np.isfinite(res.threshold)
            events += len(res.events)
            total_h += tested.sum() * cfg.window / 3600.0
            stat = res.window_statistic[tested]
            maxima.append(float(stat.max()))
            n_tests = onset_lags(cfg).size * 2 * 6
            for rate in DESIGN_RATES:
                thr = chi2.isf(rate * cfg.window / 3600.0 / n_tests, 1)
                by_rate[rate] += count_alarms(stat, res.window_sensor[tested], thr, cfg.confirm)
            print(f"  clean {kind} seed {seed}: {len(res.events)} events, max statistic "
                  f"{stat.max():.1f} (threshold {np.nanmax(res.threshold):.1f})", flush=True)
        rows.append((kind, events, total_h, maxima, by_rate, float(np.nanmax(res.threshold))))
    lines += ["### False alarms on clean data", "",
              f"{len(seeds)} seeds x {hours:g} h per block (windows tested: the first ones only "
              "train the filter); the default design rate is "
              f"{cfg.false_alarm_rate:g} per hour (threshold "
              f"{rows[0][5]:.1f} on the GLR statistic). The same statistics against the "
              "thresholds of higher design rates show how conservative the Bonferroni "
              "threshold is (confirmed alarm episodes per hour):", "",
              "| block | hours | events at the default | largest statistic (per seed) | "
              + " | ".join(f"design {r:g}/h" for r in DESIGN_RATES) + " |",
              "|---|---|---|---|" + "---|" * len(DESIGN_RATES)]
    for kind, events, hours_t, maxima, by_rate, _ in rows:
        lines.append(f"| {kind} | {hours_t:.1f} | {events} ({events / hours_t:.3g}/h) | "
                     f"{', '.join(f'{v:.1f}' for v in maxima)} | "
                     + " | ".join(f"{by_rate[r] / hours_t:.3g}/h" for r in DESIGN_RATES) + " |")
    lines.append("")
    return rows


def faults(kind, sizes, fkind, seeds, seconds, t_onset, lines, unit, unit_label):
    """Detection statistics for one block, fault kind and list of sizes (in ``unit``)."""
    header = ("| size | detected | wrong sensor | latency mean / max (s) | size at detection | "
              "onset error mean (s) | excluded before the onset |")
    lines += [header, "|---|---|---|---|---|---|---|"]
    for size in sizes:
        det = wrong = early = 0
        lat, err, reach = [], [], []
        n = 0
        for seed in seeds:
            for sensor in (seed % 6, (seed + 3) % 6):
                rng = np.random.default_rng([seed, sensor, 7])
                t0 = t_onset + rng.uniform(0.0, 300.0)
                n += 1
                si = size * (unit_sigma(kind) if fkind == "step" else unit)
                res, _ = run_case(kind, seconds, seed, fault=(sensor, fkind, t0, si))
                ev = [e for e in res.events if e.t_detect > t0]
                if not ev:
                    continue
                e = ev[0]
                if e.sensor != sensor:
                    wrong += 1
                    continue
                det += 1
                lat.append(e.t_detect - t0)
                err.append(e.t_onset - t0)
                early += e.t_exclude <= t0
                reach.append(si * (e.t_detect - t0) if fkind == "ramp" else si)
        conv = 1.0 / (DEG_H if kind == "gyro" else MGAL)
        label = (f"{size:g} sigma ({size * unit_sigma(kind) * conv:.3g} {unit_label})"
                 if fkind == "step" else f"{size:g} {unit_label}")
        if det:
            lines.append(f"| {label} | {det}/{n} | {wrong} | {np.mean(lat):.0f} / "
                         f"{np.max(lat):.0f} | {np.mean(reach) * conv:.3g} "
                         f"{'deg/h' if kind == 'gyro' else 'mGal'} | {np.mean(err):+.0f} | "
                         f"{early}/{det} |")
        else:
            lines.append(f"| {label} | 0/{n} | {wrong} | - | - | - | - |")
        print("  " + lines[-1], flush=True)
    lines.append("")


_SIGMA = {}


def unit_sigma(kind):
    """A sensor's white noise over one window, input units (from the declared density)."""
    if kind not in _SIGMA:
        from vgrav.pipeline.preprocess.fdi import FdiConfig
        from vgrav.pipeline.preprocess.redundant import declared_noise
        from vgrav.surveys.scenario_sections import ImuSpec

        density, _, _, _ = declared_noise(ImuSpec(), kind, FdiConfig())
        _SIGMA[kind] = density / math.sqrt(FdiConfig().window)
    return _SIGMA[kind]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--clean-hours", type=float, default=8.0)
    p.add_argument("--quick", action="store_true", help="fewer sizes (a smoke run)")
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    seeds = list(range(1, args.seeds + 1))
    t_start = time.perf_counter()
    lines = [SECTION, "",
             "`.venv/bin/python benchmarks/bench_fdi.py` "
             f"(--seeds {args.seeds}; this section is written by it). Six-sensor 54.7 deg cone "
             "blocks simulated with the survey simulator's sensor models and the scenario "
             "defaults of `[imu]` (gyro ARW 0.002 deg/sqrt(h), instability 0.003 deg/h over 1 h, "
             "20 ppm scale and 30\" axis errors per sensor; accelerometer VRW 1 mGal/sqrt(Hz), "
             "bias random walk 2 mGal/sqrt(h), drift 10 mGal/h (1 sigma per sensor), 20 ppm "
             "scale and 10\" axis errors), against the nominal calibration, on a motion with "
             "180 deg turns every 20 min; the detector gets the declared figures, as in "
             "`vgrav run`. A fault is counted detected when its sensor is isolated after the "
             "onset; latency from the true onset to the confirming window.", ""]
    clean(seeds, args.clean_hours, lines)
    steps = STEP_SIGMAS[1:3] if args.quick else STEP_SIGMAS
    for kind, unit_label in (("gyro", "deg/h"), ("accel", "mGal")):
        lines += [f"### Steps, {kind}", "",
                  "2 h records, onset 1 h in (+ 0-5 min), two sensors per seed; size in sigma "
                  "of the sensor's white noise over a 1 s window (a step of 3 sigma moves the "
                  "parity by 2.1 sigma of its per-window noise: the cone's parity columns have "
                  "length 1/sqrt 2).", ""]
        faults(kind, steps, "step", seeds, 7200.0, 3600.0, lines, 1.0, unit_label)
    for kind, unit_label, unit in (("gyro", "deg/h per h", DEG_H / 3600.0),
                                   ("accel", "mGal/h", MGAL / 3600.0)):
        sizes = RAMPS[kind][1:4] if args.quick else RAMPS[kind]
        lines += [f"### Ramps, {kind}", "",
                  "5 h records, onset 1.5 h in (+ 0-5 min), two sensors per seed; size at "
                  "detection is the ramp's bias change by then (it never enters the "
                  "combination: the sensor is excluded from before the onset).", ""]
        faults(kind, sizes, "ramp", seeds, 5 * 3600.0, 5400.0, lines, unit, unit_label)
    lines.append(f"({time.perf_counter() - t_start:.0f} s.)")
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        replace_section(text, SECTION, DOC)
        print(f"written to {DOC} ({SECTION})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
