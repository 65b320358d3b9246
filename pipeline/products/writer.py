"""Writing the products of ``vgrav run``, atomically as a set (:func:`write_products`).

The files are described in :mod:`vgrav.pipeline.products.files` (and docs/products.md).
Atomicity: :func:`prepare_products` checks every table first, :func:`write_product_files` writes
them into the staging folder of a :func:`~vgrav.pipeline.products.transaction.products_transaction`
and the set replaces the products folder as a whole; ``vgrav run`` adds the report, the
GeoPackage and the log to the same transaction.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyproj

from vgrav.pipeline.products.files import (
    CONTRACT_VERSION,
    FORMAT_VERSION,
    MAP_CSV,
    MAP_NC,
    MAP_TIF,
    RESIDUALS,
    RESIDUALS_CSV,
    SENSORS_CSV,
    STANDARD_FILES,
    SUMMARY_JSON,
    TRACK_CSV,
    check_time,
)
from vgrav.pipeline.solution import MapProduct
from vgrav.surveys.columns import MAP_BANDS, TRACK

__all__ = ["PreparedProducts", "map_bands", "map_scalars", "prepare_products", "summary_text",
           "write_map_files", "write_product_files", "write_products"]


# printf formats per column: fixed decimals chosen well below each quantity's accuracy
# (1e-10 deg of latitude is 11 micrometres; 1e-5 mGal and 1e-5 arcsec are far below any survey).
_FMT_T = "%.9f"
_FMT_LATLON = "%.10f"
_FMT_XY = "%.4f"
_FMT_M = "%.4f"
_FMT_MS = "%.6f"
_FMT_DEG = "%.8f"
_FMT_FIELD = "%.5f"
_FMT_GENERIC = "%.12g"

_MAP_FORMATS = {"x": _FMT_XY, "y": _FMT_XY, "lon": _FMT_LATLON, "lat": _FMT_LATLON,
                **{name: _FMT_FIELD for name in MAP_BANDS}}
_TRACK_FORMATS = {
    "t": _FMT_T, "lat": _FMT_LATLON, "lon": _FMT_LATLON, "h": _FMT_M, "depth": _FMT_M,
    "v_east": _FMT_MS, "v_north": _FMT_MS, "v_up": _FMT_MS,
    "roll": _FMT_DEG, "pitch": _FMT_DEG, "heading": _FMT_DEG,
    "dg": _FMT_FIELD, "xi": _FMT_FIELD, "eta": _FMT_FIELD,
    "sigma_east": _FMT_M, "sigma_north": _FMT_M, "sigma_up": _FMT_M,
    "dg_sigma": _FMT_FIELD, "xi_sigma": _FMT_FIELD, "eta_sigma": _FMT_FIELD,
    # the per-line along-track values of the joint method (vgrav.pipeline.staged.line_values)
    **{f"{c}_{s}": _FMT_FIELD for c in ("dg", "xi", "eta") for s in ("raw", "raw_sigma", "line")},
}
_RESIDUAL_FORMATS = {"t": _FMT_T, "residual": _FMT_GENERIC, "normalized": _FMT_GENERIC}

_KNOWN_ELLIPSOIDS = ("PZ-90.11", "WGS84", "GRS80")


# --------------------------------------------------------------------------------------------
# Writing


ExtraContent = str | bytes | pd.DataFrame | Callable[[Path], Any]


def write_products(
    out_dir: str | os.PathLike,
    *,
    map_product: MapProduct,
    track: pd.DataFrame,
    sensors: pd.DataFrame,
    summary: Mapping[str, Any],
    ellipsoid: str,
    time_origin: str,
    residuals: pd.DataFrame | None = None,
    extra_files: Mapping[str, ExtraContent] | None = None,
) -> dict[str, Path]:
    """Write a complete products folder, atomically as a set.

    Parameters
    ----------
    out_dir : path-like
        The products folder (e.g. ``SURVEY/products``). It may not exist yet; if it exists it
        must be empty or a previous products folder (it holds ``summary.json``), and it is then
        replaced as a whole (:mod:`vgrav.pipeline.products.transaction`): vgrav's files of the
        old set (an old report.html or evaluation.json) disappear with it, since they describe
        the old products; files vgrav did not write are kept.
    map_product, track, sensors, summary, ellipsoid, time_origin, residuals, extra_files
        As :func:`write_product_files`.

    Returns
    -------
    dict of str to Path
        Final path of every file written, by file name.

    Raises
    ------
    InputError
        If ``out_dir`` exists and is not a folder, or is a non-empty folder without
        summary.json (not a products folder: it is never deleted), or cannot be written.
    ValueError
        If an argument breaks the contract (missing columns, bad values); nothing is written.
    ProductsWriteError
        The file system refused (full, read-only); nothing of the new set remains.
    """
    from vgrav.pipeline.products.transaction import check_writable, products_transaction

    out_dir = Path(out_dir)
    check_writable(out_dir)
    prepared = prepare_products(map_product=map_product, track=track, sensors=sensors,
                                summary=summary, ellipsoid=ellipsoid, time_origin=time_origin,
                                residuals=residuals, extra_files=extra_files)
    with products_transaction(out_dir) as tmp:
        names = write_product_files(tmp, prepared)
    return {name: out_dir / name for name in names}


@dataclass(frozen=True)
class PreparedProducts:
    """The checked tables of a products set (:func:`prepare_products`), ready to write."""

    map_product: MapProduct
    track: pd.DataFrame
    sensors: pd.DataFrame
    residuals: pd.DataFrame | None
    summary: dict
    ellipsoid: str
    time_origin: str
    extras: dict


def prepare_products(*, map_product: MapProduct, track: pd.DataFrame, sensors: pd.DataFrame,
                     summary: Mapping[str, Any], ellipsoid: str, time_origin: str,
                     residuals: pd.DataFrame | None = None,
                     extra_files: Mapping[str, ExtraContent] | None = None) -> PreparedProducts:
    """Check every argument against the contract before anything is written.

    Parameters
    ----------
    map_product : MapProduct
        Its six bands plus any ``extra_bands`` (name -> (ny, nx) array, e.g. ``dg_rel_sigma``)
        are written to map.tif, map.nc and map.csv; its ``scalars`` (name -> float, e.g.
        ``dg_level_sigma``), when it has them, become map.tif dataset tags and map.nc global
        attributes. Units come from :mod:`vgrav.pipeline.products.units`.
    track : DataFrame
        One row per solved state with every ``TRACK`` column (``t`` strictly increasing; sigmas
        in m, mGal, arcsec). Extra columns are written after the contract's, in given order.
    sensors : DataFrame
        ``t`` plus, for every estimated bias or scale factor ``<name>``, the columns ``<name>``
        and ``<name>_sigma``.
    summary : mapping
        JSON-serialisable summary (numpy scalars/arrays accepted; NaN and inf become null).
        ``software`` (versions, :func:`~vgrav.pipeline.products.versions.software_versions`),
        ``format_version``, ``contract`` and ``units`` (of every CSV column) are added.
    ellipsoid : str
        The survey's ellipsoid name (``PZ-90.11``, ``WGS84`` or ``GRS80``).
    time_origin : str
        ``survey.time_origin``, ISO 8601 UTC.
    residuals : DataFrame, optional
        Columns ``t, sensor, line_id, residual, normalized, rejected``; written as residuals.csv
        sorted by ``t`` (stable).
    extra_files : mapping of str to content, optional
        Further files of the set, by plain file name: ``str`` (written as UTF-8), ``bytes``, a
        ``DataFrame`` (CSV, ``%.12g``) or a callable ``f(path)`` that writes the file at
        ``path``. Standard product names are not allowed.

    Raises
    ------
    ValueError
        If an argument breaks the contract (missing columns, bad values).
    """
    ellipsoid, time_origin = _check_metadata(ellipsoid, time_origin)
    if not isinstance(map_product, MapProduct):
        raise ValueError(f"map_product must be a MapProduct, got {type(map_product).__name__}")
    track_out = _prepare_track(track)
    sensors_out = _prepare_sensors(sensors)
    residuals_out = None if residuals is None else _prepare_residuals(residuals)
    extras = _check_extra_files(extra_files or {})
    if not isinstance(summary, Mapping):
        raise ValueError(f"summary must be a mapping, got {type(summary).__name__}")
    summary_out = _json_safe(summary, "")
    return PreparedProducts(map_product=map_product, track=track_out, sensors=sensors_out,
                            residuals=residuals_out, summary=summary_out, ellipsoid=ellipsoid,
                            time_origin=time_origin, extras=extras)


def write_product_files(directory: str | os.PathLike, prepared: PreparedProducts) -> list[str]:
    """Write the files of a checked set into ``directory`` (a staging folder; not atomic).

    Returns the names written, summary.json last.
    """
    tmp = Path(directory)
    mp = prepared.map_product
    bands = map_bands(mp)
    _write_map_tif(tmp / MAP_TIF, mp, bands, ellipsoid=prepared.ellipsoid,
                   time_origin=prepared.time_origin)
    _write_map_nc(tmp / MAP_NC, mp, bands, ellipsoid=prepared.ellipsoid,
                  time_origin=prepared.time_origin)
    map_frame = mp.to_frame()
    flat = np.flatnonzero(mp.constrained.ravel())
    for name in bands:
        if name not in map_frame.columns:
            map_frame[name] = bands[name].ravel()[flat]
    _write_csv(tmp / MAP_CSV, map_frame, {**{n: _FMT_FIELD for n in bands}, **_MAP_FORMATS})
    _write_csv(tmp / TRACK_CSV, prepared.track, _TRACK_FORMATS)
    _write_csv(tmp / SENSORS_CSV, prepared.sensors, {"t": _FMT_T})
    names = [MAP_TIF, MAP_NC, MAP_CSV, TRACK_CSV, SENSORS_CSV]
    tables = {MAP_CSV: list(map_frame.columns), TRACK_CSV: list(prepared.track.columns),
              SENSORS_CSV: list(prepared.sensors.columns)}
    if prepared.residuals is not None:
        _write_csv(tmp / RESIDUALS_CSV, prepared.residuals, _RESIDUAL_FORMATS)
        names.append(RESIDUALS_CSV)
        tables[RESIDUALS_CSV] = list(prepared.residuals.columns)
    for name, content in prepared.extras.items():
        _write_extra(tmp / name, content)
        if not (tmp / name).is_file():
            raise ValueError(f"extra file {name!r}: its writer did not create the file")
        names.append(name)
        if isinstance(content, pd.DataFrame):
            tables[name] = [str(c) for c in content.columns]
    (tmp / SUMMARY_JSON).write_text(summary_text(prepared.summary, tables, bands),
                                    encoding="utf-8")
    names.append(SUMMARY_JSON)
    return names


def write_map_files(directory: str | os.PathLike, map_product: MapProduct,
                    summary: Mapping[str, Any], *, ellipsoid: str, time_origin: str) -> list[str]:
    """A map-only set into ``directory`` (a staging folder): map.tif, map.nc, map.csv and
    summary.json, written as by :func:`write_product_files` (a campaign's merged map, which has
    no track of its own). Returns the names written, summary.json last."""
    ellipsoid, time_origin = _check_metadata(ellipsoid, time_origin)
    if not isinstance(map_product, MapProduct):
        raise ValueError(f"map_product must be a MapProduct, got {type(map_product).__name__}")
    tmp = Path(directory)
    bands = map_bands(map_product)
    _write_map_tif(tmp / MAP_TIF, map_product, bands, ellipsoid=ellipsoid,
                   time_origin=time_origin)
    _write_map_nc(tmp / MAP_NC, map_product, bands, ellipsoid=ellipsoid, time_origin=time_origin)
    frame = map_product.to_frame()
    flat = np.flatnonzero(map_product.constrained.ravel())
    for name in bands:
        if name not in frame.columns:
            frame[name] = bands[name].ravel()[flat]
    _write_csv(tmp / MAP_CSV, frame, {**{n: _FMT_FIELD for n in bands}, **_MAP_FORMATS})
    (tmp / SUMMARY_JSON).write_text(summary_text(summary, {MAP_CSV: list(frame.columns)},
                                                 bands), encoding="utf-8")
    return [MAP_TIF, MAP_NC, MAP_CSV, SUMMARY_JSON]


def map_bands(product: MapProduct) -> dict[str, np.ndarray]:
    """Every band of the map product, NaN at unconstrained nodes: the six of the contract, then
    the product's ``extra_bands`` (if it has any), in order. Arrays (ny, nx), row 0 south."""
    bands = {name: product.band(name) for name in MAP_BANDS}
    for name, values in dict(getattr(product, "extra_bands", None) or {}).items():
        arr = np.asarray(values, dtype=float)
        if arr.shape != product.constrained.shape:
            raise ValueError(f"map band {name}: shape {arr.shape}, the grid needs "
                             f"{product.constrained.shape}")
        bands[str(name)] = np.where(product.constrained, arr, np.nan)
    return bands


