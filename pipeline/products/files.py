"""The products folder of ``vgrav run`` (SURVEY_FORMAT.md, "Products"): file names, the contract
version and the checks that the writer and the reader share.

Files written by :func:`vgrav.pipeline.products.writer.write_products` and read back by
:func:`vgrav.pipeline.products.reader.read_products` (see docs/products.md for every column, band
and tag):

- ``map.tif``: GeoTIFF, float32, NaN nodata, six bands ``dg, xi, eta, dg_sigma, xi_sigma,
  eta_sigma`` (band descriptions and a ``units`` tag each), dataset tags ``reference_depth_m``,
  ``ellipsoid``, ``time_origin``. North up: raster row 0 holds the northernmost grid nodes.
  Pixel-is-area with the grid nodes at the pixel *centres*: the affine transform's origin is
  half a spacing west and north of the north-west node, so ``rasterio.transform.xy(transform,
  row, col)`` (centre offset, the default) returns exactly the node's ``x, y``.
- ``map.csv``: one row per constrained node (``MAP`` columns), in flat node order
  (``iy * nx + ix``: west to east, then south to north), full float64 precision.
- ``track.csv``, ``sensors.csv``, ``summary.json`` (with a ``software`` block), and
  ``residuals.csv`` when residuals are given, plus any caller-supplied extra files.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DATASET_TAGS",
    "FORMAT_VERSION",
    "MAP_CSV",
    "MAP_TIF",
    "RESIDUALS",
    "RESIDUALS_CSV",
    "SENSORS_CSV",
    "STANDARD_FILES",
    "SUMMARY_JSON",
    "TRACK_CSV",
    "check_time",
]

#: Version of the products contract written into summary.json (``format_version``).
FORMAT_VERSION = 1

MAP_TIF = "map.tif"
MAP_CSV = "map.csv"
TRACK_CSV = "track.csv"
SENSORS_CSV = "sensors.csv"
SUMMARY_JSON = "summary.json"
RESIDUALS_CSV = "residuals.csv"
STANDARD_FILES = (MAP_TIF, MAP_CSV, TRACK_CSV, SENSORS_CSV, SUMMARY_JSON, RESIDUALS_CSV)


#: Columns of residuals.csv.
RESIDUALS = ("t", "sensor", "line_id", "residual", "normalized", "rejected")


DATASET_TAGS = ("reference_depth_m", "ellipsoid", "time_origin")


def check_time(t: np.ndarray, what: str, *, strict: bool = True) -> list[str]:
    """Problems of a table's ``t`` column: none, not finite, not (strictly) increasing."""
    problems = []
    if t.size == 0:
        return [f"{what} has no rows"]
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        problems.append(f"{what}: t is not finite at row {i}: {t[i]!r}")
    dt = np.diff(t)
    bad = (dt <= 0) if strict else (dt < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        order = "strictly increasing" if strict else "sorted"
        problems.append(f"{what}: t must be {order}; row {i + 1} has t={t[i + 1]!r} after "
                        f"t={t[i]!r}")
    return problems
