"""Assemble the survey factor graph from preprocessed arrays.

One graph over every tack: keyframe poses, velocities and biases; a gravitation variable per
IMU interval; the map nodes; the DVL scale and the bias-model variable. Built-in GTSAM factors
carry the IMU preintegration and simple priors (C++ speed); everything else is a vectorised
:class:`~vgrav.factors.batch.FactorFamily`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import gtsam
import numpy as np

from vgrav.factors.batch import FactorFamily, RobustLoss
from vgrav.factors.bias_model import bias_chain_family, bias_initial_family
from vgrav.factors.depth_factor import depth_family
from vgrav.factors.dvl_factor import dvl_family
from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.field_factor import FieldModel, field_family
from vgrav.factors.gap_factor import gap_position_family
from vgrav.factors.gnss_factor import gnss_family
from vgrav.factors.grid import MapGrid
from vgrav.factors.imu_factor import ImuNoise, imu_factors, preintegration_params
from vgrav.factors.map_prior import curl_family, curvature_family, smoothness_family
from vgrav.factors.state import A, B, C, Estimate, G, M, S, V, X
from vgrav.factors.tie_factor import deflection_tie_family, gravity_tie_family

__all__ = ["BiasModel", "GraphConfig", "GraphInputs", "SurveyGraph", "TieRows",
           "bias_epochs", "build_graph"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BiasModel:
    """Per-axis bias model [accel x, y, z, gyro x, y, z] (m/s^2, rad/s, s)."""

    sigma_initial: np.ndarray
    sigma_gm: np.ndarray
    tau: np.ndarray
    sigma_drift: np.ndarray  # (m/s^2)/s and (rad/s)/s
    random_walk: np.ndarray | None = None  # (m/s^2)/sqrt(s) and (rad/s)/sqrt(s)


@dataclass(frozen=True)
class GraphConfig:
    """Noise and prior settings of the graph (configuration ``[graph]``)."""

    field_sigma_enu: tuple[float, float, float] = (2e-5, 2e-5, 1e-5)
    free_field_sigma_enu: tuple[float, float, float] = (5e-4, 5e-4, 5e-4)
    offdepth_field_sigma_enu: tuple[float, float, float] = (3e-5, 3e-5, 5e-4)
    map_sigma_abs: tuple[float, float, float] = (100.0, 100.0, 100.0)
    map_sigma_diff: tuple[float, float, float] = (3.0, 3.0, 3.0)
    map_sigma_curl: float = 0.5
    # second differences, mGal per grid step squared, per component; 0: no such prior
    map_sigma_curvature: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dvl_scale_sigma: float = 0.002
    dvl_misalignment_sigma: float = 1.0  # deg, per axis, on top of the nominal mounting
    zupt_sigma: float = 1e-4  # m/s: a tie rests on a fixed support (quay, deck at a pier)
    tie_position_sigma: float = 1.0
    initial_attitude_sigma: float = 0.01
    initial_position_sigma: float = 50.0
    initial_velocity_sigma: float = 0.5
    gap_velocity_sigma: float = 0.5  # m/s per sqrt(s) of gap
    gap_attitude_sigma: float = 0.02  # rad per sqrt(s) of gap
    # m per s of gap: misfit of the mean-velocity position link across a gap (a few percent of
    # the distance run); a looser link (a velocity random walk's 26 m over 20 s) leaves a
    # stretch with no fix of its own with less absolute information than float64 resolves next
    # to the IMU factors' (measured: the factorisation then fails)
    gap_position_sigma: float = 0.1
    bias_epoch: float = 60.0  # s: one bias variable per epoch (conditioning of the GM chain)
    dvl_loss: RobustLoss = field(default_factory=lambda: RobustLoss("huber", 1.345, 5.0))
    depth_loss: RobustLoss = field(default_factory=lambda: RobustLoss("huber", 1.345, 5.0))
    gnss_loss: RobustLoss = field(default_factory=lambda: RobustLoss("cauchy", 2.5, 5.0))


@dataclass
class TieRows:
    """One gravity tie: the intervals and keyframes inside its stationary period."""

    intervals: np.ndarray
    keyframes: np.ndarray
    gravity: float  # m/s^2
    sigma: float  # m/s^2
    pos_e: np.ndarray  # (3,) IMU reference point
    deflection: tuple[float, float, float] | None = None  # xi, eta, sigma (rad)


@dataclass
class GraphInputs:
    """Everything the graph needs, as arrays on the keyframe time base.

    IMU samples are resampled increments (``vgrav.pipeline.preprocess.imu_resample``) with the
    keyframe interval each belongs to; intervals listed in ``imu_intervals`` have complete data, the
    others (gaps) get loose links instead of an IMU factor: velocity (random walk,
    ``gap_velocity_sigma``), position moving with the mean velocity (``gap_position_sigma`` per
    second, :mod:`vgrav.factors.gap_factor`) and the attitude change of the initial trajectory,
    bridged with the neighbours' rate (``gap_attitude_sigma`` per root second). Without them a
    stretch after a gap with no fix or tie of its own would float and the system be singular.
    """

    ellipsoid: Ellipsoid
    t_key: np.ndarray
    rot_eb: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    sample_dt: np.ndarray
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    dpos_b: np.ndarray | None
    sample_interval: np.ndarray
    imu_intervals: np.ndarray
    imu_noise: ImuNoise
    bias_model: BiasModel
    grid: MapGrid
    h_ref: float
    water_gradient: float
    map_intervals: np.ndarray
    tide_up: np.ndarray  # (K-1,) per interval, m/s^2 positive up
    horizontal_intervals: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    depth: object | None = None  # rows with key_index, dt, t, data (preprocess.AidingRows)
    dvl: object | None = None
    gnss: object | None = None
    ties: list[TieRows] = field(default_factory=list)


@dataclass
class SurveyGraph:
    builtin: gtsam.NonlinearFactorGraph
    families: list[FactorFamily]
    values: gtsam.Values
    n_key: int
    grav_index: np.ndarray
    grid: MapGrid
    bias_index: np.ndarray  # (K-1,) bias variable of each interval
    t_bias: np.ndarray  # (n_bias,) centre time of each bias epoch

    def to_estimate(self, values: gtsam.Values) -> Estimate:
        return Estimate.from_values(values, n_key=self.n_key, n_nodes=self.grid.n_nodes,
                                    grav_index=self.grav_index, n_bias=self.t_bias.size)


def bias_epochs(t_key: np.ndarray, epoch: float) -> tuple[np.ndarray, np.ndarray]:
    """Bias variable of every keyframe interval and the centre time of every epoch.

    A Gauss-Markov chain between per-keyframe biases of a navigation-grade gyro has steps of
    1e-10 rad/s against an information of the IMU data many orders smaller: the chain makes the
    linear system numerically indeterminate. Epochs of ``epoch`` seconds (empty ones dropped)
    keep the steps physically meaningful and the system well conditioned; within an epoch the
    bias is constant (its Gauss-Markov variation over 60 s is a fraction of its noise).
    """
    t_mid = 0.5 * (t_key[:-1] + t_key[1:])
    raw = np.floor((t_mid - t_key[0]) / epoch).astype(int)
    used, index = np.unique(raw, return_inverse=True)
    t_bias = np.array([t_mid[index == j].mean() for j in range(used.size)])
    return index, t_bias


def build_graph(inp: GraphInputs, config: GraphConfig = GraphConfig()) -> SurveyGraph:
    """Build the joint graph and its initial values."""
    ell = inp.ellipsoid
    n_key = inp.t_key.size
    builtin = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    families: list[FactorFamily] = []

    # keyframe variables
    for k in range(n_key):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(inp.rot_eb[k]), inp.pos_e[k]))
        values.insert(V(k), inp.vel_e[k])
    bias_index, t_bias = bias_epochs(inp.t_key, config.bias_epoch)
    for j in range(t_bias.size):
        values.insert(B(j), gtsam.imuBias.ConstantBias())
    sig = config
    builtin.add(gtsam.PriorFactorPose3(
        X(0), gtsam.Pose3(gtsam.Rot3(inp.rot_eb[0]), inp.pos_e[0]),
        gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, sig.initial_attitude_sigma),
                                               np.full(3, sig.initial_position_sigma)])))
    vel_noise = gtsam.noiseModel.Isotropic.Sigma(3, sig.initial_velocity_sigma)
    builtin.add(gtsam.PriorFactorVector(V(0), inp.vel_e[0], vel_noise))

    # IMU factors and gravitation variables
    params = preintegration_params(ell.omega, inp.imu_noise)
    imu_int = np.asarray(inp.imu_intervals, int)
    for f in imu_factors(params, inp.sample_dt, inp.dtheta_b, inp.dvel_b, inp.sample_interval,
                         imu_int, dpos_b=inp.dpos_b, bias_index=bias_index[imu_int]):
        builtin.add(f)
    mid = 0.5 * (inp.pos_e[imu_int] + inp.pos_e[imu_int + 1])
    gam = normal_gravity_ecef(mid, ell, centrifugal=False)
    for row, k in enumerate(imu_int):
        values.insert(G(k), gam[row])
    gaps = np.setdiff1d(np.arange(n_key - 1), imu_int)
    for k in gaps:  # no IMU data: loose velocity and pose links keep the chain connected
        span = inp.t_key[k + 1] - inp.t_key[k]
        sv = sig.gap_velocity_sigma * np.sqrt(span)
        builtin.add(gtsam.BetweenFactorVector(V(k), V(k + 1), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, sv)))
        # attitude: the dead-reckoned change (the neighbours' mean rate across the gap);
        # position: the mean-velocity family below, not the dead-reckoned track
        pose_k = gtsam.Pose3(gtsam.Rot3(inp.rot_eb[k]), inp.pos_e[k])
        pose_k1 = gtsam.Pose3(gtsam.Rot3(inp.rot_eb[k + 1]), inp.pos_e[k + 1])
        sigmas = np.r_[np.full(3, sig.gap_attitude_sigma * np.sqrt(span)), np.full(3, 1e3)]
        builtin.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), pose_k.between(pose_k1),
                                             gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    if gaps.size:
        spans = inp.t_key[gaps + 1] - inp.t_key[gaps]
        families.append(gap_position_family(gaps, spans, sig.gap_position_sigma * spans))
        log.info("%d keyframe intervals without IMU data bridged by loose velocity and pose "
                 "links", gaps.size)

    # bias model
    bm = inp.bias_model
    values.insert(C(0), np.zeros(12))
    builtin.add(gtsam.PriorFactorVector(C(0), np.zeros(12), gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[bm.sigma_initial, bm.sigma_drift])))
    if t_bias.size > 1:
        pairs = np.column_stack([np.arange(t_bias.size - 1), np.arange(1, t_bias.size)])
        families.append(bias_chain_family(t_bias, pairs, bm.tau, bm.sigma_gm, bm.random_walk))
    # the split of the first epoch's bias between c and m is arbitrary; a Gauss-Markov sigma
    # far below one epoch's random-walk step would only make the system stiff
    rw = np.zeros(6) if bm.random_walk is None else bm.random_walk
    sigma_m0 = np.maximum(bm.sigma_gm, rw * np.sqrt(sig.bias_epoch))
    families.append(bias_initial_family(float(t_bias[0]), sigma_m0))

    # field: map nodes and their prior
    grid = inp.grid
    for j in range(grid.n_nodes):
        values.insert(M(j), np.zeros(3))
        builtin.add(gtsam.PriorFactorVector(M(j), np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(
            np.asarray(sig.map_sigma_abs))))
    families.append(smoothness_family(grid, np.asarray(sig.map_sigma_diff)))
    families.append(curl_family(grid, sig.map_sigma_curl))
    if min(sig.map_sigma_curvature) > 0:
        families.append(curvature_family(grid, np.asarray(sig.map_sigma_curvature)))
    map_int = np.intersect1d(inp.map_intervals, imu_int)
    horiz_int = np.setdiff1d(np.intersect1d(inp.horizontal_intervals, imu_int), map_int)
    free_int = np.setdiff1d(imu_int, np.union1d(map_int, horiz_int))
    model = FieldModel(ell, grid, inp.h_ref, inp.water_gradient, np.asarray(sig.field_sigma_enu))
    if map_int.size:
        families.append(field_family(model, map_int, inp.tide_up[map_int], inp.pos_e))
    if horiz_int.size:
        off = FieldModel(ell, grid, inp.h_ref, inp.water_gradient,
                         np.asarray(sig.offdepth_field_sigma_enu))
        families.append(field_family(off, horiz_int, inp.tide_up[horiz_int], inp.pos_e,
                                     name="field_horizontal"))
    if free_int.size:
        free = FieldModel(ell, None, inp.h_ref, inp.water_gradient,
                          np.asarray(sig.free_field_sigma_enu))
        families.append(field_family(free, free_int, inp.tide_up[free_int], inp.pos_e,
                                     name="field_free"))
    log.info("field: %d intervals on the map, %d on its horizontal components only (away from "
             "the reference depth), %d with a loose normal-gravity prior (off the grid)",
             map_int.size, horiz_int.size, free_int.size)

    # aiding
    if inp.depth is not None and inp.depth.key_index.size:
        d = inp.depth
        families.append(depth_family(ell, d.key_index, d.dt, d.data["h_measured"],
                                     d.data["sigma"], d.data["lever_arm_b"],
                                     loss=sig.depth_loss, times=d.t))
    values.insert(A(0), np.zeros(3))
    builtin.add(gtsam.PriorFactorVector(A(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(
        3, np.radians(sig.dvl_misalignment_sigma))))
    values.insert(S(0), np.zeros(1))
    builtin.add(gtsam.PriorFactorVector(S(0), np.zeros(1),
                                        gtsam.noiseModel.Isotropic.Sigma(1, sig.dvl_scale_sigma)))
    if inp.dvl is not None and inp.dvl.key_index.size:
        d = inp.dvl
        families.append(dvl_family(d.key_index, d.dt, d.data["vel_d"], d.data["sigma"],
                                   d.data["rot_bd"], d.data["lever_arm_b"], d.data["rate_eb_b"],
                                   rot_delta=d.data.get("rot_delta"),
                                   accel_e=d.data.get("accel_e"), loss=sig.dvl_loss,
                                   times=d.t))
    if inp.gnss is not None and inp.gnss.key_index.size:
        d = inp.gnss
        families.append(gnss_family(d.key_index, d.dt, d.data["pos_e"], d.data["lat"],
                                    d.data["lon"], d.data["sigma_enu"], d.data["lever_arm_b"],
                                    loss=sig.gnss_loss, times=d.t))
    for tie in inp.ties:
        ints = np.intersect1d(tie.intervals, imu_int)
        if ints.size:
            lat, lon, _ = ecef_to_geodetic(inp.pos_e[ints], ell)
            up = enu_to_ecef_matrix(lat, lon)[:, :, 2]  # the ellipsoid normal, as the field factor
            families.append(gravity_tie_family(ints, tie.gravity, tie.sigma, ell.omega,
                                               up * inp.tide_up[ints, None]))
            if tie.deflection is not None:
                xi, eta, sigma = tie.deflection
                families.append(deflection_tie_family(ints, xi, eta, sigma, ell,
                                                      up * inp.tide_up[ints, None]))
        zupt = gtsam.noiseModel.Isotropic.Sigma(3, sig.zupt_sigma)
        for k in tie.keyframes:
            builtin.add(gtsam.PriorFactorVector(V(k), np.zeros(3), zupt))
            builtin.add(gtsam.GPSFactor(X(k), tie.pos_e, gtsam.noiseModel.Isotropic.Sigma(
                3, sig.tie_position_sigma)))
    return SurveyGraph(builtin=builtin, families=families, values=values, n_key=n_key,
                       grav_index=imu_int, grid=grid, bias_index=bias_index, t_bias=t_bias)