def map_scalars(product: MapProduct) -> dict[str, float]:
    """The map product's scalar attributes (``scalars``: e.g. ``dg_level_sigma``), if any."""
    return {str(k): float(v) for k, v in dict(getattr(product, "scalars", None) or {}).items()}


def _check_metadata(ellipsoid: str, time_origin: str) -> tuple[str, str]:
    problems = []
    if ellipsoid not in _KNOWN_ELLIPSOIDS:
        problems.append(f"ellipsoid must be one of {', '.join(_KNOWN_ELLIPSOIDS)}, "
                        f"got {ellipsoid!r}")
    try:
        parsed = _dt.datetime.fromisoformat(str(time_origin))
        if parsed.tzinfo is None or parsed.utcoffset() != _dt.timedelta(0):
            problems.append(f"time_origin must be a UTC instant (Z or +00:00), got {time_origin!r}")
    except ValueError:
        problems.append(f"time_origin is not an ISO 8601 instant: {time_origin!r}")
    if problems:
        raise ValueError("; ".join(problems))
    return str(ellipsoid), str(time_origin)


def _text(col: pd.Series) -> np.ndarray:
    """A text column as an object array of str, missing values as empty strings."""
    values = col.to_numpy(dtype=object)
    missing = pd.isna(col).to_numpy()
    return np.array(["" if m else str(v) for v, m in zip(values, missing, strict=True)],
                    dtype=object)


