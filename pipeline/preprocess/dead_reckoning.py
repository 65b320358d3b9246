"""Initial trajectory for the graph: attitude from the gyros, velocity from the DVL, position fixes.

Mechanisation in ECEF (Earth-centred, Earth-fixed; source eqs. (30)-(31)):

- attitude: ``rot_eb(k+1) = Exp(-[w_ie] dt_k) rot_eb(k) Exp(phi_k)`` over the resampled IMU
  intervals (``phi_k`` their rotation vectors). The Earth rotates about a fixed axis, so this is
  ``rot_eb(t_k) = Rz(-W (t_k - t_a)) rot_eb(t_a) P_a^T P_k`` with ``P_k`` the cumulative body
  rotation, computed for all k at once by a parallel prefix product (log2 n vectorised steps).
- velocity: from the DVL where it has bottom lock, ``v_e = rot_eb (rot_bd v_d / (1 + s) -
  w_eb_b x l_dvl)``, interpolated between pings; zero in declared stationary periods; bridged
  across DVL dropouts by integrating the IMU, ``dv_e = Rz(-W dt/2) rot_eb dvel_b + (g_e -
  2 w_ie x v_e) dt`` (``g_e`` normal gravity including centrifugal acceleration), with the
  mismatch at the far end of a bridged dropout removed linearly in time (the velocity error of
  free inertial navigation grows about linearly over minutes).
- position: trapezoidal integration of the velocity from an anchor fix, the horizontal position
  pulled to the GNSS fixes by a piecewise-linear correction through the mean offset of each
  surfacing (constant before the first and after the last), and the height taken from the depth
  sensor: ``h = ssh - depth - up . (rot_eb l_depth)``.

Everything is computed on the boundaries of the resampled IMU intervals (about 10 Hz) and
interpolated to the keyframe times at the end (attitude by slerp).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vgrav.factors.earth.ellipsoids import Ellipsoid
from vgrav.factors.earth.geodesy import (
    ecef_to_geodetic,
    enu_to_ecef_matrix,
    geodetic_to_ecef,
    resolve_ellipsoid,
)
from vgrav.factors.earth.normal_gravity import normal_gravity_ecef
from vgrav.pipeline.preprocess.imu_resample import quat_from_rotvec, quat_mul

__all__ = [
    "DeadReckoningOptions",
    "DepthInput",
    "DvlInput",
    "FixInput",
    "Trajectory",
    "dead_reckon",
    "propagate_attitude",
    "rotation_rates",
]


@dataclass(frozen=True)
class DeadReckoningOptions:
    """Options of :func:`dead_reckon`.

    Attributes
    ----------
    dvl_max_gap : float
        Pings further apart than this (s) are not interpolated: the gap is bridged by the IMU
        (default 3.0).
    depth_max_gap : float
        Depth samples further apart than this (s) leave the dead-reckoned height in place
        (default 5.0).
    cluster_gap : float
        GNSS fixes closer than this (s) form one surfacing (default 60).
    gap_rate_window : float
        An IMU gap's attitude change is bridged with the mean rate of the valid data this many
        seconds on either side (default 60): several periods of the vehicle's attitude
        oscillations (20 s in the simulator), so that they average out while a steady turn is
        kept. The nearest sample's rate alone bridged a 20 s gap on the faulty demo with
        1.6 deg of roll error.
    dvl_smooth : float
        Width of the centred moving average applied to the DVL velocities in ECEF, s (default
        2.0; 0 for none). It lowers the ping noise that the bridges of dropouts start from.
    """

    dvl_max_gap: float = 3.0
    dvl_smooth: float = 2.0
    depth_max_gap: float = 5.0
    cluster_gap: float = 60.0
    gap_rate_window: float = 60.0


@dataclass(frozen=True, eq=False)
class DvlInput:
    """DVL samples for dead reckoning.

    ``t`` (n,) s; ``vel_d`` (n, 3) m/s in the DVL frame; ``usable`` (n,) bool (bottom lock, finite,
    not a spike); ``rot_bd`` (3, 3) DVL to body; ``lever_arm_b`` (3,) m; ``scale`` the DVL scale
    factor s (measured = (1 + s) true), default 0.
    """

    t: np.ndarray
    vel_d: np.ndarray
    usable: np.ndarray
    rot_bd: np.ndarray
    lever_arm_b: np.ndarray
    scale: float = 0.0


@dataclass(frozen=True, eq=False)
class DepthInput:
    """Depth samples: ``t`` (n,) s, ``depth`` (n,) m positive down (NaN: unusable), the pressure
    port ``lever_arm_b`` (3,) m, and ``ssh`` the sea-surface height above the ellipsoid (m): a
    number or a function ``ssh(lat, lon)`` of degrees."""

    t: np.ndarray
    depth: np.ndarray
    lever_arm_b: np.ndarray
    ssh: float | Callable[[np.ndarray, np.ndarray], np.ndarray] = 0.0


@dataclass(frozen=True, eq=False)
class FixInput:
    """GNSS antenna fixes to pull the position to: ``t`` (n,) s, ``lat``, ``lon`` degrees, ``h``
    m, ``lever_arm_b`` (3,) m (IMU to antenna) and ``weight`` (n,) optional relative weights
    (e.g. 1 / sigma^2 of the horizontal position)."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    lever_arm_b: np.ndarray
    weight: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Dead-reckoned trajectory at keyframe times.

    Attributes
    ----------
    t : (n,) s
    pos_e : (n, 3) ECEF position of the IMU reference point, m
    vel_e : (n, 3) ECEF velocity, m/s
    rot_eb : (n, 3, 3) body-to-ECEF rotation
    vel_source : (n,) str: "dvl", "imu" (bridged dropout) or "static"
    dropouts : (m, 2) s: the (start, end) of every bridged DVL dropout
    fix_offsets : (c, 4): per surfacing ``t_mean, east, north, up`` offset (m) of the fixes from
        the unaided track (what the pull removed; the horizontal part only is applied)
    """

    t: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    rot_eb: np.ndarray
    vel_source: np.ndarray
    dropouts: np.ndarray
    fix_offsets: np.ndarray

    def geodetic(self, ellipsoid: Ellipsoid | str):
        """(lat, lon, h) of ``pos_e``."""
        return ecef_to_geodetic(self.pos_e, ellipsoid)


def _rotate_z(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate ECEF vectors (n, 3) about the z axis by ``angle`` (n,) rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


@numba.njit(cache=True)
def _prefix_kernel(q):
    out = np.empty_like(q)
    x, y, z, w = q[0, 0], q[0, 1], q[0, 2], q[0, 3]
    out[0] = q[0]
    for k in range(1, q.shape[0]):
        bx, by, bz, bw = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        # Hamilton product (x, y, z, w) (bx, by, bz, bw), as quat_mul
        x, y, z, w = (w * bx + bw * x + y * bz - z * by,
                      w * by + bw * y + z * bx - x * bz,
                      w * bz + bw * z + x * by - y * bx,
                      w * bw - x * bx - y * by - z * bz)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x, y, z, w
    return out


def _prefix_product(q: np.ndarray) -> np.ndarray:
    """Inclusive prefix products ``q_0, q_0 q_1, q_0 q_1 q_2, ...`` of quaternions (n, 4),
    each normalised.

    One compiled pass (an 8 h survey has 5.8 M intervals: the vectorised Hillis-Steele scan,
    23 passes over them, took 1.4 s); the rounding of the running product grows as about
    sqrt(n) 1e-16, 3e-13 rad there.
    """
    q = np.ascontiguousarray(q, dtype=float)
    if len(q) == 0:
        return q.copy()
    out = _prefix_kernel(q)
    return out / np.linalg.norm(out, axis=1)[:, None]


def _bridged_rotvecs(t_start, t_end, dtheta_b, valid, window: float):
    """Rotation vectors per interval; each run of gap intervals gets the mean rate of the valid
    intervals within ``window`` s before and after it."""
    phi = np.array(dtheta_b, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    if valid.all():
        return phi
    if not valid.any():
        return np.zeros_like(phi)
    dt = t_end - t_start
    good = np.where(valid[:, None], phi, 0.0)
    cum_phi = np.concatenate([np.zeros((1, 3)), np.cumsum(good, axis=0)])
    cum_dt = np.concatenate([[0.0], np.cumsum(np.where(valid, dt, 0.0))])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], (~valid).astype(np.int8), [0]])))
    for first, stop in zip(edges[::2], edges[1::2], strict=True):
        lo = int(np.searchsorted(t_start, t_start[first] - window))
        hi = int(np.searchsorted(t_end, t_end[stop - 1] + window, side="right"))
        span = cum_dt[hi] - cum_dt[lo]
        rate = (cum_phi[hi] - cum_phi[lo]) / span if span > 0 else np.zeros(3)
        phi[first:stop] = rate * dt[first:stop, None]
    return phi


def propagate_attitude(t_start, t_end, dtheta_b, valid, *, rot_eb_ref, t_ref: float,
                       omega: float,
                       gap_rate_window: float = DeadReckoningOptions.gap_rate_window
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Body-to-ECEF attitude at every interval boundary, forwards and backwards from a reference.

    Parameters
    ----------
    t_start, t_end : array_like, shape (n,)
        Tiling IMU intervals (:class:`~vgrav.pipeline.preprocess.imu_resample.Resampled`), s.
    dtheta_b : array_like, shape (n, 3)
        Rotation vector of each interval (body at start to body at end), rad.
    valid : array_like of bool, shape (n,)
        Gap intervals are bridged with the mean rate of the valid intervals within
        ``gap_rate_window`` s on either side (:class:`DeadReckoningOptions`).
    rot_eb_ref : array_like, shape (3, 3)
        Attitude at ``t_ref`` (e.g. from
        :func:`~vgrav.pipeline.preprocess.alignment.static_alignment`).
    t_ref : float, keyword-only
        Must lie within [t_start[0], t_end[-1]]; the attitude there is taken from the nearest
        boundary's propagation (exact when t_ref is a boundary).
    omega : float, keyword-only
        Earth rotation rate, rad/s.
    gap_rate_window : float, keyword-only
        See ``valid``.

    Returns
    -------
    t_b : ndarray, shape (n + 1,)
        Boundaries ``[t_start[0], t_end...]``, s.
    rot_eb : ndarray, shape (n + 1, 3, 3)
    """
    t_start = np.asarray(t_start, dtype=float)
    t_end = np.asarray(t_end, dtype=float)
    t_b = np.concatenate([t_start[:1], t_end])
    if not (t_b[0] <= t_ref <= t_b[-1]):
        raise ValueError(f"t_ref = {t_ref} lies outside the IMU data [{t_b[0]}, {t_b[-1]}]")
    phi = _bridged_rotvecs(t_start, t_end, dtheta_b, valid, gap_rate_window)
    steps = np.vstack([[0.0, 0.0, 0.0, 1.0], quat_from_rotvec(phi)])
    cum = _prefix_product(steps)  # P_k: b_k -> b_0
    a = int(np.argmin(np.abs(t_b - t_ref)))
    inv_a = cum[a] * np.array([-1.0, -1.0, -1.0, 1.0])
    rel = quat_mul(np.broadcast_to(inv_a, cum.shape), cum)  # b_k -> b_a
    ref = Rotation.from_matrix(np.asarray(rot_eb_ref, dtype=float)).as_quat()
    earth = quat_from_rotvec(np.outer(-omega * (t_b - t_b[a]), [0.0, 0.0, 1.0]))
    rot = quat_mul(earth, quat_mul(np.broadcast_to(ref, rel.shape), rel))
    return t_b, Rotation.from_quat(rot).as_matrix()


