"""calibration.toml: exact round trip, defaults, normalisation, one message per problem."""

from __future__ import annotations

import numpy as np
import pytest

from vgrav.surveys.calibration_file import (
    Calibration,
    SensorBlockCalibration,
    read_calibration,
    write_calibration,
)
from vgrav.surveys.errors import InputError


def random_block(rng, n):
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    return SensorBlockCalibration(axes, 1 + rng.normal(0, 1e-4, n), rng.normal(0, 1e-3, n),
                                  rng.normal(0, 1e-6, n))


def test_round_trip_is_exact(tmp_path, rng):
    cal = Calibration(random_block(rng, 6), random_block(rng, 6))
    path = tmp_path / "calibration.toml"
    write_calibration(path, cal)
    back = read_calibration(path)
    for name in ("accel", "gyro"):
        a, b = getattr(cal, name), getattr(back, name)
        for field in ("scale", "bias", "nonlinearity"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        # unit axes come back normalised again: equal to the last bit or one ulp
        np.testing.assert_allclose(a.axes, b.axes, rtol=0, atol=4e-16)
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.toml"]  # no temp file left


def test_write_replaces_atomically(tmp_path, rng):
    path = tmp_path / "calibration.toml"
    path.write_text("old")
    write_calibration(path, Calibration(random_block(rng, 3), random_block(rng, 3)))
    assert read_calibration(path).accel.axes.shape == (3, 3)


def test_defaults_and_normalisation(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text("[accel]\naxes = [[0.7071, 0.7071, 0.0], [0, 0, 1]]\n"
                    "[gyro]\naxes = [[1, 0, 0]]\nbias = [1e-6]\n")
    cal = read_calibration(path)
    np.testing.assert_allclose(np.linalg.norm(cal.accel.axes, axis=1), 1.0, atol=1e-15)
    np.testing.assert_array_equal(cal.accel.scale, [1.0, 1.0])
    np.testing.assert_array_equal(cal.accel.bias, [0.0, 0.0])
    np.testing.assert_array_equal(cal.gyro.nonlinearity, [0.0])
    np.testing.assert_array_equal(cal.gyro.bias, [1e-6])
    with pytest.raises(ValueError):
        cal.accel.scale[0] = 2.0  # read-only


@pytest.mark.parametrize("text, message", [
    ("[accel]\naxes = [[1,0,0]]\n", "calibration.toml: missing section [gyro]"),
    ("[accel]\naxes = [[1,0,0]]\n[gyro]\naxes = [[1,0,0]]\n[mag]\nx = 1\n",
     "calibration.toml: unknown section [mag] (allowed: [accel], [gyro])"),
    ("[accel]\naxes = [[1,0,0]]\nbais = [0]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: unknown key [accel].bais (allowed: axes, scale, bias, nonlinearity)"),
    ("[accel]\nscale = [1]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: missing required key [accel].axes"),
    ("[accel]\naxes = [[1,0]]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: [accel].axes: expected a non-empty list of [ex, ey, ez] unit vectors "
     "(finite numbers)"),
    ("[accel]\naxes = [[1,0,0]]\n[gyro]\naxes = [[1,0,0], [0.5,0.5,0]]\n",
     "calibration.toml: [gyro].axes[2] = [0.5, 0.5, 0.0]: not a unit vector (norm 0.707107)"),
    ("[accel]\naxes = [[1,0,0]]\nscale = [1, 1]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: [accel].scale has 2 entries, [accel].axes has 1"),
    ("[accel]\naxes = [[1,0,0]]\nbias = ['x']\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: [accel].bias: expected a list of finite numbers"),
    ("[accel]\naxes = [[1,0,0]]\nscale = [-1.0]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: [accel].scale[1] = -1.0: must be positive (output per input unit)"),
    ("[accel]\naxes = [[1,0,0]]\nnonlinearity = [nan]\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: [accel].nonlinearity: expected a list of finite numbers"),
    ("accel = 1\n[gyro]\naxes = [[1,0,0]]\n",
     "calibration.toml: accel = ...: expected a table [accel]"),
    ("[accel\n", "calibration.toml: TOML syntax error: Expected ']' at the end of a table "
     "declaration (at line 1, column 7)"),
])
def test_each_error(tmp_path, text, message):
    path = tmp_path / "calibration.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        read_calibration(path)
    assert info.value.messages == [message]


def test_missing_file(tmp_path):
    with pytest.raises(InputError) as info:
        read_calibration(tmp_path / "nope.toml")
    assert info.value.messages == [f"{tmp_path / 'nope.toml'}: cannot read (No such file or "
                                   "directory)"]


def test_block_shapes_are_checked():
    with pytest.raises(ValueError, match="axes must have shape"):
        SensorBlockCalibration(np.zeros((3, 2)), np.ones(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="bias must have shape"):
        SensorBlockCalibration(np.eye(3), np.ones(3), np.zeros(2), np.zeros(3))
