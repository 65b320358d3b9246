"""A small Python API to the products: :func:`open_map` and :func:`open_track`.

    from vgrav.pipeline.products import open_map, open_track

    ds = open_map("SURVEY/products")       # xarray.Dataset of map.nc (units in attrs)
    track = open_track("SURVEY/products")  # pandas.DataFrame of track.csv (units in attrs)

Both take the products folder or the file itself. Units come from the file (map.nc) or from
summary.json's ``units`` block, else from the registry (:mod:`vgrav.pipeline.products.units`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from vgrav.pipeline.products.files import MAP_NC, SUMMARY_JSON, TRACK_CSV
from vgrav.pipeline.products.units import column_unit
from vgrav.surveys.errors import InputError

__all__ = ["open_map", "open_track"]


def _locate(path: str | os.PathLike, name: str) -> Path:
    path = Path(path)
    target = path / name if path.is_dir() else path
    if not target.is_file():
        raise InputError(f"{target}: not found (a products folder holds {name})")
    return target


def open_map(path: str | os.PathLike):
    """The map grid as an :class:`xarray.Dataset` (CF-1.8, from map.nc), loaded into memory.

    Variables ``dg, xi, eta, dg_sigma, ...`` on ``(y, x)`` with ``units`` and ``long_name``,
    coordinates ``x, y`` (m, projected) and ``lon, lat`` (degrees), the ``crs`` grid mapping
    (``ds.crs.attrs["crs_wkt"]``) and the dataset tags (``reference_depth_m``, ``ellipsoid``,
    ``time_origin``) as attributes. ``ds.dg.sel(x=..., y=..., method="nearest")`` reads a node.

    Raises
    ------
    InputError
        No map.nc, or a file that is not netCDF.
    """
    import xarray as xr

    target = _locate(path, MAP_NC)
    try:
        with xr.open_dataset(target) as ds:
            return ds.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"{target}: cannot be read as netCDF ({exc})") from None


def open_track(path: str | os.PathLike):
    """track.csv as a :class:`pandas.DataFrame`, ``line_id`` as text, ``attrs["units"]`` the
    unit of every column (summary.json's ``units``, else the registry) and ``attrs["time_origin"]``
    (the ISO 8601 instant of ``t = 0``) when summary.json has it.

    Raises
    ------
    InputError
        No track.csv, or a malformed one (a missing column, a non-numeric cell: file, line,
        column and value).
    """
    import pandas as pd

    from vgrav.pipeline.products.reader import _read_csv
    from vgrav.surveys.columns import TRACK
    from vgrav.surveys.errors import ErrorCollector

    target = _locate(path, TRACK_CSV)
    errors = ErrorCollector()
    frame = _read_csv(target, TRACK, errors, text_columns=("line_id",))
    errors.raise_if_any()
    frame["line_id"] = frame["line_id"].astype("string").replace("", pd.NA)
    units = {c: column_unit(c) for c in frame.columns}
    summary_path = target.parent / SUMMARY_JSON
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except ValueError:
            summary = {}
        listed = (summary.get("units") or {}).get(TRACK_CSV) if isinstance(summary, dict) else None
        if isinstance(listed, dict):
            units.update({k: v for k, v in listed.items() if k in units})
        if isinstance(summary, dict) and isinstance(summary.get("time_origin"), str):
            frame.attrs["time_origin"] = summary["time_origin"]
    frame.attrs["units"] = units
    return frame