def rotation_rates(t_start, t_end, dtheta_b, valid, t_query, rot_eb_query, *,
                   omega: float) -> np.ndarray:
    """Body rate relative to the Earth, ``w_eb_b = phi/dt - rot_eb^T w_ie_e``, at query times.

    The rate of the interval containing each query time is used (gaps: NaN).
    """
    t_start = np.asarray(t_start, dtype=float)
    t_end = np.asarray(t_end, dtype=float)
    i = np.clip(np.searchsorted(t_end, t_query, side="left"), 0, len(t_end) - 1)
    dt = t_end - t_start
    w_ib = np.asarray(dtheta_b, dtype=float)[i] / dt[i, None]
    w_ib[~np.asarray(valid, dtype=bool)[i]] = np.nan
    w_ie_b = np.einsum("nji,j->ni", rot_eb_query, np.array([0.0, 0.0, omega]))
    return w_ib - w_ie_b


def _segments_between(t_anchor: np.ndarray, t: np.ndarray, max_gap: float):
    """For grid times t: index j of the next anchor and whether (t_anchor[j-1], t_anchor[j]] is
    a short (interpolated) gap."""
    j = np.searchsorted(t_anchor, t, side="left")
    exact = (j < len(t_anchor)) & (t_anchor[np.clip(j, 0, len(t_anchor) - 1)] == t)
    inner = (j > 0) & (j < len(t_anchor))
    gap = np.full(len(t), np.inf)
    jj = np.clip(j, 1, len(t_anchor) - 1)
    gap[inner] = t_anchor[jj[inner]] - t_anchor[jj[inner] - 1]
    # Before the first and after the last anchor: held constant for up to half a gap.
    ends = ((j == 0) & (t_anchor[0] - t <= 0.5 * max_gap)) | (
        (j == len(t_anchor)) & (t - t_anchor[-1] <= 0.5 * max_gap))
    return j, exact | ends | (inner & (gap <= max_gap))


