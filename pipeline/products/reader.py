"""Reading a products folder back (:func:`read_products`), with every problem reported.

The folder's files are described in :mod:`vgrav.pipeline.products.files`; the report has its own
defensive reader (:mod:`vgrav.reports.products`) for folders that may be incomplete.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyproj

from vgrav.factors.grid import MapGrid
from vgrav.pipeline.products.files import (
    DATASET_TAGS,
    MAP_TIF,
    RESIDUALS,
    RESIDUALS_CSV,
    SENSORS_CSV,
    SUMMARY_JSON,
    TRACK_CSV,
    check_time,
)
from vgrav.pipeline.solution import MapProduct
from vgrav.surveys.columns import MAP_BAND_UNITS, MAP_BANDS, TRACK
from vgrav.surveys.errors import ErrorCollector, InputError

__all__ = ["Products", "read_products"]


@dataclass(frozen=True, eq=False)
class Products:
    """A products folder read back by :func:`read_products`.

    Attributes
    ----------
    directory : Path
    map : MapProduct
        Reconstructed from map.tif (float32 values; map.csv holds the float64 ones).
    track, sensors : DataFrame
        track.csv (``TRACK`` columns first, ``line_id`` as text) and sensors.csv.
    summary : dict
        summary.json.
    ellipsoid, time_origin : str
        From map.tif's dataset tags.
    residuals : DataFrame or None
        residuals.csv when present.
    """

    directory: Path
    map: MapProduct
    track: pd.DataFrame
    sensors: pd.DataFrame
    summary: dict
    ellipsoid: str
    time_origin: str
    residuals: pd.DataFrame | None = None


def read_products(products_dir: str | os.PathLike) -> Products:
    """Read and validate a products folder written by :func:`write_products`.

    Raises
    ------
    InputError
        One message per problem: the folder or a required file (map.tif, track.csv,
        sensors.csv, summary.json) missing, an unreadable file, a missing band, tag or column,
        a non-numeric cell (with its line number), times not strictly increasing.
    """
    directory = Path(products_dir)
    if not directory.is_dir():
        raise InputError(f"{directory}: products folder not found")
    errors = ErrorCollector()
    for name in (MAP_TIF, TRACK_CSV, SENSORS_CSV, SUMMARY_JSON):
        if not (directory / name).is_file():
            errors.add(f"{directory / name}: missing (not a complete products folder)")
    errors.raise_if_any()

    map_product, ellipsoid, time_origin = _read_map_tif(directory / MAP_TIF, errors)
    track = _read_csv(directory / TRACK_CSV, TRACK, errors, text_columns=("line_id",))
    sensors = _read_csv(directory / SENSORS_CSV, ("t",), errors)
    summary = _read_summary(directory / SUMMARY_JSON, errors)
    residuals = None
    if (directory / RESIDUALS_CSV).is_file():
        residuals = _read_csv(directory / RESIDUALS_CSV, RESIDUALS, errors,
                              text_columns=("sensor", "line_id"), strict_time=False)
    errors.raise_if_any()
    return Products(directory=directory, map=map_product, track=track, sensors=sensors,
                    summary=summary, ellipsoid=ellipsoid, time_origin=time_origin,
                    residuals=residuals)


def _numeric_tags(tags: dict) -> dict[str, float]:
    """The map's scalar attributes among the dataset tags: the numeric ones beyond the
    contract's (``dg_level_sigma``, ...)."""
    out = {}
    for key, value in tags.items():
        if key in DATASET_TAGS or key == "reference_depth_m":
            continue
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            continue
    return out


def _from_rasterio_crs(rio_crs) -> pyproj.CRS:
    crs = pyproj.CRS.from_wkt(rio_crs.to_wkt())
    epsg = crs.to_epsg(min_confidence=100)
    return pyproj.CRS.from_epsg(epsg) if epsg is not None else crs