def _numeric(df: pd.DataFrame, name: str, what: str, problems: list[str]) -> np.ndarray | None:
    col = df[name]
    if pd.api.types.is_bool_dtype(col) or not pd.api.types.is_numeric_dtype(col):
        problems.append(f"{what}: column {name!r} is not numeric (dtype {col.dtype})")
        return None
    return col.to_numpy(dtype=float, na_value=np.nan)


def _prepare_track(track: pd.DataFrame) -> pd.DataFrame:
    if not isinstance(track, pd.DataFrame):
        raise ValueError(f"track must be a DataFrame, got {type(track).__name__}")
    missing = [c for c in TRACK if c not in track.columns]
    if missing:
        raise ValueError(f"track is missing column(s) {', '.join(missing)}")
    problems: list[str] = []
    out = {}
    for name in TRACK:
        if name == "line_id":
            out[name] = _text(track[name])
            continue
        values = _numeric(track, name, "track", problems)
        out[name] = values
    if problems:
        raise ValueError("; ".join(problems))
    problems += check_time(out["t"], "track")
    lat = out["lat"]
    if np.any(np.abs(lat[np.isfinite(lat)]) > 90.0):
        problems.append("track: lat outside [-90, 90]")
    for name in ("sigma_east", "sigma_north", "sigma_up", "dg_sigma", "xi_sigma", "eta_sigma"):
        sig = out[name]
        if np.any(sig[np.isfinite(sig)] < 0):
            problems.append(f"track: {name} has negative values")
    if problems:
        raise ValueError("; ".join(problems))
    # Heading in [0, 360) as the contract says, also after rounding to the written digits.
    heading = np.mod(out["heading"], 360.0)
    out["heading"] = np.where(np.round(heading, 8) >= 360.0, 0.0, heading)
    frame = pd.DataFrame(out, columns=list(TRACK))
    extra = [c for c in track.columns if c not in TRACK]
    for name in extra:
        frame[name] = track[name].to_numpy()
    return frame


