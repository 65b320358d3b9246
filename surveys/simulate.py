"""Simulate a survey: write a survey folder (SURVEY_FORMAT.md) with exact truth from a scenario.

:func:`simulate` plans the mission (:mod:`~vgrav.surveys.trajectory`), builds the true field
(:mod:`~vgrav.surveys.truth_field`), synthesises the IMU exactly
(:mod:`~vgrav.surveys.imu_synthesis`), applies the sensor error models
(:mod:`~vgrav.surveys.sensor_models`) and writes, atomically (a temporary folder moved into
place when complete):

    survey.toml, imu.parquet | imu.csv, depth.csv, dvl.csv, gnss.csv, lines.csv,
    calibration.toml (redundant IMU), ssh.csv ([sea] ssh_file = "series"), reference.csv
    ([reference_field]), truth/trajectory.csv, truth/track_field.csv, truth/map.csv,
    truth/sensors.csv, truth/sea_surface.csv and truth/tidal_gravity.csv (a moving sea or an
    Earth tide)

Randomness: one :class:`numpy.random.SeedSequence` per run, spawned into independent streams
(motion, field, gyros, accelerometers, depth, DVL, GNSS, ties, and for the later options sea,
ssh.csv error, depth systematic errors, reference field) so that changing one sensor's settings
leaves the others' noise unchanged, and a scenario that uses none of the later options gives
the same folder as before they existed. The same scenario and seed give byte-identical
folders.

Gravity used by the IMU synthesis: the exact normal gravity and water-layer term at every
sample, plus the buried bodies' field evaluated exactly every ``[output] field_step`` seconds
along the track and interpolated by a cubic spline in time (error bound in docs/scenarios.md:
below 1e-5 mGal for the default step; measured in the tests).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vgrav.factors.earth.ellipsoids import MGAL
from vgrav.factors.earth.geodesy import ecef_to_geodetic, geodetic_to_ecef, product_crs
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.surveys import columns as C
from vgrav.surveys.atomic import atomic_dir
from vgrav.surveys.errors import InputError
from vgrav.surveys.imu_synthesis import synthesize
from vgrav.surveys.reference_model import reference_table
from vgrav.surveys.scenario import Scenario, resolve_scenario
from vgrav.surveys.sea_level import SeaLevel, evaluate_cosines, smooth_process
from vgrav.surveys.sensor_models import (
    depth_errors,
    depth_readings,
    dvl_readings,
    gnss_readings,
    imu_block,
    measure_block,
)
from vgrav.surveys.tidal_gravity import TidalGravity
from vgrav.surveys.trajectory import Trajectory, build_trajectory
from vgrav.surveys.truth_field import TruthField

__all__ = ["SimulationResult", "simulate", "declared_imu", "random_streams", "DECLARED_FLOORS",
           "STREAMS"]

#: Order of the spawned random streams (do not reorder: it would change every survey; new
#: streams go at the end, so that the existing ones keep their draws).
STREAMS = ("motion", "field", "gyro", "accel", "depth", "dvl", "gnss", "ties", "sea",
           "sea_file", "depth_errors", "reference")
#: File names of the optional inputs the simulator writes.
SSH_FILE = "ssh.csv"
REFERENCE_FILE = "reference.csv"

#: survey.toml requires positive noise figures; error-free sensors are declared with these.
DECLARED_FLOORS = {
    "gyro_arw": 1e-5, "gyro_bias_sigma": 1e-5, "gyro_bias_instability": 1e-5,
    "accel_vrw": 1e-3, "accel_bias_sigma": 1e-3, "accel_bias_instability": 1e-3,
    "gyro_bias_drift": 1e-6, "accel_bias_drift": 1e-3,
    "accel_scale_sigma": 1e-3, "depth_sigma": 1e-4, "dvl_sigma": 1e-5, "dvl_scale_sigma": 1e-6,
    "tie_sigma": 1e-4, "gnss_sigma": 1e-3, "gnss_sigma_v": 1e-4,
}

Progress = Callable[[str, float], None]


@dataclass
class SimulationResult:
    """What :func:`simulate` wrote: the folder, sizes and the time of each stage (s)."""

    path: Path
    duration: float
    imu_rows: int
    seed: int
    reference_depth: float
    timings: dict[str, float] = field(default_factory=dict)


def random_streams(seed: int) -> dict[str, np.random.Generator]:
    """The simulator's independent random streams of ``seed``, by name (:data:`STREAMS`)."""
    seqs = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {k: np.random.default_rng(v) for k, v in zip(STREAMS, seqs, strict=True)}