def _read_map_tif(path: Path, errors: ErrorCollector):
    import rasterio
    from rasterio.errors import RasterioIOError

    try:
        ds = rasterio.open(path)
    except RasterioIOError as exc:
        errors.add(f"{path}: not a readable GeoTIFF ({exc})")
        return None, None, None
    with ds:
        n_before = len(errors.messages)
        if ds.count < len(MAP_BANDS):  # bands beyond the six are compatible extensions
            errors.add(f"{path}: {ds.count} band(s), expected at least {len(MAP_BANDS)} "
                       f"({', '.join(MAP_BANDS)})")
        else:
            for i, name in enumerate(MAP_BANDS, start=1):
                if ds.descriptions[i - 1] != name:
                    errors.add(f"{path}: band {i} description is {ds.descriptions[i - 1]!r}, "
                               f"expected {name!r}")
                units = ds.tags(i).get("units")
                if units != MAP_BAND_UNITS[name]:
                    errors.add(f"{path}: band {i} ({name}) units tag is {units!r}, expected "
                               f"{MAP_BAND_UNITS[name]!r}")
        tags = ds.tags()
        for key in DATASET_TAGS:
            if key not in tags:
                errors.add(f"{path}: dataset tag {key!r} missing")
        depth = math.nan
        if "reference_depth_m" in tags:
            try:
                depth = float(tags["reference_depth_m"])
            except ValueError:
                errors.add(f"{path}: dataset tag reference_depth_m is not a number: "
                           f"{tags['reference_depth_m']!r}")
        if ds.crs is None:
            errors.add(f"{path}: no CRS")
        tr = ds.transform
        if not (tr.b == 0 and tr.d == 0 and tr.a > 0 and math.isclose(tr.e, -tr.a,
                                                                     rel_tol=1e-12)):
            errors.add(f"{path}: transform {tuple(tr)[:6]} is not north-up with square pixels")
        if len(errors.messages) > n_before:
            return None, None, None
        data = ds.read().astype(float)[:, ::-1, :]  # iy=0 south
        s = tr.a
        grid = MapGrid(crs=_from_rasterio_crs(ds.crs), x0=tr.c + 0.5 * s,
                       y0=tr.f - 0.5 * s - (ds.height - 1) * s, spacing=s, nx=ds.width,
                       ny=ds.height)
        bands = {name: np.ascontiguousarray(data[i]) for i, name in enumerate(MAP_BANDS)}
        # bands beyond the six (compatible extensions, e.g. dg_rel_sigma) by their description
        extra = {ds.descriptions[i]: np.ascontiguousarray(data[i])
                 for i in range(len(MAP_BANDS), ds.count) if ds.descriptions[i]}
        constrained = np.isfinite(bands["dg"])
        try:
            product = MapProduct(grid=grid, constrained=constrained, reference_depth_m=depth,
                                 extra_bands=extra, scalars=_numeric_tags(tags), **bands)
        except ValueError as exc:
            errors.add(f"{path}: {exc}")
            return None, None, None
        return product, tags.get("ellipsoid"), tags.get("time_origin")


def _read_csv(path: Path, required: tuple[str, ...], errors: ErrorCollector, *,
              text_columns: tuple[str, ...] = (), strict_time: bool = True) -> pd.DataFrame | None:
    try:
        frame = pd.read_csv(path, dtype={c: str for c in text_columns}, keep_default_na=False,
                            na_values={c: [""] for c in required if c not in text_columns})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            ValueError) as exc:
        errors.add(f"{path}: cannot be read as CSV ({exc})")
        return None
    n_before = len(errors.messages)
    missing = [c for c in required if c not in frame.columns]
    if missing:
        errors.add(f"{path}: missing column(s) {', '.join(missing)}")
        return None
    for name in frame.columns:
        if name in text_columns:
            frame[name] = frame[name].fillna("").astype(str)
            continue
        col = frame[name]
        if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
            continue
        as_num = pd.to_numeric(col.replace("", np.nan), errors="coerce")
        # Missing values are empty fields or NaN (SURVEY_FORMAT.md conventions).
        missing = col.isna() | col.astype(str).str.strip().str.lower().isin(["", "nan"])
        bad = as_num.isna() & ~missing
        if not bad.any():
            frame[name] = as_num.astype(float)
        elif name in required:
            i = int(np.flatnonzero(bad.to_numpy())[0])
            errors.add(f"{path} line {i + 2}, column {name}: {col.iloc[i]!r} is not a number")
        else:  # a text column beyond the contract (a compatible extension): keep it as text
            frame[name] = col.fillna("").astype(str)
    if len(errors.messages) > n_before:
        return None
    t = frame["t"].to_numpy(dtype=float)
    for problem in check_time(t, "", strict=strict_time) if len(t) else []:
        errors.add(f"{path}{problem}")
    return frame


def _read_summary(path: Path, errors: ErrorCollector) -> dict | None:
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        errors.add(f"{path} line {exc.lineno}, column {exc.colno}: invalid JSON ({exc.msg})")
        return None
    except UnicodeDecodeError as exc:
        errors.add(f"{path}: not UTF-8 text ({exc})")
        return None
    if not isinstance(summary, dict):
        errors.add(f"{path}: top level must be a JSON object, got {type(summary).__name__}")
        return None
    return summary
