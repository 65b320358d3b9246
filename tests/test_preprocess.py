"""End-to-end test of vgrav.pipeline.preprocess on a synthetic survey folder with truth.

The mission: 300 s at rest at the surface (a gravity tie, GNSS fixes), then a smooth start and
dive to 50 m and a straight 1200 s run. IMU data are exact (100 Hz), DVL (5 Hz), depth (10 Hz)
and GNSS (1 Hz) carry white noise, spikes, a DVL dropout and one GNSS outlier.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from scipy.spatial.transform import Rotation

from vgrav.factors.earth.ellipsoids import MGAL, get_ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix, geodetic_to_ecef
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.earth.rotations import rot_e_ned, rot_nb_from_euler
from vgrav.factors.earth.tides import longman_tide
from vgrav.pipeline.preprocess.imu_resample import resample_increments
from vgrav.pipeline.preprocess.prepare import prepare
from vgrav.pipeline.preprocess.prepared import PreprocessConfig
from vgrav.surveys.calibration_file import Calibration, SensorBlockCalibration, write_calibration
from vgrav.surveys.errors import InputError
from vgrav.surveys.reader import load_survey

ELL = get_ellipsoid("PZ-90.11")
W_IE = np.array([0.0, 0.0, ELL.omega])
T_REST, T_RAMP, T_DIVE, T_END = 300.0, 100.0, 200.0, 1500.0
SPEED, DEPTH0, DEPTH1 = 1.5, 0.5, 50.0
LAT0, LON0 = 44.6, 33.5
COURSE = 60.0
ROT_BD = rot_nb_from_euler(0.0, 0.0, 45.0)
LEVER_DVL = np.array([1.0, 0.0, 0.3])
LEVER_DEPTH = np.array([0.5, 0.0, 0.1])
LEVER_GNSS = np.array([-0.5, 0.0, -0.6])


def _step(x):
    """Quintic smoothstep p, its derivatives p', p'' and its integral P on [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return (10 * x**3 - 15 * x**4 + 6 * x**5, 30 * x**2 - 60 * x**3 + 30 * x**4,
            60 * x - 180 * x**2 + 120 * x**3, 2.5 * x**4 - 3 * x**5 + x**6)


