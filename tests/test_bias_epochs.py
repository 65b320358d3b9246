"""Bias epochs (pipeline/joint/graph.bias_epochs): fixed length on straight runs, ended early in
turns, where the gyro scale and misalignment terms act through each epoch's mean rate; and the
gyro error terms themselves (factors/bias_model) against the rate they scale."""

import numpy as np

from vgrav.factors.bias_model import TRIAD_ERROR_INDEX, error_matrix, physical_bias
from vgrav.pipeline.joint.graph import bias_epochs


def test_straight_runs_keep_the_fixed_epochs():
    t = np.arange(0.0, 601.0, 1.0)
    index, t_bias = bias_epochs(t, 60.0)
    assert t_bias.size == 10
    again, t_again = bias_epochs(t, 60.0, turn_angle=np.zeros(t.size - 1),
                                 max_turn=np.deg2rad(5.0))
    np.testing.assert_array_equal(again, index)
    np.testing.assert_allclose(t_again, t_bias)


def test_a_turn_is_cut_into_epochs_of_at_most_the_turn_angle():
    """A 180 degree turn at 3 deg/s from t = 300 s: 60 s epochs before and after it, epochs of
    at most 5 degrees during it, to one keyframe interval (3 deg here): an epoch is a run of
    whole intervals."""
    t = np.arange(0.0, 901.0, 1.0)
    t_mid = 0.5 * (t[:-1] + t[1:])
    turning = (t_mid >= 300.0) & (t_mid < 360.0)
    angle = np.where(turning, np.deg2rad(3.0), 0.0)
    index, t_bias = bias_epochs(t, 60.0, turn_angle=angle, max_turn=np.deg2rad(5.0))
    in_turn = np.unique(index[turning])
    turned = np.array([np.rad2deg(angle[index == j].sum()) for j in in_turn])
    assert in_turn.size >= 30 and np.all(turned <= 5.0 + 3.0 + 1e-9)
    assert np.mean(turned) < 5.0
    straight = np.unique(index[t_mid < 250.0])
    lengths = np.array([(index == j).sum() for j in straight])
    assert np.all(lengths[:-1] == 60)
    # consecutive, each used, centre times increasing
    assert np.array_equal(np.unique(index), np.arange(t_bias.size))
    assert np.all(np.diff(t_bias) > 0)


def test_physical_gyro_bias_removes_the_scaled_rate():
    """w_m = (I + E) w + b: the effective bias b + E w_j minus E w_j is b again."""
    rng = np.random.default_rng(3)
    e = rng.normal(size=9) * 1e-4
    mat = error_matrix(e)
    for k, (row, col) in enumerate(TRIAD_ERROR_INDEX):
        assert mat[row, col] == e[k]
    rate = rng.normal(size=(4, 3)) * 0.02
    b = rng.normal(size=(4, 6)) * 1e-6
    eff = b.copy()
    eff[:, 3:] += rate @ mat.T
    np.testing.assert_allclose(physical_bias(eff, None, np.zeros(9), rate, e), b, atol=1e-18)


def test_physical_accel_bias_removes_the_scaled_and_misaligned_force():
    """f_m = (I + E) f + b: a vertical axis tilted towards y reads E_zy f_y (a rolled vehicle)."""
    rng = np.random.default_rng(4)
    e = rng.normal(size=9) * 1e-4
    roll = np.deg2rad(2.0)
    force = np.array([[0.0, 0.0, -9.81], [0.0, 9.81 * np.sin(roll), -9.81 * np.cos(roll)]])
    b = rng.normal(size=(2, 6)) * 1e-5
    eff = b.copy()
    eff[:, :3] += force @ error_matrix(e).T
    np.testing.assert_allclose(physical_bias(eff, force, e), b, atol=1e-18)
    # the vertical row of the rolled epoch carries E_zy f_y (index 8: (2, 1)) and E_zz f_z
    assert TRIAD_ERROR_INDEX[8] == (2, 1)
    expected = e[8] * force[1, 1] + e[2] * force[1, 2]
    np.testing.assert_allclose(eff[1, 2] - b[1, 2], expected, rtol=1e-12)