def dead_reckon(t_key, t_start, t_end, dtheta_b, dvel_b, valid, *, rot_eb_ref, t_ref: float,
                r_anchor_e, t_anchor: float, ellipsoid: Ellipsoid | str,
                dvl: DvlInput | None = None, depth: DepthInput | None = None,
                fixes: FixInput | None = None, static_periods=None,
                options: DeadReckoningOptions | None = None) -> Trajectory:
    """Dead-reckoned trajectory (position, velocity, attitude) at keyframe times.

    Parameters
    ----------
    t_key : array_like, shape (p,)
        Keyframe times, s, within the IMU span.
    t_start, t_end, dtheta_b, dvel_b, valid
        Resampled IMU intervals (:class:`~vgrav.pipeline.preprocess.imu_resample.Resampled`), with
        ``dvel_b`` referred to the interval start.
    rot_eb_ref, t_ref : keyword-only
        Attitude (3, 3) at time ``t_ref`` (static alignment).
    r_anchor_e, t_anchor : keyword-only
        ECEF position (3,) of the IMU reference point at ``t_anchor`` (a tie point or the first
        surfacing's fixes).
    ellipsoid : Ellipsoid or str, keyword-only
    dvl, depth, fixes : optional, keyword-only
        See :class:`DvlInput`, :class:`DepthInput`, :class:`FixInput`. Without DVL the velocity
        is the free inertial solution from zero velocity at ``t_anchor``.
    static_periods : array_like (m, 2), optional, keyword-only
        Periods (s) in which the vehicle is known to be at rest (zero velocity).
    options : DeadReckoningOptions, optional

    Returns
    -------
    Trajectory
    """
    opt = options or DeadReckoningOptions()
    ell = resolve_ellipsoid(ellipsoid)
    w_ie = np.array([0.0, 0.0, ell.omega])
    t_key = np.asarray(t_key, dtype=float)
    t_start = np.asarray(t_start, dtype=float)
    t_end = np.asarray(t_end, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    dvel_b = np.asarray(dvel_b, dtype=float)
    t_b, rot_b = propagate_attitude(t_start, t_end, dtheta_b, valid, rot_eb_ref=rot_eb_ref,
                                    t_ref=t_ref, omega=ell.omega,
                                    gap_rate_window=opt.gap_rate_window)
    slerp = Slerp(t_b, Rotation.from_matrix(rot_b))
    n_b = len(t_b)
    dt = np.diff(t_b)

    # --- velocity anchors: DVL pings and stationary periods ---------------------------------
    anc_t: list[np.ndarray] = []
    anc_v: list[np.ndarray] = []
    anc_src: list[np.ndarray] = []
    periods = (np.empty((0, 2)) if static_periods is None
               else np.asarray(static_periods, dtype=float).reshape(-1, 2))
    for a, b in periods:  # zero velocity is known better than any ping: static first
        ts = t_b[(t_b >= a) & (t_b <= b)]
        anc_t.append(ts)
        anc_v.append(np.zeros((len(ts), 3)))
        anc_src.append(np.full(len(ts), 1))
    if dvl is not None:
        use = np.asarray(dvl.usable, dtype=bool) & np.all(np.isfinite(dvl.vel_d), axis=1)
        td = np.asarray(dvl.t, dtype=float)[use]
        inside = (td >= t_b[0]) & (td <= t_b[-1])
        for a, b in periods:
            inside &= ~((td >= a) & (td <= b))
        td = td[inside]
        vd = np.asarray(dvl.vel_d, dtype=float)[use][inside]
        if len(td):
            rot_d = slerp(td).as_matrix()
            rate = rotation_rates(t_start, t_end, dtheta_b, valid, td, rot_d, omega=ell.omega)
            rate = np.nan_to_num(rate)
            v_b = vd @ np.asarray(dvl.rot_bd, dtype=float).T / (1.0 + dvl.scale)
            v_b -= np.cross(rate, np.asarray(dvl.lever_arm_b, dtype=float))
            anc_t.append(td)
            anc_v.append(_moving_average(td, np.einsum("nij,nj->ni", rot_d, v_b),
                                         opt.dvl_smooth))
            anc_src.append(np.full(len(td), 0))
    if anc_t:
        at = np.concatenate(anc_t)
        order = np.argsort(at, kind="stable")
        at = at[order]
        av = np.concatenate(anc_v)[order]
        asrc = np.concatenate(anc_src)[order]
        # One anchor per time (static periods come first and win).
        at, first = np.unique(at, return_index=True)
        av, asrc = av[first], asrc[first]
    else:
        at = np.array([t_anchor])
        av = np.zeros((1, 3))
        asrc = np.array([1])

    j, covered = _segments_between(at, t_b, opt.dvl_max_gap)
    vel = np.column_stack([np.interp(t_b, at, av[:, c]) for c in range(3)])
    src = np.where(covered, np.where(np.interp(t_b, at, asrc.astype(float)) > 0.5, 2, 0), 1)

    # --- IMU bridging of the uncovered stretches -----------------------------------------------
    pos = _integrate_position(t_b, vel, r_anchor_e, t_anchor)
    if not covered.all():
        # Stretches that contain an IMU gap are not integrated: across the gap the attitude
        # (and with it the tilt that turns gravity into acceleration) is only extrapolated,
        # 0.4 deg of tilt is 0.07 m/s^2, and the faulty demo's 60 s dropout around a 20 s IMU
        # gap came out 4.5 m/s off. The anchors' linear interpolation is kept there.
        b_valid = np.concatenate([[True], valid]) & np.concatenate([valid, [True]])
        keep_linear = np.zeros(n_b, bool)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], (~covered).view(np.int8), [0]])))
        for first, stop in zip(edges[::2], edges[1::2], strict=True):
            if not b_valid[first:stop].all():
                keep_linear[first:stop] = True
        vel_linear = vel.copy()
        for _ in range(2):  # gravity and Coriolis from the previous pass's position, velocity
            g_e = normal_gravity_ecef(0.5 * (pos[1:] + pos[:-1]), ell, centrifugal=True)
            sf = _rotate_z(np.einsum("nij,nj->ni", rot_b[:-1],
                                     np.where(valid[:, None], dvel_b, 0.0)),
                           -0.5 * ell.omega * dt)
            # In a gap the specific force is unknown: assume no kinematic acceleration.
            sf[~valid] = -g_e[~valid] * dt[~valid, None]
            vmid = 0.5 * (vel[1:] + vel[:-1])
            inc = sf + (g_e - 2.0 * np.cross(w_ie, vmid)) * dt[:, None]
            cum = np.concatenate([np.zeros((1, 3)), np.cumsum(inc, axis=0)])
            vel = _bridge(t_b, cum, at, av, j, covered, vel)
            vel[keep_linear] = vel_linear[keep_linear]
            pos = _integrate_position(t_b, vel, r_anchor_e, t_anchor)
    dropouts = _runs(t_b, ~covered)

    # --- height from the depth sensor ---------------------------------------------------------
    lat, lon, h = ecef_to_geodetic(pos, ell)
    if depth is not None:
        tdp = np.asarray(depth.t, dtype=float)
        zd = np.asarray(depth.depth, dtype=float)
        ok = np.isfinite(zd) & np.isfinite(tdp)
        tdp, zd = tdp[ok], zd[ok]
        if len(tdp):
            _, dcov = _segments_between(tdp, t_b, opt.depth_max_gap)
            z_b = np.interp(t_b, tdp, zd)
            ssh = depth.ssh(lat, lon) if callable(depth.ssh) else float(depth.ssh)
            up_e = enu_to_ecef_matrix(lat, lon)[..., :, 2]
            lever_up = np.einsum("ni,nij,j->n", up_e, rot_b,
                                 np.asarray(depth.lever_arm_b, dtype=float))
            # Where the depth sensor is silent the dead-reckoned height carries on from the
            # depth-derived one: its offset is interpolated across the gap (held at the ends).
            offset = ssh - z_b - lever_up - h
            if dcov.any():
                h = h + np.interp(t_b, t_b[dcov], offset[dcov])

    # --- pull the horizontal position to the GNSS fixes ---------------------------------------
    offsets = np.empty((0, 4))
    if fixes is not None and len(fixes.t):
        lat, lon, offsets = _pull_to_fixes(t_b, lat, lon, h, rot_b, slerp, fixes, ell,
                                           opt.cluster_gap)
    pos = geodetic_to_ecef(lat, lon, h, ell)
    # Velocity consistent with the corrected position where the pull changed it (slopes).
    if len(offsets) >= 2:
        vel = vel + _pull_velocity(t_b, lat, lon, offsets)

    # --- keyframes ------------------------------------------------------------------------------
    if np.any(t_key < t_b[0]) or np.any(t_key > t_b[-1]):
        raise ValueError(f"keyframes must lie within the IMU data [{t_b[0]}, {t_b[-1]}] s")
    pos_k = np.column_stack([np.interp(t_key, t_b, pos[:, c]) for c in range(3)])
    vel_k = np.column_stack([np.interp(t_key, t_b, vel[:, c]) for c in range(3)])
    rot_k = slerp(t_key).as_matrix()
    near = np.clip(np.searchsorted(t_b, t_key), 0, n_b - 1)
    names = np.array(["dvl", "imu", "static"])
    return Trajectory(t=t_key, pos_e=pos_k, vel_e=vel_k, rot_eb=rot_k,
                      vel_source=names[src[near]], dropouts=dropouts, fix_offsets=offsets)


