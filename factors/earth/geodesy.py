"""Geodetic <-> Earth-centred Earth-fixed (ECEF) coordinates, local ENU frames, product CRS.

All functions are vectorised over numpy arrays (they broadcast their inputs); angles are in
degrees, lengths in metres. An ``ellipsoid`` argument is an
:class:`~vgrav.factors.earth.ellipsoids.Ellipsoid` or its name (``"PZ-90.11"``, ``"WGS84"``,
``"GRS80"``); any custom ellipsoid works because PROJ is given its ``+a`` and ``+rf`` directly,
never a datum name.

Accuracy. The forward conversion is PROJ's ``+proj=cart`` (the closed form, exact to rounding).
PROJ's inverse (Bowring-type, one step) leaves errors of up to 1.9e-6 m at heights of
-6000..+10000 m (measured on 5.8 million random points); :func:`ecef_to_geodetic` therefore
applies one Gauss-Newton correction through the exact forward map, which brings the round trip
to the rounding level of double precision (about 1e-9 m at Earth radius; see
docs/earth_model.md for the measured numbers). Valid for points more than 100 km from the
Earth's centre (the inverse is singular near the focal disc).
"""

from __future__ import annotations

import functools
import math
import numbers

import numpy as np
import pyproj

from vgrav.factors.earth.ellipsoids import Ellipsoid, get_ellipsoid

__all__ = [
    "ecef_to_enu",
    "ecef_to_geodetic",
    "enu_to_ecef",
    "enu_to_ecef_matrix",
    "enu_to_ned",
    "geodetic_to_ecef",
    "ned_to_enu",
    "product_crs",
    "resolve_ellipsoid",
    "utm_epsg",
]


def resolve_ellipsoid(ellipsoid: Ellipsoid | str) -> Ellipsoid:
    """Accept an :class:`Ellipsoid` or a name from
    :data:`~vgrav.factors.earth.ellipsoids.ELLIPSOIDS`."""
    if isinstance(ellipsoid, Ellipsoid):
        return ellipsoid
    return get_ellipsoid(ellipsoid)


@functools.lru_cache(maxsize=16)
def _cart_transformer(a: float, f: float) -> pyproj.Transformer:
    # Geodetic (lon, lat in degrees, h) -> ECEF on the given ellipsoid. repr() keeps all digits.
    return pyproj.Transformer.from_pipeline(f"+proj=cart +a={a!r} +rf={1.0 / f!r}")


def _check_lat(lat: np.ndarray) -> None:
    bad = np.abs(lat) > 90.0
    if np.any(bad):
        first = float(lat[bad].flat[0])
        raise ValueError(
            f"latitude must lie in [-90, 90] degrees; {int(bad.sum())} value(s) outside, "
            f"first {first!r}"
        )


def geodetic_to_ecef(lat, lon, h, ellipsoid: Ellipsoid | str) -> np.ndarray:
    """Geodetic latitude, longitude (degrees) and ellipsoidal height (m) to ECEF position.

    Parameters
    ----------
    lat, lon : array_like
        Geodetic latitude and longitude, degrees (broadcast together with ``h``).
    h : array_like
        Height above the ellipsoid along its normal, m (negative below it, e.g. under water).
    ellipsoid : Ellipsoid or str

    Returns
    -------
    r_e : ndarray, shape (..., 3)
        ECEF position (x to lon 0 on the equator, z to the north pole), m.
    """
    ell = resolve_ellipsoid(ellipsoid)
    lat, lon, h = np.broadcast_arrays(
        np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(h, dtype=float)
    )
    _check_lat(lat)
    shape = lat.shape
    x, y, z = _cart_transformer(ell.a, ell.f).transform(
        np.ravel(lon), np.ravel(lat), np.ravel(h), errcheck=False
    )
    return np.stack([np.reshape(x, shape), np.reshape(y, shape), np.reshape(z, shape)], axis=-1)