class Mission:
    r0 = geodetic_to_ecef(LAT0, LON0, -DEPTH0, ELL)
    rot_en0 = enu_to_ecef_matrix(LAT0, LON0)
    e_h = rot_en0 @ np.array([np.sin(np.radians(COURSE)), np.cos(np.radians(COURSE)), 0.0])
    e_d = -rot_en0[:, 2]

    @classmethod
    def kinematics(cls, t):
        t = np.asarray(t, dtype=float)
        x = (t - T_REST) / T_RAMP
        p, dp, _, big_p = _step(x)
        s = np.where(x <= 1, SPEED * T_RAMP * big_p, SPEED * (T_RAMP / 2 + t - T_REST - T_RAMP))
        s_dot = SPEED * p
        s_ddot = np.where((x > 0) & (x < 1), SPEED * dp / T_RAMP, 0.0)
        y = (t - T_REST) / T_DIVE
        q, dq, ddq, _ = _step(y)
        dz = DEPTH1 - DEPTH0
        d = dz * q
        d_dot = dz * dq / T_DIVE
        d_ddot = np.where((y > 0) & (y < 1), dz * ddq / T_DIVE**2, 0.0)
        pos = cls.r0 + np.outer(s, cls.e_h) + np.outer(d, cls.e_d)
        vel = np.outer(s_dot, cls.e_h) + np.outer(d_dot, cls.e_d)
        acc = np.outer(s_ddot, cls.e_h) + np.outer(d_ddot, cls.e_d)
        return pos, vel, acc

    @classmethod
    def rot_eb(cls, t):
        pos, _, _ = cls.kinematics(t)
        lat, lon, _ = ecef_to_geodetic(pos, ELL)
        return rot_e_ned(lat, lon) @ rot_nb_from_euler(1.0, -2.0, COURSE)

    @classmethod
    def f_b(cls, tt, rot=None):
        pos, vel, acc = cls.kinematics(tt)
        f_e = acc + 2 * np.cross(W_IE, vel) - normal_gravity_ecef(pos, ELL)
        return np.einsum("nji,nj->ni", cls.rot_eb(tt) if rot is None else rot, f_e)

    @classmethod
    def imu(cls, t):
        """Increments over (t[i-1], t[i]]: rotation vectors and Simpson-integrated dv."""
        rot = cls.rot_eb(t)
        r_ib = Rotation.from_rotvec(np.outer(ELL.omega * t, [0, 0, 1.0])) * Rotation.from_matrix(
            rot)
        dth = (r_ib[:-1].inv() * r_ib[1:]).as_rotvec()
        f = cls.f_b(t, rot)
        fm = cls.f_b(0.5 * (t[1:] + t[:-1]))
        dv = (f[:-1] + 4 * fm + f[1:]) * (np.diff(t) / 6)[:, None]
        return np.vstack([np.zeros(3), dth]), np.vstack([np.zeros(3), dv])

    @classmethod
    def rate_eb_b(cls, t, d=0.01):
        r = Rotation.from_rotvec(np.outer(ELL.omega * np.r_[t - d, t + d], [0, 0, 1.0])) \
            * Rotation.from_matrix(cls.rot_eb(np.r_[t - d, t + d]))
        n = len(t)
        return ((r[:n].inv() * r[n:]).as_rotvec() / (2 * d)
                - np.einsum("nji,j->ni", cls.rot_eb(t), W_IE))


@functools.lru_cache(maxsize=1)
def _data(seed=21):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T_END + 1e-9, 0.01)
    dth, dv = Mission.imu(t)
    t_dvl = np.arange(0.0, T_END, 0.2)
    _, vel, _ = Mission.kinematics(t_dvl)
    rot = Mission.rot_eb(t_dvl)
    v_b = np.einsum("nji,nj->ni", rot, vel) + np.cross(Mission.rate_eb_b(t_dvl), LEVER_DVL)
    v_d = v_b @ ROT_BD + rng.normal(0, 0.003, (len(t_dvl), 3))
    valid = ~((t_dvl > 900.0) & (t_dvl < 960.0))
    v_d[[3100, 5000]] += [0.3, -0.2, 0.1]
    v_d[~valid] = np.nan
    t_dep = np.arange(0.0, T_END, 0.1)
    pos, _, _ = Mission.kinematics(t_dep)
    port = pos + np.einsum("nij,j->ni", Mission.rot_eb(t_dep), LEVER_DEPTH)
    h_port = ecef_to_geodetic(port, ELL)[2]
    depth = -h_port + rng.normal(0, 0.01, len(t_dep))
    depth[[5000, 9000, 12000]] += [1.0, -0.8, 2.0]
    t_fix = np.arange(5.0, T_REST - 5.0, 1.0)
    pos_f, _, _ = Mission.kinematics(t_fix)
    ant = pos_f + np.einsum("nij,j->ni", Mission.rot_eb(t_fix), LEVER_GNSS)
    lat_a, lon_a, _ = ecef_to_geodetic(ant, ELL)
    enu = rng.normal(0, 1, (len(t_fix), 3)) * [2.0, 2.0, 4.0]
    enu[100] += [500.0, 0.0, 0.0]  # a gross outlier
    ant = ant + np.einsum("nij,nj->ni", enu_to_ecef_matrix(lat_a, lon_a), enu)
    lat_f, lon_f, h_f = ecef_to_geodetic(ant, ELL)
    return {"t": t, "dth": dth, "dv": dv, "t_dvl": t_dvl, "v_d": v_d, "valid": valid,
            "t_dep": t_dep, "depth": depth, "h_port": h_port, "t_fix": t_fix, "lat_f": lat_f,
            "lon_f": lon_f, "h_f": h_f}