def _moving_average(t, x, width):
    """Centred moving average of x (n, k) over samples within +-width/2 of each time."""
    if width <= 0 or len(t) < 2:
        return x
    lo = np.searchsorted(t, t - 0.5 * width, side="left")
    hi = np.searchsorted(t, t + 0.5 * width, side="right")
    cum = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    return (cum[hi] - cum[lo]) / (hi - lo)[:, None]


def _integrate_position(t_b, vel, r_anchor_e, t_anchor):
    dt = np.diff(t_b)
    steps = 0.5 * (vel[1:] + vel[:-1]) * dt[:, None]
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    at = np.column_stack([np.interp(t_anchor, t_b, cum[:, c]) for c in range(3)])[0]
    return np.asarray(r_anchor_e, dtype=float) + cum - at


def _bridge(t_b, cum, at, av, j, covered, vel):
    """Inertial velocity across uncovered stretches between anchors (linear end correction)."""
    out = vel.copy()
    c_at = np.column_stack([np.interp(at, t_b, cum[:, c]) for c in range(3)])
    unc = ~covered
    jj = j[unc]
    has_prev = jj > 0
    has_next = jj < len(at)
    ip = np.clip(jj - 1, 0, len(at) - 1)
    inx = np.clip(jj, 0, len(at) - 1)
    tt = t_b[unc]
    fwd = av[ip] + cum[unc] - c_at[ip]
    bwd = av[inx] + cum[unc] - c_at[inx]
    both = has_prev & has_next
    # Mismatch at the far end, spread linearly over the dropout.
    span = np.where(both, at[inx] - at[ip], 1.0)
    mis = av[ip] + c_at[inx] - c_at[ip] - av[inx]
    frac = np.where(both, (tt - at[ip]) / span, 0.0)
    v = np.where(has_prev[:, None], fwd - mis * frac[:, None] * both[:, None], bwd)
    out[unc] = v
    return out


