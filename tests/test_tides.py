"""Longman tide against a JPL ephemeris (DE421) with the exact Newtonian tide, and the source's
lunar and solar figures."""

from __future__ import annotations

import datetime as dt
import warnings

import numpy as np
import pytest

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.tides import (
    GRAVIMETRIC_FACTOR,
    longman_parts,
    longman_tide,
    utc_from_survey_time,
)

# Exact Newtonian tidal acceleration, up component along the WGS84 normal, rigid Earth:
# GM [(s - r)/|s - r|^3 - s/|s|^3] . up, with the Moon's and the Sun's geocentric ITRS positions
# s from JPL DE421 (skyfield 1.55 + skyfield-data 7.0.0, builtin timescale), GM_moon =
# 4.902800582e12 and GM_sun = 1.32712440041e20 m^3/s^2. Printed by _newtonian_tide_up below
# for 40 random (seed 7) epochs in 1990-2049 and stations: UTC, lat, lon, h, moon, sun (m/s^2).
DE421_TIDE = [
    ("2027-07-04T08:12:33", -37.184, -110.713, -5871.6, 1.2077102330e-06, 4.1684197827e-07),
    ("2043-10-31T13:02:15", 60.853, 154.046, -343.8, 1.2460924462e-07, 1.0424157371e-07),
    ("2036-07-16T09:01:45", 1.567, 18.838, 1137.2, -2.9856526400e-07, 2.6667370982e-07),
    ("2003-07-07T04:34:07", 55.544, -115.001, -1383.0, -3.6411681398e-07, -2.3906590805e-07),
    ("2008-01-04T20:15:18", 22.355, 138.26, 532.6, -3.3219595452e-07, -2.0238291989e-07),
    ("2042-05-31T01:12:17", 38.683, 50.966, -3962.2, -2.2266434899e-07, -2.4193759206e-07),
    ("1990-04-26T09:12:47", -65.361, 25.09, -4213.3, -6.7515112531e-07, -2.2359143171e-07),
    ("2039-04-10T09:35:22", 6.583, -44.536, -2731.9, -6.3488409740e-07, -2.2991206031e-07),
    ("2037-10-27T23:30:25", 1.244, -32.056, -4385.3, -4.7600374028e-07, 2.3498162558e-07),
    ("2018-01-28T07:50:14", 59.414, -93.784, -2885.4, -2.5863818478e-07, 1.4896256276e-07),
    ("2008-03-07T15:39:44", -22.198, -166.299, 2533.1, -3.9323876925e-07, -1.6658367171e-07),
    ("2006-09-15T10:03:09", 15.709, 135.439, -840.0, 2.7804464564e-07, -1.9272497292e-07),
    ("2005-04-17T05:05:29", -70.52, -11.617, -2939.4, 9.7718524801e-08, -1.7644427721e-07),
    ("2016-09-14T09:39:07", -17.979, 17.149, -3556.3, 6.3425254992e-07, 3.4414819149e-07),
    ("2020-04-09T16:05:35", -28.314, -64.021, 2568.4, 2.6686837479e-07, 2.3889725297e-07),
    ("2023-03-18T08:11:00", -55.968, 90.477, -1999.7, -2.5407201369e-07, -6.8279043049e-08),
    ("2049-09-23T09:26:13", 50.614, -170.929, 2823.6, -1.4993047385e-07, -7.5549992752e-09),
    ("2037-07-23T09:26:20", -19.289, -46.013, -1360.3, 2.8971728642e-08, -2.3910413191e-07),
    ("2027-05-01T10:27:18", 76.6, -169.074, -1309.5, -3.8697792367e-07, -2.4558905113e-07),
    ("2049-05-03T01:44:39", 14.399, -135.759, 2068.9, -4.8336835498e-08, -1.4642897359e-07),
    ("2002-12-02T06:35:43", 16.809, 168.173, 684.9, -1.4847929384e-07, -2.5513825838e-07),
    ("1999-08-12T21:16:34", 22.079, 56.794, -774.1, 6.3179872818e-07, 1.8945700537e-07),
    ("2026-10-02T04:37:45", 28.232, -25.841, -2160.2, 9.9243306573e-07, 5.5804846102e-08),
    ("1992-08-20T22:41:02", -55.874, 8.546, 1903.7, -3.7553681559e-07, 1.2634989179e-07),
    ("1992-02-21T21:32:35", -9.55, 134.211, -2295.2, 1.3456757115e-07, -2.5388779368e-07),
    ("2020-11-22T06:33:59", -41.67, -56.084, 2304.8, -3.8632006989e-07, -2.0928033279e-07),
    ("2017-12-21T10:31:55", -15.6, 32.505, -5381.6, 7.1350713162e-07, 4.9045063620e-07),
    ("2045-01-10T19:32:59", -64.527, 66.126, -2130.0, -4.7865236394e-07, -2.6165712522e-07),
    ("2027-10-02T20:44:21", 74.852, -52.051, -1324.4, -4.9910732865e-07, -2.5082899692e-07),
    ("2020-11-05T08:58:42", -45.599, 6.875, 2558.4, -3.5594911184e-07, 1.7996075875e-07),
    ("2019-10-24T11:37:37", 27.482, 95.489, -3741.0, -1.2793436885e-08, -2.3879037078e-07),
    ("2004-11-07T01:00:28", -31.933, 147.305, 1254.4, -2.7484905885e-07, 4.3006533358e-07),
    ("1990-09-16T10:54:09", 59.852, -125.618, 88.2, -5.6360200910e-07, -1.5699236354e-07),
    ("2001-07-18T07:12:50", 25.954, 156.031, 453.8, -4.8792861818e-07, -1.9066217135e-07),
    ("2031-07-10T04:36:19", -58.941, -178.136, -333.4, 2.3371837588e-08, -2.2218417264e-07),
    ("2002-01-14T02:17:52", 55.212, 91.072, 2744.0, -4.8131738357e-07, -2.6515034214e-07),
    ("2012-03-04T00:26:56", 71.192, 111.79, -3005.9, -5.3529012649e-07, -2.5751646945e-07),
    ("1990-03-23T19:58:20", 64.627, -130.765, -2415.5, -5.4098454759e-07, -1.0851375906e-07),
    ("2039-10-20T15:58:58", 11.155, -29.195, -4173.8, 7.5405547815e-07, 1.8952400991e-07),
    ("1999-04-08T20:38:35", -56.726, 113.492, -5543.7, 3.2441679047e-07, -1.5544328146e-07),
]
GM_MOON = 4.902800582e12
GM_SUN = 1.32712440041e20


