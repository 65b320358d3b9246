"""Solid-Earth tide: Longman's (1959) vertical tidal acceleration of the Moon and the Sun.

Longman, I. M. (1959), Formulas for computing the tidal accelerations due to the moon and the
sun, J. Geophys. Res. 64(12), 2351-2355. The Moon's and Sun's positions come from the classical
mean orbital elements (Bartels 1957; Schureman 1958, *Manual of harmonic analysis and prediction
of tides*, table 1) with the principal periodic terms of the lunar longitude and parallax;
the Moon's vertical attraction includes the degree-3 term. Accuracy against a JPL ephemeris
with the exact Newtonian tidal acceleration: see docs/earth_model.md (about 1 % of the signal).

Sign convention: the returned value is the *up* component of the tidal acceleration (positive
away from the Earth's centre), including the gravimetric factor (rigid-Earth tide times
1 + h2 - 3/2 k2 = 1.16 by default: the elastic Earth's yield and potential change). Since
gravity points down, the tide changes the magnitude of gravity by minus this value:

    |g|_observed = |g|_tide-free - longman_tide(...)

so a tide-free gravity magnitude (or dg) is obtained by *adding* ``longman_tide`` to the
observed one; a tidal acceleration to add to a modelled gravity vector is
``longman_tide * up_unit_vector``. The horizontal tidal components (the same size, about
0.02" of deflection) are not modelled.

Time: numpy ``datetime64`` in UTC (naive values are taken as UTC). Survey times (seconds since
``survey.time_origin``) convert with :func:`utc_from_survey_time`. UT1 - UTC (< 0.9 s) is
ignored: it shifts the tide by less than 3e-5 mGal.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "GRAVIMETRIC_FACTOR",
    "LongmanParts",
    "longman_parts",
    "longman_tide",
    "utc_from_survey_time",
]

#: 1 + h2 - 3/2 k2 with Longman's Love numbers h2 = 0.612, k2 = 0.303 (= 1.1575, rounded).
GRAVIMETRIC_FACTOR = 1.16

# --- Longman's constants (SI) ------------------------------------------------------------------
_MU = 6.670e-11  # gravitational constant used by Longman, m^3 kg^-1 s^-2
_MASS_MOON = 7.3537e22  # kg
_MASS_SUN = 1.993e30  # kg
_E_MOON = 0.05490  # eccentricity of the Moon's orbit
_M_RATIO = 0.074804  # mean motion of the Sun / mean motion of the Moon
_C_MOON = 3.84402e8  # mean Earth-Moon distance, m
_C_SUN = 1.495e11  # mean Earth-Sun distance, m
_A_EARTH = 6.378270e6  # equatorial radius, m
_EP2 = 0.006738  # second eccentricity squared, for the geocentric distance of the station
_I_MOON = math.radians(5.145)  # inclination of the lunar orbit to the ecliptic
_OMEGA_ECL = math.radians(23.452)  # obliquity of the ecliptic

_ARCSEC = math.pi / 648000.0
_REV = 2.0 * math.pi


def _dms(deg: float, minutes: float, seconds: float) -> float:
    return math.radians(deg + minutes / 60.0 + seconds / 3600.0)


# Mean elements as polynomials in T, Julian centuries of 36525 days from 1899-12-31 12:00 UT
# (Bartels 1957 as quoted by Longman; Schureman 1958 for the solar perigee), radians.
_S_COEF = (_dms(270, 26, 11.72), 1336 * _REV + 1108406.05 * _ARCSEC, 7.128 * _ARCSEC,
           0.0072 * _ARCSEC)  # mean longitude of the Moon
_P_COEF = (_dms(334, 19, 46.42), 11 * _REV + 392522.51 * _ARCSEC, -37.15 * _ARCSEC,
           -0.036 * _ARCSEC)  # longitude of the lunar perigee
_H_COEF = (_dms(279, 41, 48.04), 129602768.13 * _ARCSEC, 1.089 * _ARCSEC, 0.0)  # mean Sun
_N_COEF = (_dms(259, 10, 57.12), -(5 * _REV + 482912.63 * _ARCSEC), 7.58 * _ARCSEC,
           0.008 * _ARCSEC)  # longitude of the Moon's ascending node
_P1_COEF = (_dms(281, 13, 15.0), 6189.03 * _ARCSEC, 1.63 * _ARCSEC,
            0.012 * _ARCSEC)  # longitude of the solar perigee
_E1_COEF = (0.01675104, -0.00004180, -0.000000126, 0.0)  # eccentricity of the Earth's orbit

_EPOCH = np.datetime64("1899-12-31T12:00:00", "ns")
_NS_PER_DAY = 86400 * 10**9


@numba.njit(cache=True, error_model="numpy")
def _poly(coef, t):
    return coef[0] + t * (coef[1] + t * (coef[2] + t * coef[3]))


def utc_from_survey_time(time_origin: str | np.datetime64, t) -> np.ndarray:
    """UTC instants ``datetime64[ns]`` of survey times ``t`` (s since ``time_origin``).

    Parameters
    ----------
    time_origin : str or numpy.datetime64
        ISO 8601 UTC instant, e.g. ``"2026-06-01T00:00:00Z"`` (a trailing ``Z`` is accepted).
    t : array_like
        Seconds since the origin.
    """
    if isinstance(time_origin, str):
        text = time_origin.strip()
        if text.endswith(("Z", "z")):
            text = text[:-1]
        elif len(text) > 19 and text[-6] in "+-" and text[-3] == ":":
            if text[-6:] not in ("+00:00", "-00:00"):
                raise ValueError(f"time_origin must be UTC ('Z' or +00:00), got {time_origin!r}")
            text = text[:-6]
        try:
            origin = np.datetime64(text, "ns")
        except ValueError:
            raise ValueError(f"time_origin is not an ISO 8601 instant: {time_origin!r}") from None
    else:
        origin = np.datetime64(time_origin, "ns")
    t = np.asarray(t, dtype=float)
    return origin + np.round(t * 1e9).astype("timedelta64[ns]")


def _as_datetime64(time_utc) -> np.ndarray:
    arr = np.asarray(time_utc)
    if arr.dtype.kind in "iuf":
        raise TypeError(
            "time_utc must be numpy datetime64 (UTC); convert survey seconds with "
            "utc_from_survey_time(time_origin, t)"
        )
    return arr.astype("datetime64[ns]")


@numba.njit(cache=True, error_model="numpy")
def _longman_point(days_whole, day_frac, lat, lon, h):
    """Longman's formulas at one epoch and place (floats); see :func:`longman_parts`."""
    t_cent = (days_whole + day_frac) / 36525.0
    s = _poly(_S_COEF, t_cent)
    p = _poly(_P_COEF, t_cent)
    h_sun = _poly(_H_COEF, t_cent)
    n_node = _poly(_N_COEF, t_cent)
    p1 = _poly(_P1_COEF, t_cent)
    e1 = _poly(_E1_COEF, t_cent)

    # Lunar orbit relative to the equator (Longman eqs. 12-17).
    cos_n, sin_n = math.cos(n_node), math.sin(n_node)
    cos_w, sin_w = math.cos(_OMEGA_ECL), math.sin(_OMEGA_ECL)
    cos_i, sin_i = math.cos(_I_MOON), math.sin(_I_MOON)
    cos_incl = cos_w * cos_i - sin_w * sin_i * cos_n
    sin_incl = math.sqrt(1.0 - cos_incl * cos_incl)  # I lies in (18, 29) degrees
    sin_nu = sin_i * sin_n / sin_incl
    nu = math.asin(sin_nu)
    cos_alpha = cos_n * math.sqrt(1.0 - sin_nu * sin_nu) + sin_n * sin_nu * cos_w
    sin_alpha = sin_w * sin_n / sin_incl
    alpha = math.atan2(sin_alpha, cos_alpha)
    xi = n_node - alpha
    sigma = s - xi
    e = _E_MOON
    m = _M_RATIO
    sin_sp, cos_sp = math.sin(s - p), math.cos(s - p)
    arg_evec = s - 2.0 * h_sun + p  # evection
    arg_var = 2.0 * (s - h_sun)  # variation
    sin_ev, cos_ev = math.sin(arg_evec), math.cos(arg_evec)
    sin_var, cos_var = math.sin(arg_var), math.cos(arg_var)
    # Longitude of the Moon in its orbit from its ascending intersection with the equator.
    l_moon = (
        sigma
        + 2.0 * e * sin_sp
        + 2.5 * e * e * sin_sp * cos_sp
        + 3.75 * m * e * sin_ev
        + 1.375 * m * m * sin_var
    )
    # Longitude of the Sun in the ecliptic.
    l_sun = h_sun + 2.0 * e1 * math.sin(h_sun - p1)

    # Hour angle of the mean Sun west of the station: 0 at local mean noon.
    t_hour = 2.0 * math.pi * day_frac + math.radians(lon)
    chi = t_hour + h_sun - nu  # right ascension of the meridian from A
    chi1 = t_hour + h_sun  # right ascension of the meridian from the equinox

    phi = math.radians(lat)
    sin_phi, cos_phi = math.sin(phi), math.cos(phi)
    cos_theta = sin_phi * sin_incl * math.sin(l_moon) + cos_phi * (
        0.5 * (1.0 + cos_incl) * math.cos(l_moon - chi)
        + 0.5 * (1.0 - cos_incl) * math.cos(l_moon + chi)
    )
    cos_psi = sin_phi * sin_w * math.sin(l_sun) + cos_phi * (
        0.5 * (1.0 + cos_w) * math.cos(l_sun - chi1)
        + 0.5 * (1.0 - cos_w) * math.cos(l_sun + chi1)
    )

    # Distances (Longman eqs. 29-34).
    a_prime = 1.0 / (_C_MOON * (1.0 - e * e))
    inv_d = (
        1.0 / _C_MOON
        + a_prime * e * cos_sp
        + a_prime * e * e * (2.0 * cos_sp * cos_sp - 1.0)
        + 1.875 * a_prime * m * e * cos_ev
        + a_prime * m * m * cos_var
    )
    a1_prime = 1.0 / (_C_SUN * (1.0 - e1 * e1))
    inv_big_d = 1.0 / _C_SUN + a1_prime * e1 * math.cos(h_sun - p1)
    r = _A_EARTH / math.sqrt(1.0 + _EP2 * sin_phi * sin_phi) + h

    gm_moon = _MU * _MASS_MOON
    lunar2 = gm_moon * r * inv_d**3 * (3.0 * cos_theta * cos_theta - 1.0)
    lunar3 = 1.5 * gm_moon * r * r * inv_d**4 * (5.0 * cos_theta**3 - 3.0 * cos_theta)
    solar = _MU * _MASS_SUN * r * inv_big_d**3 * (3.0 * cos_psi * cos_psi - 1.0)
    return lunar2, lunar3, solar, 1.0 / inv_d, 1.0 / inv_big_d, cos_theta, cos_psi, r