def declared_imu(sc: Scenario) -> dict[str, float]:
    """The survey.toml ``[imu]`` noise figures for a scenario.

    The simulator's bias model (initial + Gauss-Markov + random walk + linear drift) is declared
    term by term: ``*_bias_instability`` / ``*_bias_time`` the Gauss-Markov part,
    ``*_bias_random_walk`` and ``*_bias_drift`` the optional keys docs/survey_folder.md adds to
    SURVEY_FORMAT.md. ``[imu.declared]`` overrides any value; every value is at least its
    :data:`DECLARED_FLOORS` entry.
    """
    s = sc.imu
    out = {
        "gyro_arw": s.gyro_arw,
        "gyro_bias_sigma": s.gyro_bias_sigma,
        "gyro_bias_instability": s.gyro_bias_instability,
        "gyro_bias_time": s.gyro_bias_time,
        "gyro_bias_random_walk": s.gyro_bias_random_walk,
        "gyro_bias_drift": s.gyro_bias_drift,
        "accel_vrw": s.accel_vrw,
        "accel_bias_sigma": s.accel_bias_sigma,
        "accel_bias_instability": s.accel_bias_instability,
        "accel_bias_time": s.accel_bias_time,
        "accel_bias_random_walk": s.accel_bias_random_walk,
        "accel_bias_drift": s.accel_bias_drift,
        "accel_scale_sigma": s.accel_scale_sigma,
    }
    out.update(s.declared)
    for key, floor in DECLARED_FLOORS.items():
        if key in out:
            out[key] = max(out[key], floor)
    return out


def _fmt_table(names, arrays) -> dict:
    return dict(zip(names, arrays, strict=True))


def _write_csv(path: Path, table: dict) -> None:
    """CSV with shortest round-trip float formatting (exact), NaN as empty, \\n line ends.

    Arrow's writer (C++) is ten times faster than pandas' for millions of floats; the header is
    written here so that it is not quoted.
    """
    import pyarrow as pa
    import pyarrow.csv as pcsv

    arrays = []
    for v in table.values():
        v = np.asarray(v)
        arrays.append(pa.array(v, from_pandas=True) if v.dtype.kind == "f" else pa.array(v))
    with open(path, "wb") as f:
        f.write((",".join(table) + "\n").encode())
        pcsv.write_csv(pa.Table.from_arrays(arrays, names=list(table)), f,
                       pcsv.WriteOptions(include_header=False, quoting_style="none"))