def _newtonian_tide_up(times, lat, lon, h):
    """(moon, sun) up tidal accelerations from DE421 (needs skyfield and skyfield-data)."""
    skyfield_data = pytest.importorskip("skyfield_data")
    api = pytest.importorskip("skyfield.api")
    from skyfield.framelib import itrs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skyfield-data warns that its EOP file is old
        loader = api.Loader(skyfield_data.get_skyfield_data_path())
        ts = loader.timescale(builtin=True)
        eph = loader("de421.bsp")
    t = ts.from_datetimes(
        [x.astype("datetime64[us]").item().replace(tzinfo=dt.UTC) for x in times]
    )
    r_e = geodetic_to_ecef(lat, lon, h, "WGS84")
    up_e = enu_to_ecef_matrix(lat, lon)[..., :, 2]
    out = []
    for body, gm in [("moon", GM_MOON), ("sun", GM_SUN)]:
        s_e = (eph[body] - eph["earth"]).at(t).frame_xyz(itrs).m.T
        d_e = s_e - r_e
        acc = gm * (d_e / np.linalg.norm(d_e, axis=-1, keepdims=True) ** 3
                    - s_e / np.linalg.norm(s_e, axis=-1, keepdims=True) ** 3)
        out.append(np.sum(acc * up_e, axis=-1))
    return out[0], out[1]


def test_against_de421_table():
    times = np.array([np.datetime64(row[0]) for row in DE421_TIDE])
    lat, lon, h, moon, sun = (np.array([row[i] for row in DE421_TIDE]) for i in range(1, 6))
    parts = longman_parts(times, lat, lon, h)
    d_moon = (parts.lunar - moon) / MGAL
    d_sun = (parts.solar - sun) / MGAL
    d_total = d_moon + d_sun
    # Longman's truncated lunar theory: measured over 2026 at half-hourly steps the total differs
    # by at most 0.0040 mGal (rms 0.0009) from DE421; the Sun by 0.00025 mGal.
    assert np.abs(d_total).max() < 0.005
    assert np.sqrt(np.mean(d_total**2)) < 0.0015
    assert np.abs(d_sun).max() < 0.0004
    # The differences are small against the signal itself (up to 0.19 mGal).
    assert np.abs((moon + sun) / MGAL).max() > 0.1


def test_against_de421_series():
    times = utc_from_survey_time("2031-03-01T00:00:00Z", np.arange(0.0, 30 * 86400.0, 1800.0))
    for lat, lon, h in [(59.9, 30.2, -300.0), (-5.0, 140.0, -4000.0)]:
        moon, sun = _newtonian_tide_up(times, lat, lon, h)
        longman = longman_tide(times, lat, lon, h, gravimetric_factor=1.0)
        diff = (longman - moon - sun) / MGAL
        assert np.abs(diff).max() < 0.005
        assert np.sqrt(np.mean(diff**2)) < 0.0015