@numba.njit(cache=True, error_model="numpy")
def _longman_kernel(days_whole, day_frac, lat, lon, h, out):
    for n in range(days_whole.shape[0]):
        vals = _longman_point(days_whole[n], day_frac[n], lat[n], lon[n], h[n])
        for k in range(8):
            out[k, n] = vals[k]


class LongmanParts(NamedTuple):
    """The rigid-Earth pieces of Longman's formula (accelerations up, m/s^2)."""

    lunar_deg2: np.ndarray  #: G m r / d^3 (3 cos^2 theta - 1)
    lunar_deg3: np.ndarray  #: 3/2 G m r^2 / d^4 (5 cos^3 theta - 3 cos theta)
    solar: np.ndarray  #: G S r / D^3 (3 cos^2 phi - 1)
    moon_distance: np.ndarray  #: d, m
    sun_distance: np.ndarray  #: D, m
    cos_zenith_moon: np.ndarray
    cos_zenith_sun: np.ndarray
    station_radius: np.ndarray  #: r, m

    @property
    def lunar(self) -> np.ndarray:
        return self.lunar_deg2 + self.lunar_deg3

    @property
    def total(self) -> np.ndarray:
        return self.lunar_deg2 + self.lunar_deg3 + self.solar


def longman_parts(time_utc, lat, lon, h) -> LongmanParts:
    """Longman's rigid-Earth lunar and solar vertical tidal accelerations and geometry.

    Parameters
    ----------
    time_utc : array_like of numpy.datetime64
        UTC instants (broadcast with the positions).
    lat, lon : array_like
        Latitude and longitude (east positive), degrees.
    h : array_like
        Height, m.

    Returns
    -------
    LongmanParts
        Arrays of the broadcast shape; no gravimetric factor applied.
    """
    time = _as_datetime64(time_utc)
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    h = np.asarray(h, dtype=float)
    shape = np.broadcast_shapes(time.shape, lat.shape, lon.shape, h.shape)
    delta_ns = (time - _EPOCH).astype(np.int64)
    # Whole days and the fraction of the day since noon, kept apart for precision.
    days_whole, ns_rest = np.divmod(delta_ns, _NS_PER_DAY)
    day_frac = ns_rest / _NS_PER_DAY
    days_whole = np.where(np.isnat(time), np.nan, days_whole)  # NaT gives NaN

    def flat(a):
        return np.ascontiguousarray(np.broadcast_to(a, shape), dtype=float).ravel()

    out = np.empty((8, math.prod(shape)))
    _longman_kernel(flat(days_whole), flat(day_frac), flat(lat), flat(lon), flat(h), out)
    return LongmanParts(*(row.reshape(shape) for row in out))


def longman_tide(
    time_utc, lat, lon, h, *, gravimetric_factor: float = GRAVIMETRIC_FACTOR
) -> np.ndarray:
    """Vertical (up) solid-Earth tidal acceleration of the Moon and the Sun, Longman (1959).

    Parameters
    ----------
    time_utc : array_like of numpy.datetime64
        UTC instants; broadcast with ``lat``, ``lon``, ``h`` (millions of epochs are fine).
    lat, lon : array_like
        Latitude and longitude (east positive), degrees.
    h : array_like
        Height, m (a few km of depth change the result by < 0.1 %).
    gravimetric_factor : float, keyword-only
        Multiplies the rigid-Earth tide: 1.16 (default) for the elastic Earth, 1.0 rigid.

    Returns
    -------
    a_up : ndarray
        m/s^2, positive up (away from the Earth). Up to about 2.2e-6 (0.22 mGal), 0.33 mGal
        peak to peak.
        The observed gravity magnitude is *reduced* by this amount: add it to an observed
        magnitude (or dg) to remove the tide.
    """
    parts = longman_parts(time_utc, lat, lon, h)
    return float(gravimetric_factor) * parts.total
