"""map.nc: the product grid as CF-1.8 netCDF-4 (SURVEY_FORMAT.md v1.1, "Products").

Layout (``ncdump -h map.nc``)::

    dimensions: y = ny ; x = nx ;
    variables:
      float dg(y, x), xi(y, x), eta(y, x), dg_sigma(y, x), ... (every map band, in band order)
          units, long_name, grid_mapping = "crs", coordinates = "lat lon", _FillValue = NaN
      double x(x)   projection_x_coordinate, m       double y(y)   projection_y_coordinate, m
      double lon(y, x)  longitude, degrees_east      double lat(y, x)  latitude, degrees_north
      int crs       grid_mapping_name ..., crs_wkt (pyproj's CF attributes; no GDAL
                    spatial_ref: GMT 6.4 cannot read a grid whose grid mapping has one)
    global attributes: Conventions = "CF-1.8", the map.tif dataset tags (reference_depth_m,
      ellipsoid, time_origin), title, source, and any scalar map attributes (e.g. level sigmas)

``y`` increases northwards (row 0 the southernmost nodes, as :class:`MapProduct`); the first
variable is ``dg``, so tools that read "the first 2-D variable" (GMT) read dg, and
``map.nc?xi`` any other. Unconstrained nodes are NaN (the fill value) in every band. The file
holds no time stamp: writing the same map twice gives the same bytes.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from vgrav.pipeline.products.units import column_unit

__all__ = ["LONG_NAMES", "long_name", "write_map_nc"]

#: long_name of every standard band (a band beyond these gets a name built from its own)
LONG_NAMES = {
    "dg": "gravity disturbance |g| - |gamma| at the reference depth",
    "xi": "north-south deflection of the vertical (positive: zenith north of the normal)",
    "eta": "east-west deflection of the vertical (positive: zenith east of the normal)",
}

#: the HDF5 library under netCDF4 is not thread-safe: two threads of one process writing
#: map.nc at once (a campaign's surveys on a threaded dask worker) fail with "HDF error"
_HDF5_LOCK = threading.Lock()


def long_name(band: str) -> str:
    """The long_name of a map band: ``dg_sigma`` -> "1 sigma of the gravity disturbance ..."."""
    if band in LONG_NAMES:
        return LONG_NAMES[band]
    base, _, rest = band.partition("_")
    what = LONG_NAMES.get(base, base)
    if rest == "sigma":
        return f"1 sigma of the {what}"
    return f"{rest.replace('_', ' ')} of the {what}"


def write_map_nc(path: str | Path, *, bands: Mapping[str, np.ndarray], x: np.ndarray,
                 y: np.ndarray, lon: np.ndarray, lat: np.ndarray, crs, attributes: Mapping,
                 source: str) -> None:
    """Write the CF-1.8 grid.

    Parameters
    ----------
    path : path
    bands : mapping of str to ndarray (ny, nx)
        Band name -> values (NaN where unconstrained), row 0 the southernmost; written as float32
        in the given order. Units come from :func:`~vgrav.pipeline.products.units.column_unit`.
    x, y : ndarray (nx,), (ny,)
        Node coordinates in the product CRS, m (increasing).
    lon, lat : ndarray (ny, nx)
        The nodes on the geodetic CRS of the projection, degrees.
    crs : pyproj.CRS
    attributes : mapping
        Global attributes (the map.tif dataset tags, scalar map attributes); numbers stay numbers.
    source : str
        Software that wrote the file (``vgrav X.Y``).
    """
    import netCDF4

    ny, nx = len(y), len(x)
    with _HDF5_LOCK, netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        nc.setncattr("Conventions", "CF-1.8")
        nc.setncattr("title", "vgrav gravity disturbance and deflection map")
        nc.setncattr("source", source)
        for key, value in attributes.items():
            nc.setncattr(str(key), value if isinstance(value, int | float | np.number)
                         else str(value))
        nc.createDimension("y", ny)
        nc.createDimension("x", nx)
        for name, values in bands.items():
            values = np.asarray(values, dtype=np.float32)
            if values.shape != (ny, nx):
                raise ValueError(f"map.nc band {name}: shape {values.shape}, grid {(ny, nx)}")
            var = nc.createVariable(name, "f4", ("y", "x"), zlib=True, complevel=4,
                                    fill_value=np.float32(np.nan))
            var.units = column_unit(name) or "unknown"
            var.long_name = long_name(name)
            var.grid_mapping = "crs"
            var.coordinates = "lat lon"
            finite = values[np.isfinite(values)]
            if finite.size:  # GMT's header range (grdinfo shows it without reading the data)
                var.actual_range = np.array([finite.min(), finite.max()], dtype=np.float32)
            var[:] = values
        for name, values, std, axis in (("x", x, "projection_x_coordinate", "X"),
                                        ("y", y, "projection_y_coordinate", "Y")):
            var = nc.createVariable(name, "f8", (name,))
            var.standard_name = std
            var.long_name = f"{'easting' if name == 'x' else 'northing'} in the product CRS"
            var.units = "m"
            var.axis = axis
            var.actual_range = np.array([values[0], values[-1]], dtype=float)
            var[:] = np.asarray(values, dtype=float)
        for name, values, std, units in (("lon", lon, "longitude", "degrees_east"),
                                         ("lat", lat, "latitude", "degrees_north")):
            var = nc.createVariable(name, "f8", ("y", "x"), zlib=True, complevel=4)
            var.standard_name = std
            var.long_name = std
            var.units = units
            var[:] = np.asarray(values, dtype=float)
        var = nc.createVariable("crs", "i4", fill_value=False)
        var.assignValue(0)
        for key, value in crs.to_cf().items():
            var.setncattr(key, value)