def _toml(kind="increments", tie=True, imu_file="imu.parquet"):
    doc = {
        "survey": {"name": "synthetic", "time_origin": "2026-06-01T00:00:00Z",
                   "ellipsoid": "PZ-90.11"},
        "imu": {"file": imu_file, "kind": kind, "gyro_arw": 0.002, "gyro_bias_sigma": 0.01,
                "gyro_bias_instability": 0.003, "gyro_bias_time": 3600.0, "accel_vrw": 0.5,
                "accel_bias_sigma": 100.0, "accel_bias_instability": 10.0,
                "accel_bias_time": 3600.0, "accel_scale_sigma": 50.0},
        "depth": {"lever_arm": LEVER_DEPTH.tolist(), "sigma": 0.01},
        "dvl": {"lever_arm": LEVER_DVL.tolist(), "rotation": [0.0, 0.0, 45.0], "sigma": 0.003,
                "scale_sigma": 0.002},
        "gnss": {"lever_arm": LEVER_GNSS.tolist()},
    }
    if tie:
        lat, lon, h = ecef_to_geodetic(Mission.r0, ELL)
        doc["gravity_tie"] = [{"t_start": 0.0, "t_end": T_REST, "gravity": 980500.0,
                               "sigma": 0.05, "lat": float(lat), "lon": float(lon),
                               "h": float(h)}]
    return doc


def _write(folder: Path, *, kind="increments", tie=True, gnss=True, calibration=None):
    d = _data()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "survey.toml").write_bytes(tomli_w.dumps(_toml(kind, tie)).encode())
    t = d["t"]
    if kind == "increments":
        cols = {"t": t, **{f"dtheta_{a}": d["dth"][:, i] for i, a in enumerate("xyz")},
                **{f"dvel_{a}": d["dv"][:, i] for i, a in enumerate("xyz")}}
    elif kind == "redundant":
        gyro, accel = calibration(d["dth"], d["dv"])
        cols = {"t": t, **{f"gyro_{i + 1}": gyro[:, i] for i in range(gyro.shape[1])},
                **{f"accel_{i + 1}": accel[:, i] for i in range(accel.shape[1])}}
    else:
        dt = np.r_[1.0, np.diff(t)][:, None]
        gyro, accel = d["dth"] / dt, d["dv"] / dt
        if calibration is not None:
            gyro, accel = calibration(gyro, accel)
        cols = {"t": t, **{f"gyro_{a}": gyro[:, i] for i, a in enumerate("xyz")},
                **{f"accel_{a}": accel[:, i] for i, a in enumerate("xyz")}}
    pd.DataFrame(cols).to_parquet(folder / "imu.parquet")
    pd.DataFrame({"t": d["t_dep"], "depth": d["depth"]}).to_csv(folder / "depth.csv",
                                                                index=False)
    pd.DataFrame({"t": d["t_dvl"], "vx": d["v_d"][:, 0], "vy": d["v_d"][:, 1],
                  "vz": d["v_d"][:, 2], "valid": d["valid"].astype(int)}).to_csv(
        folder / "dvl.csv", index=False)
    n = len(d["t_fix"]) if gnss else 0
    pd.DataFrame({"t": d["t_fix"][:n], "lat": d["lat_f"][:n], "lon": d["lon_f"][:n],
                  "h": d["h_f"][:n], "sigma_east": np.full(n, 2.0),
                  "sigma_north": np.full(n, 2.0), "sigma_up": np.full(n, 4.0)}).to_csv(
        folder / "gnss.csv", index=False)
    return folder


@functools.lru_cache(maxsize=4)
def _prepared(tmp: str, **kw):
    folder = _write(Path(tmp) / "_".join(f"{k}{v}" for k, v in kw.items()), **kw)
    return prepare(load_survey(folder))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return _prepared(str(tmp_path_factory.mktemp("survey")))


