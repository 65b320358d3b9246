"""Speed and accuracy of the earth model on an 8-hour 200 Hz track (5.8 million points).

Run by hand: ``.venv/bin/python benchmarks/bench_earth_model.py``. Prints wall times of each
vectorised call and the round-trip error of the geodetic conversions; the numbers go into
docs/benchmarks.md ("Earth model") and docs/earth_model.md.
"""

from __future__ import annotations

import time

import numpy as np

from vgrav.factors.earth.disturbance import components_to_disturbance, disturbance_to_components
from vgrav.factors.earth.geodesy import ecef_to_geodetic, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import (
    normal_gravity_ecef,
    normal_gravity_enu,
    normal_gravity_gradient_ecef,
)
from vgrav.factors.earth.tides import longman_tide, utc_from_survey_time

N_POINTS = 5_800_000
ELLIPSOID = "PZ-90.11"


REPEAT = 3


def _timed(label: str, func, *args, **kwargs):
    """Best of REPEAT wall times (the machine is shared: the minimum is the least disturbed)."""
    best = float("inf")
    for _ in range(REPEAT):
        start = time.perf_counter()
        out = func(*args, **kwargs)
        best = min(best, time.perf_counter() - start)
    print(f"{label:<44s} {best:7.2f} s")
    return out


def _warm_up() -> None:
    """Compile (or load from numba's cache) the kernels once, and say how long that took."""
    start = time.perf_counter()
    r_e = geodetic_to_ecef(10.0, 20.0, 0.0, ELLIPSOID)
    normal_gravity_gradient_ecef(r_e, ELLIPSOID)
    longman_tide(np.datetime64("2026-06-01"), 10.0, 20.0, 0.0)
    print(f"{'first calls (numba compile or cache load)':<44s} "
          f"{time.perf_counter() - start:7.2f} s")


def main() -> None:
    rng = np.random.default_rng(5)
    lat = rng.uniform(-90.0, 90.0, N_POINTS)
    lon = rng.uniform(-180.0, 180.0, N_POINTS)
    h = rng.uniform(-6000.0, 10000.0, N_POINTS)
    print(f"{N_POINTS} points, ellipsoid {ELLIPSOID}, best of {REPEAT}")
    _warm_up()
    r_e = _timed("geodetic_to_ecef", geodetic_to_ecef, lat, lon, h, ELLIPSOID)
    lat2, lon2, h2 = _timed("ecef_to_geodetic", ecef_to_geodetic, r_e, ELLIPSOID)
    r2_e = geodetic_to_ecef(lat2, lon2, h2, ELLIPSOID)
    err = np.linalg.norm(r2_e - r_e, axis=-1)
    print(f"  ECEF round trip: max {err.max():.2e} m, rms {np.sqrt(np.mean(err**2)):.2e} m, "
          f"h max {np.abs(h2 - h).max():.2e} m")
    _timed("normal_gravity_ecef (gravity)", normal_gravity_ecef, r_e, ELLIPSOID)
    _timed("normal_gravity_ecef (gravitation)", normal_gravity_ecef, r_e, ELLIPSOID,
           centrifugal=False)
    gamma_enu = _timed("normal_gravity_enu (incl. geodetic_to_ecef)", normal_gravity_enu,
                       lat, lon, h, ELLIPSOID)
    _timed("normal_gravity_gradient_ecef", normal_gravity_gradient_ecef, r_e, ELLIPSOID)
    dgv = rng.normal(scale=[1e-4, 1e-4, 5e-4], size=(N_POINTS, 3))
    dg, xi, eta = _timed("disturbance_to_components", disturbance_to_components, dgv, gamma_enu)
    _timed("components_to_disturbance", components_to_disturbance, dg, xi, eta, gamma_enu)
    times = utc_from_survey_time("2026-06-01T00:00:00Z", np.arange(N_POINTS) * 0.005)
    _timed("longman_tide (fixed station)", longman_tide, times, 59.9, 30.2, -300.0)
    _timed("longman_tide (moving point)", longman_tide, times, lat, lon, h)


if __name__ == "__main__":
    main()