def _prepare_sensors(sensors: pd.DataFrame) -> pd.DataFrame:
    if not isinstance(sensors, pd.DataFrame):
        raise ValueError(f"sensors must be a DataFrame, got {type(sensors).__name__}")
    columns = [str(c) for c in sensors.columns]
    if "t" not in columns:
        raise ValueError("sensors is missing column 't'")
    problems: list[str] = []
    names = [c for c in columns if c != "t" and not c.endswith("_sigma")]
    sigmas = {c for c in columns if c.endswith("_sigma")}
    for name in names:
        if f"{name}_sigma" not in sigmas:
            problems.append(f"sensors: column {name!r} has no {name + '_sigma'!r}")
    for sig in sigmas:
        if sig[: -len("_sigma")] not in names:
            problems.append(f"sensors: column {sig!r} has no estimate column "
                            f"{sig[: -len('_sigma')]!r}")
    out = {c: _numeric(sensors, c, "sensors", problems) for c in columns}
    if problems:
        raise ValueError("; ".join(problems))
    problems += check_time(out["t"], "sensors")
    for sig in sigmas:
        s = out[sig]
        if np.any(s[np.isfinite(s)] < 0):
            problems.append(f"sensors: {sig} has negative values")
    if problems:
        raise ValueError("; ".join(problems))
    order = ["t"]
    for name in names:
        order += [name, f"{name}_sigma"]
    return pd.DataFrame({c: out[c] for c in order}, columns=order)