def _errors(p):
    tk = p.t_key
    pos, vel, _ = Mission.kinematics(tk)
    lat, lon, _ = ecef_to_geodetic(p.trajectory.pos_e, ELL)
    enu = np.einsum("nji,nj->ni", enu_to_ecef_matrix(lat, lon), p.trajectory.pos_e - pos)
    att = (Rotation.from_matrix(p.trajectory.rot_eb).inv()
           * Rotation.from_matrix(Mission.rot_eb(tk))).magnitude()
    return enu, p.trajectory.vel_e - vel, att


def test_imu_stage(base):
    p = base
    assert p.imu_factor == 10 and len(p.imu_gaps) == 0
    np.testing.assert_allclose(np.diff(p.t_key), PreprocessConfig().keyframe_interval, atol=1e-9)
    assert p.t_key[0] == 0.0 and p.t_key[-1] == pytest.approx(T_END)
    # Each resampled interval lies in its keyframe interval.
    k = p.sample_interval
    assert np.all(p.t_key[k] <= p.imu.t_start + 1e-9)
    assert np.all(p.imu.t_end <= p.t_key[k + 1] + 1e-9)


def test_alignment_and_stationary(base):
    p = base
    assert p.alignment_period == (0.0, T_REST)
    assert list(p.stationary.source)[:1] == ["gravity_tie"]
    # The IMU finds the rest too (DVL speed ~0 there).
    imu_rows = p.stationary[p.stationary.source == "imu"]
    assert len(imu_rows) == 1 and imu_rows.t_start.iloc[0] == 0.0
    assert imu_rows.t_end.iloc[0] == pytest.approx(T_REST, abs=10.0)
    a = p.alignment
    assert a.roll == pytest.approx(1.0, abs=1e-6)
    assert a.pitch == pytest.approx(-2.0, abs=1e-6)
    assert a.heading == pytest.approx(COURSE, abs=1e-5)
    assert 0.03 < a.sigma_heading < 0.1  # 0.01 deg/h over 300 s at 44.6 N


def test_trajectory_against_truth(base):
    enu, vel, att = _errors(base)
    assert att.max() < 1e-6  # rad
    assert np.abs(enu[:, :2]).max() < 0.5  # m after 1200 s of DVL dead reckoning
    assert np.abs(enu[:, 2]).max() < 0.05  # m: from the depth sensor
    assert np.sqrt(np.mean(vel**2)) < 0.002
    assert np.abs(vel).max() < 0.01
    src = base.trajectory.vel_source
    assert set(src[base.t_key < T_REST - 5]) == {"static"}
    assert set(src[(base.t_key > 905) & (base.t_key < 955)]) == {"imu"}
    np.testing.assert_allclose(base.dvl_dropouts, [[900.0, 960.0]], atol=1e-6)


def test_aiding_rows(base):
    d = _data()
    dep = base.depth
    assert dep.n_rejected >= 3  # the three spikes (plus rare 5-sigma noise)
    truth = np.interp(dep.t, d["t_dep"], d["h_port"])
    z = (dep.data["h_measured"] - truth) / dep.data["sigma"]
    assert np.sqrt(np.mean(z**2)) < 1.5
    dvl = base.dvl
    assert dvl.n_rejected >= 2
    assert not np.any((dvl.t > 901) & (dvl.t < 959))  # the dropout has no rows
    _, vel, _ = Mission.kinematics(dvl.t)
    v_b = np.einsum("nji,nj->ni", Mission.rot_eb(dvl.t), vel) + np.cross(
        Mission.rate_eb_b(dvl.t), LEVER_DVL)
    err = dvl.data["vel_d"] - v_b @ ROT_BD
    # Bins average 10 pings linearly: the velocity's curvature in the start ramp adds < 1 mm/s.
    assert np.sqrt(np.mean((err / dvl.data["sigma"]) ** 2)) < 1.5
    np.testing.assert_allclose(dvl.data["rate_eb_b"], Mission.rate_eb_b(dvl.t), atol=1e-9)
    g = base.gnss
    assert base.gnss_screen.n_rejected == 1 and not base.gnss_screen.accepted[100]
    assert len(g.t) == len(d["t_fix"]) - 1
    assert np.all(np.abs(g.dt) <= 1.0 + 1e-9)


