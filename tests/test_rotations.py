"""Attitude and local-frame rotations against scipy and GeographicLib."""

import warnings

import numpy as np
import pytest
from pygeodesy import EcefKarney, Ellipsoids
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler


def _random_attitudes(rng, n):
    roll = rng.uniform(-180.0, 180.0, n)
    pitch = rng.uniform(-89.9, 89.9, n)
    heading = rng.uniform(0.0, 360.0, n)
    return roll, pitch, heading


def _angle_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def test_rot_nb_matches_scipy_zyx():
    rng = np.random.default_rng(11)
    roll, pitch, heading = _random_attitudes(rng, 2000)
    expected = Rotation.from_euler("ZYX", np.c_[heading, pitch, roll], degrees=True).as_matrix()
    got = rot_nb_from_euler(roll, pitch, heading)
    assert got.shape == (2000, 3, 3)
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-15)
    np.testing.assert_allclose(np.linalg.det(got), 1.0, rtol=0, atol=1e-14)


def test_rot_nb_maps_forward_to_heading():
    # Level, heading 90: body forward is east, body starboard is south, body down is down.
    rot = rot_nb_from_euler(0.0, 0.0, 90.0)
    np.testing.assert_array_equal(rot, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    # Bow up 30 deg: forward has an up (negative down) component sin 30.
    fwd = rot_nb_from_euler(0.0, 30.0, 0.0)[:, 0]
    np.testing.assert_allclose(fwd, [np.cos(np.pi / 6), 0, -0.5], atol=1e-15)
    # Roll 30 starboard down: the starboard axis has a positive down component.
    stb = rot_nb_from_euler(30.0, 0.0, 0.0)[:, 1]
    np.testing.assert_allclose(stb, [0, np.cos(np.pi / 6), 0.5], atol=1e-15)


def test_euler_round_trip_and_scipy():
    rng = np.random.default_rng(12)
    roll, pitch, heading = _random_attitudes(rng, 3000)
    rot = Rotation.from_euler("ZYX", np.c_[heading, pitch, roll], degrees=True).as_matrix()
    r, p, h = euler_from_rot_nb(rot)
    assert np.abs(_angle_diff(r, roll)).max() < 1e-9
    assert np.abs(p - pitch).max() < 1e-9
    assert np.abs(_angle_diff(h, heading)).max() < 1e-9
    assert np.all((h >= 0.0) & (h < 360.0))
    # scipy's own inverse, an independent algorithm.
    ypr = Rotation.from_matrix(rot).as_euler("ZYX", degrees=True)
    assert np.abs(_angle_diff(h, ypr[:, 0])).max() < 1e-9
    assert np.abs(p - ypr[:, 1]).max() < 1e-9
    assert np.abs(_angle_diff(r, ypr[:, 2])).max() < 1e-9


@pytest.mark.parametrize("pitch", [90.0, -90.0])
def test_gimbal_lock_convention(pitch):
    rng = np.random.default_rng(13)
    roll = rng.uniform(-180, 180, 200)
    heading = rng.uniform(0, 360, 200)
    rot = rot_nb_from_euler(roll, pitch, heading)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r, p, h = euler_from_rot_nb(rot)
    np.testing.assert_array_equal(r, 0.0)
    np.testing.assert_allclose(p, pitch, atol=1e-12)
    # At +90 only heading - roll is fixed, at -90 heading + roll.
    combined = heading - roll if pitch > 0 else heading + roll
    assert np.abs(_angle_diff(h, combined)).max() < 1e-9
    np.testing.assert_allclose(rot_nb_from_euler(r, p, h), rot, atol=1e-12)


def test_near_gimbal_lock_rebuilds_matrix():
    # Heading and roll are ill-conditioned near the lock, but the rotation they rebuild is not.
    rng = np.random.default_rng(14)
    n = 500
    roll = rng.uniform(-180, 180, n)
    heading = rng.uniform(0, 360, n)
    pitch = 90.0 - 10.0 ** rng.uniform(-9, -3, n) * rng.choice([-1, 1], n)
    pitch = np.clip(pitch, -90, 90)
    rot = Rotation.from_euler("ZYX", np.c_[heading, pitch, roll], degrees=True).as_matrix()
    rebuilt = rot_nb_from_euler(*euler_from_rot_nb(rot))
    np.testing.assert_allclose(rebuilt, rot, atol=1e-9)


def test_heading_never_360():
    _, _, h = euler_from_rot_nb(rot_nb_from_euler(0.0, 0.0, [-1e-15, 0.0, -0.0, 359.9999999]))
    assert np.all((h >= 0.0) & (h < 360.0))
    assert h[0] == 0.0


def test_euler_rejects_wrong_shape():
    with pytest.raises(ValueError, match="rot_nb must have shape"):
        euler_from_rot_nb(np.eye(4))


def test_rot_e_ned_matches_geographiclib():
    ecef = EcefKarney(Ellipsoids.WGS84)
    rng = np.random.default_rng(15)
    lat = np.r_[rng.uniform(-90, 90, 300), -90.0, 0.0, 90.0]
    lon = np.r_[rng.uniform(-180, 180, 300), 17.0, -180.0, 123.0]
    got = rot_e_ned(lat, lon)
    for k in range(lat.size):
        # Karney's M (pygeodesy's port of GeographicLib) maps local east-north-up to ECEF:
        # columns east, north, up.
        m = np.array(ecef.forward(lat[k], lon[k], 0.0, M=True).M).reshape(3, 3)
        np.testing.assert_allclose(got[k][:, 0], m[:, 1], atol=1e-15)
        np.testing.assert_allclose(got[k][:, 1], m[:, 0], atol=1e-15)
        np.testing.assert_allclose(got[k][:, 2], -m[:, 2], atol=1e-15)


def test_rot_e_ned_exact_at_pole_and_broadcast():
    rot = rot_e_ned(90.0, 0.0)
    np.testing.assert_array_equal(rot[:, 2], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(rot[:, 0], [-1.0, 0.0, 0.0])
    shape_rot = rot_e_ned(np.zeros((4, 1)), np.zeros((1, 5)))
    assert shape_rot.shape == (4, 5, 3, 3)
    assert rot_nb_from_euler(0.0, np.zeros(7), 0.0).shape == (7, 3, 3)
    orth = np.einsum(
        "...ji,...jk->...ik", rot_e_ned([10, 50], [20, -60]), rot_e_ned([10, 50], [20, -60])
    )
    np.testing.assert_allclose(orth, np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-15)