def _prepare_residuals(residuals: pd.DataFrame) -> pd.DataFrame:
    if not isinstance(residuals, pd.DataFrame):
        raise ValueError(f"residuals must be a DataFrame, got {type(residuals).__name__}")
    missing = [c for c in RESIDUALS if c not in residuals.columns]
    if missing:
        raise ValueError(f"residuals is missing column(s) {', '.join(missing)}")
    problems: list[str] = []
    t = _numeric(residuals, "t", "residuals", problems)
    res = _numeric(residuals, "residual", "residuals", problems)
    norm = _numeric(residuals, "normalized", "residuals", problems)
    rejected = residuals["rejected"]
    if not (pd.api.types.is_bool_dtype(rejected) or pd.api.types.is_integer_dtype(rejected)):
        problems.append(f"residuals: column 'rejected' must be boolean or 0/1 "
                        f"(dtype {rejected.dtype})")
    elif not rejected.isin([0, 1]).all():
        problems.append("residuals: column 'rejected' must hold only 0/1 or False/True")
    if problems:
        raise ValueError("; ".join(problems))
    if t.size and not np.all(np.isfinite(t)):
        raise ValueError("residuals: t is not finite everywhere")
    order = np.argsort(t, kind="stable")
    return pd.DataFrame({
        "t": t[order],
        "sensor": _text(residuals["sensor"])[order],
        "line_id": _text(residuals["line_id"])[order],
        "residual": res[order],
        "normalized": norm[order],
        "rejected": rejected.to_numpy().astype(int)[order],
    }, columns=list(RESIDUALS))


