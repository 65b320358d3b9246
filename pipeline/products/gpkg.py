"""survey.gpkg: the survey as vectors for QGIS and ogr (SURVEY_FORMAT.md v1.1, "Products").

A GeoPackage in EPSG:4326 (longitude, latitude, degrees) with three layers:

``track``
    One LineString per line of lines.csv (every kind) through the solved states of that line,
    with ``line_id``, ``kind``, ``t_start``, ``t_end`` (s since time_origin), ``start_time``,
    ``end_time`` (ISO 8601 UTC), ``n_states`` and ``length_m`` (geodesic, on WGS 84).
``crossovers``
    One Point per row of crossovers.csv (both stages), with every column of it.
``ties``
    One Point per ``[[gravity_tie]]`` of survey.toml: ``t_start``, ``t_end``, ``gravity``,
    ``sigma`` (mGal), ``h`` (m) and, where given, ``xi``, ``eta``, ``deflection_sigma`` (arcsec).

Written with GDAL through pyogrio. GeoPackage records a "last change" time stamp per layer;
it is set to the end of the survey (time_origin plus the last solved ``t``), not the wall clock,
so that writing the same products twice gives the same bytes.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["GPKG_LAYERS", "write_survey_gpkg"]

GPKG_LAYERS = ("track", "crossovers", "ties")


def _iso(time_origin: _dt.datetime, t: float) -> str:
    return (time_origin + _dt.timedelta(seconds=float(t))).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _track_layer(track: pd.DataFrame, lines: pd.DataFrame, origin: _dt.datetime):
    import shapely
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    t = track["t"].to_numpy(float)
    lat = track["lat"].to_numpy(float)
    lon = track["lon"].to_numpy(float)
    ids = track["line_id"].astype("string").fillna("").to_numpy(str)
    rows, geoms = [], []
    for line in lines.itertuples(index=False):
        sel = (ids == str(line.line_id)) & np.isfinite(lat) & np.isfinite(lon)
        if sel.sum() < 2:  # a line with fewer than two states has no line geometry
            sel = (t >= line.t_start) & (t <= line.t_end) & np.isfinite(lat) & np.isfinite(lon)
        if sel.sum() < 2:
            continue
        xy = np.column_stack([lon[sel], lat[sel]])
        geoms.append(shapely.linestrings(xy))
        rows.append({"line_id": str(line.line_id), "kind": str(line.kind),
                     "t_start": float(line.t_start), "t_end": float(line.t_end),
                     "start_time": _iso(origin, line.t_start), "end_time": _iso(origin, line.t_end),
                     "n_states": int(sel.sum()),
                     "length_m": float(geod.line_length(lon[sel], lat[sel]))})
    return pd.DataFrame(rows, columns=["line_id", "kind", "t_start", "t_end", "start_time",
                                       "end_time", "n_states", "length_m"]), geoms


def _points(frame: pd.DataFrame):
    import shapely

    ok = np.isfinite(frame["lon"].to_numpy(float)) & np.isfinite(frame["lat"].to_numpy(float))
    frame = frame.loc[ok]
    return frame, list(shapely.points(frame["lon"].to_numpy(float), frame["lat"].to_numpy(float)))


def _write_layer(path: Path, name: str, frame: pd.DataFrame, geoms: list, geometry_type: str,
                 append: bool) -> None:
    import shapely
    from pyogrio.raw import write

    fields = [str(c) for c in frame.columns]
    data = []
    for c in frame.columns:
        col = frame[c]
        if pd.api.types.is_bool_dtype(col):
            data.append(col.to_numpy().astype(np.int32))
        elif pd.api.types.is_integer_dtype(col):
            data.append(col.to_numpy().astype(np.int64))
        elif pd.api.types.is_float_dtype(col):
            data.append(col.to_numpy(dtype=float))
        else:
            data.append(col.astype("string").fillna("").to_numpy(dtype=object))
    wkb = np.array([shapely.to_wkb(g) for g in geoms], dtype=object)
    # GeoPackage 1.2: read by every GDAL from 2.2 on (QGIS 3 included), 1.4 only by GDAL >= 3.11
    options = {} if path.exists() else {"dataset_options": {"VERSION": "1.2"}}
    write(str(path), wkb, data, fields, layer=name, driver="GPKG", geometry_type=geometry_type,
          crs="EPSG:4326", encoding="UTF-8", append=append, promote_to_multi=False, **options)


def write_survey_gpkg(path: str | Path, *, track: pd.DataFrame, lines: pd.DataFrame,
                      crossovers: pd.DataFrame | None, ties: pd.DataFrame,
                      time_origin: str) -> None:
    """Write survey.gpkg.

    Parameters
    ----------
    path : path
    track : DataFrame
        track.csv (``t, line_id, lat, lon``).
    lines : DataFrame
        lines.csv (``line_id, t_start, t_end, kind``).
    crossovers : DataFrame or None
        crossovers.csv (``lat, lon`` and its other columns); None or empty: an empty layer.
    ties : DataFrame
        One row per gravity tie with ``lat, lon`` and its other keys (may be empty).
    time_origin : str
        ISO 8601 UTC instant of ``t = 0``.
    """
    import pyogrio

    path = Path(path)
    origin = _dt.datetime.fromisoformat(str(time_origin).replace("Z", "+00:00"))
    t_end = float(np.nanmax(track["t"].to_numpy(float))) if len(track) else 0.0
    stamp = _iso(origin, t_end)[:23] + "Z"
    previous = pyogrio.get_gdal_config_option("OGR_CURRENT_DATE")
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": stamp})
    try:
        frame, geoms = _track_layer(track, lines, origin)
        _write_layer(path, "track", frame, geoms, "LineString", append=False)
        xo = crossovers if crossovers is not None else pd.DataFrame({"lat": [], "lon": []})
        xo, pts = _points(xo.reset_index(drop=True))
        _write_layer(path, "crossovers", xo, pts, "Point", append=False)
        ti, pts = _points(ties.reset_index(drop=True) if len(ties)
                          else pd.DataFrame({"lat": [], "lon": []}))
        _write_layer(path, "ties", ti, pts, "Point", append=False)
    finally:
        pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": previous})
