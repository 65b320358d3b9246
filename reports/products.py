"""Reading a products folder for the report, defensively.

Every product except ``track.csv`` (or an existing ``crossovers.csv``) is optional: a missing file
is reported as "not available", a malformed one raises :class:`InputError` naming the file, the row
or column, and the value.

Compatible extensions read here (documented in docs/reports.md):

* raw (per-line) along-track values: columns ``dg_raw, xi_raw, eta_raw`` (and their ``_sigma``)
  in ``track.csv``, or a separate ``track_raw.csv`` with the track columns ``t, line_id, dg, xi,
  eta`` (positions optional: the raw stage is evaluated at the adjusted crossings, by time);
* the adjusted stage's per-line values: columns ``dg_line, xi_line, eta_line`` in ``track.csv``
  (the joint method: each line's along-track values with the joint solution's sensor
  calibration, :mod:`vgrav.pipeline.staged.line_values`); without them the adjusted stage uses the
  track's ``dg, xi, eta``;
* ``lines.csv`` (the segmentation the run used, columns of the survey's lines.csv) in the products
  folder, else beside it in the survey folder;
* ``residuals.csv``: ``t, sensor, line_id, residual, normalized, rejected``;
* ``sensors.csv``: ``t`` plus ``<name>`` / ``<name>_sigma`` pairs; units from
  ``summary.json["sensors"]["units"]`` when given.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vgrav.surveys.columns import LINE_KINDS, LINES, MAP_BAND_UNITS, MAP_BANDS, TRACK
from vgrav.surveys.errors import ErrorCollector, InputError

__all__ = ["MapGrid", "Products", "read_products", "read_table", "read_track", "read_map",
           "read_lines", "read_sensors", "read_residuals", "read_summary", "project_track",
           "track_crs", "finite_json", "make_readable", "RESIDUALS", "TRACK_REQUIRED"]

RESIDUALS = ("t", "sensor", "line_id", "residual", "normalized", "rejected")
TRACK_REQUIRED = ("t", "line_id", "lat", "lon")
_TEXT = {"line_id", "sensor", "kind"}


@dataclass
class MapGrid:
    """A product grid: ``bands[name]`` has shape (y.size, x.size), rows south to north."""

    x: np.ndarray
    y: np.ndarray
    bands: dict[str, np.ndarray]
    crs: object | None = None
    units: dict[str, str] = field(default_factory=dict)
    source: str = ""
    #: scalar map attributes (dataset tags with a number: ``dg_level_sigma``, ...)
    scalars: dict[str, float] = field(default_factory=dict)


@dataclass
class Products:
    """What a products folder holds (None where a product is absent)."""

    directory: Path
    track: pd.DataFrame | None = None
    track_raw: pd.DataFrame | None = None
    raw_source: str = ""
    track_adjusted: pd.DataFrame | None = None
    adjusted_source: str = ""
    map: MapGrid | None = None
    sensors: pd.DataFrame | None = None
    residuals: pd.DataFrame | None = None
    summary: dict = field(default_factory=dict)
    lines: pd.DataFrame | None = None
    lines_source: str = ""
    notes: list[str] = field(default_factory=list)


def _find(directory: Path, stem: str) -> Path | None:
    csv, pq = directory / f"{stem}.csv", directory / f"{stem}.parquet"
    if csv.exists() and pq.exists():
        raise InputError(f"{directory}: both {csv.name} and {pq.name} exist; keep one")
    if csv.exists():
        return csv
    if pq.exists():
        return pq
    return None


def read_table(path: Path, *, required: tuple[str, ...] = (),
               text: set[str] | frozenset[str] = frozenset(_TEXT)) -> pd.DataFrame:
    """Read a CSV or Parquet table: text columns as strings, all others as float64.

    Raises
    ------
    InputError
        Unreadable file, missing required columns, non-numeric cells (first few per column,
        with the 1-based data row and the value).
    """
    path = Path(path)
    try:
        if path.suffix == ".parquet":
            raw = pd.read_parquet(path)
            raw = raw.astype({c: "string" for c in raw.columns if c in text})
        else:
            # numbers through the C parser (fast); empty and NaN cells are missing values, text
            # columns keep every other spelling ("NA", "007") as text
            header = pd.read_csv(path, nrows=0).columns
            raw = pd.read_csv(path, dtype={c: str for c in header if c in text},
                              keep_default_na=False,
                              na_values={c: ([""] if c in text else ["", "NaN", "nan"])
                                         for c in header})
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: empty file (no header)") from None
    except Exception as exc:  # any reader failure is bad input here, never a traceback
        raise InputError(f"{path}: cannot read table: {exc}") from None
    missing = [c for c in required if c not in raw.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    errors = ErrorCollector()
    out = pd.DataFrame(index=raw.index)
    for c in raw.columns:
        col = raw[c]
        if c in text:
            out[c] = col.astype("string").str.strip()
            continue
        if pd.api.types.is_numeric_dtype(col):
            out[c] = col.astype(float)
            continue
        s = col.astype("string").str.strip()
        v = pd.to_numeric(s.where(s != "", None), errors="coerce").astype(float)
        bad = v.isna().to_numpy() & (s.fillna("") != "").to_numpy()
        for r in np.flatnonzero(bad)[:5]:
            errors.add(f"{path}: row {r + 1}, column {c}: {col.iloc[r]!r} is not a number")
        out[c] = v
    errors.raise_if_any()
    return out


def read_track(path: Path) -> pd.DataFrame:
    """track.csv: required ``t, line_id, lat, lon``; other TRACK columns optional (NaN)."""
    track = read_table(path, required=TRACK_REQUIRED)
    t = track["t"].to_numpy()
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(f"{path}: row {bad[0] + 1}, column t: missing time")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        r = back[0] + 1
        raise InputError(f"{path}: row {r + 1}, column t: {t[r]!r} is not after the previous "
                         f"row's {t[r - 1]!r} (rows must be sorted by t, strictly increasing)")
    for c in TRACK:
        if c not in track.columns:
            track[c] = np.nan if c != "line_id" else pd.NA
    track["line_id"] = track["line_id"].astype("string").replace("", pd.NA)
    return track


def read_lines(path: Path) -> pd.DataFrame:
    """lines.csv: ``line_id, t_start, t_end, kind`` with kinds checked."""
    lines = read_table(path, required=LINES)
    bad = ~lines["kind"].isin(LINE_KINDS)
    errors = ErrorCollector()
    for r in np.flatnonzero(bad.to_numpy())[:5]:
        errors.add(f"{path}: row {r + 1}, column kind: {lines['kind'].iloc[r]!r} is not one of "
                   f"{', '.join(LINE_KINDS)}")
    errors.raise_if_any()
    return lines


def read_sensors(path: Path) -> pd.DataFrame:
    """sensors.csv: ``t`` plus ``<name>`` and optional ``<name>_sigma`` columns."""
    return read_table(path, required=("t",))


def read_residuals(path: Path) -> pd.DataFrame:
    """residuals.csv: ``t, sensor, line_id, residual, normalized, rejected`` (0/1)."""
    res = read_table(path, required=("t", "sensor", "residual"))
    for c in ("normalized", "rejected"):
        if c not in res.columns:
            res[c] = np.nan if c == "normalized" else 0.0
    if "line_id" not in res.columns:
        res["line_id"] = pd.NA
    res["rejected"] = res["rejected"].fillna(0.0) != 0
    return res


def make_readable(path: str | os.PathLike) -> None:
    """Give a freshly written temporary file the usual permissions (0666 minus the umask).

    Temporary files are created private (0600); a product is meant to be shared.
    """
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


def finite_json(obj):
    """NaN/inf are not JSON: replace them by None (recursively)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj


