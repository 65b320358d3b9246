"""Tests of vgrav.pipeline.preprocess.aiding: robust binning, dropouts, GNSS screening."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.factors.earth.geodesy import enu_to_ecef, geodetic_to_ecef
from vgrav.pipeline.preprocess.aiding import (
    MAD_TO_SIGMA,
    bin_measurements,
    dropout_intervals,
    screen_gnss,
)


def test_mad_constant():
    from scipy.stats import norm

    assert MAD_TO_SIGMA == pytest.approx(1.0 / norm.ppf(0.75), rel=1e-14)


def _diving_depth(rng, n_spikes=40):
    """10 Hz depth of a vehicle diving at 0.3 m/s then holding 100 m, noise 1 cm, spikes."""
    t = np.arange(0.0, 1000.0, 0.1)
    truth = np.minimum(0.3 * t, 100.0) + 0.2 * np.sin(2 * np.pi * t / 60.0)
    sigma = 0.01
    z = truth + rng.normal(0, sigma, len(t))
    spikes = rng.choice(len(t), n_spikes, replace=False)
    z[spikes] += rng.choice([-1, 1], n_spikes) * rng.uniform(0.3, 5.0, n_spikes)
    return t, z, truth, sigma, spikes


def test_depth_binning_rejects_spikes_and_is_consistent():
    rng = np.random.default_rng(11)
    t, z, truth, sigma, spikes = _diving_depth(rng)
    t_key = np.arange(0.0, 1000.0, 2.0)
    b = bin_measurements(t, z, t_key, half_window=1.0, scale_floor=sigma, sigma=sigma)
    # Every spike (>= 30 sigma) is caught; false alarms are rare at 5 sigma.
    assert b.rejected_mask[spikes].all()
    false = b.rejected_mask.sum() - len(spikes)
    assert false <= 5
    assert b.total_rejected == int(b.n_rejected.sum())
    # Every keyframe has a bin; the means are unbiased and their sigmas honest.
    assert len(b) == len(t_key)
    np.testing.assert_array_equal(b.index_key, np.arange(len(t_key)))
    ref = np.interp(b.t_mean, t, truth)
    z_score = (b.mean[:, 0] - ref) / b.sigma_of_mean[:, 0]
    assert abs(np.mean(z_score)) < 0.15
    assert 0.8 < np.sqrt(np.mean(z_score**2)) < 1.25
    assert np.median(b.sigma_of_mean) == pytest.approx(sigma / np.sqrt(20), rel=0.2)
    assert b.n_used.sum() + b.total_rejected == b.assigned.sum() == len(t) - 9  # last 0.9 s


def test_detrending_finds_spikes_hidden_by_a_dive():
    # A 0.3 m/s dive spans 0.6 m within a 2 s window: about the median the robust scale is the
    # ramp's (0.2 m) and a 0.5 m spike hides; about the bin's line it is 0.01 m and the spike
    # stands out at 50 sigma. The ramp itself is never a spike.
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 100.0, 0.1)
    z = 0.3 * t + rng.normal(0, 0.01, len(t))
    z[[105, 333, 777]] += 0.5
    t_key = np.arange(0.0, 100.0, 2.0)
    b1 = bin_measurements(t, z, t_key, half_window=1.0, scale_floor=0.01, detrend=True)
    b2 = bin_measurements(t, z, t_key, half_window=1.0, scale_floor=0.01, detrend=False)
    np.testing.assert_array_equal(np.flatnonzero(b1.rejected_mask), [105, 333, 777])
    assert b2.total_rejected == 0
    np.testing.assert_allclose(b1.mean[:, 0], 0.3 * b1.t_mean, atol=0.01)


def test_bins_outside_window_and_nonfinite_rows():
    t = np.array([0.0, 0.1, 0.5, 3.0, 3.1, 3.2, np.nan, 3.3])
    v = np.array([[1.0, 2.0], [1.2, 2.2], [1.1, np.nan], [5.0, 6.0], [5.0, 6.0], [5.0, 6.0],
                  [7.0, 7.0], [5.0, 6.0]])
    b = bin_measurements(t, v, np.array([0.0, 2.0, 4.0]), half_window=0.45, robust=False)
    # Row 2 is NaN, row 6 has no time, t = 3.0..3.3 lie 0.7..1.0 s from any key -> no bin for 2
    # or 4 except 3.3 (0.7 from 4.0: outside). Only key 0 has samples.
    np.testing.assert_array_equal(b.index_key, [0])
    np.testing.assert_allclose(b.mean, [[1.1, 2.1]])
    assert b.n_used[0] == 2
    np.testing.assert_array_equal(b.assigned, [True, True, False, False, False, False, False,
                                               False])


def test_dvl_with_dropouts():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 600.0, 0.2)  # 5 Hz
    vel = np.column_stack([1.3 + 0.0 * t, 0.05 * np.sin(t / 30), 0.0 * t])
    meas = vel + rng.normal(0, 0.003, vel.shape)
    valid = np.ones(len(t), bool)
    valid[(t > 100) & (t < 160)] = False  # bottom lock lost for 60 s
    valid[(t > 300) & (t < 301.5)] = False  # 1.5 s: shorter than max_gap
    meas[~valid] = np.nan
    meas[[50, 1000]] += [0.5, 0.0, 0.0]  # two spikes
    t_key = np.arange(0.0, 600.0, 2.0)
    b = bin_measurements(t, meas, t_key, half_window=1.0, scale_floor=0.003, sigma=0.003)
    assert b.rejected_mask[[50, 1000]].all()
    assert b.total_rejected <= 4
    # Dropout keyframes have no bin.
    no_bin = np.setdiff1d(np.arange(len(t_key)), b.index_key)
    assert np.all((t_key[no_bin] > 100) & (t_key[no_bin] < 160))
    d = dropout_intervals(t, valid, max_gap=2.0, t_range=(0.0, 600.0))
    np.testing.assert_allclose(d, [[100.0, 160.0]], atol=1e-9)
    d = dropout_intervals(t, valid, max_gap=1.0)
    np.testing.assert_allclose(d, [[100.0, 160.0], [300.0, 301.6]], atol=1e-9)
    # No usable sample at all: the whole range is one dropout.
    np.testing.assert_allclose(dropout_intervals(t, np.zeros(len(t), bool), max_gap=1.0,
                                                 t_range=(0.0, 600.0)), [[0.0, 600.0]])


def _gnss_case(rng):
    lat0, lon0 = 59.9, 30.2
    # Track: 1.5 m/s east for an hour, ECEF.
    t_track = np.arange(0.0, 3600.0, 1.0)
    enu = np.column_stack([1.5 * t_track, 0.0 * t_track, 0.0 * t_track])
    r0 = geodetic_to_ecef(lat0, lon0, 0.0, "WGS84")
    r_track = r0 + enu_to_ecef(enu, lat0, lon0)
    # Three surfacings of 30 fixes (1 Hz) and one isolated fix.
    t_fix = np.concatenate([np.arange(0.0, 30.0), np.arange(1200.0, 1230.0),
                            np.arange(2400.0, 2430.0), [3500.0]])
    n = len(t_fix)
    sig = np.tile([3.0, 3.0, 5.0], (n, 1))
    offset = np.zeros((n, 3))
    offset[30:60] = [40.0, -25.0, 0.0]  # the DR track has drifted by 47 m: not an outlier
    err = rng.normal(0, 1, (n, 3)) * sig + offset
    bad = np.array([5, 44, 70])
    err[bad] += [[300.0, 0.0, 0.0], [0.0, -150.0, 0.0], [0.0, 0.0, 80.0]]
    err[-1] += [900.0, 0.0, 0.0]  # isolated fix, 900 m off the track
    enu_fix = np.column_stack([1.5 * t_fix, 0 * t_fix, 0 * t_fix]) + err
    r_fix = r0 + enu_to_ecef(enu_fix, lat0, lon0)
    lat = np.full(n, lat0)
    lon = np.full(n, lon0)
    return t_fix, r_fix, sig, lat, lon, t_track, r_track, bad


def test_gnss_screening():
    rng = np.random.default_rng(9)
    t_fix, r_fix, sig, lat, lon, t_track, r_track, bad = _gnss_case(rng)
    s = screen_gnss(t_fix, r_fix, sig, lat, lon, t_track, r_track, track_sigma=100.0)
    expected = np.zeros(len(t_fix), bool)
    expected[bad] = True
    expected[-1] = True
    np.testing.assert_array_equal(~s.accepted, expected)
    assert list(s.reason[bad]) == ["cluster"] * 3 and s.reason[-1] == "track"
    np.testing.assert_array_equal(np.unique(s.cluster), [0, 1, 2, 3])
    assert s.n_rejected == 4
    # The residuals are fix minus track in ENU (the surfacing's drift shows).
    assert np.median(s.residual_enu[30:60, 0]) == pytest.approx(40.0, abs=2.0)
    # With a large track sigma the isolated fix passes.
    s2 = screen_gnss(t_fix, r_fix, sig, lat, lon, t_track, r_track, track_sigma=1000.0)
    assert s2.accepted[-1]


def test_gnss_empty():
    s = screen_gnss(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0),
                    np.arange(3.0), np.zeros((3, 3)))
    assert s.accepted.shape == (0,) and s.n_rejected == 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="values must have shape"):
        bin_measurements(np.arange(3.0), np.zeros((4, 1)), np.arange(2.0), half_window=1.0)
    with pytest.raises(ValueError, match="t_key"):
        bin_measurements(np.arange(3.0), np.zeros(3), np.array([1.0, 1.0]), half_window=1.0)
    with pytest.raises(ValueError, match="half_window"):
        bin_measurements(np.arange(3.0), np.zeros(3), np.arange(2.0), half_window=0.0)
