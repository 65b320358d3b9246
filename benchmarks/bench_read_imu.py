"""Read-time benchmark: an 8-hour 200 Hz increments IMU table (5.76 M rows), CSV and Parquet.

Writes a complete survey folder into a temporary directory (the big IMU table, one hour-long
set of depth/DVL/GNSS tables at their usual rates), then times :func:`load_survey` on it, which
includes every check (columns, NaN, time order, gaps, units), best of ``--repeat`` runs, once
with ``imu.csv`` and once with ``imu.parquet``. Targets: Parquet < 5 s, CSV < 30 s. Then
times the error path once: a bad cell in the last CSV row, located with its row and line.

    .venv/bin/python benchmarks/bench_read_imu.py [--hours 8] [--rate 200] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OMEGA = 7.292115e-5  # rad/s
G = 9.8195  # m/s^2 at about 60 N
LAT = math.radians(59.95)

SURVEY_TOML = """\
[survey]
name = "bench-8h"
time_origin = "2026-06-01T00:00:00Z"
ellipsoid = "PZ-90.11"

[imu]
file = "{imu}"
kind = "increments"
gyro_arw = 0.002
gyro_bias_sigma = 0.01
gyro_bias_instability = 0.003
gyro_bias_time = 3600.0
accel_vrw = 0.5
accel_bias_sigma = 100.0
accel_bias_instability = 10.0
accel_bias_time = 3600.0
accel_scale_sigma = 50.0

[depth]
lever_arm = [0.5, 0.0, 0.1]
sigma = 0.01

[dvl]
lever_arm = [1.0, 0.0, 0.3]
rotation = [0.0, 0.0, 45.0]
sigma = 0.003
scale_sigma = 0.002

[gnss]
lever_arm = [-0.5, 0.0, -0.6]
"""


def imu_table(hours: float, rate: float, rng: np.random.Generator):
    """Increments of an AUV on slow zig-zag headings: Earth rate + turns + gravity + noise."""
    import pyarrow as pa

    n = round(hours * 3600 * rate) + 1
    dt = 1.0 / rate
    t = np.arange(n) * dt
    heading = np.radians(45.0) + 0.5 * np.sin(2 * np.pi * t / 1800.0)  # tacks every 15 min
    w_n = np.array([OMEGA * math.cos(LAT), 0.0, -OMEGA * math.sin(LAT)])
    c, s = np.cos(heading), np.sin(heading)
    dtheta = np.empty((n, 3))
    dtheta[:, 0] = (c * w_n[0]) * dt
    dtheta[:, 1] = (-s * w_n[0]) * dt
    dtheta[:, 2] = w_n[2] * dt + np.gradient(heading, dt) * dt
    dtheta += rng.normal(0.0, 0.002 * math.radians(1) / 60 * math.sqrt(dt), (n, 3))
    dvel = np.empty((n, 3))
    dvel[:, 0:2] = rng.normal(0.0, 0.02, (n, 2)) * dt  # surge/sway accelerations
    dvel[:, 2] = -G * dt + rng.normal(0.0, 0.01, n) * dt
    dvel += rng.normal(0.0, 0.5e-5 * math.sqrt(rate), (n, 3)) * dt
    dtheta[0] = dvel[0] = 0.0
    names = ["t", "dtheta_x", "dtheta_y", "dtheta_z", "dvel_x", "dvel_y", "dvel_z"]
    return pa.table(dict(zip(names, [t, *dtheta.T, *dvel.T], strict=True)))


def small_tables(folder: Path, hours: float, rng: np.random.Generator) -> None:
    duration = hours * 3600.0
    td = np.arange(0.0, duration, 1.0)
    surface = 120.0  # s at the surface (GNSS fixes) before the dive
    depth = np.clip((np.minimum(td, duration - td) - surface) * 0.2, 0.2, 50.0)
    depth += rng.normal(0, .01, len(td))
    with open(folder / "depth.csv", "w") as f:
        f.write("t,depth\n")
        f.writelines(f"{a:.2f},{b:.3f}\n" for a, b in zip(td, depth, strict=True))
    with open(folder / "dvl.csv", "w") as f:
        f.write("t,vx,vy,vz,valid\n")
        f.writelines(f"{a + 0.3:.2f},1.06,-1.06,0.0,1\n" for a in td)
    with open(folder / "gnss.csv", "w") as f:
        f.write("t,lat,lon,h,sigma_east,sigma_north,sigma_up\n")
        f.writelines(f"{a:.1f},59.95,29.5,19.0,1.5,1.5,3.0\n" for a in range(60))


def best_of(repeat: int, fn) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    from vgrav.surveys.errors import InputError
    from vgrav.surveys.reader import load_survey

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=8.0)
    p.add_argument("--rate", type=float, default=200.0, help="Hz")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--dir", type=Path, default=None, help="work directory (default: a temp dir)")
    args = p.parse_args(argv)

    rng = np.random.default_rng(20260601)
    work = Path(tempfile.mkdtemp(prefix="bench_read_imu.", dir=args.dir))
    try:
        t0 = time.perf_counter()
        table = imu_table(args.hours, args.rate, rng)
        print(f"generated {table.num_rows:,} IMU rows ({args.hours:g} h at {args.rate:g} Hz) in "
              f"{time.perf_counter() - t0:.1f} s")
        folders = {}
        for fmt in ("csv", "parquet"):
            folder = work / fmt
            folder.mkdir()
            (folder / "survey.toml").write_text(SURVEY_TOML.format(imu=f"imu.{fmt}"))
            small_tables(folder, args.hours, rng)
            t0 = time.perf_counter()
            if fmt == "csv":
                pacsv.write_csv(table, folder / "imu.csv")
            else:
                pq.write_table(table, folder / "imu.parquet")
            size = (folder / f"imu.{fmt}").stat().st_size
            print(f"wrote imu.{fmt}: {size / 1e6:,.0f} MB in {time.perf_counter() - t0:.1f} s")
            folders[fmt] = folder
        del table
        print(f"load_survey (all checks), best of {args.repeat}; "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        results = {}
        for fmt, target in (("parquet", 5.0), ("csv", 30.0)):
            seconds, survey = best_of(args.repeat, lambda f=folders[fmt]: load_survey(f))
            results[fmt] = seconds
            verdict = "ok" if seconds < target else "TOO SLOW"
            print(f"  imu.{fmt:<8} {seconds:6.2f} s  (target < {target:g} s: {verdict}); "
                  f"{len(survey.imu):,} rows, {len(survey.findings)} findings")
            del survey
        # the error path: one bad cell in the last row must still be located quickly
        with open(folders["csv"] / "imu.csv", "a") as f:
            f.write(f"{args.hours * 3600 + 1:.3f},abc,0,0,0,0,0\n")
        t0 = time.perf_counter()
        try:
            load_survey(folders["csv"])
        except InputError as exc:
            print(f"  error path: {time.perf_counter() - t0:.2f} s to report {exc.messages}")
        return 0 if results["parquet"] < 5.0 and results["csv"] < 30.0 else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