def test_lines_and_tide(base):
    lines = base.lines
    assert base.lines_source == "detected"
    assert list(lines.kind) == ["surface", "transit", "tack"]
    tack = lines.iloc[-1]
    assert tack.line_id == "T01" and tack.t_start < T_REST + T_DIVE + 60
    assert set(base.key_line) <= set(lines.line_id)
    lat, lon, h = ecef_to_geodetic(base.trajectory.pos_e[10], ELL)
    utc = np.datetime64("2026-06-01T00:00:00", "ns") + np.timedelta64(int(base.t_key[10] * 1e9),
                                                                      "ns")
    assert base.tide_up_key[10] == pytest.approx(float(longman_tide(utc, lat, lon, h)),
                                                 rel=1e-9)
    assert np.abs(base.tide_up_interval).max() < 0.35 * MGAL
    assert len(base.tide_up_interval) == len(base.t_key) - 1


def test_log_says_why(base):
    text = "\n".join(base.log)
    for phrase in ("combined 10 to 1", "declared by a [[gravity_tie]]", "spike(s) rejected",
                   "gross outlier(s) rejected", "lines.csv absent", "alignment on 0.0..300.0 s",
                   "Longman"):
        assert phrase in text, phrase


def test_gnss_anchor_and_imu_stationary(tmp_path):
    # No gravity tie: the anchor is the first surfacing's median fix, the alignment period is
    # found by the IMU (with the DVL at rest).
    folder = _write(tmp_path / "notie", tie=False)
    p = prepare(load_survey(folder), PreprocessConfig(keyframe_interval=4.0, tide=False))
    np.testing.assert_allclose(np.diff(p.t_key), 4.0, atol=1e-9)
    assert np.all(p.tide_up_key == 0.0)
    assert list(p.stationary.source) == ["imu"]
    assert p.alignment_period[0] == 0.0
    enu, _, att = _errors(p)
    # The detected period ends at a 10 s window boundary and may take in the first seconds of
    # the (very gentle) start: a few microradians of tilt.
    assert p.alignment_period[1] == pytest.approx(T_REST, abs=10.0)
    assert att.max() < 2e-5
    assert np.abs(enu[:, :2]).max() < 1.0  # 294 fixes of 2 m: the anchor is good to ~0.2 m
    assert "median of the first surfacing" in "\n".join(p.log)


def test_rates_with_calibration(tmp_path, base):
    """Rates distorted by a triad calibration (misaligned axes, scale, bias) are undone."""
    rng = np.random.default_rng(2)
    blocks = {}
    for name, bias in (("gyro", 1e-5), ("accel", 2e-3)):
        axes = np.eye(3) + rng.normal(0, 1e-3, (3, 3))
        axes /= np.linalg.norm(axes, axis=1)[:, None]
        blocks[name] = SensorBlockCalibration(axes=axes, scale=1 + rng.normal(0, 1e-3, 3),
                                              bias=rng.normal(0, bias, 3),
                                              nonlinearity=np.zeros(3))

    def distort(gyro, accel):  # u = K (e . x + b)
        out = []
        for name, x in (("gyro", gyro), ("accel", accel)):
            b = blocks[name]
            out.append(b.scale * (x @ b.axes.T + b.bias))
        return out

    folder = _write(tmp_path / "rates", kind="rates", calibration=distort)
    write_calibration(folder / "calibration.toml", Calibration(**blocks))
    p = prepare(load_survey(folder))
    np.testing.assert_allclose(p.imu.dvel_b, base.imu.dvel_b, atol=1e-12)
    np.testing.assert_allclose(p.imu.dtheta_b, base.imu.dtheta_b, atol=1e-14)
    assert "calibration.toml applied" in "\n".join(p.log)


