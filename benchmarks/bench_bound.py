"""Analysis: the information bound on the map's dg, xi and eta for a scenario's real plan.

An independent reduced model, written from the physics and not from the joint graph's code
(no import of its factors or priors): the posterior sigma of the disturbance at the covered
map nodes by generalised least squares / collocation on the scenario's mission plan (the
simulator's own planner, ``build_trajectory``), with the field's covariance fitted to the
scenario's TRUE field.

The field. The disturbance potential is taken as that of layers of equivalent sources with
white (iid) surface density, i.e. a Gaussian process whose covariance is the Poisson-kernel
("reciprocal distance") model: for a layer at height u_L and two points p1, p2 above it,
``H = (u1 - u_L) + (u2 - u_L)``, horizontal separation ``r``, ``R = sqrt(r^2 + H^2)``, the
potential covariance is ``-A ln(H + R)`` and the covariance of the disturbance vector
``delta_g = grad T`` follows by differentiation (:func:`field_cov`):
``C_uu = A H / R^3``, ``C_xu = A r_x / R^3``, ``C_xx = A (1 / (R (H + R)) - r_x^2 (H + 2 R)
/ (R^3 (H + R)^2))``, ``C_xy = -A r_x r_y (H + 2 R) / (R^3 (H + R)^2)``. dg = -delta_g_up,
xi = -delta_g_north / g, eta = -delta_g_east / g. So dg, xi and eta, at every depth, have one
consistent covariance: harmonic continuation between depths and the coupling of the deflections
to dg are physics of the model. Two layers (a shallow and a deep one) plus a constant level
(dg, xi, eta; prior ``--level-sigma``) are fitted by restricted maximum likelihood to the true
dg, xi and eta along the tack and tie lines of the scenario (the simulator's own field,
``TruthField``: prisms, spheres, background; pooled over ``--seeds`` when the scenario draws
random bodies); the water layer and the tides are deterministic and taken as known.

The observations, one per step of ``--dt`` (averages over the step, sampled at its midpoint),
at every step of the mission except the surfacings for GNSS (waves), the gravity-tie rests
included; the vehicle's depth, DVL and position are taken as giving the kinematic acceleration
and the position exactly (the assumption that makes this a bound):

- vertical: ``dg + b_z + white``; b_z = turn-on constant (``accel_bias_sigma``, with the
  scale factor's ``accel_scale_sigma x g``) + drift (``accel_bias_drift`` x t) + random walk
  (``accel_bias_random_walk``) + Gauss-Markov (``accel_bias_instability``,
  ``accel_bias_time``); white ``accel_vrw / sqrt(dt)``;
- horizontal (north, east; in arcsec of tilt, g = 4.75 mGal per arcsec):
  ``(xi, eta) - tilt + R(heading) b_h / g + white``, with b_h the body-axes horizontal
  accelerometer biases (the same process as b_z per axis, the constant widened by the
  misalignment ``accel_misalignment_sigma x g``) rotated by the heading, so that it reverses
  on reversed lines; the tilt error = initial tilt (``--tilt-sigma``: the alignment levels the
  platform with the same accelerometers, so it does not know the deflection) + the integral of
  the body-axes gyro bias rotated by the heading (constant ``gyro_bias_sigma``, drift
  ``gyro_bias_drift``, random walk, Gauss-Markov ``gyro_bias_instability``/``gyro_bias_time``)
  + the gyro x/y axis misalignment toward z times the heading changes
  (``gyro_misalignment_sigma``: a tilt step at every turn) + angle random walk
  (``gyro_arw``);
- gravity ties: dg at the tie point (at the surface) to ``gravity_ties.sigma``, and xi, eta
  there to ``deflection_sigma`` when the scenario gives tie deflections.

Left out, i.e. taken as known (each would only add unknowns): the heading error and the
Earth-rate coupling of the attitude errors (which turns a tilt at Omega sin(lat) and feeds the
heading error into the tilt), Schuler dynamics (no velocity error: the DVL is exact), gyro
scale factors, the DVL's and depth sensor's own errors, accelerometer non-linearity.

The fixed effects (constants and drifts, initial tilt, level) are eliminated exactly
(universal-kriging form with their Gaussian priors); the stochastic parts (field, random walks,
Gauss-Markov processes, the integrated gyro noise) enter the observations' covariance.

Output per scenario and variant: over the covered nodes (within 0.75 grid spacing of a tack or
tie state on the product grid the run builds): the rms posterior sigma of dg, xi, eta, the
sigma of their level (mean over the covered nodes) and the rms sigma of the level-removed
(relative) values, with the prior (fitted field) relative sigma and the true field's own
variation there for comparison. Variants: ``bundled`` (the scenario's plan and sensors);
``no_tie_lines`` (the plan without the E-W tie lines); ``deflections`` (the ties' deflections
withheld or, where the scenario has none, given at 1"); ``dg_only`` and ``horizontal_only``
(only the vertical or only the horizontal accelerometer rows, the ties kept: where the
deflection pattern comes from); ``scaled`` (the fitted field's variance scaled so that its
relative dg sigma over the covered nodes equals the true field's variation there: how much
the bound depends on the fit). ``--consistency JSON`` adds the ratio of the joint method's
pooled rms error (benchmarks/bench_consistency.py; a JSON or its ``--work`` folder) to this
bound over the same nodes (``vgrav evaluate``'s covered area: one grid spacing of a tack
state).

Note on the deflection level: the constant xi, eta level enters the horizontal rows only as
level - initial tilt, and the initial tilt has a wide prior (``--tilt-sigma``), so without
deflections at the ties (or a reference field) the data do not determine the level: its
posterior sigma is its prior (the level prior plus the fitted field's long-wavelength part
that the dg data do not resolve). The relative (level-removed) pattern is determined by the
data.

Usage::

    .venv/bin/python benchmarks/bench_bound.py                      # all scenarios -> docs
    .venv/bin/python benchmarks/bench_bound.py --scenario seamount --no-write
    .venv/bin/python benchmarks/bench_bound.py --consistency benchmarks/results/consistency.json
    .venv/bin/python benchmarks/bench_bound.py --self-test
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
SECTION = "## Reduced-model bound (issue 12 item 9)"
#: earlier headings of this section (bench_dg_bound.py's, the first draft's): replaced
OLD_SECTIONS = ("## dg information bound", "## Information bound (dg, xi, eta)")
SCENARIOS = ("demo", "tsl-reference", "seamount", "two-depth", "gravimeter", "tide-mismatch",
             "tide-given", "long")
COMPONENTS = ("dg", "xi", "eta")
UNITS = {"dg": "mGal", "xi": "\"", "eta": "\""}
#: standard gravity (m/s^2) and the horizontal specific force of one arcsec of tilt (mGal)
G0 = 9.80665
ARCSEC = math.pi / 648000.0
G_ARCSEC = G0 * ARCSEC / 1e-5
#: GP component index -> (axis of the disturbance vector e=0, n=1, u=2; scale to it)
_AXIS = (2, 1, 0)
_SCALE = (-1.0, -1.0 / G_ARCSEC, -1.0 / G_ARCSEC)


# --------------------------------------------------------------------------------------------
# the field's covariance


@dataclass(frozen=True)
class Layer:
    """A layer of iid equivalent sources at height ``u_layer`` (tangent-frame up, m) with
    amplitude ``amplitude`` (mGal^2 m^2): dg has variance A / (2 d)^2 at d above the layer."""

    u_layer: float
    amplitude: float

    def dg_sigma(self, u: float) -> float:
        """Prior dg standard deviation (mGal) of this layer at height ``u``."""
        return math.sqrt(self.amplitude) / (2.0 * (u - self.u_layer))


def _block(ax1: int, ax2: int, rx, ry, h) -> np.ndarray:
    """Cov(delta_g_ax1(p1), delta_g_ax2(p2)) / A for axes 0 = east, 1 = north, 2 = up."""
    r2 = rx * rx + ry * ry + h * h
    r = np.sqrt(r2)
    r3 = r2 * r
    if ax1 == 2 and ax2 == 2:
        return h / r3
    if ax2 == 2:
        return (rx if ax1 == 0 else ry) / r3
    if ax1 == 2:
        return -(rx if ax2 == 0 else ry) / r3
    a = h + r
    q = (h + 2.0 * r) / (r3 * a * a)
    if ax1 == ax2:
        d = rx if ax1 == 0 else ry
        return 1.0 / (r * a) - d * d * q
    return -rx * ry * q


def field_cov(p1, c1, p2, c2, layers: Sequence[Layer]) -> np.ndarray:
    """Covariance of field components at points ``p1`` (n1, 3: east, north, up; m) with
    components ``c1`` (0 dg mGal, 1 xi arcsec, 2 eta arcsec) and at ``p2``, ``c2``."""
    p1, p2 = np.asarray(p1, float).reshape(-1, 3), np.asarray(p2, float).reshape(-1, 3)
    c1, c2 = np.asarray(c1, int).ravel(), np.asarray(c2, int).ravel()
    out = np.zeros((p1.shape[0], p2.shape[0]))
    for i in range(3):
        rows = np.flatnonzero(c1 == i)
        if rows.size == 0:
            continue
        for j in range(3):
            cols = np.flatnonzero(c2 == j)
            if cols.size == 0:
                continue
            a, b = p1[rows], p2[cols]
            rx = a[:, None, 0] - b[None, :, 0]
            ry = a[:, None, 1] - b[None, :, 1]
            blk = np.zeros((rows.size, cols.size))
            for lay in layers:
                h = (a[:, None, 2] - lay.u_layer) + (b[None, :, 2] - lay.u_layer)
                if np.any(h <= 0.0):
                    raise ValueError("a point lies below a source layer")
                blk += lay.amplitude * _block(_AXIS[i], _AXIS[j], rx, ry, h)
            out[np.ix_(rows, cols)] = _SCALE[i] * _SCALE[j] * blk
    return out


def truth_components(fld, p) -> np.ndarray:
    """(n, 3) true dg (mGal), xi, eta (arcsec) of the bodies + background at tangent points
    (the water layer, deterministic, left out)."""
    g = fld.bodies_tangent(np.asarray(p, float)) / 1e-5          # mGal, east north up
    return np.column_stack([-g[:, 2], -g[:, 1] / G_ARCSEC, -g[:, 0] / G_ARCSEC])


# --------------------------------------------------------------------------------------------
# fitting the covariance to the true field (restricted maximum likelihood)

#: white misfit allowed in the fit (dg mGal, xi, eta arcsec): numerical, far below the signal
FIT_NUGGET = (0.02, 0.005, 0.005)


@dataclass(frozen=True)
class FieldFit:
    layers: tuple[Layer, ...]
    u_ref: float            # the height the layer depths are given below (deepest data)
    n_points: int
    n_sets: int
    nll: float

    def describe(self, u_map: float) -> str:
        parts = [f"layer {k + 1}: {self.u_ref - lay.u_layer:.0f} m below the deepest data, "
                 f"dg sigma {lay.dg_sigma(u_map):.2f} mGal at the map depth"
                 for k, lay in enumerate(self.layers)]
        return "; ".join(parts)


def _reml(layers, sets) -> float:
    total = 0.0
    for p, z, comp in sets:
        cov = field_cov(p, comp, p, comp, layers)
        cov[np.diag_indices_from(cov)] += np.asarray(FIT_NUGGET)[comp] ** 2
        try:
            chol = sla.cholesky(cov, lower=True)
        except np.linalg.LinAlgError:
            return 1e30
        f = np.stack([comp == k for k in range(3)], axis=1).astype(float)
        lz = sla.solve_triangular(chol, z, lower=True)
        lf = sla.solve_triangular(chol, f, lower=True)
        q, rr = np.linalg.qr(lf)
        res = lz - q @ (q.T @ lz)
        total += (np.sum(np.log(np.diag(chol))) + 0.5 * res @ res
                  + np.sum(np.log(np.abs(np.diag(rr)))))
    return float(total)


def fit_field(sets: Sequence[tuple[np.ndarray, np.ndarray]], u_ref: float, *,
              n_layers: int = 2, depth0: float = 100.0) -> FieldFit:
    """Fit ``n_layers`` source layers below ``u_ref`` to the true field.

    ``sets``: one (points (n, 3), values (n, 3): dg, xi, eta) per independent realisation
    (seed); each set has its own constant level (restricted likelihood)."""
    data = []
    sd = []
    for p, v in sets:
        n = p.shape[0]
        comp = np.repeat(np.arange(3), n)
        data.append((np.tile(p, (3, 1)), v.T.ravel(), comp))
        sd.append(np.std(v[:, 0]))
    s0 = max(float(np.mean(sd)), 0.1)

    def unpack(theta):
        layers, depth = [], 0.0
        for k in range(n_layers):
            depth += math.exp(theta[2 * k + 1])
            layers.append(Layer(u_ref - depth, (math.exp(theta[2 * k]) * 2.0 * depth) ** 2))
        return tuple(layers)

    theta0 = []
    depth = 0.0
    for k in range(n_layers):
        step = depth0 * (4.0 ** k) - depth
        depth += step
        theta0 += [math.log(s0 / math.sqrt(n_layers)), math.log(step)]
    lo = [math.log(1e-3), math.log(5.0)] * n_layers
    hi = [math.log(1e3), math.log(2e4)] * n_layers
    res = minimize(lambda th: _reml(unpack(th), data), np.array(theta0), method="L-BFGS-B",
                   bounds=list(zip(lo, hi, strict=True)), options={"maxiter": 200})
    return FieldFit(unpack(res.x), u_ref, sum(p.shape[0] for p, _ in sets), len(sets),
                    float(res.fun))


# --------------------------------------------------------------------------------------------
# the mission plan


@dataclass
class Plan:
    """A scenario's plan on steps of ``dt``: step midpoints ``t`` (s), tangent positions
    ``pos`` (n, 3), mean body-to-north/east rotation over each step ``rot`` (n, 2, 2), the
    integrals of the rotation to each midpoint for the gyro terms (``int_r`` s, ``int_rt``
    s h, ``int_rpsi`` rad), the steps that observe (``keep``), the ties (midpoint position,
    t0, t1) and the tack/tie states (lon, lat, kind) at 1 s for the grid and the cover."""

    dt: float
    t: np.ndarray
    pos: np.ndarray
    rot: np.ndarray
    int_r: np.ndarray
    int_rt: np.ndarray
    int_rpsi: np.ndarray
    keep: np.ndarray
    ties: list[tuple[np.ndarray, float, float]]
    line_lon: np.ndarray
    line_lat: np.ndarray
    line_kind: np.ndarray
    line_pos: np.ndarray
    line_depth: np.ndarray
    hours: float
    line_km: float


def _rot2(psi) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def build_plan(sc, fld, dt: float) -> Plan:
    """The plan of scenario ``sc`` (positions in the tangent frame of ``fld``)."""
    from vgrav.surveys.trajectory import build_trajectory

    if abs(dt - round(dt)) > 1e-9 or dt < 1:
        raise ValueError("dt must be a whole number of seconds")
    dt = float(round(dt))
    traj = build_trajectory(sc, np.random.default_rng(0))
    n = math.floor(traj.duration / dt)
    # 1 s cells for the rotation integrals
    t_f = np.arange(n * int(dt)) + 0.5
    smp = traj.evaluate(t_f)
    psi = np.unwrap(np.radians(traj.truth(t_f, smp)["heading"]))
    rot_f = _rot2(psi)
    dpsi = np.gradient(psi)
    rot = rot_f.reshape(n, int(dt), 2, 2).mean(axis=1)
    t = (np.arange(n) + 0.5) * dt

    def integral(w):
        c = np.concatenate([np.zeros((1, 2, 2)), np.cumsum(rot_f * w[:, None, None], axis=0)])
        return c[(t).astype(int)]          # cells before the midpoint (t is k dt + dt/2)

    int_r = integral(np.ones_like(t_f))
    int_rt = integral(t_f / 3600.0)
    int_rpsi = integral(dpsi)
    pos = fld.tangent(traj.evaluate(t).r_e)
    keep = np.ones(n, bool)
    for ph in traj.phases:
        if ph.kind == "surface":
            keep &= ~((t >= ph.t_start) & (t < ph.t_end))
    ties = []
    for a, b in traj.ties:
        keep |= (t >= a) & (t < b)
        ties.append((fld.tangent(traj.evaluate(np.array([0.5 * (a + b)])).r_e)[0], a, b))
    t_l, k_l = [], []
    for ph in traj.phases:
        if ph.kind in ("tack", "tie"):
            tt = np.arange(ph.t_start, ph.t_end, 1.0)
            t_l.append(tt)
            k_l.append(np.full(tt.size, ph.kind))
    t_l = np.concatenate(t_l)
    s_l = traj.evaluate(t_l)
    tr = traj.truth(t_l, s_l)
    return Plan(dt, t, pos, rot, int_r, int_rt, int_rpsi, keep, ties, tr["lon"], tr["lat"],
                np.concatenate(k_l), fld.tangent(s_l.r_e),
                traj.sea_surface(t_l) - tr["h"], traj.duration / 3600.0,
                sum(ln.length for ln in traj.lines) / 1000.0)


# --------------------------------------------------------------------------------------------
# sensor error model


@dataclass(frozen=True)
class Sensors:
    """The sensor figures the bound uses (the scenario's true ones; units as [imu])."""

    accel_vrw: float = 1.0
    accel_bias_sigma: float = 10.0
    accel_bias_drift: float = 10.0
    accel_bias_random_walk: float = 2.0
    accel_bias_instability: float = 0.0
    accel_bias_time: float = 3600.0
    accel_scale_sigma: float = 20.0
    accel_misalignment_sigma: float = 0.0
    gyro_arw: float = 0.002
    gyro_bias_sigma: float = 0.01
    gyro_bias_drift: float = 0.0
    gyro_bias_random_walk: float = 0.0
    gyro_bias_instability: float = 0.003
    gyro_bias_time: float = 3600.0
    gyro_misalignment_sigma: float = 0.0
    tie_sigma: float = 0.05
    tie_deflection_sigma: float = 0.0      # 0: the ties give no deflection

    @classmethod
    def from_scenario(cls, sc, *, declared: bool = False) -> Sensors:
        """The scenario's true figures, or with ``declared`` those survey.toml states
        (``[imu.declared]`` over the true ones: what the processor is told)."""
        imu, gt = sc.imu, sc.gravity_ties
        keys = {k: float(getattr(imu, k)) for k in cls.__dataclass_fields__
                if hasattr(imu, k)}
        if declared:
            keys.update({k: float(v) for k, v in (imu.declared or {}).items() if k in keys})
        defl = gt.deflection_sigma if gt.deflection and gt.deflection_sigma > 0 else 0.0
        return cls(**keys, tie_sigma=max(gt.sigma, 1e-3), tie_deflection_sigma=defl)


def _process_cov(t, rw: float, gm: float, tau: float) -> np.ndarray:
    """Covariance of random walk (``rw`` per sqrt(s), from 0 at t = 0) + stationary
    Gauss-Markov (``gm``, ``tau`` s) at times ``t``."""
    out = np.zeros((t.size, t.size))
    if rw:
        out += rw * rw * np.minimum(t[:, None], t[None, :])
    if gm:
        out += gm * gm * np.exp(-np.abs(t[:, None] - t[None, :]) / tau)
    return out


def _rotated(c: np.ndarray, rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """(2 na, 2 nb) covariance [north rows; east rows] of R_a x_a, R_b x_b for body-axes
    processes with iid axes of covariance ``c`` (na, nb)."""
    na, nb = c.shape
    out = np.empty((2 * na, 2 * nb))
    for i in range(2):
        for j in range(2):
            rr = np.einsum("ik,jk->ij", rot_a[:, i, :], rot_b[:, j, :])
            out[i * na:(i + 1) * na, j * nb:(j + 1) * nb] = c * rr
    return out


# --------------------------------------------------------------------------------------------
# the bound


@dataclass
class Observations:
    """Observation rows: positions, GP components, stochastic covariance ``cov`` (field
    excluded), fixed-effect design ``design`` with prior variances ``beta_var``."""

    pos: np.ndarray
    comp: np.ndarray
    cov: np.ndarray
    design: np.ndarray
    beta_var: np.ndarray
    names: list[str]


def observations(plan: Plan, sen: Sensors, *, tie_deflection: bool | float = True,
                 vertical: bool = True, horizontal: bool = True,
                 level_sigma: tuple[float, float] = (100.0, 10.0),
                 tilt_sigma: float = 3600.0) -> Observations:
    """The reduced model's observations for ``plan`` with sensors ``sen`` (module docstring).

    ``tie_deflection``: False withholds the ties' deflections, a number gives them at that
    sigma (arcsec) even where the scenario has none, True uses the scenario's.
    ``vertical``, ``horizontal``: False drops the vertical (dg) or the horizontal
    accelerometer rows (the ties stay)."""
    k = np.flatnonzero(plan.keep)
    nk = k.size
    t = plan.t
    dt = plan.dt
    th = t[k] / 3600.0
    rot = plan.rot[k]
    g2 = G_ARCSEC * G_ARCSEC
    # stochastic covariance of the step observations: vertical, then north, then east
    rw_a = sen.accel_bias_random_walk / 60.0                    # mGal / sqrt(s)
    c_acc = _process_cov(t[k], rw_a, sen.accel_bias_instability, sen.accel_bias_time)
    cov_v = c_acc + np.eye(nk) * sen.accel_vrw ** 2 / dt
    cov_h = _rotated(c_acc, rot, rot) / g2
    cov_h[np.diag_indices_from(cov_h)] += sen.accel_vrw ** 2 / dt / g2
    # tilt: gyro bias random walk + Gauss-Markov (deg/h = arcsec/s), body axes, integrated
    rw_g = sen.gyro_bias_random_walk / 60.0
    if rw_g or sen.gyro_bias_instability:
        n = t.size
        c_g = _process_cov(t, rw_g, sen.gyro_bias_instability, sen.gyro_bias_time)
        integ = np.tril(np.full((n, n), dt), -1) + np.eye(n) * (0.5 * dt)
        q = _rotated(c_g, plan.rot, plan.rot)
        big = np.kron(np.eye(2), integ)
        tilt = big @ q @ big.T
        sel = np.concatenate([k, n + k])
        cov_h += tilt[np.ix_(sel, sel)]
    arw = sen.gyro_arw * 60.0                                   # arcsec / sqrt(s)
    if arw:
        m = arw * arw * np.minimum(t[k][:, None], t[k][None, :])
        cov_h += np.kron(np.eye(2), m)
    pos_steps = plan.pos[k]
    rows_pos = [pos_steps, pos_steps, pos_steps]
    rows_comp = [np.zeros(nk, int), np.ones(nk, int), np.full(nk, 2)]
    tie_sig: list[float] = []
    defl_sigma = (sen.tie_deflection_sigma if tie_deflection is True else
                  0.0 if tie_deflection is False else float(tie_deflection))
    tie_comp = []
    for p, _a, _b in plan.ties:
        rows_pos.append(p[None, :])
        rows_comp.append(np.array([0]))
        tie_sig.append(sen.tie_sigma)
        tie_comp.append(0)
        if defl_sigma > 0:
            rows_pos.append(np.vstack([p, p]))
            rows_comp.append(np.array([1, 2]))
            tie_sig += [defl_sigma, defl_sigma]
            tie_comp += [1, 2]
    nt = len(tie_sig)
    n_obs = 3 * nk + nt
    cov = np.zeros((n_obs, n_obs))
    cov[:nk, :nk] = cov_v
    cov[nk:3 * nk, nk:3 * nk] = cov_h
    cov[3 * nk:, 3 * nk:] = np.diag(np.square(tie_sig))
    # fixed effects
    cols, var, names = [], [], []

    def add(name, sigma, col):
        if sigma > 0:
            cols.append(col)
            var.append(sigma * sigma)
            names.append(name)

    zero = np.zeros(n_obs)
    tie_comp = np.asarray(tie_comp, int)
    for c, name in enumerate(COMPONENTS):
        col = zero.copy()
        col[c * nk:(c + 1) * nk] = 1.0
        col[3 * nk:] = tie_comp == c
        add(f"level {name}", level_sigma[0] if c == 0 else level_sigma[1], col)
    g_mgal = G0 / 1e-5
    const_z = math.hypot(sen.accel_bias_sigma, sen.accel_scale_sigma * 1e-6 * g_mgal)
    col = zero.copy()
    col[:nk] = 1.0
    add("accel z constant", const_z, col)
    col = zero.copy()
    col[:nk] = th
    add("accel z drift", sen.accel_bias_drift, col)
    const_h = math.hypot(sen.accel_bias_sigma, sen.accel_misalignment_sigma * G_ARCSEC)
    for axis in range(2):
        for label, sigma, w in (("constant", const_h, 1.0), ("drift", sen.accel_bias_drift, th)):
            col = zero.copy()
            col[nk:2 * nk] = rot[:, 0, axis] * w / G_ARCSEC
            col[2 * nk:3 * nk] = rot[:, 1, axis] * w / G_ARCSEC
            add(f"accel {'xy'[axis]} {label}", sigma, col)
    for axis in range(2):
        col = zero.copy()
        col[(1 + axis) * nk:(2 + axis) * nk] = -1.0
        add(f"initial tilt {'NE'[axis]}", tilt_sigma, col)
    for axis in range(2):
        for label, sigma, integral in (
                ("gyro constant", sen.gyro_bias_sigma, plan.int_r),
                ("gyro drift", sen.gyro_bias_drift, plan.int_rt),
                ("gyro misalignment", sen.gyro_misalignment_sigma, plan.int_rpsi)):
            col = zero.copy()
            col[nk:2 * nk] = -integral[k, 0, axis]
            col[2 * nk:3 * nk] = -integral[k, 1, axis]
            add(f"{label} {'xy'[axis]}", sigma, col)
    design = np.column_stack(cols)
    use = np.r_[np.full(nk, vertical), np.full(2 * nk, horizontal), np.ones(nt, bool)]
    return Observations(np.vstack(rows_pos)[use], np.concatenate(rows_comp)[use],
                        cov[np.ix_(use, use)], design[use], np.asarray(var), names)


class Collocation:
    """The reduced model's estimator: least-squares collocation of (dg, xi, eta) at ``nodes``
    (n, 3) from the observations, the fixed effects eliminated with their Gaussian priors
    (universal kriging). Rows of the node vectors: [dg of every node, xi..., eta...]."""

    def __init__(self, obs: Observations, layers: Sequence[Layer], nodes: np.ndarray):
        n = nodes.shape[0]
        pn = np.tile(nodes, (3, 1))
        cn = np.repeat(np.arange(3), n)
        self.obs = obs
        self.c_nn = field_cov(pn, cn, pn, cn, layers)
        self.c_no = field_cov(pn, cn, obs.pos, obs.comp, layers)
        s = field_cov(obs.pos, obs.comp, obs.pos, obs.comp, layers) + obs.cov
        f = obs.design
        # the level columns are the fixed effects that also reach the nodes
        self.f_n = np.zeros((3 * n, f.shape[1]))
        for c, name in enumerate(COMPONENTS):
            if f"level {name}" in obs.names:
                self.f_n[c * n:(c + 1) * n, obs.names.index(f"level {name}")] = 1.0
        self.fac = sla.cho_factor(s, lower=True)
        self.k_f = sla.cho_solve(self.fac, f)
        self.m = np.diag(1.0 / obs.beta_var) + f.T @ self.k_f

    def posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """Posterior and prior covariance of the node values."""
        k_on = sla.cho_solve(self.fac, self.c_no.T)
        e = self.f_n - self.c_no @ self.k_f
        post = self.c_nn - self.c_no @ k_on + e @ np.linalg.solve(self.m, e.T)
        prior = self.c_nn + (self.f_n * self.obs.beta_var) @ self.f_n.T
        return 0.5 * (post + post.T), prior

    def estimate(self, y: np.ndarray) -> np.ndarray:
        """The node values (3n,) from observations ``y`` (rows of ``obs``; dg mGal, arcsec)."""
        f = self.obs.design
        beta = np.linalg.solve(self.m, f.T @ sla.cho_solve(self.fac, y))
        return self.c_no @ sla.cho_solve(self.fac, y - f @ beta) + self.f_n @ beta


def posterior(obs: Observations, layers: Sequence[Layer], nodes: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Posterior and prior covariance of (dg, xi, eta) at ``nodes`` (n, 3), rows ordered
    [dg of every node, xi..., eta...]."""
    return Collocation(obs, layers, nodes).posterior()


def summarize(cov: np.ndarray, mask: np.ndarray) -> dict[str, dict[str, float]]:
    """Per component over the nodes ``mask`` (of the n nodes in ``cov``'s blocks): rms sigma,
    level sigma (of the mean) and the rms sigma of the level-removed values."""
    n = mask.size
    out = {}
    for c, name in enumerate(COMPONENTS):
        idx = c * n + np.flatnonzero(mask)
        p = cov[np.ix_(idx, idx)]
        m = idx.size
        d = np.eye(m) - 1.0 / m
        rel = d @ p @ d
        out[name] = {"rms": float(np.sqrt(np.mean(np.diag(p)))),
                     "level": float(np.sqrt(max(p.sum(), 0.0)) / m),
                     "relative": float(np.sqrt(max(np.mean(np.diag(rel)), 0.0)))}
    return out


# --------------------------------------------------------------------------------------------
# the estimator on the true field: is the bound achieved, and what an honest z looks like


def _jittered_cholesky(cov: np.ndarray) -> np.ndarray:
    scale = float(np.mean(np.diag(cov)))
    return np.linalg.cholesky(cov + np.eye(cov.shape[0]) * (1e-12 * scale))


def realised(est: Collocation, post: np.ndarray, fld, nodes: np.ndarray, mask: np.ndarray, *,
             draws: int = 400, seed: int = 0, truth: Observations | None = None
             ) -> dict[str, dict[str, float]]:
    """The reduced model's estimator applied to the TRUE field (the simulator's prisms, not a
    draw of the fitted covariance) plus sensor errors drawn from the model (the stochastic
    part and the fixed effects from their priors), ``draws`` times.

    Per component over the nodes ``mask``: the rms level error against the level sigma, the
    level error with no sensor error at all (what the field's departure from the fitted
    covariance costs), the rms relative error against the relative sigma, and the per-draw
    z = rms(error / sigma) as bench_consistency computes it per survey: pooled, the fraction
    of draws inside its per-survey band, its 5-95 % range and the fraction of 12-draw pools
    inside the pooled band. So it shows whether the bound is achieved on this field, and what
    the z of an estimator whose sigma is exact looks like.

    ``truth``: draw the sensor errors from these observations' model instead (the same rows;
    the true sensor figures where ``est`` was built with the declared ones)."""
    from bench_consistency import Z_POOLED, Z_SURVEY

    obs = est.obs
    src = truth if truth is not None else obs
    n = nodes.shape[0]
    rows = np.arange(obs.comp.size)
    truth_obs = truth_components(fld, obs.pos)[rows, obs.comp]
    truth_nodes = truth_components(fld, nodes).T.ravel()
    chol = _jittered_cholesky(src.cov)
    sensor = np.array([not nm.startswith("level") for nm in src.names])
    sd_beta = np.where(sensor, np.sqrt(src.beta_var), 0.0)
    sigma = np.sqrt(np.maximum(np.diag(post), 0.0))
    rng = np.random.default_rng(seed)
    field_only = est.estimate(truth_obs) - truth_nodes
    levels = np.zeros((draws, 3))
    rel = np.zeros((draws, 3))
    z = np.zeros((draws, 3))
    z_rel = np.zeros((draws, 3))
    # the per-node sigma of the level-removed values over the mask (as map.csv *_rel_sigma)
    m_idx = np.flatnonzero(mask)
    centre = np.eye(m_idx.size) - 1.0 / m_idx.size
    rel_sigma = []
    for c in range(3):
        blk = post[np.ix_(c * n + m_idx, c * n + m_idx)]
        rel_sigma.append(np.sqrt(np.maximum(np.diag(centre @ blk @ centre), 1e-30)))
    for d in range(draws):
        y = (truth_obs + chol @ rng.standard_normal(rows.size)
             + src.design @ (sd_beta * rng.standard_normal(sd_beta.size)))
        err = est.estimate(y) - truth_nodes
        for c in range(3):
            e = err[c * n:(c + 1) * n][mask]
            levels[d, c] = e.mean()
            rel[d, c] = np.sqrt(np.mean((e - e.mean()) ** 2))
            z[d, c] = np.sqrt(np.mean((e / sigma[c * n:(c + 1) * n][mask]) ** 2))
            z_rel[d, c] = np.sqrt(np.mean(((e - e.mean()) / rel_sigma[c]) ** 2))
    claimed = summarize(post, mask)
    out = {}
    pools = draws // 12
    for c, name in enumerate(COMPONENTS):
        zc = z[:, c]
        pooled12 = np.sqrt(np.mean(zc[:pools * 12].reshape(pools, 12) ** 2, axis=1))
        out[name] = {
            "level_sigma": claimed[name]["level"],
            "level_rms": float(np.sqrt(np.mean(levels[:, c] ** 2))),
            "field_level": float(field_only[c * n:(c + 1) * n][mask].mean()),
            "relative_sigma": claimed[name]["relative"],
            "relative_rms": float(np.sqrt(np.mean(rel[:, c] ** 2))),
            "z_pooled": float(np.sqrt(np.mean(zc ** 2))),
            "z_in_survey_band": float(np.mean((zc >= Z_SURVEY[0]) & (zc <= Z_SURVEY[1]))),
            "z_p05": float(np.percentile(zc, 5)), "z_p95": float(np.percentile(zc, 95)),
            "pooled12_in_band": float(np.mean((pooled12 >= Z_POOLED[0])
                                              & (pooled12 <= Z_POOLED[1]))),
            "relative_z_pooled": float(np.sqrt(np.mean(z_rel[:, c] ** 2))),
            "relative_z_p05": float(np.percentile(z_rel[:, c], 5)),
            "relative_z_p95": float(np.percentile(z_rel[:, c], 95)),
            "relative_z_in_survey_band": float(np.mean((z_rel[:, c] >= Z_SURVEY[0])
                                                       & (z_rel[:, c] <= Z_SURVEY[1]))),
            "draws": draws}
    return out


def true_vertical_error(folder: Path, t_mid: np.ndarray, dt: float) -> np.ndarray:
    """The simulated survey's own vertical accelerometer error (mGal) averaged over the
    observation steps ``t_mid`` +- dt/2: from its truth/sensors.csv (FRD body axes: the
    up specific force reads ``scale_z g - b_z``, so dg reads too high by
    ``(scale_z - 1) g - b_z``)."""
    import pandas as pd

    tab = pd.read_csv(folder / "truth" / "sensors.csv",
                      usecols=["t", "accel_bias_z", "accel_scale_z"])
    t = tab["t"].to_numpy(float)
    err = ((tab["accel_scale_z"].to_numpy(float) - 1.0) * G0
           - tab["accel_bias_z"].to_numpy(float)) / 1e-5
    csum = np.r_[0.0, np.cumsum(err)]
    lo = np.searchsorted(t, t_mid - 0.5 * dt)
    hi = np.maximum(np.searchsorted(t, t_mid + 0.5 * dt), lo + 1)
    hi = np.minimum(hi, t.size)
    lo = np.minimum(lo, hi - 1)
    return (csum[hi] - csum[lo]) / (hi - lo)


def oracle_levels(name: str, sc, plan: Plan, layers: Sequence[Layer], nodes: np.ndarray,
                  mask: np.ndarray, work: Path, log=print) -> dict[int, dict[str, float]]:
    """Per simulated survey of ``work`` (bench_consistency's ``--work``: WORK/NAME/seed-NNN):
    the dg level error over ``mask`` of the reduced estimator (dg rows and ties; the
    horizontal rows left out) given that survey's own true field and vertical accelerometer
    error: what an efficient estimator makes of the same sensor realisation the joint graph
    saw. The plan's times are the noise-free plan's (``build_trajectory`` with seed 0)."""
    folders = sorted((work / name).glob("seed-*"))
    folders = [f for f in folders if (f / "truth" / "sensors.csv").is_file()]
    if not folders:
        return {}
    sen = Sensors.from_scenario(sc)
    obs = observations(plan, sen, horizontal=False)
    est = Collocation(obs, layers, nodes)
    n = nodes.shape[0]
    k = np.flatnonzero(plan.keep)
    out = {}
    fixed = sc.field.random.count == 0
    shared = truth_fields(sc, (1,))[0] if fixed else None
    for folder in folders:
        seed = int(folder.name.split("-")[1])
        fld = shared if fixed else truth_fields(sc, (seed,))[0]
        y = truth_components(fld, obs.pos)[np.arange(obs.comp.size), obs.comp]
        y[:k.size] += true_vertical_error(folder, plan.t[k], plan.dt)
        err = est.estimate(y)[:n] - truth_components(fld, nodes)[:, 0]
        out[seed] = {"level": float(err[mask].mean())}
    log(f"  oracle: {len(out)} survey(s) of {work / name}")
    return out


# --------------------------------------------------------------------------------------------
# a scenario


def load(name: str):
    from vgrav.surveys.scenario import resolve_scenario

    path = SCENARIO_DIR / f"{name}.toml"
    return resolve_scenario(path if path.is_file() else name)


def truth_fields(sc, seeds: Sequence[int]) -> list:
    """The simulator's true field for each seed (the random bodies drawn from the seed's
    ``field`` stream as ``vgrav simulate`` draws them)."""
    from vgrav.surveys.simulate import STREAMS
    from vgrav.surveys.trajectory import build_trajectory
    from vgrav.surveys.truth_field import TruthField

    extent = build_trajectory(sc, np.random.default_rng(0)).line_extent()
    out = []
    for seed in seeds:
        ss = np.random.SeedSequence(seed).spawn(len(STREAMS))[STREAMS.index("field")]
        out.append(TruthField.from_scenario(sc, np.random.default_rng(ss), extent=extent))
    return out


def node_grid(sc, plan: Plan, fld):
    """The product grid as the run builds it (CRS of the tack and tie states, aligned to the
    spacing, their extent plus [map].margin), the node positions at the reference depth in the
    tangent frame, and the masks: ``covered`` (0.75 spacing of a tack or tie state) and
    ``evaluate`` (one spacing of a tack state: ``vgrav evaluate``'s covered area)."""
    from vgrav.factors.earth.geodesy import geodetic_to_ecef, product_crs
    from vgrav.factors.grid import MapGrid
    from vgrav.pipeline.config import MapConfig
    from vgrav.pipeline.evaluation.metrics import nodes_near

    lon, lat = plan.line_lon, plan.line_lat
    crs = product_crs(sc.products.crs, float(np.mean(lon)), float(np.mean(lat)))
    x, y = MapGrid(crs, 0.0, 0.0, 1.0, 2, 2).to_xy(lon, lat)
    grid = MapGrid.covering(crs, x, y, spacing=sc.products.grid_spacing,
                            margin=MapConfig().margin)
    ref = sc.scenario.reference_depth
    ref_depth = float(np.mean(plan.line_depth)) if ref == "mean" else float(ref)
    tack = plan.line_kind == "tack"
    covered = nodes_near(grid, x, y, 0.75 * grid.spacing)
    evaluate = nodes_near(grid, x[tack], y[tack], grid.spacing)
    use = covered | evaluate
    xn, yn = grid.node_xy()
    lon_n, lat_n = grid.to_lonlat(xn[use], yn[use])
    h = np.full(lon_n.shape, sc.scenario.sea_surface_height - ref_depth)
    pos = fld.tangent(geodetic_to_ecef(np.asarray(lat_n), np.asarray(lon_n), h, fld.ellipsoid))
    return pos, covered[use], evaluate[use], ref_depth


def scenario_bound(name: str, *, seeds: Sequence[int] = (1, 2, 3), dt: float = 30.0,
                   n_layers: int = 2, fit_points: int = 200,
                   level_sigma: tuple[float, float] = (100.0, 10.0),
                   tilt_sigma: float = 3600.0, draws: int = 400, work: Path | None = None,
                   log=print) -> dict[str, Any]:
    """Fit the field of scenario ``name`` and compute the bound for its plan and variants."""
    t0 = time.perf_counter()
    sc = load(name)
    fixed = sc.field.random.count == 0
    seeds = tuple(seeds)[:1] if fixed else tuple(seeds)
    fields = truth_fields(sc, seeds)
    plan = build_plan(sc, fields[0], dt)
    line_steps = np.zeros(plan.t.size, bool)
    # the fit samples: the step midpoints on the tack and tie lines
    from vgrav.surveys.trajectory import build_trajectory

    traj = build_trajectory(sc, np.random.default_rng(0))
    for ph in traj.phases:
        if ph.kind in ("tack", "tie"):
            line_steps |= (plan.t >= ph.t_start) & (plan.t < ph.t_end)
    idx = np.flatnonzero(line_steps)
    if idx.size > fit_points:
        idx = idx[np.round(np.linspace(0, idx.size - 1, fit_points)).astype(int)]
    p_fit = plan.pos[idx]
    obs_u = plan.pos[plan.keep, 2]
    u_ref = float(np.min(obs_u))
    depth0 = max(sc.area.water_depth - float(np.max(sc.motion.depth)), 20.0)
    fit = fit_field([(p_fit, truth_components(f, p_fit)) for f in fields], u_ref,
                    n_layers=n_layers, depth0=depth0)
    nodes, covered, evaluate, ref_depth = node_grid(sc, plan, fields[0])
    u_map = float(np.mean(nodes[:, 2]))
    log(f"{name}: field fitted to {fit.n_points} points x 3 components ({fit.n_sets} seed(s)): "
        f"{fit.describe(u_map)} ({time.perf_counter() - t0:.0f} s)")
    # the true field's own variation over the covered nodes (rms over the seeds)
    var = {c: [] for c in COMPONENTS}
    for f in fields:
        tv = truth_components(f, nodes[covered])
        for c, comp in enumerate(COMPONENTS):
            var[comp].append(float(np.std(tv[:, c])))
    pattern = {c: float(np.sqrt(np.mean(np.square(v)))) for c, v in var.items()}
    sen = Sensors.from_scenario(sc)
    has_defl = sen.tie_deflection_sigma > 0
    # (key, label, plan, tie deflections, vertical rows, horizontal rows, field variance
    # scale; 0: scaled to the truth's variation over the covered nodes)
    variants: list[tuple[str, str, Plan, bool | float, bool, bool, float]] = [
        ("bundled", "bundled plan", plan, True, True, True, 1.0)]
    if sc.lines.tie_count:
        variants.append(("no_tie_lines", "without the E-W tie lines",
                         build_plan(sc.replace(lines={"tie_count": 0}), fields[0], dt), True,
                         True, True, 1.0))
    variants.append(("deflections", "tie deflections withheld" if has_defl else
                     "tie deflections given (1\")", plan, False if has_defl else 1.0, True, True,
                     1.0))
    variants.append(("dg_only", "dg data only", plan, True, True, False, 1.0))
    variants.append(("horizontal_only", "horizontal accelerometer data only", plan, True, False,
                     True, 1.0))
    variants.append(("scaled", "field variance scaled", plan, True, True, True, 0.0))
    rows = []
    for key, label, vplan, defl, vertical, horizontal, scale in variants:
        t1 = time.perf_counter()
        obs = observations(vplan, sen, tie_deflection=defl, vertical=vertical,
                           horizontal=horizontal, level_sigma=level_sigma,
                           tilt_sigma=tilt_sigma)
        if scale == 0.0:
            # the fitted covariance scaled so that its relative dg sigma over the covered
            # nodes equals the true field's variation there
            scale = (pattern["dg"] / rows[0]["prior"]["dg"]["relative"]) ** 2
        layers = tuple(Layer(lay.u_layer, lay.amplitude * scale) for lay in fit.layers)
        est = Collocation(obs, layers, nodes)
        post, prior = est.posterior()
        row = {"key": key, "variant": label, "hours": vplan.hours, "line_km": vplan.line_km,
               "field_variance_scale": scale,
               "n_covered": int(covered.sum()), "n_evaluate": int(evaluate.sum()),
               "covered": summarize(post, covered), "evaluate": summarize(post, evaluate),
               "prior": summarize(prior, covered), "n_obs": int(obs.pos.shape[0])}
        if key == "bundled" and draws:
            row["realised"] = realised(est, post, fields[0], nodes, evaluate, draws=draws)
            if work is not None:
                row["oracle"] = oracle_levels(name, sc, vplan, layers, nodes, evaluate, work,
                                              log=log)
            if sc.imu.declared:
                # what an efficient estimator told survey.toml's sensor figures achieves on the
                # true sensors: the fair measure for a processor given those figures
                obs_d = observations(vplan, Sensors.from_scenario(sc, declared=True),
                                     tie_deflection=defl, level_sigma=level_sigma,
                                     tilt_sigma=tilt_sigma)
                est_d = Collocation(obs_d, layers, nodes)
                post_d, _ = est_d.posterior()
                row["declared"] = {
                    "evaluate": summarize(post_d, evaluate),
                    "realised": realised(est_d, post_d, fields[0], nodes, evaluate,
                                         draws=draws, truth=obs)}
        rows.append(row)
        b = row["covered"]
        log(f"  {label}: " + ", ".join(
            f"{c} {b[c]['rms']:.2f} (level {b[c]['level']:.2f}, rel {b[c]['relative']:.2f})"
            for c in COMPONENTS) + f" [{obs.pos.shape[0]} rows, {time.perf_counter() - t1:.0f} s]")
    return {"scenario": name, "seeds": list(seeds), "dt": dt, "ref_depth": ref_depth,
            "fit": {"layers": [{"depth_below_data": fit.u_ref - lay.u_layer,
                                "dg_sigma_map": lay.dg_sigma(u_map)} for lay in fit.layers],
                    "n_points": fit.n_points, "n_seeds": fit.n_sets},
            "pattern": pattern, "sensors": sen.__dict__, "variants": rows,
            "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------------------------
# closed-form checks


def self_test() -> list[tuple[str, float, float]]:
    """(name, computed, expected) of checks with closed-form or independent answers."""
    out = []
    # 1. the covariance against an explicit layer of iid point sources (unit density
    # variance, G = 1) on a 10 m grid over a disk of 3 km radius
    d, spacing, half = 100.0, 10.0, 3000.0
    xs = np.arange(-half, half + spacing / 2, spacing)
    qx, qy = np.meshgrid(xs, xs)
    disk = np.hypot(qx, qy) <= half
    q = np.column_stack([qx[disk], qy[disk], np.full(disk.sum(), -d)])
    pts = np.array([[0.0, 0.0, 0.0], [60.0, -35.0, 40.0]])

    def kern(p):                                   # gradient of 1/|p - q| w.r.t. p
        r = p[None, :] - q
        return -r / np.linalg.norm(r, axis=1)[:, None] ** 3

    k1, k2 = kern(pts[0]), kern(pts[1])
    explicit = k1.T @ k2 * spacing ** 2            # (3, 3) e n u
    # the sources beyond the disk: r_x^2 / r^6 integrated from ``half`` out, pi / (2 half^2)
    explicit[0, 0] += math.pi / (2.0 * half ** 2)
    explicit[1, 1] += math.pi / (2.0 * half ** 2)
    # sigma^2 of the source density 1 -> A = 2 pi G^2 sigma^2: with G = 1, A = 2 pi
    lay = [Layer(-d, 2.0 * math.pi)]
    comp_of_axis = (2, 1, 0)
    for a1 in range(3):
        for a2 in range(3):
            c = field_cov(pts[:1], [comp_of_axis[a1]], pts[1:], [comp_of_axis[a2]], lay)[0, 0]
            c /= _SCALE[comp_of_axis[a1]] * _SCALE[comp_of_axis[a2]]
            out.append((f"layer covariance {'enu'[a1]}{'enu'[a2]} vs explicit sources", c,
                        explicit[a1, a2]))
    # 2. a bias random walk between two ties (Brownian bridge), stationary points far apart
    # and uncorrelated: steps at A, N, A; perfect-ish field prior flat
    q_rw, sw, st, dt = 2.0, 0.3, 0.05, 600.0
    far = Layer(-5.0, (1e3 * 10.0) ** 2)          # sigma 1000 mGal at 5 m: r = 1e4 m apart
    pa, pnode = np.array([0.0, 0.0, 0.0]), np.array([1e4, 0.0, 0.0])
    t = np.array([0.5, 1.5, 2.5]) * dt
    n = 3
    pos = np.vstack([pa, pnode, pa, pa, pa])
    comp = np.zeros(5, int)
    cov = np.zeros((5, 5))
    cov[:3, :3] = _process_cov(t, q_rw / 60.0, 0.0, 1.0) + np.eye(3) * sw ** 2
    cov[3:, 3:] = np.eye(2) * st ** 2
    design = np.zeros((5, 1))
    design[:n, 0] = 1.0                           # the turn-on constant, flat prior
    obs = Observations(pos, comp, cov, design, np.array([1e8]), ["accel z constant"])
    post, _ = posterior(obs, [far], pnode[None, :])
    rw2 = (q_rw / 60.0) ** 2
    expected = sw ** 2 + sw ** 2 / 2 + st ** 2 / 2 + rw2 * dt / 2
    out.append(("random walk between two ties: dg variance at the middle node", post[0, 0],
                expected))
    # 3. heading reversal separates a body-fixed horizontal bias from xi: two steps at one
    # point, heading 0 then 180 deg: var(xi) = white^2 / 2 (bias and xi flat)
    sh = 0.1
    rot = _rot2(np.array([0.0, math.pi]))
    pos = np.vstack([pnode, pnode])
    obs = Observations(pos, np.array([1, 1]), np.eye(2) * sh ** 2,
                       np.column_stack([rot[:, 0, 0], rot[:, 0, 1]]), np.array([1e8, 1e8]),
                       ["accel x constant", "accel y constant"])
    post, _ = posterior(obs, [far], pnode[None, :])
    out.append(("reversed headings: xi variance", post[1, 1], sh ** 2 / 2))
    return out


# --------------------------------------------------------------------------------------------
# tables


def _f(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def _variant(r: dict, key: str) -> dict | None:
    return next((v for v in r["variants"] if v["key"] == key), None)


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _head(cells: Sequence[str]) -> list[str]:
    return [_row(cells), "|" + "---|" * len(cells)]


def bound_table(results: Sequence[dict]) -> str:
    """The bound per scenario: bundled plan, without the tie lines, tie deflections toggled;
    and the prior (fitted field + level prior) over the same nodes."""
    lines = _head(["scenario", "variant", "hours", "covered nodes", "dg (mGal)", "dg level",
                   "dg relative", "xi (\")", "xi level", "xi relative", "eta (\")",
                   "eta level", "eta relative"])
    for r in results:
        v = r["variants"][0]
        lines.append(_row([r["scenario"], "prior (fitted field + level)", "-",
                           str(v["n_covered"]),
                           *(_f(v["prior"][c][k]) for c in COMPONENTS
                             for k in ("rms", "level", "relative"))]))
        for key in ("bundled", "no_tie_lines", "deflections"):
            v = _variant(r, key)
            if v is None:
                continue
            b = v["covered"]
            lines.append(_row([r["scenario"], v["variant"], f"{v['hours']:.1f}",
                               str(v["n_covered"]),
                               *(_f(b[c][k]) for c in COMPONENTS
                                 for k in ("rms", "level", "relative"))]))
    return "\n".join(lines)


def source_table(results: Sequence[dict]) -> str:
    """Where the deflection pattern comes from: the relative xi, eta sigma with all data, dg
    data only, horizontal data only, against the prior's and the true variation; and the
    bound with the field variance scaled to the truth's."""
    lines = _head(["scenario", "true variation xi, eta", "prior relative xi, eta",
                   "all data", "dg data only", "horizontal data only",
                   "field variance scaled: factor; dg, xi rel, eta rel"])
    for r in results:
        cells = [r["scenario"], ", ".join(_f(r["pattern"][c]) for c in ("xi", "eta")),
                 ", ".join(_f(r["variants"][0]["prior"][c]["relative"]) for c in ("xi", "eta"))]
        for key in ("bundled", "dg_only", "horizontal_only"):
            v = _variant(r, key)
            cells.append("-" if v is None else
                         ", ".join(_f(v["covered"][c]["relative"]) for c in ("xi", "eta")))
        v = _variant(r, "scaled")
        cells.append("-" if v is None else
                     f"{v['field_variance_scale']:.1f}; {_f(v['covered']['dg']['rms'])}, "
                     f"{_f(v['covered']['xi']['relative'])}, "
                     f"{_f(v['covered']['eta']['relative'])}")
        lines.append(_row(cells))
    return "\n".join(lines)


def fit_table(results: Sequence[dict]) -> str:
    lines = _head(["scenario", "seeds", "fit points", "layer 1: depth below the deepest data "
                   "(m), dg sigma at the map depth (mGal)", "layer 2",
                   "true variation dg, xi, eta", "prior relative sigma dg, xi, eta"])
    for r in results:
        lay = r["fit"]["layers"]
        cells = [f"{x['depth_below_data']:.0f}, {x['dg_sigma_map']:.2f}" for x in lay]
        cells += ["-"] * (2 - len(cells))
        pr = r["variants"][0]["prior"]
        lines.append(_row([r["scenario"], " ".join(map(str, r["seeds"])),
                           str(r["fit"]["n_points"]), *cells[:2],
                           ", ".join(_f(r["pattern"][c]) for c in COMPONENTS),
                           ", ".join(_f(pr[c]["relative"]) for c in COMPONENTS)]))
    return "\n".join(lines)


def joint_records(path: Path) -> list[dict] | None:
    """The joint method's per-survey records of a bench_consistency run: its JSON's
    ``surveys``, or, for its ``--work`` folder (a run still in progress), the records of the
    evaluation.json files there; None when there is nothing to read."""
    import bench_consistency as bc

    if not path.is_dir():
        try:
            surveys = json.loads(path.read_text()).get("surveys", [])
        except (OSError, ValueError, AttributeError):
            return None
        return [r for r in surveys if r.get("method") == "joint"]
    records = []
    for ev in sorted(path.glob("*/seed-*/products-joint/evaluation.json")):
        try:
            metrics = bc.metrics_from_evaluation(json.loads(ev.read_text()))
        except (OSError, ValueError, KeyError, TypeError):
            continue
        records.append({"scenario": ev.parents[2].name,
                        "seed": int(ev.parents[1].name.split("-")[1]),
                        "method": "joint", "wall": 0.0, **metrics})
    return records


def read_consistency(path: Path) -> dict[str, dict] | None:
    """The joint method's pooled rows by scenario (:func:`joint_records` summarized), or None
    when there is nothing to read."""
    import bench_consistency as bc

    records = joint_records(path)
    if records is None:
        return None
    return {r["scenario"]: r for r in bc.summarize(records) if r.get("ok")}


def read_joint_levels(path: Path) -> dict[str, dict[int, float]]:
    """The joint method's dg level error (mean error over the covered nodes) per scenario and
    seed (:func:`joint_records`)."""
    out: dict[str, dict[int, float]] = {}
    for r in joint_records(path) or []:
        level = (r.get("dg") or {}).get("level")
        if level is not None:
            out.setdefault(r["scenario"], {})[int(r["seed"])] = float(level)
    return out


def realised_table(results: Sequence[dict]) -> str:
    """The reduced estimator on the true field with sensor errors drawn from the model."""
    lines = _head(["scenario", "quantity", "level sigma", "level rms error",
                   "level error from the field alone", "relative sigma", "relative rms error",
                   "z pooled", "z 5-95 %", "surveys with z in [0.8, 1.25]",
                   "12-survey pools with z in [0.9, 1.1]", "relative z pooled",
                   "relative z 5-95 %", "surveys with relative z in [0.8, 1.25]"])
    for r in results:
        bundled = r["variants"][0]
        real = bundled.get("realised")
        if not real:
            continue
        # the estimator told survey.toml's figures, the errors drawn from the true ones
        declared = (bundled.get("declared") or {}).get("realised")
        for c, v, told in [*((c, real[c], "") for c in COMPONENTS),
                           *((c, declared[c], ", declared figures") for c in COMPONENTS
                             if declared)]:
            lines.append(_row([
                r["scenario"], f"{c} ({UNITS[c]}){told}", _f(v["level_sigma"]),
                _f(v["level_rms"]),
                f"{v['field_level']:+.2f}", _f(v["relative_sigma"]), _f(v["relative_rms"]),
                _f(v["z_pooled"]), f"{v['z_p05']:.2f} .. {v['z_p95']:.2f}",
                f"{100 * v['z_in_survey_band']:.0f} %", f"{100 * v['pooled12_in_band']:.0f} %",
                _f(v["relative_z_pooled"]),
                f"{v['relative_z_p05']:.2f} .. {v['relative_z_p95']:.2f}",
                f"{100 * v['relative_z_in_survey_band']:.0f} %"]))
    return "\n".join(lines)


def oracle_table(results: Sequence[dict], joint: dict[str, dict[int, float]]) -> str:
    """Per scenario: the reduced estimator's dg level error given each survey's own sensor
    realisation against the joint graph's on the same survey."""
    lines = _head(["scenario", "surveys", "reduced: level rms", "level sigma", "z",
                   "joint: level rms", "correlation", "rms(joint - reduced)", "per seed "
                   "(reduced / joint)"])
    for r in results:
        oracle = r["variants"][0].get("oracle") or {}
        levels = joint.get(r["scenario"], {})
        seeds = sorted(set(oracle) & set(levels))
        if not seeds:
            continue
        a = np.array([oracle[s]["level"] for s in seeds])
        b = np.array([levels[s] for s in seeds])
        sig = r["variants"][0]["evaluate"]["dg"]["level"]
        corr = float(np.corrcoef(a, b)[0, 1]) if len(seeds) > 2 else float("nan")
        rms_a = float(np.sqrt(np.mean(a * a)))
        lines.append(_row([
            r["scenario"], str(len(seeds)), _f(rms_a), _f(sig), _f(rms_a / sig),
            _f(float(np.sqrt(np.mean(b * b)))), _f(corr),
            _f(float(np.sqrt(np.mean((b - a) ** 2)))),
            " ".join(f"{s}: {x:+.2f}/{y:+.2f}" for s, x, y in zip(seeds, a, b, strict=True))]))
    return "\n".join(lines)


def _declared_cell(bundled: dict, joint: dict) -> str:
    """The rms error the reduced estimator told the declared sensor figures achieves on the
    true sensors (level and relative combined), and the joint graph's dg against it."""
    d = bundled.get("declared")
    if not d:
        return "-"
    real = d["realised"]
    rms = {c: math.hypot(real[c]["level_rms"], real[c]["relative_rms"]) for c in COMPONENTS}
    jdg = joint["dg"].get("rms")
    ratio = "-" if jdg is None else _f(jdg / rms["dg"])
    return ", ".join(_f(rms[c]) for c in COMPONENTS) + f"; {ratio}"


def ratio_table(results: Sequence[dict], joint: dict[str, dict]) -> str:
    lines = _head(["scenario", "joint runs", "bound dg, xi, eta", "joint rms dg, xi, eta",
                   "ratio dg", "ratio xi", "ratio eta", "bound relative xi, eta",
                   "joint demeaned xi, eta", "ratio demeaned / relative xi, eta",
                   "declared sensors: achieved dg, xi, eta; ratio dg"])
    for r in results:
        j = joint.get(r["scenario"])
        if j is None:
            continue
        b = r["variants"][0]["evaluate"]

        def ratio(c, key="rms", bkey="rms", j=j, b=b):
            v = j[c].get(key)
            return None if v is None else v / b[c][bkey]

        def mark(v):
            return _f(v) if v is None or v <= 1.1 else f"**{_f(v)}!**"

        lines.append(_row([
            r["scenario"], f"{j['ok']}/{j['runs']}",
            ", ".join(_f(b[c]["rms"]) for c in COMPONENTS),
            ", ".join(_f(j[c].get("rms")) for c in COMPONENTS),
            *(mark(ratio(c)) for c in COMPONENTS),
            ", ".join(_f(b[c]["relative"]) for c in ("xi", "eta")),
            ", ".join(_f(j[c].get("demeaned")) for c in ("xi", "eta")),
            ", ".join(mark(ratio(c, "demeaned", "relative")) for c in ("xi", "eta")),
            _declared_cell(r["variants"][0], j)]))
    return "\n".join(lines)


MODEL_TEXT = (
    "The model (benchmarks/bench_bound.py, its docstring in full): an independent reduced "
    "model, not the joint graph's factors or priors. The field: the disturbance potential of "
    "two layers of iid equivalent sources (the Poisson-kernel covariance, one consistent "
    "covariance for dg, xi and eta at every depth: harmonic continuation and the coupling of "
    "the deflections to dg are physics of the model) plus a constant level (prior 100 mGal, "
    "10\"), the layers' depths and amplitudes fitted by restricted maximum likelihood to the "
    "scenario's TRUE dg, xi and eta along its tack and tie lines (the simulator's prisms, "
    "spheres and background; pooled over the seeds where bodies are drawn at random). "
    "Observations every 30 s over the whole mission except the GNSS surfacings: vertical: dg + "
    "the accelerometer bias (constant with the scale factor, drift, random walk, Gauss-Markov: "
    "the scenario's true [imu] figures, not the declared ones) + white noise; horizontal: "
    "deflection - tilt + the body-axes horizontal accelerometer bias rotated by the heading "
    "(constant with the misalignment, drift, random walk, Gauss-Markov), the tilt = an unknown "
    "initial tilt (1 deg prior: the alignment levels with the same accelerometers) + the "
    "integral of the body-axes gyro bias rotated by the heading (constant, drift, random walk, "
    "Gauss-Markov) + the gyro axis misalignment times the heading changes + the angle random "
    "walk; the gravity ties give dg, and xi, eta to their deflection_sigma (1\" by default), "
    "at the tie point at the surface. Taken as exact (what makes it a bound): the kinematic "
    "acceleration and the position from depth, DVL and GNSS, the heading, the water layer and "
    "the tides; left out (each would add unknowns): the Earth-rate coupling of the attitude "
    "errors, gyro scale factors, DVL and depth-sensor errors. Over the map nodes within 0.75 "
    "grid spacing of a tack or tie state (the run's product grid): the rms posterior sigma, "
    "the sigma of the level (the mean over those nodes) and the rms sigma of the "
    "level-removed (relative) values. The code is checked against closed forms "
    "(`--self-test`, tests/test_bench_bound.py): the layer covariance against an explicit "
    "grid of point sources, a bias random walk between two ties, reversed headings.")


LEVEL_TEXT = (
    "Level and relative: 'level' is the sigma of the mean over the covered nodes, 'relative' "
    "the rms sigma of the level-removed values. In this model the constant deflection level "
    "enters the horizontal rows only as level - initial tilt (the tilt's prior is 1 deg), so "
    "without deflections at the ties the data do not determine it: its posterior is its prior "
    "(the 10\" level prior and the fitted field's long-wavelength part the dg data leave "
    "open; compare the prior row); with them it is about deflection_sigma / sqrt(ties). "
    "The relative pattern comes from the data.")


REALISED_TEXT = (
    "Is the bound achieved, and what does an exact sigma's z look like? The reduced model's "
    "own estimator (collocation with the fitted covariance) applied to the TRUE field, not a "
    "draw of its covariance, plus sensor errors drawn from the model (400 draws; over `vgrav "
    "evaluate`'s covered nodes). 'From the field alone' is the level error with no sensor "
    "error at all: what the field's departure from a stationary Gaussian field costs. The z "
    "columns are those bench_consistency computes per survey (rms(error / sigma) over the "
    "nodes), for an estimator whose sigma is exact by construction. Rows marked 'declared "
    "figures' are the same estimator told survey.toml's sensor figures (what the processor "
    "is told) while the errors are drawn from the true ones: its sigma is no longer exact, "
    "and its z shows what the declaration alone does to an efficient estimator's sigmas:")

ORACLE_TEXT = (
    "The same estimator given each simulated survey's own truth (bench_consistency's "
    "`--work` folders: the survey's field and its true vertical accelerometer error from "
    "truth/sensors.csv; dg rows and ties, the horizontal rows left out), against the joint "
    "graph's dg level error on that survey: the level errors of the joint graph are the ones "
    "an efficient estimator makes of the same sensor realisation, not a defect of its own.")


def docs_text(results: Sequence[dict], command: str, seconds: float,
              ratios: str | None, consistency: str | None, load: str = "",
              oracle: str | None = None) -> str:
    when = f"{seconds / 60:.0f} min" if seconds >= 60 else f"{seconds:.0f} s"
    load = f", load average {load}" if load else ""
    parts = [SECTION, "", f"Regenerate with `{command}` ({when} on the shared 2-core machine"
             f"{load}).", "", MODEL_TEXT, "", bound_table(results), "", LEVEL_TEXT, "",
             "Where the deflection pattern comes from (relative xi, eta sigma, bundled plan): "
             "all data, the dg rows (and ties) alone, the horizontal accelerometer rows (and "
             "ties) alone, against the fitted prior's relative sigma (nothing resolved) and the "
             "true field's variation over the covered nodes; and the bound with the fitted "
             "field's variance scaled so that its relative dg sigma over the covered nodes "
             "equals the truth's (the fit's sensitivity):", "", source_table(results), "",
             "The fitted field:", "", fit_table(results)]
    real = realised_table(results)
    if real.count("\n") > 1:
        parts += ["", REALISED_TEXT, "", real]
    if oracle:
        parts += ["", ORACLE_TEXT, "", oracle]
    if ratios:
        parts += ["", f"The joint method against the bound ({consistency}: its pooled rms "
                  "errors over the seeds, over `vgrav evaluate`'s covered nodes, one grid "
                  "spacing of a tack state; the bound over the same nodes; bold with ! above "
                  "1.1):", "", ratios]
    return "\n".join(parts)


def _one_blas_thread():
    """One BLAS thread while the bound runs (threadpoolctl, when installed): the matrices are
    small to medium and on a shared machine BLAS threads contend (30x slower Cholesky of a
    200 x 200 matrix at load 9 on 2 cores)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", nargs="+", default=list(SCENARIOS),
                        help="bundled or benchmarks/scenarios/ names")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3],
                        help="seeds whose random bodies the field fit pools")
    parser.add_argument("--dt", type=float, default=30.0, help="observation step (s)")
    parser.add_argument("--layers", type=int, default=2, help="source layers in the fit")
    parser.add_argument("--consistency", type=Path, default=None,
                        help="bench_consistency JSON: add joint/bound ratios")
    parser.add_argument("--draws", type=int, default=400,
                        help="Monte Carlo draws of the estimator on the true field (0: none)")
    parser.add_argument("--surveys", type=Path, default=None,
                        help="bench_consistency --work folder: the estimator on each "
                             "survey's own sensor realisation, against the joint graph")
    parser.add_argument("--json", type=Path, default=None, help="write every number here")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--self-test", action="store_true",
                        help="run the closed-form checks and exit")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if args.self_test:
        bad = 0
        for name, got, want in self_test():
            ok = math.isclose(got, want, rel_tol=2e-3, abs_tol=1e-12)
            bad += not ok
            print(f"{'ok  ' if ok else 'FAIL'} {name}: {got:.6g} (expected {want:.6g})")
        return 1 if bad else 0
    t0 = time.perf_counter()
    with _one_blas_thread():
        results = [scenario_bound(name, seeds=args.seeds, dt=args.dt, n_layers=args.layers,
                                  draws=args.draws, work=args.surveys)
                   for name in args.scenario]
    oracle = None
    if args.surveys is not None:
        oracle = oracle_table(results, read_joint_levels(args.consistency or args.surveys))
    ratios = None
    if args.consistency is not None:
        joint = read_consistency(args.consistency)
        if joint is None:
            print(f"{args.consistency}: not readable (yet): no ratios")
        elif not joint:
            print(f"{args.consistency}: no joint results: no ratios")
        else:
            ratios = ratio_table(results, joint)
    seconds = time.perf_counter() - t0
    shown = [a for a in argv if a != "--no-write"]
    command = " ".join(["python benchmarks/bench_bound.py", *shown])
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    text = docs_text(results, command, seconds, ratios,
                     None if args.consistency is None else args.consistency.name, load,
                     oracle=oracle)
    print(text)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    if not args.no_write:
        from docs_section import DOC, replace_section

        doc = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
        heading = next((h for h in (SECTION, *OLD_SECTIONS) if f"\n{h}\n" in f"\n{doc}"),
                       SECTION)
        replace_section(text, heading)
        print(f"written to {DOC} ({SECTION})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