def test_source_lunar_and_solar_figures():
    """The source's 0.16452 and 0.07576 mGal are 3 GM R / a^3 (R = 6371 km, a the mean distance:
    384 748 km, 1 AU): the full range, from +2 GM R/a^3 under the body to -GM R/a^3 on its
    horizon, of the rigid-Earth degree-2 vertical tide. Over a year at 10-minute steps at a
    point on the equator of radius 6371 km, Longman's parts scaled to the mean distance
    ((d/a)^3) span that range; Longman's constants (G m, G S) exceed today's by 0.05 % and
    0.17 %, and sampling costs < 0.05 %."""
    r_station = 6.371e6
    assert 3 * GM_MOON * r_station / 3.84748e8**3 / MGAL == pytest.approx(0.16452, rel=1e-4)
    assert 3 * GM_SUN * r_station / 1.495978707e11**3 / MGAL == pytest.approx(0.07576, rel=1e-4)

    times = utc_from_survey_time("2026-01-01T00:00:00Z", np.arange(0.0, 365.25 * 86400, 600.0))
    parts = longman_parts(times, 0.0, 0.0, r_station - 6.378270e6)  # Longman's r = a + h here
    np.testing.assert_allclose(parts.station_radius, r_station)
    lunar = parts.lunar_deg2 * (parts.moon_distance / 3.84748e8) ** 3
    solar = parts.solar * (parts.sun_distance / 1.495978707e11) ** 3
    assert (lunar.max() - lunar.min()) / MGAL == pytest.approx(0.16452, rel=1.5e-3)
    assert (solar.max() - solar.min()) / MGAL == pytest.approx(0.07576, rel=2.5e-3)
    # the pattern 3 cos^2 - 1 spans +2 to -1
    assert lunar.max() / -lunar.min() == pytest.approx(2.0, rel=2e-3)
    assert solar.max() / -solar.min() == pytest.approx(2.0, rel=2e-3)


def test_sign_up_under_the_moon():
    # At the sub-lunar point the tide pulls up (positive), 90 degrees away it pushes down.
    times = utc_from_survey_time("2026-06-01T00:00:00Z", np.arange(0.0, 86400.0 * 30, 600.0))
    parts = longman_parts(times, 10.0, 20.0, 0.0)
    overhead = parts.cos_zenith_moon > 0.99
    horizon = np.abs(parts.cos_zenith_moon) < 0.01
    assert np.all(parts.lunar_deg2[overhead] > 0)
    assert np.all(parts.lunar_deg2[horizon] < 0)


def test_gravimetric_factor_and_broadcast():
    times = utc_from_survey_time("2026-06-01T00:00:00Z", np.arange(0.0, 7200.0, 60.0))
    rigid = longman_tide(times, 45.0, 10.0, 0.0, gravimetric_factor=1.0)
    assert GRAVIMETRIC_FACTOR == 1.16
    np.testing.assert_allclose(longman_tide(times, 45.0, 10.0, 0.0), 1.16 * rigid, rtol=1e-15)
    grid = longman_tide(times[:, None], np.array([0.0, 45.0, 80.0]), 10.0, -100.0)
    assert grid.shape == (times.size, 3)
    np.testing.assert_array_equal(grid[:, 1], longman_tide(times, 45.0, 10.0, -100.0))


def test_time_api():
    t = utc_from_survey_time("2026-06-01T00:00:00Z", [0.0, 1.5, 86400.0])
    assert t.dtype == np.dtype("datetime64[ns]")
    assert t[1] == np.datetime64("2026-06-01T00:00:01.500")
    assert t[2] == np.datetime64("2026-06-02T00:00:00")
    assert utc_from_survey_time("2026-06-01T00:00:00+00:00", 0.0) == np.datetime64("2026-06-01")
    with pytest.raises(ValueError, match="UTC"):
        utc_from_survey_time("2026-06-01T00:00:00+03:00", 0.0)
    with pytest.raises(ValueError, match="ISO 8601"):
        utc_from_survey_time("1 June 2026", 0.0)
    with pytest.raises(TypeError, match="datetime64"):
        longman_tide(np.array([0.0, 1.0]), 0.0, 0.0, 0.0)
    # strings and datetime64 of any unit are accepted
    a = longman_tide(np.array(["2026-06-01T00:00"], dtype="datetime64[m]"), 0.0, 0.0, 0.0)
    b = longman_tide(np.array(["2026-06-01T00:00:00"]), 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(a, b)


def test_missing_values_give_nan():
    times = np.array(["2026-06-01T00:00", "NaT"], dtype="datetime64[ns]")
    a = longman_tide(times, [10.0, 10.0], 0.0, 0.0)
    assert np.isfinite(a[0]) and np.isnan(a[1])
    assert np.isnan(longman_tide(times[0], np.nan, 0.0, 0.0))