def ecef_to_geodetic(r_e, ellipsoid: Ellipsoid | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF position (m) to geodetic latitude, longitude (degrees) and ellipsoidal height (m).

    Parameters
    ----------
    r_e : array_like, shape (..., 3)
        ECEF position, m.
    ellipsoid : Ellipsoid or str

    Returns
    -------
    lat, lon, h : ndarray, shape (...)
        Geodetic latitude in [-90, 90], longitude in (-180, 180] degrees, height m.
    """
    ell = resolve_ellipsoid(ellipsoid)
    r_e = np.asarray(r_e, dtype=float)
    if r_e.shape[-1:] != (3,):
        raise ValueError(f"r_e must have shape (..., 3), got {r_e.shape}")
    shape = r_e.shape[:-1]
    x = np.ravel(r_e[..., 0])
    y = np.ravel(r_e[..., 1])
    z = np.ravel(r_e[..., 2])
    lon, lat0, h0 = _cart_transformer(ell.a, ell.f).transform(
        x, y, z, direction=pyproj.enums.TransformDirection.INVERSE, errcheck=False
    )
    # One Gauss-Newton step through the exact forward map. The residual between the given point
    # and the forward image of PROJ's solution is a few micrometres, so it is formed without
    # cancellation and the step's own (quadratic) error is below 1e-17 m.
    e2 = ell.e2
    phi0 = np.radians(lat0)
    sphi = np.sin(phi0)
    cphi = np.cos(phi0)
    w2 = 1.0 - e2 * sphi * sphi
    w = np.sqrt(w2)
    n = ell.a / w
    rho = np.hypot(x, y)
    d_rho = rho - (n + h0) * cphi
    d_z = z - (n * (1.0 - e2) + h0) * sphi
    m_radius = n * (1.0 - e2) / w2  # meridian radius of curvature
    d_phi = (d_z * cphi - d_rho * sphi) / (m_radius + h0)
    h = h0 + d_rho * cphi + d_z * sphi
    lat = lat0 + np.degrees(d_phi)
    np.clip(lat, -90.0, 90.0, out=lat)
    return lat.reshape(shape), np.asarray(lon).reshape(shape), h.reshape(shape)


def enu_to_ecef_matrix(lat, lon) -> np.ndarray:
    """Rotation from local east-north-up to ECEF at geodetic (lat, lon) in degrees.

    Returns
    -------
    rot_en : ndarray, shape (..., 3, 3)
        ``v_e = rot_en @ v_enu``; its columns are the east, north and up unit vectors in ECEF.
    """
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    lat, lon = np.broadcast_arrays(lat, lon)
    phi = np.radians(lat)
    lam = np.radians(lon)
    sphi, cphi = np.sin(phi), np.cos(phi)
    slam, clam = np.sin(lam), np.cos(lam)
    rot = np.empty((*lat.shape, 3, 3))
    rot[..., 0, 0] = -slam
    rot[..., 1, 0] = clam
    rot[..., 2, 0] = 0.0
    rot[..., 0, 1] = -sphi * clam
    rot[..., 1, 1] = -sphi * slam
    rot[..., 2, 1] = cphi
    rot[..., 0, 2] = cphi * clam
    rot[..., 1, 2] = cphi * slam
    rot[..., 2, 2] = sphi
    return rot


def enu_to_ecef(v_enu, lat, lon) -> np.ndarray:
    """Rotate vectors (..., 3) from local ENU at (lat, lon) degrees to ECEF axes."""
    rot = enu_to_ecef_matrix(lat, lon)
    return np.einsum("...ij,...j->...i", rot, np.asarray(v_enu, dtype=float))


def ecef_to_enu(v_e, lat, lon) -> np.ndarray:
    """Rotate vectors (..., 3) from ECEF axes to local ENU at (lat, lon) degrees."""
    rot = enu_to_ecef_matrix(lat, lon)
    return np.einsum("...ji,...j->...i", rot, np.asarray(v_e, dtype=float))


def ned_to_enu(v_ned) -> np.ndarray:
    """(north, east, down) -> (east, north, up) for arrays of shape (..., 3)."""
    v = np.asarray(v_ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def enu_to_ned(v_enu) -> np.ndarray:
    """(east, north, up) -> (north, east, down) for arrays of shape (..., 3)."""
    v = np.asarray(v_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


# UTM grid exceptions (zones widened for Norway and Svalbard), as in the MGRS/UTM convention.
_UTM_MAX_LAT = 84.0
_UTM_MIN_LAT = -80.0
_UPS_NORTH_EPSG = 32661
_UPS_SOUTH_EPSG = 32761


def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the WGS 84 UTM zone (or UPS beyond 84N / 80S) containing (lon, lat).

    Zones are 6 degrees wide starting at 180 W; the Norway (56-64 N, zone 32V) and Svalbard
    (72-84 N, zones 31X/33X/35X/37X) exceptions of the UTM grid apply. The survey's ellipsoid
    does not change the code: PZ-90.11, GRS80 and WGS 84 positions agree with ITRF at the
    centimetre level, far below a product grid cell.

    Returns
    -------
    int
        326zz (north) or 327zz (south) with zz the zone; 32661 / 32761 for UPS.
    """
    lon = float(lon)
    lat = float(lat)
    if not (math.isfinite(lon) and math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"survey centre (lon={lon!r}, lat={lat!r}) is not a valid position")
    if lat > _UTM_MAX_LAT:
        return _UPS_NORTH_EPSG
    if lat < _UTM_MIN_LAT:
        return _UPS_SOUTH_EPSG
    lon = (lon + 180.0) % 360.0 - 180.0
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif 72.0 <= lat <= _UTM_MAX_LAT and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return (32600 if lat >= 0.0 else 32700) + zone


def product_crs(spec: str | int, lon: float, lat: float) -> pyproj.CRS:
    """The projected CRS of the product grid.

    Parameters
    ----------
    spec : str or int
        ``"auto"``: the UTM zone of the survey centre (:func:`utm_epsg`); otherwise an EPSG code
        as an int, a digit string or ``"EPSG:xxxx"``. It must be a projected CRS in metres.
    lon, lat : float
        Survey centre, degrees (used by ``"auto"`` only).

    Raises
    ------
    ValueError
        For an unknown code or a CRS that is not projected in metres (the message names it).
    """
    if isinstance(spec, str) and spec.strip().lower() == "auto":
        return pyproj.CRS.from_epsg(utm_epsg(lon, lat))
    if isinstance(spec, bool) or not isinstance(spec, numbers.Integral | str):
        raise ValueError(f"products.crs must be 'auto' or an EPSG code, got {spec!r}")
    text = str(spec).strip() if isinstance(spec, str) else str(int(spec))
    code = text[5:] if text.upper().startswith("EPSG:") else text
    if not code.isdigit():
        raise ValueError(f"products.crs must be 'auto' or an EPSG code, got {spec!r}")
    try:
        crs = pyproj.CRS.from_epsg(int(code))
    except pyproj.exceptions.CRSError as exc:
        raise ValueError(f"products.crs: unknown EPSG code {spec!r} ({exc})") from None
    if not crs.is_projected:
        raise ValueError(f"products.crs {spec!r} ({crs.name}) is not a projected CRS")
    units = {axis.unit_name for axis in crs.axis_info}
    if units != {"metre"}:
        raise ValueError(f"products.crs {spec!r} ({crs.name}) has axis units {sorted(units)}, "
                         "not metres")
    return crs