def read_summary(path: Path) -> dict:
    """summary.json as a dict ({} if absent); a file that is not a JSON object is an error."""
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level, "
                         f"got {type(data).__name__}")
    return data


def read_map(directory: Path) -> MapGrid | None:
    """The product grid from map.tif (preferred) or map.csv; None if neither exists."""
    tif = directory / "map.tif"
    if tif.exists():
        import rasterio

        try:
            with rasterio.open(tif) as src:
                names = [d or f"band{i + 1}" for i, d in enumerate(src.descriptions)]
                data = src.read(masked=True).astype(float).filled(np.nan)
                tr = src.transform
                crs = src.crs
                units = {}
                for i, name in enumerate(names):
                    u = src.tags(i + 1).get("units") or (src.units[i] if src.units else None)
                    if u:
                        units[name] = u
                nodata = src.nodata
                scalars = {}
                for key, value in src.tags().items():
                    if key.endswith("_sigma") or key == "reference_depth_m":
                        try:
                            scalars[key] = float(value)
                        except ValueError:
                            pass
        except Exception as exc:  # rasterio raises several error types for broken files
            raise InputError(f"{tif}: cannot read GeoTIFF: {exc}") from None
        if nodata is not None and np.isfinite(nodata):
            data[data == nodata] = np.nan
        ny, nx = data.shape[1:]
        x = tr.c + tr.a * (np.arange(nx) + 0.5)
        y = tr.f + tr.e * (np.arange(ny) + 0.5)
        bands = {n: data[i] for i, n in enumerate(names)}
        if y.size > 1 and y[1] < y[0]:
            y = y[::-1]
            bands = {n: b[::-1] for n, b in bands.items()}
        return MapGrid(x=x, y=y, bands=bands, crs=crs, units=units, source="map.tif",
                       scalars=scalars)
    path = _find(directory, "map")
    if path is None:
        return None
    table = read_table(path, required=("x", "y"))
    x = np.unique(table["x"].to_numpy())
    y = np.unique(table["y"].to_numpy())
    ix = np.searchsorted(x, table["x"].to_numpy())
    iy = np.searchsorted(y, table["y"].to_numpy())
    bands = {}
    for name in MAP_BANDS:
        if name in table.columns:
            grid = np.full((y.size, x.size), np.nan)
            grid[iy, ix] = table[name].to_numpy()
            bands[name] = grid
    return MapGrid(x=x, y=y, bands=bands, crs=None, units=dict(MAP_BAND_UNITS),
                   source=path.name)


