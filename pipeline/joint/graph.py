"""Assemble the survey factor graph from preprocessed arrays.

One graph over every tack: keyframe poses, velocities and biases; a gravitation variable per
IMU interval; the field (knots along the path, equivalent sources, its level:
:mod:`vgrav.factors.field_sources`, :mod:`vgrav.factors.knot_factor`); the sea-level offset;
the accelerometer scale errors, the DVL scale and mounting, and the bias-model variable.
Built-in GTSAM factors
carry the IMU preintegration and simple priors (C++ speed); everything else is a vectorised
:class:`~vgrav.factors.batch.FactorFamily`.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import gtsam
import numpy as np

from vgrav.factors.batch import FactorFamily, RobustLoss
from vgrav.factors.bias_model import bias_chain_family, bias_initial_family
from vgrav.factors.depth_factor import depth_family
from vgrav.factors.dvl_factor import dvl_family
from vgrav.factors.earth.ellipsoids import MGAL, Ellipsoid
from vgrav.factors.earth.geodesy import ecef_to_geodetic, enu_to_ecef_matrix
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.factors.field_sources import N_LEVEL
from vgrav.factors.gap_factor import gap_position_family
from vgrav.factors.gnss_factor import gnss_family
from vgrav.factors.grid import MapGrid
from vgrav.factors.imu_factor import ImuNoise, imu_factors, preintegration_params
from vgrav.factors.knot_factor import knot_gravitation_family, knot_source_families
from vgrav.factors.reference_factor import reference_field_families
from vgrav.factors.sea_level import sea_level_families
from vgrav.factors.state import A, B, C, Estimate, F, G, K, L, M, Q, S, V, W, X
from vgrav.factors.tie_factor import deflection_tie_family, gravity_tie_family

__all__ = ["BiasModel", "GraphConfig", "GraphInputs", "SurveyGraph", "TieRows", "with_field",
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

    dvl_scale_sigma: float = 0.002
    dvl_misalignment_sigma: float = 1.0  # deg, per axis, on top of the nominal mounting
    zupt_sigma: float = 1e-4  # m/s, horizontal: a tie rests (on a support, or afloat)
    # m/s, vertical: afloat, the vehicle rises and falls with the tide (1.4e-4 m/s for 1 m of
    # M2); the depth record and the sea-level process carry the vertical motion there
    zupt_vertical_sigma: float = 1e-3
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
    # deg: a bias epoch also ends once the body has turned by this much (bias_epochs: the gyro
    # scale and misalignment terms act through each epoch's mean angular rate)
    epoch_turn: float = 5.0
    # the gyro triad's scale errors (ppm) and axis misalignments (arcsec, each axis towards
    # each other one), 1 sigma: states of the solution (factors/bias_model.py); both 0: none.
    # Navigation-grade triads after calibration: tens of ppm and of arcsec
    gyro_scale_sigma: float = 50.0
    gyro_misalignment_sigma: float = 30.0
    # the accelerometer triad's axis misalignments (arcsec, 1 sigma; 0: none), states beside
    # its scale errors (whose sigma is survey.toml's [imu].accel_scale_sigma): the vertical
    # axis reads this fraction of the horizontal specific force, which a rolled vehicle makes
    # large (2 deg of roll in a turn, 20 arcsec: 3.4 mGal)
    accel_misalignment_sigma: float = 30.0
    dvl_loss: RobustLoss = field(default_factory=lambda: RobustLoss("huber", 1.345, 5.0))
    depth_loss: RobustLoss = field(default_factory=lambda: RobustLoss("huber", 1.345, 5.0))
    gnss_loss: RobustLoss = field(default_factory=lambda: RobustLoss("cauchy", 2.5, 5.0))
    # the sea level the survey does not know (factors/sea_level.py): stationary sigma (m) when
    # ssh is a number or a static surface, and when it is a t, ssh series (its error); 0: none
    sea_level_sigma: float = 0.5
    sea_level_series_sigma: float = 0.05
    sea_level_period: float = 44714.0  # s: the M2 tide
    sea_level_quality: float = 1.0
    sea_level_step: float = 600.0  # s between sea-level knots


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
    field_setup: object  # pipeline.joint.field_setup.FieldSetup
    tide_up: np.ndarray  # (K-1,) per interval, m/s^2 positive up
    # (9,) sigmas of the accelerometer errors k 0 (dimensionless, rad); None: no such states
    accel_error_sigma: np.ndarray | None = None
    force_epoch_b: np.ndarray | None = None  # (n_bias, 3) mean specific force per bias epoch
    # (9,) sigmas of the gyro errors m 0 (dimensionless, rad); None: no gyro-error states
    gyro_error_sigma: np.ndarray | None = None
    rate_epoch_b: np.ndarray | None = None  # (n_bias, 3) mean angular rate per bias epoch
    # (bias_index, t_bias) of bias_epochs when the inputs chose them (shorter in turns)
    bias_epochs: tuple | None = None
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
    field_setup: object = None  # FieldSetup
    force_epoch_b: np.ndarray | None = None
    rate_epoch_b: np.ndarray | None = None
    #: where the field's factors are: the built-in prior indices and the family slice
    field_slots: tuple = ((), slice(0, 0))

    def to_estimate(self, values: gtsam.Values) -> Estimate:
        return Estimate.from_values(values, n_key=self.n_key, grav_index=self.grav_index,
                                    n_bias=self.t_bias.size)

    @property
    def n_knots(self) -> int:
        return self.field_setup.knots.n


def bias_epochs(t_key: np.ndarray, epoch: float, *, turn_angle: np.ndarray | None = None,
                max_turn: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bias variable of every keyframe interval and the centre time of every epoch.

    A Gauss-Markov chain between per-keyframe biases of a navigation-grade gyro has steps of
    1e-10 rad/s against an information of the IMU data many orders smaller: the chain makes the
    linear system numerically indeterminate. Epochs of ``epoch`` seconds (empty ones dropped)
    keep the steps physically meaningful and the system well conditioned; within an epoch the
    bias is constant (its Gauss-Markov variation over 60 s is a fraction of its noise).

    With ``turn_angle`` (K-1,), the angle the body turns in each keyframe interval (rad), an
    epoch also ends once the body has turned by ``max_turn`` (rad): an epoch's gyro scale and
    misalignment terms act through its mean angular rate (:mod:`vgrav.factors.bias_model`),
    and a 60 s epoch smears a turn of a minute over its whole length (tide-given seed 22 with
    20 arcsec misalignments: dg 5.5 mGal with 60 s epochs, 1.4 with 10 s epochs everywhere,
    as without the misalignment). The epochs are the unit steps of the clock
    ``t / epoch + turned angle / max_turn``.
    """
    t_mid = 0.5 * (t_key[:-1] + t_key[1:])
    if turn_angle is None or max_turn is None:
        raw = np.floor((t_mid - t_key[0]) / epoch).astype(int)
    else:
        step = np.diff(t_key) / epoch + np.abs(turn_angle) / max_turn
        clock = np.cumsum(step) - 0.5 * step  # at each interval's centre
        raw = np.floor(clock).astype(int)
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
    if inp.bias_epochs is not None:
        bias_index, t_bias = inp.bias_epochs
    else:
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

    # bias model and the triads' scale and misalignment errors
    bm = inp.bias_model
    t_first = float(inp.t_key[0])  # drift referenced to the first sample, not to t = 0
    values.insert(C(0), np.zeros(12))
    builtin.add(gtsam.PriorFactorVector(C(0), np.zeros(12), gtsam.noiseModel.Diagonal.Sigmas(
        np.r_[bm.sigma_initial, bm.sigma_drift])))
    # each triad's error matrix (9 terms), where it is modelled: it needs the epochs' mean
    # specific force (accelerometers) or angular rate (gyros)
    signal = {}
    for key, sigma, epoch_mean in ((K(0), inp.accel_error_sigma, inp.force_epoch_b),
                                   (M(0), inp.gyro_error_sigma, inp.rate_epoch_b)):
        if sigma is None or epoch_mean is None:
            continue
        signal[key] = epoch_mean
        values.insert(key, np.zeros(9))
        builtin.add(gtsam.PriorFactorVector(key, np.zeros(9), gtsam.noiseModel.Diagonal.Sigmas(
            np.asarray(sigma, float))))
    force, rate = signal.get(K(0)), signal.get(M(0))
    if t_bias.size > 1:
        pairs = np.column_stack([np.arange(t_bias.size - 1), np.arange(1, t_bias.size)])
        families.append(bias_chain_family(t_bias, pairs, bm.tau, bm.sigma_gm, bm.random_walk,
                                          t0=t_first, force_b=force, rate_b=rate))
    # the split of the first epoch's bias between c and m is arbitrary; a Gauss-Markov sigma
    # far below one epoch's random-walk step would only make the system stiff
    rw = np.zeros(6) if bm.random_walk is None else bm.random_walk
    sigma_m0 = np.maximum(bm.sigma_gm, rw * np.sqrt(sig.bias_epoch))
    families.append(bias_initial_family(float(t_bias[0]), sigma_m0, t0=t_first,
                                        force_b=None if force is None else force[0],
                                        rate_b=None if rate is None else rate[0]))

    # field and sea level
    fs = inp.field_setup
    for i in range(fs.knots.n):
        values.insert(F(i), np.zeros(3))
    values.insert(Q(0), np.zeros(fs.layer.n))
    values.insert(L(0), np.zeros(N_LEVEL))
    if fs.sea_level is not None:
        for i in range(fs.sea_level.n):
            values.insert(W(i), np.zeros(2))
    priors = _field_priors(fs)
    field_builtin = tuple(range(builtin.size(), builtin.size() + len(priors)))
    for f in priors:
        builtin.add(f)
    fam0 = len(families)
    families.extend(_field_families(inp, fs, imu_int))
    field_slots = (field_builtin, slice(fam0, len(families)))

    # aiding
    if inp.depth is not None and inp.depth.key_index.size:
        d = inp.depth
        families.append(depth_family(ell, d.key_index, d.dt, d.data["h_measured"],
                                     d.data["sigma"], d.data["lever_arm_b"],
                                     loss=sig.depth_loss, times=d.t, sea_level=fs.sea_level))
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
        for k in tie.keyframes:
            # the velocity prior in the local frame: horizontal tight, vertical loose
            up_k = enu_to_ecef_matrix(*ecef_to_geodetic(inp.pos_e[k:k + 1], ell)[:2])[0][:, 2]
            info = (np.eye(3) - np.outer(up_k, up_k)) / sig.zupt_sigma**2 + np.outer(
                up_k, up_k) / sig.zupt_vertical_sigma**2
            zupt = gtsam.noiseModel.Gaussian.Information(info)
            builtin.add(gtsam.PriorFactorVector(V(k), np.zeros(3), zupt))
            builtin.add(gtsam.GPSFactor(X(k), tie.pos_e, gtsam.noiseModel.Isotropic.Sigma(
                3, sig.tie_position_sigma)))
    return SurveyGraph(builtin=builtin, families=families, values=values, n_key=n_key,
                       grav_index=imu_int, grid=inp.grid, bias_index=bias_index, t_bias=t_bias,
                       field_setup=fs, force_epoch_b=force, rate_epoch_b=rate,
                       field_slots=field_slots)


