"""The reduced-model bound (benchmarks/bench_bound.py) on cases with a hand-computed answer, and
its deflection-level behaviour on the bundled demo plan (not the full benchmark run)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_bound as bb  # noqa: E402


def _plan(points: np.ndarray, dt: float = 10.0) -> bb.Plan:
    """A hand-made plan: one step per point, heading north, no ties."""
    n = points.shape[0]
    zeros = np.zeros((n, 2, 2))
    rot = np.tile(np.eye(2), (n, 1, 1))
    return bb.Plan(dt, (np.arange(n) + 0.5) * dt, points, rot, zeros, zeros, zeros,
                   np.ones(n, bool), [], np.zeros(n), np.zeros(n), np.array(["tack"] * n),
                   points, np.zeros(n), n * dt / 3600.0, 0.0)


#: a sensor with white accelerometer noise only (no bias, no gyro error)
_WHITE = dict(accel_bias_sigma=0.0, accel_bias_drift=0.0, accel_bias_random_walk=0.0,
              accel_bias_instability=0.0, accel_scale_sigma=0.0, accel_misalignment_sigma=0.0,
              gyro_arw=0.0, gyro_bias_sigma=0.0, gyro_bias_drift=0.0, gyro_bias_random_walk=0.0,
              gyro_bias_instability=0.0, gyro_misalignment_sigma=0.0)


def test_self_test_closed_forms():
    for name, got, want in bb.self_test():
        assert math.isclose(got, want, rel_tol=2e-3, abs_tol=1e-12), name


def test_one_layer_dg_posterior_against_hand_gls():
    """Two dg steps at one point over one layer, white noise only, a dg level with a Gaussian
    prior: the node's posterior variance is the scalar GLS of the two-point covariances
    (dg-dg covariance A H / R^3, H the sum of the heights above the layer)."""
    d, amp, vrw, dt, lev = 120.0, 4.0e5, 0.6, 10.0, 3.0
    lay = bb.Layer(-d, amp)
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    q = np.array([[150.0, -80.0, -30.0]])
    sen = bb.Sensors(accel_vrw=vrw, **_WHITE)
    obs = bb.observations(_plan(p, dt), sen, horizontal=False, level_sigma=(lev, 0.0),
                          tilt_sigma=0.0)
    assert obs.names == ["level dg"]
    post, prior = bb.posterior(obs, [lay], q)

    def c(a, b):
        h = (a[2] + d) + (b[2] + d)
        r = math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + h * h)
        return amp * h / r ** 3

    c_pp, c_qq, c_qp = c(p[0], p[0]), c(q[0], q[0]), c(q[0], p[0])
    assert c_pp == pytest.approx(amp / (2 * d) ** 2)
    noise = vrw ** 2 / dt
    # two equal observations = their mean with half the white variance
    expected = (c_qq + lev ** 2) - (c_qp + lev ** 2) ** 2 / (c_pp + lev ** 2 + noise / 2)
    assert post[0, 0] == pytest.approx(expected, rel=1e-9)
    assert prior[0, 0] == pytest.approx(c_qq + lev ** 2, rel=1e-12)
    # xi straight below an xi observation: C = A / (2 H^2) / g^2 (H = R), no coupling to dg
    obs_h = bb.observations(_plan(p[:1], dt), sen, vertical=False, level_sigma=(lev, 0.0),
                            tilt_sigma=0.0)
    below = np.array([[0.0, 0.0, -50.0]])
    post_h, _ = bb.posterior(obs_h, [lay], below)
    g2 = bb.G_ARCSEC ** 2
    hh = (0.0 + d) + (-50.0 + d)
    c_n = amp / (2 * (2 * (-50.0 + d)) ** 2) / g2
    c_o = amp / (2 * (2 * d) ** 2) / g2
    c_x = amp / (2 * hh ** 2) / g2
    # isotropy: each horizontal component carries half the vertical variance
    assert c_o * g2 == pytest.approx(c_pp / 2)
    noise_h = vrw ** 2 / dt / g2
    assert post_h[1, 1] == pytest.approx(c_n - c_x ** 2 / (c_o + noise_h), rel=1e-9)


@pytest.fixture(scope="module")
def demo_bound():
    with bb._one_blas_thread():
        return bb.scenario_bound("demo", seeds=(1,), draws=200, log=lambda *_: None)


def test_withheld_tie_deflections_lose_the_level(demo_bound):
    rows = {v["key"]: v for v in demo_bound["variants"]}
    assert set(rows) >= {"bundled", "deflections", "dg_only", "horizontal_only", "scaled"}
    given, withheld = rows["bundled"]["covered"], rows["deflections"]["covered"]
    prior = rows["bundled"]["prior"]
    for c in ("xi", "eta"):
        # two ties with 1" deflections: the level to about 1 / sqrt(2)
        assert given[c]["level"] < 1.0
        # without them the level is the prior's: not determined by the data
        assert withheld[c]["level"] > 5.0 * given[c]["level"]
        assert withheld[c]["level"] == pytest.approx(prior[c]["level"], rel=0.05)
        # the relative pattern does not depend on the ties' deflections
        assert withheld[c]["relative"] == pytest.approx(given[c]["relative"], rel=0.2)
    # the data determine dg far below its prior; the tables render every variant
    assert given["dg"]["rms"] < 0.2 * prior["dg"]["rms"]
    text = bb.docs_text([demo_bound], "python benchmarks/bench_bound.py", 1.0, None, None)
    assert text.startswith(bb.SECTION)
    assert "tie deflections withheld" in text and "| demo |" in bb.source_table([demo_bound])


def test_the_estimator_on_the_true_field_achieves_its_deflection_level_sigma(demo_bound):
    """The Monte Carlo of the reduced estimator: where the level comes from the ties'
    deflections (1"), its rms level error over 200 draws equals its claimed level sigma (MC
    error about 5 %), and the table says so."""
    real = demo_bound["variants"][0]["realised"]
    for c in ("xi", "eta"):
        assert real[c]["draws"] == 200
        assert 0.85 < real[c]["level_rms"] / real[c]["level_sigma"] < 1.15
        assert 0.85 < real[c]["z_pooled"] < 1.15
        assert 0.0 <= real[c]["z_in_survey_band"] <= 1.0
    assert "| demo | xi (\") |" in bb.realised_table([demo_bound])


def test_true_vertical_error_reads_the_simulated_sensor(tmp_path):
    """FRD axes: the up specific force reads scale_z g - b_z, so dg reads (scale_z - 1) g - b_z
    too high; step averages over +-dt/2."""
    import pandas as pd

    t = np.arange(0.0, 100.0, 1.0)
    b = 1e-5 * (2.0 + 0.1 * t)                      # 2 mGal + 0.1 mGal/s, in m/s^2
    (tmp_path / "truth").mkdir()
    pd.DataFrame({"t": t, "accel_bias_z": b, "accel_scale_z": 1.0 + 3e-6}).to_csv(
        tmp_path / "truth" / "sensors.csv", index=False)
    got = bb.true_vertical_error(tmp_path, np.array([20.0, 50.0]), 10.0)
    scale = 3e-6 * bb.G0 / 1e-5
    # the mean of 15..24 s and of 45..54 s: the bias at 19.5 and 49.5 s
    np.testing.assert_allclose(got, scale - (2.0 + 0.1 * np.array([19.5, 49.5])), rtol=1e-9)
