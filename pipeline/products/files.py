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
- ``map.nc``: the same grid as CF-1.8 netCDF-4 (:mod:`vgrav.pipeline.products.netcdf`).
- ``track.csv``, ``sensors.csv``, ``summary.json`` (with a ``software`` block and the ``units``
  of every CSV column), and ``residuals.csv`` when residuals are given, plus any
  caller-supplied extra files.
- Written by the run around them (:mod:`vgrav.pipeline.run`): ``lines.csv``, ``crossovers.csv``
  and ``report.html`` (the report), ``survey.gpkg`` (:mod:`vgrav.pipeline.products.gpkg`),
  ``vgrav.log``; by ``vgrav evaluate``: ``evaluation.json``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DATASET_TAGS",
    "FORMAT_VERSION",
    "CONTRACT_VERSION",
    "CROSSOVERS_CSV",
    "EVALUATION_JSON",
    "LINES_CSV",
    "LOG_FILE",
    "MAP_CSV",
    "MAP_NC",
    "MAP_TIF",
    "REPORT_HTML",
    "RESIDUALS",
    "RESIDUALS_CSV",
    "SENSORS_CSV",
    "STANDARD_FILES",
    "SUMMARY_JSON",
    "SURVEY_GPKG",
    "TRACK_CSV",
    "VGRAV_FILES",
    "check_time",
]

#: Version of the products contract written into summary.json (``format_version``): the major
#: version of SURVEY_FORMAT.md; ``contract`` in summary.json gives the full one ("1.1").
FORMAT_VERSION = 1
CONTRACT_VERSION = "1.1"

MAP_TIF = "map.tif"
MAP_NC = "map.nc"
MAP_CSV = "map.csv"
TRACK_CSV = "track.csv"
SENSORS_CSV = "sensors.csv"
SUMMARY_JSON = "summary.json"
RESIDUALS_CSV = "residuals.csv"
STANDARD_FILES = (MAP_TIF, MAP_NC, MAP_CSV, TRACK_CSV, SENSORS_CSV, SUMMARY_JSON, RESIDUALS_CSV)
LINES_CSV = "lines.csv"
CROSSOVERS_CSV = "crossovers.csv"
REPORT_HTML = "report.html"
SURVEY_GPKG = "survey.gpkg"
LOG_FILE = "vgrav.log"
EVALUATION_JSON = "evaluation.json"

#: every name a vgrav command writes into a products folder (a rerun replaces these and keeps
#: everything else: :mod:`vgrav.pipeline.products.transaction`)
VGRAV_FILES = (*STANDARD_FILES, LINES_CSV, CROSSOVERS_CSV, REPORT_HTML, SURVEY_GPKG, LOG_FILE,
               EVALUATION_JSON, "view3d.vtm", "view3d", "view3d.html")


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