def _runs(t_b, mask):
    edges = np.diff(np.concatenate([[0], mask.view(np.int8), [0]]))
    first = np.flatnonzero(edges == 1)
    last = np.flatnonzero(edges == -1) - 1
    return np.column_stack([t_b[np.maximum(first - 1, 0)], t_b[np.minimum(last + 1,
                                                                             len(t_b) - 1)]])


def _pull_to_fixes(t_b, lat, lon, h, rot_b, slerp, fixes: FixInput, ell: Ellipsoid,
                   cluster_gap: float):
    tf = np.asarray(fixes.t, dtype=float)
    inside = (tf >= t_b[0]) & (tf <= t_b[-1])
    if not inside.any():
        return lat, lon, np.empty((0, 4))
    tf = tf[inside]
    r_ant = geodetic_to_ecef(np.asarray(fixes.lat)[inside], np.asarray(fixes.lon)[inside],
                             np.asarray(fixes.h)[inside], ell)
    r_imu = r_ant - slerp(tf).apply(np.asarray(fixes.lever_arm_b, dtype=float))
    w = (np.ones(len(tf)) if fixes.weight is None
         else np.asarray(fixes.weight, dtype=float)[inside])
    track = geodetic_to_ecef(np.interp(tf, t_b, lat), np.interp(tf, t_b, lon),
                             np.interp(tf, t_b, h), ell)
    rot_en = enu_to_ecef_matrix(np.interp(tf, t_b, lat), np.interp(tf, t_b, lon))
    d_enu = np.einsum("nji,nj->ni", rot_en, r_imu - track)
    cluster = np.concatenate([[0], np.cumsum(np.diff(tf) > cluster_gap)])
    n_cl = int(cluster[-1]) + 1
    sw = np.bincount(cluster, weights=w, minlength=n_cl)
    t_c = np.bincount(cluster, weights=w * tf, minlength=n_cl) / sw
    off = np.column_stack([np.bincount(cluster, weights=w * d_enu[:, c], minlength=n_cl) / sw
                           for c in range(3)])
    de = np.interp(t_b, t_c, off[:, 0])
    dn = np.interp(t_b, t_c, off[:, 1])
    phi = np.radians(lat)
    s = np.sin(phi)
    w2 = 1.0 - ell.e2 * s * s
    n_rad = ell.a / np.sqrt(w2)
    m_rad = n_rad * (1.0 - ell.e2) / w2
    lat = lat + np.degrees(dn / (m_rad + h))
    lon = lon + np.degrees(de / ((n_rad + h) * np.cos(phi)))
    return lat, lon, np.column_stack([t_c, off])


def _pull_velocity(t_b, lat, lon, offsets):
    """Velocity (ECEF) of the piecewise-linear horizontal correction."""
    t_c = offsets[:, 0]
    slope_e = np.diff(offsets[:, 1]) / np.diff(t_c)
    slope_n = np.diff(offsets[:, 2]) / np.diff(t_c)
    seg = np.searchsorted(t_c, t_b, side="right") - 1
    inside = (seg >= 0) & (seg < len(t_c) - 1)
    segc = np.clip(seg, 0, len(t_c) - 2)
    v_enu = np.column_stack([np.where(inside, slope_e[segc], 0.0),
                             np.where(inside, slope_n[segc], 0.0), np.zeros(len(t_b))])
    return np.einsum("nij,nj->ni", enu_to_ecef_matrix(lat, lon), v_enu)
