"""The time-varying part of the simulator's true gravity: the tidal water layer and the
solid-Earth tide.

The static field of :mod:`vgrav.surveys.truth_field` has the ocean at its mean surface
``ssh_0``. Two things move in time:

- **The tidal water layer.** When the sea stands at ``ssh(t) = ssh_0 + Delta``, the layer of
  water between ``ssh_0`` and ``ssh(t)`` is added (Delta < 0: removed). As an infinite plate of
  density rho_w it attracts a point below it upwards by ``2 pi G rho_w Delta`` (0.0431 mGal per
  metre: |g| smaller under a high tide) and a point above it downwards by the same; a point
  inside it by the difference of the parts above and below. This is *half* the static
  water-layer gradient (-4 pi G rho_w per metre of depth, :func:`water_layer_tide_up`): at a
  fixed height a rising tide adds water above the point only, while going down by one metre
  also takes the metre of water from below the point to above it. (A processor that applies
  ``-4 pi G rho_w`` times the depth below the instantaneous surface therefore errs by
  ``2 pi G rho_w Delta``, 0.043 mGal per metre of tide.)
- **The solid-Earth tide** (``[field] earth_tide``): the vertical tidal acceleration of the Moon
  and the Sun on the elastic Earth, gravimetric factor 1.16, along the ellipsoid normal:
  Longman (1959) (:func:`vgrav.factors.earth.tides.longman_tide`, the processor's own model), or
  the exact Newtonian tidal acceleration of the Moon and the Sun from the JPL DE421 ephemeris
  (skyfield), an independent model that differs from Longman by up to 0.004 mGal
  (tests/test_tides.py). The horizontal tidal components (about 0.02") are left out.

Neither is part of the truth's *disturbance* (truth/map.csv, truth/track_field.csv, the tie
values): those are the static, tide-free field, as gravity products and base-station values
are. The time-varying part is written to truth/tidal_gravity.csv.
"""

from __future__ import annotations

import datetime as _dt
import math
import warnings

import numpy as np

from vgrav.factors.earth.ellipsoids import G_NEWTON
from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.tides import GRAVIMETRIC_FACTOR, longman_tide, utc_from_survey_time
from vgrav.surveys.errors import InputError

__all__ = ["EARTH_TIDE_MODELS", "earth_tide_up", "water_layer_tide_up"]

EARTH_TIDE_MODELS = ("none", "longman", "de421")
#: GM of the Moon and the Sun (m^3/s^2, DE421's values).
_GM_MOON = 4.902800582e12
_GM_SUN = 1.32712440041e20
#: Step of the ephemeris evaluation for the DE421 tide (s): positions in between by cubic
#: spline (the Moon's ITRS position turns once a day: relative error ~1e-12 at 60 s).
_EPHEMERIS_STEP = 60.0


def water_layer_tide_up(h, ssh, ssh0: float, water_density: float) -> np.ndarray:
    """Upward attraction (m/s^2) of the tidal water layer between ``ssh0`` and ``ssh``.

    Parameters
    ----------
    h : array_like
        Ellipsoidal height of the points, m.
    ssh : array_like
        Instantaneous sea surface height at the points' times, m (broadcast with ``h``).
    ssh0 : float
        Mean sea surface height (the static field's ocean surface), m.
    water_density : float
        kg/m^3.

    Returns
    -------
    ndarray
        Positive up: ``2 pi G rho (above - below)`` for a layer of water (ssh > ssh0), with
        ``above``/``below`` the layer's thickness above/below the point; the opposite sign for a
        missing layer (ssh < ssh0). Below the layer: ``2 pi G rho (ssh - ssh0)``.
    """
    h = np.asarray(h, float)
    ssh = np.asarray(ssh, float)
    lo = np.minimum(ssh, ssh0)
    hi = np.maximum(ssh, ssh0)
    above = np.clip(hi - np.maximum(h, lo), 0.0, None)
    below = (hi - lo) - above
    return np.sign(ssh - ssh0) * (2.0 * math.pi * G_NEWTON * water_density) * (above - below)