def _check_extra_files(extra: Mapping[str, ExtraContent]) -> dict[str, ExtraContent]:
    problems = []
    for name, content in extra.items():
        if (not isinstance(name, str) or not name or name in (".", "..") or "/" in name
                or os.sep in name or name.startswith(".")):
            problems.append(f"extra file name {name!r} must be a plain, visible file name")
        elif name in STANDARD_FILES:
            problems.append(f"extra file {name!r} would replace a standard product")
        if not (isinstance(content, str | bytes | pd.DataFrame) or callable(content)):
            problems.append(f"extra file {name!r}: content of type {type(content).__name__} "
                            "(need str, bytes, DataFrame or a callable writing the path)")
    if problems:
        raise ValueError("; ".join(problems))
    return dict(extra)


def _write_extra(path: Path, content: ExtraContent) -> None:
    if isinstance(content, str):
        path.write_text(content, encoding="utf-8")
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, pd.DataFrame):
        _write_csv(path, content, {})
    else:
        content(path)


def _format_column(values: np.ndarray, fmt: str) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    text = np.char.mod(fmt, values).astype(object)
    text[np.isnan(values)] = ""  # missing values are empty fields (SURVEY_FORMAT.md)
    return text


def _write_csv(path: Path, frame: pd.DataFrame, formats: Mapping[str, str]) -> None:
    """Write ``frame`` with a printf format per float column (``%.12g`` by default)."""
    cells = {}
    for name in frame.columns:
        col = frame[name]
        if pd.api.types.is_float_dtype(col):
            cells[name] = _format_column(col.to_numpy(), formats.get(name, _FMT_GENERIC))
        elif pd.api.types.is_bool_dtype(col):
            cells[name] = col.astype(int).to_numpy()
        else:
            cells[name] = col.to_numpy()
    pd.DataFrame(cells, columns=list(frame.columns)).to_csv(
        path, index=False, lineterminator="\n", encoding="utf-8")


def _to_rasterio_crs(crs: pyproj.CRS):
    from rasterio.crs import CRS as RioCRS

    epsg = crs.to_epsg(min_confidence=100)
    if epsg is not None and pyproj.CRS.from_epsg(epsg) == crs:
        return RioCRS.from_epsg(epsg)
    return RioCRS.from_wkt(crs.to_wkt())


def _cog_layout(nx: int, ny: int) -> tuple[int, int]:
    """Tile size and number of overview levels of the COG: 256-pixel tiles for grids wider
    than 512 nodes, else 128 (GDAL's smallest); overviews halve down to about 16 pixels, also
    on a grid smaller than one tile (GDAL would make none there by itself), at least one."""
    size = 256 if max(nx, ny) > 512 else 128
    levels = max(int(np.ceil(np.log2(max(nx, ny, 1) / 16.0))), 1 if max(nx, ny) > 1 else 0)
    return size, levels