def _write_parquet(path: Path, table: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = [pa.array(np.ascontiguousarray(v)) for v in table.values()]
    pq.write_table(pa.Table.from_arrays(arrays, names=list(table)), path,
                   compression="snappy", use_dictionary=False)


def _iso(origin: str) -> str:
    return origin if origin.endswith("Z") else origin.replace("+00:00", "Z")


class _Stages:
    def __init__(self, progress: Progress | None):
        self.progress = progress
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()
        self._name: str | None = None

    def start(self, name: str) -> None:
        self.stop()
        self._name = name
        self._t = time.perf_counter()
        self.update(0.0)

    def update(self, fraction: float) -> None:
        if self.progress is not None and self._name is not None:
            self.progress(self._name, fraction)

    def stop(self) -> None:
        if self._name is not None:
            self.timings[self._name] = time.perf_counter() - self._t
            self.update(1.0)
            self._name = None


def _gravity_function(traj: Trajectory, fld: TruthField, step: float, duration: float,
                      pad: float, *, earth_tide: str = "none",
                      time_origin: str | None = None) -> Callable:
    """gravity(r_e, t): exact normal gravity and water term, splined bodies' field, and the
    time-varying part (tidal water layer exactly, Earth tide splined) when there is one.

    ``gravity.static(r_e, t)`` is the static (tide-free) part alone, ``gravity.tidal`` the
    :class:`~vgrav.surveys.tidal_gravity.TidalGravity` (or None).
    """
    from scipy.interpolate import CubicSpline

    knots = np.arange(-pad, duration + pad + step, step)
    smp = traj.evaluate(knots)
    bodies = fld.bodies_ecef(smp.r_e)
    spline = CubicSpline(knots, bodies, axis=0)
    ell = fld.ellipsoid

    def gravity(r_e, t):
        geo = ecef_to_geodetic(r_e, ell)
        return normal_gravity_ecef(r_e, ell) + spline(t) + fld.water_ecef(r_e, geo)

    tidal = None
    if traj.sea is not None or earth_tide != "none":
        geo_knots = ecef_to_geodetic(smp.r_e, ell) if earth_tide != "none" else None
        tidal = TidalGravity(traj.sea, ssh0=fld.ssh, water_density=fld.water_density,
                             earth_tide=earth_tide, time_origin=time_origin, ellipsoid=ell,
                             knots=knots, knot_geodetic=geo_knots)
    if tidal is None:
        gravity.static = gravity  # type: ignore[attr-defined]
        gravity.tidal = None  # type: ignore[attr-defined]
        gravity.spline = spline  # type: ignore[attr-defined]
        return gravity

    def gravity_tidal(r_e, t):
        geo = ecef_to_geodetic(r_e, ell)
        return (normal_gravity_ecef(r_e, ell) + spline(t) + fld.water_ecef(r_e, geo)
                + tidal.ecef(t, geo))

    gravity_tidal.static = gravity  # type: ignore[attr-defined]
    gravity_tidal.tidal = tidal  # type: ignore[attr-defined]
    gravity_tidal.spline = spline  # type: ignore[attr-defined]
    return gravity_tidal


def simulate(scenario: Scenario | str | Path, out_dir: str | Path, *, seed: int | None = None,
             duration_scale: float = 1.0, progress: Progress | None = None,
             overwrite: bool = False, noise_only: bool = False) -> SimulationResult:
    """Simulate the survey of ``scenario`` and write the survey folder ``out_dir``.

    Parameters
    ----------
    scenario : Scenario, path or bundled name
    out_dir : path
        The survey folder to create. An existing non-empty folder is an error unless
        ``overwrite`` (then it is replaced, atomically, once the new one is complete).
    seed : int, optional
        Overrides ``[scenario] seed``.
    duration_scale : float
        Scales line lengths and stationary durations (:meth:`Scenario.scaled`).
    noise_only : bool
        Switch the systematic sensor errors off (:meth:`Scenario.noise_only`).
    progress : callable, optional
        ``progress(stage, fraction)`` as the stages advance.

    Returns
    -------
    SimulationResult
    """
    sc = scenario if isinstance(scenario, Scenario) else resolve_scenario(scenario)
    sc = sc.scaled(duration_scale)
    if noise_only:
        sc = sc.noise_only()
    if seed is not None:
        if not (isinstance(seed, int) and seed >= 0):
            raise InputError(f"seed = {seed!r}: expected a non-negative integer")
        sc = sc.replace(scenario={"seed": int(seed)})
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError(f"{out}: exists and is not empty (choose a new folder, or replace it "
                         "with --force)")
    stages = _Stages(progress)
    rng = random_streams(sc.scenario.seed)

    stages.start("trajectory")
    sea = SeaLevel.from_scenario(sc, rng["sea"])
    traj = build_trajectory(sc, rng["motion"], sea)
    imu = sc.imu
    rate = imu.rate
    dt = 1.0 / rate
    n_int = math.floor(traj.duration * rate + 1e-6)
    t_imu = np.arange(n_int + 1) * dt

    stages.start("field")
    fld = TruthField.from_scenario(sc, rng["field"], extent=traj.line_extent())
    step = sc.output.field_step
    gravity = _gravity_function(traj, fld, step, traj.duration, pad=max(10 * step, 10 * dt),
                                earth_tide=sc.field.earth_tide,
                                time_origin=sc.scenario.time_origin)

    stages.start("imu")
    redundant = imu.kind == "redundant"
    gyro = imu_block(imu, "gyro", redundant, n_int + 1, dt, rng["gyro"])
    accel = imu_block(imu, "accel", redundant, n_int + 1, dt, rng["accel"])
    need_sq = bool(np.any(accel.nonlinearity))
    incr = synthesize(traj, gravity, rate=rate, n_intervals=n_int,
                      omega=fld.ellipsoid.omega, points=imu.quadrature_points,
                      accel_axes=accel.axes if need_sq else None, progress=stages.update)
    gyro_out = measure_block(gyro, incr.dtheta_b, None, rng["gyro"])
    accel_out = measure_block(accel, incr.dvel_b, incr.accel_sq, rng["accel"])
    del incr
    imu_table = _imu_table(imu.kind, t_imu, gyro_out, accel_out, dt)
    del gyro_out, accel_out
    keep = np.ones(n_int + 1, bool)
    for fault in imu.fault:
        if fault.kind == "gap":
            keep &= ~((t_imu > fault.t_start) & (t_imu <= fault.t_start + fault.duration))
    if not keep.all():
        imu_table = {k: v[keep] for k, v in imu_table.items()}

    stages.start("truth")
    every = round(rate / sc.output.truth_rate)
    t_truth = t_imu[::every]
    smp = traj.evaluate(t_truth)
    geo = ecef_to_geodetic(smp.r_e, fld.ellipsoid)
    truth = traj.truth(t_truth, smp, geo)
    dg, xi, eta = fld.components(smp.r_e, geo)
    track_field = _fmt_table(C.TRUTH_TRACK_FIELD, (t_truth, dg, xi, eta))
    on_line = np.zeros(len(t_truth), bool)
    for ph in traj.phases:
        if ph.kind in ("tack", "tie"):
            on_line |= (t_truth >= ph.t_start) & (t_truth <= ph.t_end)
    ssh_truth = traj.sea_surface(t_truth)
    if sc.scenario.reference_depth == "mean":
        depth_imu = ssh_truth - geo[2]
        ref_depth = float(np.mean(depth_imu[on_line])) if on_line.any() else sc.motion.depth
    else:
        ref_depth = float(sc.scenario.reference_depth)
    ssh_series = _ssh_series(sc, sea, float(t_imu[-1]), rng["sea_file"])
    # the surface the product map lies on, as survey.toml defines it: the constant
    # sea_surface_height, or the mean of ssh.csv over the times of the tack and tie lines
    map_ssh = (sc.scenario.sea_surface_height if ssh_series is None else
               float(np.mean(np.interp(t_truth[on_line], *ssh_series))) if on_line.any()
               else float(np.mean(ssh_series[1])))
    tidal_table = None
    if gravity.tidal is not None:
        layer, tide = gravity.tidal.up_parts(t_truth, geo[2])
        tidal_table = {C.T: t_truth, "water_layer_up": layer / MGAL, "earth_tide_up": tide / MGAL}
    del smp
    every_s = round(rate / sc.output.sensors_rate)
    sensors = {C.T: t_imu[::every_s]}
    for block in (gyro, accel):
        for i, lab in enumerate(block.labels):
            sensors[f"{block.kind}_bias_{lab}"] = block.bias[::every_s, i]
        for i, lab in enumerate(block.labels):
            sensors[f"{block.kind}_scale_{lab}"] = np.full(len(sensors[C.T]), block.scale[i])
        if block.kind == "accel":
            for i, lab in enumerate(block.labels):
                sensors[f"accel_nonlinearity_{lab}"] = np.full(len(sensors[C.T]),
                                                                block.nonlinearity[i])

    stages.start("sensors")
    ssh = sc.scenario.sea_surface_height
    ell = fld.ellipsoid
    t_d = t_imu[::round(rate / sc.depth.rate)]
    s_d = traj.evaluate(t_d)
    _, depth_meas, lat_port = depth_readings(s_d, sc.depth, ssh=traj.sea_surface(t_d),
                                             ellipsoid=ell, rng=rng["depth"])
    if sc.depth.bias_sigma or sc.depth.drift_sigma:
        offset, drift, err = depth_errors(t_d, sc.depth, rng["depth_errors"])
        depth_meas = depth_meas + err
        sensors["depth_bias"] = offset + drift * (sensors[C.T] - t_d[0]) / 3600.0
    if sc.depth.quantity == "pressure":
        import gsw

        depth_table = {C.T: t_d, "pressure": np.asarray(gsw.p_from_z(-depth_meas, lat_port))}
    else:
        depth_table = {C.T: t_d, "depth": depth_meas}
    t_v = t_imu[::round(rate / sc.dvl.rate)]
    v_meas, valid, dvl_truth = dvl_readings(traj.evaluate(t_v), sc.dvl, ssh=ssh,
                                            water_depth=sc.area.water_depth, ellipsoid=ell,
                                            rate=sc.dvl.rate, rng=rng["dvl"])
    v_meas[~valid] = np.nan
    dvl_table = {C.T: t_v, "vx": v_meas[:, 0], "vy": v_meas[:, 1], "vz": v_meas[:, 2],
                 "valid": valid.astype(np.int64)}
    for k, v in dvl_truth.items():
        sensors[k] = np.full(len(sensors[C.T]), v)
    gn = sc.gnss
    t_g = t_imu[::round(rate / gn.rate)]
    idx, g_lat, g_lon, g_h, g_v = gnss_readings(traj.evaluate(t_g), gn,
                                                ssh=traj.sea_surface(t_g), ellipsoid=ell,
                                                rate=gn.rate, rng=rng["gnss"])
    k = len(idx)
    sig_h = max(gn.sigma_horizontal, DECLARED_FLOORS["gnss_sigma"])
    sig_v = max(gn.sigma_vertical, DECLARED_FLOORS["gnss_sigma"])
    gnss_table = {C.T: t_g[idx], "lat": g_lat, "lon": g_lon, "h": g_h,
                  "sigma_east": np.full(k, sig_h), "sigma_north": np.full(k, sig_h),
                  "sigma_up": np.full(k, sig_v)}
    if gn.velocity:
        gnss_table.update({"v_east": g_v[:, 0], "v_north": g_v[:, 1],
                           "sigma_v": np.full(k, max(gn.sigma_velocity,
                                                     DECLARED_FLOORS["gnss_sigma_v"]))})
    ties = []
    for t0, t1 in traj.ties:
        tm = np.array([0.5 * (t0 + t1)])
        st = traj.evaluate(tm)
        # the tie value is the static (tide-free) gravity of the point, as base values are
        g_mag = float(np.linalg.norm(gravity.static(st.r_e, tm)))
        lat, lon, h = (float(v[0]) for v in ecef_to_geodetic(st.r_e, ell))
        err = rng["ties"].normal(0.0, sc.gravity_ties.sigma) if sc.gravity_ties.sigma else 0.0
        ties.append({"t_start": float(t0), "t_end": float(min(t1, t_imu[-1])),
                     "gravity": g_mag / MGAL + err,
                     "sigma": max(sc.gravity_ties.sigma, DECLARED_FLOORS["tie_sigma"]),
                     "lat": lat, "lon": lon, "h": h})
    # the deflection at each tie point, as a user takes it from a geoid model or an
    # astrogeodetic station: the truth plus an error of the declared sigma (drawn after every
    # tie's gravity error, so that those do not depend on this option)
    sig_defl = sc.gravity_ties.deflection_sigma
    if sig_defl > 0.0 and sc.gravity_ties.deflection:
        for tie in ties:
            r_e = geodetic_to_ecef(np.array([tie["lat"]]), np.array([tie["lon"]]),
                                   np.array([tie["h"]]), ell)
            _, xi, eta = fld.components(r_e)
            err_xi, err_eta = rng["ties"].normal(0.0, sig_defl, 2)
            tie.update(xi=float(xi[0]) + err_xi, eta=float(eta[0]) + err_eta,
                       deflection_sigma=sig_defl)

    stages.start("map")
    map_table = _truth_map(sc, traj, fld, ref_depth, surface=map_ssh)
    ref_table = None
    if sc.reference_field.kind == "truth-plus-error":
        rf = sc.reference_field
        ref_table, _ = reference_table(rf, _truth_map(sc, traj, fld, ref_depth,
                                                      spacing=rf.spacing, margin=rf.margin,
                                                      surface=map_ssh), rng["reference"])

    stages.start("write")
    t_end = float(t_imu[-1])
    lines = [(p.line_id, p.t_start, min(p.t_end, t_end), p.kind) for p in traj.phases
             if p.t_start < t_end]
    lines_table = {"line_id": np.array([x[0] for x in lines], dtype=object),
                   "t_start": np.array([x[1] for x in lines]),
                   "t_end": np.array([x[2] for x in lines]),
                   "kind": np.array([x[3] for x in lines], dtype=object)}
    imu_file = "imu.parquet" if sc.output.imu_format == "parquet" else "imu.csv"
    toml_text = _survey_toml(sc, imu_file, ref_depth, ties, ssh_file=ssh_series is not None,
                             reference=ref_table is not None)
    with atomic_dir(out, replace=True) as tmp:
        (tmp / "survey.toml").write_text(toml_text, encoding="utf-8")
        if imu_file.endswith(".parquet"):
            _write_parquet(tmp / imu_file, imu_table)
        else:
            _write_csv(tmp / imu_file, imu_table)
        _write_csv(tmp / "depth.csv", depth_table)
        _write_csv(tmp / "dvl.csv", dvl_table)
        _write_csv(tmp / "gnss.csv", gnss_table)
        _write_csv(tmp / "lines.csv", lines_table)
        if redundant:
            _write_calibration(tmp / "calibration.toml", sc, gyro, accel)
        if ssh_series is not None:
            _write_csv(tmp / SSH_FILE, {C.T: ssh_series[0], "ssh": ssh_series[1]})
        if ref_table is not None:
            _write_csv(tmp / REFERENCE_FILE, ref_table)
        (tmp / "truth").mkdir()
        _write_csv(tmp / "truth" / "trajectory.csv", {c: truth[c] for c in C.TRUTH_TRAJECTORY})
        _write_csv(tmp / "truth" / "track_field.csv", track_field)
        _write_csv(tmp / "truth" / "map.csv", map_table)
        _write_csv(tmp / "truth" / "sensors.csv", sensors)
        if traj.sea is not None:
            _write_csv(tmp / "truth" / "sea_surface.csv", {C.T: t_truth, "ssh": ssh_truth})
        if tidal_table is not None:
            _write_csv(tmp / "truth" / "tidal_gravity.csv", tidal_table)
    stages.stop()
    return SimulationResult(out, traj.duration, len(imu_table[C.T]), sc.scenario.seed, ref_depth,
                            stages.timings)


def _imu_table(kind: str, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
               dt: float) -> dict:
    """The IMU table; row 0 only marks the start time (NaN values)."""
    def col(a):
        return np.concatenate([[np.nan], a])
    if kind == "redundant":
        names = C.imu_redundant(gyro.shape[1], accel.shape[1])
        arrays = [t] + [col(gyro[:, i]) for i in range(gyro.shape[1])] + \
            [col(accel[:, i]) for i in range(accel.shape[1])]
        return _fmt_table(names, arrays)
    scale = 1.0 / dt if kind == "rates" else 1.0
    names = C.IMU_RATES if kind == "rates" else C.IMU_INCREMENTS
    arrays = [t] + [col(gyro[:, i] * scale) for i in range(3)] + \
        [col(accel[:, i] * scale) for i in range(3)]
    return _fmt_table(names, arrays)


def _ssh_series(sc: Scenario, sea: SeaLevel, t_end: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """ssh.csv's (t, ssh) for ``[sea] ssh_file = "series"``: every ``ssh_file_step`` s from 0
    to the first step at or after ``t_end``, the true surface plus the model error."""
    s = sc.sea
    if s.ssh_file != "series":
        return None
    t = np.arange(math.ceil(t_end / s.ssh_file_step - 1e-9) + 1) * s.ssh_file_step
    ssh = sea(t)
    if s.ssh_file_sigma > 0.0:
        ssh = ssh + evaluate_cosines(smooth_process(s.ssh_file_sigma, s.ssh_file_error_time,
                                                    rng), t)
    return t, ssh


def _truth_map(sc: Scenario, traj: Trajectory, fld: TruthField, ref_depth: float, *,
               spacing: float | None = None, margin: float | None = None,
               surface: float | None = None) -> dict:
    """truth/map.csv: the disturbance at the reference depth on a grid of the product CRS.

    ``spacing`` and ``margin`` (m) default to ``[output] map_spacing, map_margin``;
    ``surface`` is the sea surface height (m) the reference depth is below (default: the
    constant ``[scenario] sea_surface_height``).
    """
    from pyproj import Transformer

    crs = product_crs(sc.products.crs, sc.area.lon, sc.area.lat)
    fwd = Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    inv = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
    margin = sc.output.map_margin if margin is None else margin
    e0, e1, n0, n1 = traj.line_extent(margin)
    ee, nn = np.meshgrid(np.linspace(e0, e1, 9), np.linspace(n0, n1, 9))
    lat_c, lon_c = traj.tangent_to_geodetic(ee.ravel(), nn.ravel(), 0.0)
    x_c, y_c = fwd.transform(lon_c, lat_c)
    sp = sc.output.map_spacing if spacing is None else spacing
    xs = np.arange(math.floor(np.min(x_c) / sp), math.ceil(np.max(x_c) / sp) + 1) * sp
    ys = np.arange(math.floor(np.min(y_c) / sp), math.ceil(np.max(y_c) / sp) + 1) * sp
    xg, yg = np.meshgrid(xs, ys)
    x, y = xg.ravel(), yg.ravel()
    lon, lat = inv.transform(x, y)
    lon, lat = np.asarray(lon), np.asarray(lat)
    ssh = sc.scenario.sea_surface_height if surface is None else surface
    h = np.full(x.shape, ssh - ref_depth)
    r_e = geodetic_to_ecef(lat, lon, h, fld.ellipsoid)
    dg, xi, eta = fld.components(r_e, (lat, lon, h))
    return _fmt_table(C.TRUTH_MAP, (x, y, lon, lat, dg, xi, eta))


def _survey_toml(sc: Scenario, imu_file: str, ref_depth: float, ties: list[dict], *,
                 ssh_file: bool = False, reference: bool = False) -> str:
    import tomli_w

    decl = declared_imu(sc)
    survey = {"name": sc.scenario.name, "time_origin": _iso(sc.scenario.time_origin),
              "ellipsoid": sc.scenario.ellipsoid,
              "water_density": sc.scenario.water_density,
              "sea_surface_height": SSH_FILE if ssh_file else sc.scenario.sea_surface_height,
              "reference_depth": ref_depth}
    if reference:
        survey["reference_field"] = REFERENCE_FILE
        survey["reference_field_length"] = sc.reference_field.length
    doc = {
        "survey": survey,
        "imu": {"file": imu_file, "kind": sc.imu.kind, **decl},
        "depth": {"file": "depth.csv", "quantity": sc.depth.quantity,
                  "lever_arm": list(sc.depth.lever_arm),
                  "sigma": max(sc.depth.sigma, DECLARED_FLOORS["depth_sigma"])},
        "dvl": {"file": "dvl.csv", "lever_arm": list(sc.dvl.lever_arm),
                "rotation": list(sc.dvl.rotation),
                "sigma": max(sc.dvl.sigma, DECLARED_FLOORS["dvl_sigma"]),
                "scale_sigma": max(sc.dvl.scale_sigma, DECLARED_FLOORS["dvl_scale_sigma"])},
        "gnss": {"file": "gnss.csv", "lever_arm": list(sc.gnss.lever_arm)},
    }
    if ties:
        doc["gravity_tie"] = ties
    doc["products"] = {"grid_spacing": sc.products.grid_spacing, "crs": sc.products.crs}
    head = (f"# Simulated by `vgrav simulate` from scenario {sc.scenario.name!r}, seed "
            f"{sc.scenario.seed}. The truth is in truth/.\n")
    return head + tomli_w.dumps(doc)


def _write_calibration(path: Path, sc: Scenario, gyro, accel) -> None:
    from vgrav.surveys.calibration_file import (
        Calibration,
        SensorBlockCalibration,
        write_calibration,
    )

    def block(b):
        if sc.imu.calibration == "true":
            bias0 = b.bias[0]
            return SensorBlockCalibration(b.axes, b.scale, bias0, b.nonlinearity)
        m = len(b.labels)
        return SensorBlockCalibration(b.nominal_axes, np.ones(m), np.zeros(m), np.zeros(m))

    write_calibration(path, Calibration(accel=block(accel), gyro=block(gyro)))
