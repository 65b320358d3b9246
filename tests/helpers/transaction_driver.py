"""Write one products set with ``vgrav run``'s transaction, for the SIGKILL tests.

    python tests/helpers/transaction_driver.py OUT_DIR VARIANT

A synthetic survey (tests/helpers/synthetic_products.py) through exactly the run's last part,
:func:`vgrav.pipeline.run.write_set` (products, report with figures, survey.gpkg, vgrav.log,
summary), into OUT_DIR. VARIANT (an integer) changes the map values, so that two sets differ in
every product. Prints "done" when the set is in place.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helpers.synthetic_products import make_products

from vgrav.factors.grid import MapGrid
from vgrav.pipeline.products.writer import prepare_products
from vgrav.pipeline.run import StageClock, write_set
from vgrav.pipeline.solution import MapProduct
from vgrav.surveys.columns import TRACK


def main(out: Path, variant: int) -> None:
    import pyproj

    with tempfile.TemporaryDirectory() as scratch:
        survey = make_products(Path(scratch) / "p", n_tacks=4, n_ties=2, write_map=False,
                               write_sensors=False, write_residuals=False, write_summary=False)
    grid = MapGrid(pyproj.CRS.from_epsg(32636), x0=499_800.0, y0=4_799_800.0, spacing=100.0,
                   nx=36, ny=20)
    iy, ix = np.mgrid[0:grid.ny, 0:grid.nx]
    bands = {"dg": 0.1 * ix + variant, "xi": 0.05 * iy, "eta": -0.02 * ix,
             "dg_sigma": np.full(iy.shape, 0.5), "xi_sigma": np.full(iy.shape, 0.3),
             "eta_sigma": np.full(iy.shape, 0.3)}
    mp = MapProduct(grid=grid, constrained=np.ones(iy.shape, bool), reference_depth_m=300.0,
                    **bands)
    track = survey.track[[*TRACK, "dg_raw", "xi_raw", "eta_raw"]].copy()
    t = track["t"].to_numpy()[::60]
    sensors = pd.DataFrame({"t": t, "accel_bias_z": np.full(t.size, 1e-4 * (1 + variant)),
                            "accel_bias_z_sigma": np.full(t.size, 1e-6)})
    prepared = prepare_products(map_product=mp, track=track, sensors=sensors,
                                summary={"survey": "kill-test", "variant": variant,
                                         "time_origin": "2026-06-01T00:00:00Z",
                                         "stage_order": ["products", "report"]},
                                ellipsoid="WGS84", time_origin="2026-06-01T00:00:00Z",
                                extra_files={"lines.csv": survey.lines})
    ties = pd.DataFrame({"lat": [43.35], "lon": [33.0], "gravity": [980_000.0]})
    with StageClock(show=False) as clock:
        write_set(out, prepared, lines=survey.lines, ties=ties, report=True, clock=clock,
                  timing={}, log_lines=["driver"], wall=time.perf_counter())
    print("done", flush=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]))