def test_no_absolute_position_is_an_input_error(tmp_path):
    folder = _write(tmp_path / "nopos", tie=False, gnss=False)
    with pytest.raises(InputError, match="no absolute position"):
        prepare(load_survey(folder))


def test_resampled_equals_direct(base):
    d = _data()
    r = resample_increments(d["t"], d["dth"], d["dv"], factor=10)
    np.testing.assert_allclose(base.imu.dvel_b, r.dvel_b, atol=1e-13)


def test_redundant_block(tmp_path, base):
    """Six gyros and six accelerometers on the 54.7 deg cone, with scale, bias and noise."""
    from vgrav.surveys.fixture_model import cone_axes

    rng = np.random.default_rng(6)
    blocks = {}
    for name, bias in (("gyro", 1e-6), ("accel", 1e-3)):
        axes = cone_axes(6)
        blocks[name] = SensorBlockCalibration(axes=axes, scale=1 + rng.normal(0, 1e-4, 6),
                                              bias=rng.normal(0, bias, 6),
                                              nonlinearity=np.zeros(6))
    noise = {"gyro": 1e-9, "accel": 1e-7}  # per 10 ms sample, rad and m/s

    def sensors(dth, dv):  # u_i = K_i (e_i . x + b_i dt) + noise, row 0 only marks the start
        dt = np.r_[0.0, np.full(len(dth) - 1, 0.01)][:, None]
        out = []
        for name, x in (("gyro", dth), ("accel", dv)):
            b = blocks[name]
            u = b.scale * (x @ b.axes.T + b.bias * dt) + rng.normal(0, noise[name], (len(x), 6))
            u[0] = 0.0
            out.append(u)
        return out

    folder = _write(tmp_path / "red", kind="redundant", calibration=sensors)
    write_calibration(folder / "calibration.toml", Calibration(**blocks))
    p = prepare(load_survey(folder))
    assert set(p.redundant) == {"gyro", "accel"}
    assert not p.redundant["gyro"].events and not p.redundant["accel"].events
    # Least squares over six sensors: the 10 Hz increments agree with the exact ones to the
    # combined noise (sqrt(10 samples) * noise / sqrt(2)).
    assert np.abs(p.imu.dtheta_b - base.imu.dtheta_b).max() < 1e-8
    assert np.abs(p.imu.dvel_b - base.imu.dvel_b).max() < 1e-6
    assert "6 gyro sensors combined" in "\n".join(p.log)


def test_alignment_falls_back_to_a_quiet_period(tmp_path, caplog):
    # A DVL speed limit no window meets: no period counts as "at rest"; the quiet period found
    # by the IMU alone is used, with a warning.
    from vgrav.pipeline.preprocess.alignment import StationaryOptions

    folder = _write(tmp_path / "quiet", tie=False)
    cfg = PreprocessConfig(stationary=StationaryOptions(speed_max=-1.0))
    with caplog.at_level("WARNING", logger="vgrav.pipeline.preprocess.prepare"):
        p = prepare(load_survey(folder), cfg)
    assert len(p.stationary) == 0
    assert p.alignment_period[0] == 0.0
    # The quiet period runs on into the (gently accelerating) motion: a coarser heading.
    assert p.alignment.heading == pytest.approx(COURSE, abs=0.5)
    assert any("no period at rest found" in r.message for r in caplog.records)
    # Below the Earth rate nothing is quiet.
    cfg = PreprocessConfig(stationary=StationaryOptions(speed_max=-1.0, gyro_mean_max=1e-6))
    with pytest.raises(InputError, match="no stationary or quiet period"):
        prepare(load_survey(folder), cfg)
