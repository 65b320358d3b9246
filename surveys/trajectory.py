"""The simulated vehicle's true motion: a smooth analytic trajectory from a line pattern.

Construction (everything analytic, nothing differentiated numerically):

- **Frame.** The motion is built in the tangent plane of the area centre O (on the ellipsoid):
  a Cartesian east-north-up frame fixed in ECEF, so ``r_e = r_O + R_enu(O) p`` and the ECEF
  velocity and acceleration are the same rotation of the tangent-frame derivatives. The up
  coordinate carries the ellipsoid's curvature to second order, ``U = h - E^2/(2 N0) -
  N^2/(2 M0)`` (N0, M0 the principal radii at O), so that the vehicle keeps its depth below the
  curved sea surface to about a millimetre over 10 km; the exact geodetic height follows from
  ``r_e`` wherever it is reported.
- **Path.** The horizontal path (:mod:`vgrav.surveys.path_plan`) is a chain of straight pieces
  and turns parametrised by arc length s. A turn changes the heading with a curvature that ramps up
  and down with the C^3 "septic smoothstep" S7(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7, so that the yaw
  rate is bounded (``max_turn_rate``) and the angular acceleration continuous. Positions inside a
  turn are the integral of (sin theta, cos theta) represented by a Chebyshev series (degree 24 per
  piece of at most 45 degrees, converged to rounding); velocity and acceleration are that series'
  exact derivatives, so position, velocity and acceleration are consistent by construction.
  Tacks are joined by turn-straight-turn connections (the shortest of the four left/right
  combinations).
- **Timing.** Speed along the path, depth and the envelopes that switch oscillations and waves
  on and off are sums of S7 steps in time; the arc length is the exact integral of the speed.
- **Depth keeping and attitude.** Depth, roll, pitch and heading carry small oscillations (two
  incommensurate sinusoids each, seeded phases); heading follows the path, roll leans out of
  turns by ``turn_roll_gain`` times the yaw rate.
- **Surfacing.** The vehicle hovers: it stops, ascends vertically, rides the waves at the
  surface for the GNSS fixes, descends and accelerates again. Waves are linear deep-water
  waves: a particle at depth d moves on circles of radius a exp(-k d), k = omega^2 / g; the
  vehicle follows the particle motion (heave and surge) and tilts with the surface slope.
- **Gravity ties.** The vehicle rests at the surface (calm: waves and oscillations are faded
  out) at the start and at the end, and with ``[gravity_ties] at_surfacings`` after the GNSS
  fixes of every surfacing in between.
- **Sea level and line depths.** Depths are below the instantaneous sea surface
  (:class:`~vgrav.surveys.sea_level.SeaLevel`: tides and surge), so the vehicle's height
  follows the tide: ``U = ssh(t) - depth(t) - curvature``. Lines may lie at different depths
  (``[lines] tack_depths``, ``tie_depths``); the depth changes between them during the
  connection (one S7 step from the end of the run-out, vertical speed at most
  ``[motion] vertical_speed``), so every line is flown at constant depth.

Attitude angles of the model are held relative to the fixed tangent-plane NED axes of O, so the
body rate is the exact Euler-rate kinematics; the true attitude in each point's own local
frame (what truth/trajectory.csv reports) differs from them by the convergence of the meridians
and the tilt of the tangent plane (about 0.5 arcmin per km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import (
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    resolve_ellipsoid,
)
from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler
from vgrav.surveys.errors import InputError
from vgrav.surveys.jets import Jet, StepProfile
from vgrav.surveys.path_plan import Path, plan_connection

__all__ = ["Phase", "Line", "TrajectorySample", "Trajectory", "build_trajectory",
           "planned_line_extent"]

#: Standard gravity for the deep-water dispersion relation k = omega^2 / g.
_G_WAVES = 9.80665
#: Ratio of the second oscillation period to the first (golden ratio: never commensurate).
_PERIOD_RATIO = (1.0 + math.sqrt(5.0)) / 2.0
#: Time over which the waves fade in and out around the gravity ties (s).
_WAVE_FADE = 20.0


# --------------------------------------------------------------------------------------------
# Mission


@dataclass(frozen=True)
class Phase:
    """A time range of lines.csv: ``line_id``, ``kind`` (tack|tie|turn|transit|surface)."""

    line_id: str
    kind: str
    t_start: float
    t_end: float


@dataclass(frozen=True)
class Line:
    """A planned survey line in the tangent plane (m, rad) and its IMU depth (m)."""

    line_id: str
    kind: str
    start: tuple[float, float]
    heading: float
    length: float
    depth: float = 0.0

    @property
    def end(self) -> tuple[float, float]:
        return (self.start[0] + self.length * math.sin(self.heading),
                self.start[1] + self.length * math.cos(self.heading))


@dataclass
class TrajectorySample:
    """True state at times ``t``: ECEF position, velocity, acceleration (m, m/s, m/s^2),
    body-to-ECEF rotation, body rate relative to ECEF in body axes (rad/s), and the wave
    displacement of the water particles the vehicle rides (``heave``, m, up) and the surface
    elevation above the mean sea surface at the vehicle (``surface``, m)."""

    t: np.ndarray
    r_e: np.ndarray
    v_e: np.ndarray
    a_e: np.ndarray
    rot_eb: np.ndarray
    w_eb_b: np.ndarray
    heave: np.ndarray
    surface: np.ndarray


class Trajectory:
    """The vehicle's true motion for a scenario (see the module docstring).

    Use :func:`build_trajectory`. :meth:`evaluate` gives the state at any times in
    [0, duration]; :meth:`truth` the geodetic quantities of truth/trajectory.csv.
    """

    def __init__(self, *, ellipsoid: Ellipsoid, lat0: float, lon0: float, ssh: float,
                 path: Path, speed: StepProfile, depth: StepProfile, osc_env: StepProfile,
                 wave_env: StepProfile, oscillations: dict, waves: np.ndarray,
                 phases: list[Phase], lines: list[Line], ties: list[tuple[float, float]],
                 duration: float, roll_gain: float, trim_pitch: float, tilt_factor: float,
                 sea=None):
        self.ellipsoid = ellipsoid
        self.lat0, self.lon0, self.ssh = lat0, lon0, ssh
        # a surface that moves (SeaLevel); None: the constant ``ssh``
        self.sea = sea if sea is not None and sea.varies else None
        self.path, self.speed, self.depth = path, speed, depth
        self.osc_env, self.wave_env = osc_env, wave_env
        self.oscillations = oscillations
        self.waves = waves  # rows: amplitude, omega, k, direction(rad), phase
        self.phases, self.lines, self.ties = phases, lines, ties
        self.duration = duration
        self.roll_gain, self.trim_pitch, self.tilt_factor = roll_gain, trim_pitch, tilt_factor
        self.r0_e = geodetic_to_ecef(lat0, lon0, 0.0, ellipsoid)
        self.rot_e_enu0 = enu_to_ecef_matrix(lat0, lon0)
        self.rot_e_ned0 = rot_e_ned(lat0, lon0)
        e2 = ellipsoid.e2
        w2 = 1.0 - e2 * math.sin(math.radians(lat0)) ** 2
        self.radius_n0 = ellipsoid.a / math.sqrt(w2)
        self.radius_m0 = ellipsoid.a * (1.0 - e2) / w2 ** 1.5

    # -- pieces -------------------------------------------------------------------------------
    def _osc(self, name: str, t) -> Jet:
        amp, periods, phases = self.oscillations[name]
        out = Jet(np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
        if amp == 0.0:
            return out
        for period, phase in zip(periods, phases, strict=True):
            w = 2.0 * math.pi / period
            s, c = np.sin(w * t + phase), np.cos(w * t + phase)
            out = out + Jet(amp * s, amp * w * c, -amp * w * w * s)
        return out

    def _wave_terms(self, t, depth: Jet, env: Jet, psi: Jet):
        """Wave heave, surge (east, north) and the roll and pitch (deg) from the surface slope,
        as jets, and the surface elevation at the vehicle, on the times ``t``."""
        zero = np.zeros_like(t)
        heave, surge_e, surge_n = Jet.zeros(t), Jet.zeros(t), Jet.zeros(t)
        roll, pitch = Jet.zeros(t), Jet.zeros(t)
        surface = zero.copy()
        rad2deg = 180.0 / math.pi * self.tilt_factor
        for amp, w, k, direction, phase in self.waves:
            if amp == 0.0:
                continue
            decay = (depth * (-k)).exp() * env * amp
            s, c = np.sin(w * t + phase), np.cos(w * t + phase)
            sin_j = Jet(s, w * c, -w * w * s)
            cos_j = Jet(c, -w * s, -w * w * c)
            heave = heave + decay * sin_j
            horiz = decay * cos_j
            surge_e = surge_e - horiz * math.sin(direction)
            surge_n = surge_n - horiz * math.cos(direction)
            # slope of the particle surface along the wave direction: d eta / dx = -k a cos(.)
            slope = horiz * (-k * rad2deg)
            rel = (psi * -1.0) + direction                       # wave direction - heading
            pitch = pitch + slope * rel.cos()
            roll = roll - slope * rel.sin()
            surface = surface + env.v * amp * s
        return heave, surge_e, surge_n, roll, pitch, surface

    def _local(self, t):
        """Tangent-plane position jets and Euler-angle jets (deg) at times t."""
        t = np.asarray(t, dtype=float)
        s = self.speed.integral_jet(t)
        speed = self.speed.jet(t)
        pe = self.path.evaluate(s.v)
        e = s.compose(pe["e"], pe["e_s"], pe["e_ss"])
        n = s.compose(pe["n"], pe["n_s"], pe["n_ss"])
        theta = s.compose(pe["th"], pe["th_s"], pe["th_ss"])
        # path curvature as a function of time, for the roll into turns
        kappa = s.compose(pe["th_s"], pe["th_ss"], pe["th_sss"])
        yaw_rate = kappa * speed                                 # rad/s, with 2 derivatives
        depth = self.depth.jet(t)
        heading = theta * (180.0 / math.pi)
        pitch = Jet.zeros(t) + self.trim_pitch
        roll = yaw_rate * (-self.roll_gain * 180.0 / math.pi)
        # oscillations only where their envelope is not identically zero
        env = self.osc_env.jet(t)
        idx = np.nonzero((env.v != 0.0) | (env.d1 != 0.0) | (env.d2 != 0.0))[0]
        if idx.size:
            ts, es = t[idx], env.take(idx)
            depth.add_at(idx, es * self._osc("depth", ts))
            heading.add_at(idx, es * self._osc("heading", ts))
            pitch.add_at(idx, es * self._osc("pitch", ts))
            roll.add_at(idx, es * self._osc("roll", ts))
        up = (self.ssh if self.sea is None else self.sea.jet(t)) - depth
        surface = np.zeros_like(t)
        heave = np.zeros_like(t)
        wenv = self.wave_env.jet(t)
        idx = np.nonzero((wenv.v != 0.0) | (wenv.d1 != 0.0) | (wenv.d2 != 0.0))[0]
        if idx.size:
            ts = t[idx]
            # waves decay with the nominal depth (without the small depth-keeping oscillation)
            base = self.depth.jet(ts)
            psi = heading.take(idx) * (math.pi / 180.0)
            hv, se, sn, wr, wp, surf = self._wave_terms(ts, base, wenv.take(idx), psi)
            e.add_at(idx, se)
            n.add_at(idx, sn)
            up.add_at(idx, hv)
            roll.add_at(idx, wr)
            pitch.add_at(idx, wp)
            surface[idx] = surf
            heave[idx] = hv.v
        up = up - e.square() * (0.5 / self.radius_n0) - n.square() * (0.5 / self.radius_m0)
        return e, n, up, roll, pitch, heading, heave, surface

    def evaluate(self, t) -> TrajectorySample:
        """The true state at times ``t`` (s, 1-d array)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        e, n, up, roll, pitch, heading, heave, surface = self._local(t)
        rot = self.rot_e_enu0
        p = np.stack([e.v, n.v, up.v], axis=-1)
        v = np.stack([e.d1, n.d1, up.d1], axis=-1)
        a = np.stack([e.d2, n.d2, up.d2], axis=-1)
        # einsum: numpy's matmul is slow for (N, 3) x (3, 3)
        r_e = self.r0_e + np.einsum("ij,nj->ni", rot, p)
        v_e = np.einsum("ij,nj->ni", rot, v)
        a_e = np.einsum("ij,nj->ni", rot, a)
        rot_nb = rot_nb_from_euler(roll.v, pitch.v, heading.v)
        rot_eb = np.matmul(self.rot_e_ned0, rot_nb)
        d2r = math.pi / 180.0
        phi, th = roll.v * d2r, pitch.v * d2r
        dphi, dth, dpsi = roll.d1 * d2r, pitch.d1 * d2r, heading.d1 * d2r
        sphi, cphi, sth, cth = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
        w = np.stack([dphi - dpsi * sth,
                      dth * cphi + dpsi * sphi * cth,
                      -dth * sphi + dpsi * cphi * cth], axis=-1)
        return TrajectorySample(t, r_e, v_e, a_e, rot_eb, w, heave, surface)

    def truth(self, t, sample: TrajectorySample | None = None,
              geodetic=None) -> dict[str, np.ndarray]:
        """truth/trajectory.csv columns at ``t``: lat, lon, h, v_east, v_north, v_up (local
        geodetic frame of each point), roll, pitch, heading (deg, relative to local NED).
        ``sample`` (and its ``geodetic`` lat, lon, h) may be passed if already evaluated."""
        smp = self.evaluate(t) if sample is None else sample
        lat, lon, h = (ecef_to_geodetic(smp.r_e, self.ellipsoid) if geodetic is None
                       else geodetic)
        rot_en = enu_to_ecef_matrix(lat, lon)
        v_enu = np.einsum("nji,nj->ni", rot_en, smp.v_e)
        rot_nb = np.einsum("nji,njk->nik", rot_e_ned(lat, lon), smp.rot_eb)
        roll, pitch, heading = euler_from_rot_nb(rot_nb)
        return {"t": smp.t, "lat": lat, "lon": lon, "h": h, "v_east": v_enu[:, 0],
                "v_north": v_enu[:, 1], "v_up": v_enu[:, 2], "roll": roll, "pitch": pitch,
                "heading": heading}

    def sea_surface(self, t) -> np.ndarray:
        """The instantaneous mean sea surface (tides and surge, no waves) at ``t``, m above the
        ellipsoid."""
        t = np.asarray(t, float)
        return np.full(t.shape, self.ssh) if self.sea is None else self.sea(t)

    def line_extent(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """(east_min, east_max, north_min, north_max) of the planned lines plus ``margin``."""
        return _lines_extent(self.lines, margin)

    def tangent_to_geodetic(self, east, north, h):
        """Geodetic lat, lon of tangent-plane points (east, north) at ellipsoidal height h."""
        east, north, h = np.broadcast_arrays(np.asarray(east, float), np.asarray(north, float),
                                             np.asarray(h, float))
        up = h - east ** 2 * (0.5 / self.radius_n0) - north ** 2 * (0.5 / self.radius_m0)
        p = np.stack([east, north, up], axis=-1)
        lat, lon, _ = ecef_to_geodetic(self.r0_e + np.einsum("ij,...j->...i", self.rot_e_enu0, p),
                                     self.ellipsoid)
        return lat, lon


def _plan_lines(sc) -> list[Line]:
    """Tacks (boustrophedon) and tie lines, in the order they are run."""
    ln = sc.lines
    h_t = math.radians(ln.tack_heading)
    fwd = np.array([math.sin(h_t), math.cos(h_t)])
    right = np.array([math.cos(h_t), -math.sin(h_t)])
    offset = np.array([ln.offset_east, ln.offset_north])
    shift = bool(offset.any())          # no offset: the pattern exactly as before it existed
    tacks = []
    for i in range(ln.tack_count):
        centre = (i - (ln.tack_count - 1) / 2.0) * ln.tack_spacing * right
        if shift:
            centre = centre + offset
        heading = h_t if i % 2 == 0 else h_t + math.pi
        u = fwd if i % 2 == 0 else -fwd
        start = centre - 0.5 * ln.tack_length * u
        tacks.append(Line(f"T{i + 1:02d}", "tack", (float(start[0]), float(start[1])),
                          heading % (2 * math.pi), ln.tack_length, sc.line_depth("tack", i)))
    ties = []
    for j in range(ln.tie_count):
        centre = (j - (ln.tie_count - 1) / 2.0) * ln.tie_spacing * fwd
        if shift:
            centre = centre + offset
        ties.append((centre, j))

    def tie_lines(from_point, first_dir: int | None = None):
        # run the ties from the end nearest to ``from_point``, alternating direction
        if not ties:
            return []
        order = list(ties)
        if np.linalg.norm(order[-1][0] - from_point) < np.linalg.norm(order[0][0] - from_point):
            order.reverse()
        first = order[0][0]
        d_right = np.linalg.norm(first + 0.5 * ln.tie_length * right - from_point)
        d_left = np.linalg.norm(first - 0.5 * ln.tie_length * right - from_point)
        direction = 1 if d_left <= d_right else -1     # start at the nearer end
        out = []
        for k, (centre, j) in enumerate(order):
            sgn = direction if k % 2 == 0 else -direction
            u = sgn * right
            start = centre - 0.5 * ln.tie_length * u
            heading = math.atan2(u[0], u[1]) % (2 * math.pi)
            out.append(Line(f"X{j + 1:02d}", "tie", (float(start[0]), float(start[1])),
                            heading, ln.tie_length, sc.line_depth("tie", j)))
        return out

    if ln.order == "tacks-first":
        return tacks + tie_lines(np.array(tacks[-1].end))
    xs = tie_lines(np.array(tacks[0].start))
    # then the tacks, starting from the tack end nearest to the last tie's end
    last = np.array(xs[-1].end) if xs else np.array(tacks[0].start)
    if np.linalg.norm(np.array(tacks[-1].start) - last) < np.linalg.norm(
            np.array(tacks[0].start) - last):
        tacks = [Line(t.line_id, t.kind, t.end, (t.heading + math.pi) % (2 * math.pi), t.length,
                      t.depth) for t in reversed(tacks)]
    return xs + tacks


def _lines_extent(lines, margin: float = 0.0) -> tuple[float, float, float, float]:
    pts = np.array([p for ln in lines for p in (ln.start, ln.end)])
    return (pts[:, 0].min() - margin, pts[:, 0].max() + margin,
            pts[:, 1].min() - margin, pts[:, 1].max() + margin)


def planned_line_extent(sc) -> tuple[float, float, float, float]:
    """(east_min, east_max, north_min, north_max) of scenario ``sc``'s planned lines (m, the
    tangent plane of the area centre), without building the trajectory: what
    :meth:`Trajectory.line_extent` gives once it is built."""
    return _lines_extent(_plan_lines(sc))


def build_trajectory(sc, rng: np.random.Generator, sea=None) -> Trajectory:
    """Plan the mission of scenario ``sc`` and return its :class:`Trajectory`.

    ``rng`` draws the phases of the oscillations and waves; ``sea`` is the moving sea surface
    (:class:`~vgrav.surveys.sea_level.SeaLevel`), None for the constant
    ``[scenario] sea_surface_height``.
    """
    ell = resolve_ellipsoid(sc.scenario.ellipsoid)
    mo = sc.motion
    v0 = mo.speed
    t_acc = mo.acceleration_time
    d_acc = 0.5 * v0 * t_acc
    kappa_max = math.radians(mo.max_turn_rate) / v0
    ramp = v0 * mo.turn_ramp_time
    lines = _plan_lines(sc)
    run_in, run_out = sc.lines.run_in, sc.lines.run_out
    tie_depth = sc.tie_depth
    float_depth = mo.float_depth
    # the depths the lines are flown at (one value unless [lines] tack_depths / tie_depths)
    line_depths = {ln.depth for ln in lines}

    first = lines[0]
    u0 = (math.sin(first.heading), math.cos(first.heading))
    lead = run_in + d_acc
    path = Path(first.start[0] - lead * u0[0], first.start[1] - lead * u0[1], first.heading)

    speed_steps: list[tuple[float, float, float]] = []
    depth_steps: list[tuple[float, float, float]] = []
    osc_steps: list[tuple[float, float, float]] = []
    wave_steps: list[tuple[float, float, float]] = []
    phases: list[Phase] = []
    ties: list[tuple[float, float]] = []
    counters = {"turn": 0, "transit": 0, "surface": 0}
    t = 0.0
    depth_now = tie_depth if sc.gravity_ties.start else float_depth

    def phase(line_id: str, kind: str, t0: float, t1: float) -> None:
        if t1 <= t0:
            return
        if phases and phases[-1].line_id == line_id and phases[-1].kind == kind:
            phases[-1] = Phase(line_id, kind, phases[-1].t_start, t1)
        else:
            phases.append(Phase(line_id, kind, t0, t1))

    def new_id(kind: str) -> str:
        counters[kind] += 1
        return f"{kind}-{counters[kind]:02d}"

    # Waves are switched off (by a smooth step while the vehicle is deep) between surfacings
    # when they are negligible at the survey depth: exp(-k d) < 1e-6 for the longest component.
    k_min = (2.0 * math.pi / (sc.waves.period * 1.25)) ** 2 / _G_WAVES
    deep_off = k_min * min(line_depths) > 14.0

    def vertical(target: float, line_id: str) -> None:
        nonlocal t, depth_now
        dz = target - depth_now
        if abs(dz) < 1e-9:
            return
        # S7' peaks at 35/16: the duration that keeps |dz/dt| within vertical_speed
        dur = abs(dz) * (35.0 / 16.0) / mo.vertical_speed
        fade = min(_WAVE_FADE, 0.5 * dur)
        if deep_off and target in line_depths:
            wave_steps.append((t + dur - fade, fade, -1.0))
        elif deep_off and depth_now in line_depths:
            wave_steps.append((t, fade, 1.0))
        depth_steps.append((t, dur, dz))
        phase(line_id, "transit", t, t + dur)
        t += dur
        depth_now = target

    def hold(dur: float, line_id: str, kind: str) -> None:
        nonlocal t
        phase(line_id, kind, t, t + dur)
        t += dur

    if sc.gravity_ties.start:
        ties.append((t, t + sc.gravity_ties.duration))
        hold(sc.gravity_ties.duration, "gravity-tie-start", "surface")
        fade = _WAVE_FADE
        if deep_off:
            fade = min(fade, 0.5 * abs(first.depth - depth_now) * (35.0 / 16.0)
                       / mo.vertical_speed)
        wave_steps.append((t, fade, 1.0))
    transit_id = new_id("transit")
    vertical(first.depth, transit_id)
    speed_steps.append((t, t_acc, v0))
    osc_steps.append((t, t_acc, 1.0))
    path.straight(lead)
    phase(transit_id, "transit", t, t + t_acc + run_in / v0)
    t += t_acc + run_in / v0

    n_tacks_done = 0
    for i, line in enumerate(lines):
        last = i == len(lines) - 1
        path.straight(line.length)
        phase(line.line_id, line.kind, t, t + line.length / v0)
        t += line.length / v0
        if line.kind == "tack":
            n_tacks_done += 1
        every = sc.surfacing.every_tacks
        surface_here = last or (line.kind == "tack" and every > 0 and n_tacks_done % every == 0)
        turn_id = new_id("turn") if not last else None
        if surface_here:
            tid = new_id("transit")
            path.straight(run_out + d_acc)
            phase(tid, "transit", t, t + run_out / v0 + t_acc)
            t += run_out / v0
            speed_steps.append((t, t_acc, -v0))
            osc_steps.append((t, t_acc, -1.0))
            t += t_acc
            vertical(float_depth, tid)
            sid = new_id("surface")
            if last and sc.gravity_ties.end:
                dur = max(sc.surfacing.duration, _WAVE_FADE)
                wave_steps.append((t + dur - _WAVE_FADE, _WAVE_FADE, -1.0))
                hold(dur, sid, "surface")
                vertical(tie_depth, new_id("transit"))
                ties.append((t, t + sc.gravity_ties.duration))
                hold(sc.gravity_ties.duration, "gravity-tie-end", "surface")
            elif not last and sc.gravity_ties.at_surfacings:
                # a tie after the fixes: calm (waves faded out), at rest, then waves again
                dur = max(sc.surfacing.duration, _WAVE_FADE)
                wave_steps.append((t + dur - _WAVE_FADE, _WAVE_FADE, -1.0))
                hold(dur, sid, "surface")
                vertical(tie_depth, new_id("transit"))
                ties.append((t, t + sc.gravity_ties.duration))
                hold(sc.gravity_ties.duration, f"gravity-tie-{len(ties):02d}", "surface")
                wave_steps.append((t, _WAVE_FADE, 1.0))
            else:
                hold(sc.surfacing.duration, sid, "surface")
            if last:
                break
            vertical(lines[i + 1].depth, new_id("transit"))
            speed_steps.append((t, t_acc, v0))
            osc_steps.append((t, t_acc, 1.0))
            accelerating = True
        else:
            path.straight(run_out)
            phase(turn_id, "turn", t, t + run_out / v0)
            t += run_out / v0
            accelerating = False
        # connection to the next line's lead-in
        nxt = lines[i + 1]
        s_before, e_a, n_a, h_a = path.end
        u_n = (math.sin(nxt.heading), math.cos(nxt.heading))
        target = (nxt.start[0] - run_in * u_n[0], nxt.start[1] - run_in * u_n[1])
        d1, straight, d2 = plan_connection((e_a, n_a), h_a, target, nxt.heading, kappa_max, ramp)
        path.turn(d1, kappa_max, ramp)
        path.straight(straight)
        path.turn(d2, kappa_max, ramp)
        # heading bookkeeping: keep the planned heading of the next line exactly
        path.straight(run_in)
        dist = path.length - s_before
        if accelerating:
            if dist < d_acc:
                raise InputError(f"{sc.source}: [motion] acceleration_time = {t_acc!r}: the "
                                 "vehicle cannot reach cruise speed before the next line")
            dur = t_acc + (dist - d_acc) / v0
        else:
            dur = dist / v0
        dz = nxt.depth - depth_now
        if abs(dz) > 1e-9:  # lines at different depths: change depth during the connection
            need = abs(dz) * (35.0 / 16.0) / mo.vertical_speed
            if need > dur:
                raise InputError(
                    f"{sc.source}: [lines] depths: the {abs(dz):g} m depth change from "
                    f"{line.line_id} to {nxt.line_id} takes {need:.0f} s at [motion] "
                    f"vertical_speed = {mo.vertical_speed:g} m/s, the connection lasts "
                    f"{dur:.0f} s: raise vertical_speed or the line spacing")
            depth_steps.append((t, need, dz))
            depth_now = nxt.depth
        phase(turn_id, "turn", t, t + dur)
        t += dur

    duration = t
    # one clock, but sums of durations round differently: make the phases exactly contiguous
    for i in range(1, len(phases)):
        p = phases[i]
        phases[i] = Phase(p.line_id, p.kind, phases[i - 1].t_end, p.t_end)
    rng_osc = rng
    def osc(amp: float, period: float) -> tuple:
        return (float(amp), (period, period * _PERIOD_RATIO),
                tuple(rng_osc.uniform(0.0, 2.0 * math.pi, 2)))
    oscillations = {
        "depth": osc(mo.depth_oscillation, mo.depth_oscillation_period),
        "roll": osc(mo.roll_oscillation, mo.attitude_oscillation_period),
        "pitch": osc(mo.pitch_oscillation, mo.attitude_oscillation_period * 1.3),
        "heading": osc(mo.heading_oscillation, mo.attitude_oscillation_period * 1.7),
    }
    wv = sc.waves
    n = wv.components
    periods = wv.period * np.geomspace(0.8, 1.25, n) if n > 1 else np.array([wv.period])
    amps = np.full(n, math.sqrt(2.0 / n) * wv.height / 4.0)
    spread = np.radians(np.linspace(-20.0, 20.0, n)) if n > 1 else np.zeros(1)
    omegas = 2.0 * math.pi / periods
    waves = np.stack([amps, omegas, omegas ** 2 / _G_WAVES,
                      math.radians(wv.direction) + spread,
                      rng.uniform(0.0, 2.0 * math.pi, n)], axis=-1)
    wave_base = 0.0 if sc.gravity_ties.start else 1.0
    return Trajectory(
        ellipsoid=ell, lat0=sc.area.lat, lon0=sc.area.lon, ssh=sc.scenario.sea_surface_height,
        path=path, speed=StepProfile(0.0, speed_steps),
        depth=StepProfile(tie_depth if sc.gravity_ties.start else float_depth, depth_steps),
        osc_env=StepProfile(0.0, osc_steps), wave_env=StepProfile(wave_base, wave_steps),
        oscillations=oscillations, waves=waves, phases=phases, lines=lines, ties=ties,
        duration=duration, roll_gain=mo.turn_roll_gain, trim_pitch=mo.trim_pitch,
        tilt_factor=wv.tilt_factor, sea=sea)