def earth_tide_up(model: str, time_origin: str, t, lat, lon, h, ellipsoid) -> np.ndarray:
    """Vertical solid-Earth tidal acceleration (m/s^2, positive up, gravimetric factor 1.16).

    Parameters
    ----------
    model : {"none", "longman", "de421"}
    time_origin : str
        ISO 8601 UTC instant of t = 0.
    t : array_like
        Survey times, s.
    lat, lon, h : array_like
        Geodetic position of the points (deg, deg, m), same shape as ``t``.
    ellipsoid : Ellipsoid
        For the ECEF positions of the DE421 model.

    Raises
    ------
    InputError
        For "de421" when skyfield or skyfield-data is not installed.
    """
    t = np.asarray(t, float)
    if model == "none":
        return np.zeros(t.shape)
    if model == "longman":
        return longman_tide(utc_from_survey_time(time_origin, t), lat, lon, h)
    if model != "de421":
        raise ValueError(f"earth tide model {model!r}: expected one of {EARTH_TIDE_MODELS}")
    r_e = geodetic_to_ecef(lat, lon, h, ellipsoid)
    up_e = enu_to_ecef_matrix(lat, lon)[..., :, 2]
    acc = np.zeros(t.shape)
    for body_e, gm in zip(_de421_positions(time_origin, t), (_GM_MOON, _GM_SUN), strict=True):
        d_e = body_e - r_e
        a_e = gm * (d_e / np.linalg.norm(d_e, axis=-1, keepdims=True) ** 3
                    - body_e / np.linalg.norm(body_e, axis=-1, keepdims=True) ** 3)
        acc += np.einsum("...i,...i->...", a_e, up_e)
    return GRAVIMETRIC_FACTOR * acc


def _de421_positions(time_origin: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Geocentric ITRS positions (m) of the Moon and the Sun at survey times ``t``."""
    try:
        import skyfield_data
        from skyfield.api import Loader
        from skyfield.framelib import itrs
    except ImportError:
        raise InputError("[field] earth_tide = \"de421\" needs the packages skyfield and "
                         "skyfield-data (pip install 'vgrav[dev]'), or choose \"longman\"") \
            from None
    from scipy.interpolate import CubicSpline

    t0, t1 = float(np.min(t)), float(np.max(t))
    knots = np.arange(t0 - 2 * _EPHEMERIS_STEP, t1 + 3 * _EPHEMERIS_STEP, _EPHEMERIS_STEP)
    utc = utc_from_survey_time(time_origin, knots).astype("datetime64[us]").astype(object)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skyfield-data warns that its EOP file is old
        loader = Loader(skyfield_data.get_skyfield_data_path())
        ts = loader.timescale(builtin=True)
        eph = loader("de421.bsp")
        times = ts.from_datetimes([u.replace(tzinfo=_dt.UTC) for u in utc])
        out = []
        for body in ("moon", "sun"):
            pos = (eph[body] - eph["earth"]).at(times).frame_xyz(itrs).m.T
            out.append(CubicSpline(knots, pos, axis=0)(t))
    return out[0], out[1]


class TidalGravity:
    """The time-varying gravity of a simulated survey (see the module docstring).

    Parameters
    ----------
    sea : SeaLevel or None
        The moving sea surface (None: it stands at ``ssh0``).
    ssh0 : float
        Mean sea surface height, m.
    water_density : float
        kg/m^3.
    earth_tide : {"none", "longman", "de421"}
    time_origin : str
        ISO 8601 UTC instant of t = 0.
    ellipsoid : Ellipsoid
    knots : ndarray, optional
        Times (s) at which the Earth tide is evaluated exactly, at the geodetic positions
        ``knot_geodetic`` (lat, lon, h) of the vehicle; a cubic spline in time in between (the
        tide varies over hours, the knots are the field's 0.5 s step).
    """

    def __init__(self, sea, *, ssh0: float, water_density: float, earth_tide: str,
                 time_origin: str, ellipsoid, knots=None, knot_geodetic=None):
        self.sea = sea if sea is not None and sea.varies else None
        self.ssh0 = float(ssh0)
        self.water_density = float(water_density)
        self.earth_tide = earth_tide
        self._tide = None
        if earth_tide != "none":
            from scipy.interpolate import CubicSpline

            lat, lon, h = knot_geodetic
            values = earth_tide_up(earth_tide, time_origin, knots, lat, lon, h, ellipsoid)
            self._tide = CubicSpline(knots, values)

    @property
    def active(self) -> bool:
        """True when anything varies (a moving sea or an Earth tide)."""
        return self.sea is not None or self._tide is not None

    def up_parts(self, t, h) -> tuple[np.ndarray, np.ndarray]:
        """(water layer, Earth tide) upward accelerations (m/s^2) at times ``t`` and heights
        ``h`` (m)."""
        t = np.asarray(t, float)
        layer = (np.zeros(t.shape) if self.sea is None else
                 water_layer_tide_up(h, self.sea(t), self.ssh0, self.water_density))
        tide = np.zeros(t.shape) if self._tide is None else self._tide(t)
        return layer, tide

    def ecef(self, t, geodetic) -> np.ndarray:
        """The time-varying gravity (m/s^2, ECEF axes) at times ``t`` and the points'
        geodetic (lat, lon, h)."""
        lat, lon, h = geodetic
        layer, tide = self.up_parts(t, h)
        up = enu_to_ecef_matrix(lat, lon)[..., :, 2]
        return (layer + tide)[..., None] * up