def with_field(graph: SurveyGraph, inp: GraphInputs) -> SurveyGraph:
    """The graph with the field factors of ``inp.field_setup`` in place of its own.

    For a field setup with new statistics or knots moved along the same path (the same
    number of knots): the IMU, bias and aiding factors are kept, so nothing but the field is
    rebuilt. The built-in factor graph is modified in place (the old field priors replaced).
    """
    fs = inp.field_setup
    old_b, old_f = graph.field_slots
    priors = _field_priors(fs)
    if len(priors) != len(old_b) or fs.knots.n != graph.field_setup.knots.n:
        raise ValueError("with_field needs the same field layout (knots and sources)")
    for i, f in zip(old_b, priors, strict=True):
        graph.builtin.replace(i, f)
    new = _field_families(inp, fs, np.asarray(graph.grav_index, int))
    families = [*graph.families[:old_f.start], *new, *graph.families[old_f.stop:]]
    return dataclasses.replace(graph, families=families, field_setup=fs,
                               field_slots=(old_b, slice(old_f.start, old_f.start + len(new))))


def _field_priors(fs) -> list:
    """The sources' and the level's priors (built-in factors)."""
    return [gtsam.PriorFactorVector(Q(0), np.zeros(fs.layer.n),
                                    gtsam.noiseModel.Diagonal.Sigmas(fs.source_sigma)),
            gtsam.PriorFactorVector(L(0), np.zeros(N_LEVEL), gtsam.noiseModel.Diagonal.Sigmas(
                fs.config.level_prior_sigma()))]


def _field_families(inp: GraphInputs, fs, imu_int) -> list[FactorFamily]:
    """Knot-source rows, the reference field, the sea-level process and the gravitation."""
    cfg = fs.config
    families = list(knot_source_families(fs.knots, fs.kernel, fs.basis, fs.residual_sigma(),
                                         fs.residual_length))
    if fs.reference is not None:
        ref = fs.reference
        families.extend(reference_field_families(ref.a_src, ref.a_level, ref.offset,
                                                 ref.observed, ref.sigma, ref.xy, ref.length))
    if fs.sea_level is not None:
        families.extend(sea_level_families(fs.sea_level))
    t_mid = 0.5 * (inp.t_key[imu_int] + inp.t_key[imu_int + 1])
    span = inp.t_key[imu_int + 1] - inp.t_key[imu_int]
    families.append(knot_gravitation_family(
        inp.ellipsoid, fs.knots, fs.layer.rot_eo, imu_int, t_mid, span, inp.tide_up[imu_int],
        fs.ssh_interval[imu_int], fs.water, cfg.white_density * MGAL, sea_level=fs.sea_level,
        sea_tide=fs.tide_interval[imu_int]))
    return families