def track_crs(products: Products):
    """CRS for projecting the track: map.tif's CRS, else the UTM zone of the track's centre as
    the product grid chooses it (:func:`vgrav.factors.earth.geodesy.utm_epsg`)."""
    from pyproj import CRS

    if products.map is not None and products.map.crs is not None:
        try:
            return CRS.from_user_input(products.map.crs.to_wkt())
        except Exception:  # an exotic CRS in the GeoTIFF: fall back to UTM
            products.notes.append("map.tif CRS not understood by pyproj; UTM used for the track")
    track = products.track
    lat = track["lat"].to_numpy(float)
    lon = track["lon"].to_numpy(float)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        raise InputError(f"{products.directory / 'track.csv'}: no finite lat/lon")
    # circular mean of longitude: surveys across the antimeridian
    lon_c = float(np.degrees(np.arctan2(np.mean(np.sin(np.radians(lon[ok]))),
                                        np.mean(np.cos(np.radians(lon[ok]))))))
    lat_c = float(np.mean(lat[ok]))
    from vgrav.factors.earth.geodesy import utm_epsg

    # the product grid's own rule (Norway and Svalbard zones, UPS at the poles)
    return CRS.from_epsg(utm_epsg(lon_c, lat_c))


def project_track(track: pd.DataFrame, crs) -> pd.DataFrame:
    """Add projected ``x, y`` (m) to a track with ``lat, lon`` (always_xy, lon first)."""
    from pyproj import Transformer

    tr = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = tr.transform(track["lon"].to_numpy(float), track["lat"].to_numpy(float))
    out = track.copy()
    out["x"] = np.asarray(x, dtype=float)
    out["y"] = np.asarray(y, dtype=float)
    return out


def _stage_track(track: pd.DataFrame, suffix: str, name: str) -> tuple[pd.DataFrame | None, str]:
    """The per-line values of one crossover stage held in ``track.csv`` as ``dg_<suffix>``,
    ``xi_<suffix>``, ``eta_<suffix>`` (and ``<comp>_<suffix>_sigma``), renamed to ``dg, xi, eta``
    beside the track's ``t, line_id, lat, lon``; (None, "") when the columns are absent."""
    cols = [c for c in (f"dg_{suffix}", f"xi_{suffix}", f"eta_{suffix}") if c in track.columns]
    if not cols:
        return None, ""
    out = track[["t", "line_id", "lat", "lon"]].copy()
    for c in cols:
        comp = c.removesuffix(f"_{suffix}")
        out[comp] = track[c]
        if f"{c}_sigma" in track.columns:
            out[f"{comp}_sigma"] = track[f"{c}_sigma"]
    return out, f"{name} columns {', '.join(cols)}"


def read_products(directory: str | os.PathLike, *, lines: str | os.PathLike | pd.DataFrame |
                  None = None) -> Products:
    """Read everything the report uses from a products folder."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: not a directory")
    prod = Products(directory=directory)
    prod.summary = read_summary(directory / "summary.json")
    path = _find(directory, "track")
    if path is not None:
        prod.track = read_track(path)
        prod.track_raw, prod.raw_source = _stage_track(prod.track, "raw", path.name)
        prod.track_adjusted, prod.adjusted_source = _stage_track(prod.track, "line", path.name)
    raw_path = _find(directory, "track_raw")
    if raw_path is not None:
        if prod.track_raw is not None:
            prod.notes.append(f"{raw_path.name} ignored: {prod.raw_source} used for the raw stage")
        else:
            prod.track_raw = read_table(raw_path, required=("t", "line_id"))
            prod.track_raw["line_id"] = prod.track_raw["line_id"].replace("", pd.NA)
            prod.raw_source = raw_path.name
    prod.map = read_map(directory)
    path = _find(directory, "sensors")
    if path is not None:
        prod.sensors = read_sensors(path)
    path = _find(directory, "residuals")
    if path is not None:
        prod.residuals = read_residuals(path)
    if isinstance(lines, pd.DataFrame):
        prod.lines, prod.lines_source = lines, "given"
    elif lines is not None:
        prod.lines, prod.lines_source = read_lines(Path(lines)), str(lines)
    else:
        for cand in (directory, directory.parent):
            p = _find(cand, "lines")
            if p is not None and (cand == directory or (cand / "survey.toml").exists()):
                # the name, not the path: a report must not depend on where the folder lies
                where = p.name if cand == directory else f"{p.name} of the survey folder"
                prod.lines, prod.lines_source = read_lines(p), where
                break
    return prod