def _write_map_tif(path: Path, product: MapProduct, bands: Mapping[str, np.ndarray], *,
                   ellipsoid: str, time_origin: str) -> None:
    """map.tif as a Cloud Optimized GeoTIFF: built in memory as a GeoTIFF with its band
    descriptions and tags, then copied by GDAL's COG driver (tiles, overviews averaged, deflate
    with the floating-point predictor; GDAL reports ``LAYOUT=COG``)."""
    import rasterio
    from rasterio.io import MemoryFile
    from rasterio.shutil import copy as rio_copy
    from rasterio.transform import Affine

    from vgrav.pipeline.products.units import column_unit

    grid = product.grid
    s = grid.spacing
    y_north = grid.y0 + (grid.ny - 1) * s
    # Pixel-is-area, node at the pixel centre: the raster's outer edge lies half a spacing
    # beyond the outermost nodes.
    transform = Affine(s, 0.0, grid.x0 - 0.5 * s, 0.0, -s, y_north + 0.5 * s)
    names = list(bands)
    data = np.stack([bands[name][::-1] for name in names]).astype(np.float32)
    profile = {
        "driver": "GTiff", "width": grid.nx, "height": grid.ny, "count": len(names),
        "dtype": "float32", "nodata": np.nan, "crs": _to_rasterio_crs(grid.crs),
        "transform": transform,
    }
    units = [column_unit(name) or "unknown" for name in names]
    tags = {"reference_depth_m": repr(product.reference_depth_m), "ellipsoid": ellipsoid,
            "time_origin": time_origin, "AREA_OR_POINT": "Area",
            **{k: repr(v) for k, v in map_scalars(product).items()}}
    block, levels = _cog_layout(grid.nx, grid.ny)
    with rasterio.Env(GDAL_NUM_THREADS="1"), MemoryFile() as mem:
        with mem.open(**profile) as ds:
            ds.write(data)
            for i, (name, unit) in enumerate(zip(names, units, strict=True), start=1):
                ds.set_band_description(i, name)
                ds.update_tags(i, units=unit)
            ds.units = tuple(units)
            ds.update_tags(**tags)
        with mem.open() as src:
            rio_copy(src, str(path), driver="COG", COMPRESS="DEFLATE", PREDICTOR="FLOATING_POINT",
                     BLOCKSIZE=block, OVERVIEW_COUNT=levels, OVERVIEWS="IGNORE_EXISTING",
                     OVERVIEW_RESAMPLING="AVERAGE", NUM_THREADS="1")


def _write_map_nc(path: Path, product: MapProduct, bands: Mapping[str, np.ndarray], *,
                  ellipsoid: str, time_origin: str) -> None:
    from vgrav.pipeline.products.netcdf import write_map_nc
    from vgrav.pipeline.products.versions import software_versions

    grid = product.grid
    x = grid.x0 + grid.spacing * np.arange(grid.nx)
    y = grid.y0 + grid.spacing * np.arange(grid.ny)
    xx, yy = np.meshgrid(x, y)
    lon, lat = grid.to_lonlat(xx.ravel(), yy.ravel())
    attributes = {"reference_depth_m": product.reference_depth_m, "ellipsoid": ellipsoid,
                  "time_origin": time_origin, **map_scalars(product)}
    write_map_nc(path, bands=bands, x=x, y=y, lon=np.asarray(lon).reshape(xx.shape),
                 lat=np.asarray(lat).reshape(xx.shape), crs=grid.crs, attributes=attributes,
                 source=f"vgrav {software_versions()['vgrav']}")


def _json_safe(value: Any, where: str) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist(), where)
    if isinstance(value, np.generic):
        return _json_safe(value.item(), where)
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, _dt.datetime | _dt.date):
        return value.isoformat()
    raise ValueError(f"summary{where}: value of type {type(value).__name__} is not JSON "
                     f"serialisable: {value!r}")


def summary_text(summary: Mapping[str, Any], tables: Mapping[str, list[str]],
                 bands: Mapping[str, np.ndarray] | None = None) -> str:
    """summary.json's text: ``summary`` plus ``software``, ``format_version``, ``contract`` and
    ``units`` (for every CSV product its columns' units, and the map bands')."""
    from vgrav.pipeline.products.units import RESIDUAL_UNITS, table_units
    from vgrav.pipeline.products.versions import software_versions

    out = _json_safe(summary, "")
    software = out.get("software")
    out["software"] = {**(software if isinstance(software, dict) else {}), **software_versions()}
    out.setdefault("format_version", FORMAT_VERSION)
    out.setdefault("contract", CONTRACT_VERSION)
    units = dict(out.get("units") or {}) if isinstance(out.get("units"), dict) else {}
    for name, columns in tables.items():
        units[name] = table_units(columns)
    if bands is not None:
        units[MAP_TIF] = table_units(bands)
        units[MAP_NC] = units[MAP_TIF]
    if RESIDUALS_CSV in tables:
        units["residual_units"] = dict(RESIDUAL_UNITS)
    out["units"] = units
    return json.dumps(out, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
