"""Combine high-rate IMU increments into lower-rate increments referred to the interval start.

A strapdown IMU reports, for every short sub-interval ``(t[j-1], t[j]]``, the angle increment
``dtheta_j = integral of omega_b dt`` and the velocity increment ``dvel_j = integral of f_b dt``,
both integrals taken in the *moving* body frame. Graph keyframes and GTSAM preintegration want
fewer, longer intervals. :func:`resample_increments` combines ``factor`` consecutive
sub-intervals into one and returns, per combined interval,

- ``dtheta_b``: the rotation vector of the exact composition of the sub-interval rotations
  (``Exp(dtheta_b) = Exp(phi_1) Exp(phi_2) ... Exp(phi_m)``, body at the start to body at the end);
- ``dvel_b``: the velocity increment expressed in the body frame *at the start* of the combined
  interval, ``sum_k R(start -> k-1) u_k``;
- ``dpos_b``: the double integral of specific force, in the same start frame
  (``integral over (t0, t1) of integral over (t0, s) of R(t0 -> tau) f(tau) dtau ds``).

Per sub-interval the rotation vector ``phi_k`` and the start-referred velocity increment ``u_k``
are the constant-rate closed forms plus the second-order coning and sculling corrections of the
"previous-sample" algorithms (Savage 1998, *Strapdown inertial navigation integration algorithm
design*, J. Guidance Control Dyn. 21(1) and 21(2); Ignagni 1990/1996)::

    phi_k = dtheta_k + (1/12) dtheta_{k-1} x dtheta_k                          (coning)
    u_k   = J(dtheta_k) dvel_k + (1/12) (dtheta_{k-1} x dvel_k + dvel_{k-1} x dtheta_k)

where ``J(x) = integral_0^1 Exp(s x) ds = I + (1 - cos a)/a^2 [x]x + (a - sin a)/a^3 [x]x^2``
(``a = |x|``, the left Jacobian of SO(3)) is the exact rotation compensation for a constant rate
and constant specific force over the sub-interval (to second order it is the familiar
``dvel + 0.5 dtheta x dvel``). For constant body rates every correction vanishes and the result
is exact to rounding; for coning and sculling motion the residual is of fourth order in the
sub-interval length (see docs/preprocessing.md for the measured numbers).

A consumer that applies ``dvel_b`` with the attitude at the start of the interval and spreads
``dtheta_b`` uniformly over it (GTSAM's ``integrateMeasurement(acc=dvel/dt, omega=dtheta/dt,
dt)``: both of GTSAM's preintegration schemes rotate ``acc * dt`` by the start-of-step attitude)
is then exact for the rotation and the velocity. Its position update ``0.5 acc dt^2`` differs
from ``dpos_b`` by a term of order ``omega dt^3 f / 12``; ``dpos_b`` is returned so that a
consumer can check or use the exact value.

Gaps. Sub-intervals longer than ``gap_factor`` times the nominal interval carry unknown motion
(SURVEY_FORMAT.md: the row after a gap still holds only one nominal interval's increment).
They are never combined with anything: each becomes its own output interval with
``valid = False`` and NaN increments, and the combination restarts after it, so that valid
output intervals contain no gap. A run of valid sub-intervals that does not fill ``factor``
sub-steps before a gap or the end of the data gives one shorter valid interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

__all__ = [
    "Resampled",
    "increments_to_gtsam_rates",
    "nominal_interval",
    "quat_from_rotvec",
    "quat_mul",
    "quat_rotate",
    "quat_to_rotvec",
    "rates_to_increments",
    "resample_increments",
    "so3_left_jacobian_coefficients",
]

#: Default threshold: a sub-interval longer than this many nominal intervals is a gap.
DEFAULT_GAP_FACTOR = 1.5

# Below this rotation angle (rad) the closed-form Jacobian coefficients lose digits to
# cancellation; the Taylor series to the a^4 term is exact to ~1e-16 there.
SERIES_ANGLE = 0.05


@dataclass(frozen=True, eq=False)
class Resampled:
    """Combined IMU increments (output of :func:`resample_increments`).

    Attributes
    ----------
    t_start, t_end : ndarray, shape (n,)
        Interval limits, s. Consecutive intervals tile the input span
        (``t_start[i + 1] == t_end[i]``).
    dtheta_b : ndarray, shape (n, 3)
        Rotation vector from the body frame at ``t_start`` to the body frame at ``t_end``, rad
        (``v_start = Exp(dtheta_b) v_end``). NaN where ``valid`` is False.
    dvel_b : ndarray, shape (n, 3)
        Velocity increment (integrated specific force) expressed in the body frame at
        ``t_start``, m/s. NaN where ``valid`` is False.
    dpos_b : ndarray, shape (n, 3)
        Double integral of specific force over the interval in the body frame at ``t_start``, m.
    valid : ndarray of bool, shape (n,)
        False for the intervals that are gaps in the input.
    n_sub : ndarray of int, shape (n,)
        Number of input sub-intervals combined (0 for a gap).
    nominal_dt : float
        Nominal input sample interval used for gap detection, s.
    """

    t_start: np.ndarray
    t_end: np.ndarray
    dtheta_b: np.ndarray
    dvel_b: np.ndarray
    dpos_b: np.ndarray
    valid: np.ndarray
    n_sub: np.ndarray
    nominal_dt: float

    def __len__(self) -> int:
        return len(self.t_start)

    @property
    def dt(self) -> np.ndarray:
        """Interval durations, s."""
        return self.t_end - self.t_start

    @property
    def gaps(self) -> np.ndarray:
        """Gap intervals ``(start, end)`` in s, shape (n_gaps, 2); adjacent gaps are merged."""
        bad = ~self.valid
        if not bad.any():
            return np.empty((0, 2))
        edges = np.diff(np.concatenate([[0], bad.view(np.int8), [0]]))
        first = np.flatnonzero(edges == 1)
        last = np.flatnonzero(edges == -1) - 1
        return np.column_stack([self.t_start[first], self.t_end[last]])


def so3_left_jacobian_coefficients(angle: np.ndarray) -> tuple[np.ndarray, ...]:
    """Coefficients of the SO(3) left Jacobian and of its integral, safe at small angles.

    Parameters
    ----------
    angle : ndarray
        Rotation angles ``a = |x|``, rad.

    Returns
    -------
    c1, c2 : ndarray
        ``J(x) = I + c1 [x]x + c2 [x]x^2`` with ``c1 = (1 - cos a)/a^2``,
        ``c2 = (a - sin a)/a^3``.
    d1, d2 : ndarray
        ``integral_0^1 J(s x) s ds``-type kernel for the double integral:
        ``integral_0^1 integral_0^s Exp(tau x) dtau ds = I/2 + d1 [x]x + d2 [x]x^2`` with
        ``d1 = (a - sin a)/a^3`` and ``d2 = (a^2/2 - 1 + cos a)/a^4``.
    """
    a = np.asarray(angle, dtype=float)
    a2 = a * a
    small = a < SERIES_ANGLE
    safe = np.where(small, 1.0, a)
    s2 = safe * safe
    # 1 - cos a = 2 sin^2(a/2) avoids the cancellation of the direct form.
    c1_closed = 2.0 * np.sin(0.5 * safe) ** 2 / s2
    c2_closed = (safe - np.sin(safe)) / (s2 * safe)
    d2_closed = (0.5 * s2 - 2.0 * np.sin(0.5 * safe) ** 2) / (s2 * s2)
    c1 = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, c1_closed)
    c2 = np.where(small, 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0, c2_closed)
    d2 = np.where(small, 1.0 / 24.0 - a2 / 720.0 + a2 * a2 / 40320.0, d2_closed)
    return c1, c2, c2, d2


def _apply_kernel(x: np.ndarray, v: np.ndarray, k0: float, k1: np.ndarray, k2: np.ndarray):
    """``(k0 I + k1 [x]x + k2 [x]x^2) v`` for stacked vectors (n, 3)."""
    xv = np.cross(x, v)
    return k0 * v + k1[:, None] * xv + k2[:, None] * np.cross(x, xv)


def quat_from_rotvec(phi: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w; scipy's scalar-last order) of rotation vectors (n, 3)."""
    phi = np.asarray(phi, dtype=float)
    half = 0.5 * np.linalg.norm(phi, axis=-1)
    # sin(half) / (2 half) without 0/0: numpy's sinc is sin(pi x) / (pi x).
    k = 0.5 * np.sinc(half / np.pi)
    return np.concatenate([phi * k[..., None], np.cos(half)[..., None]], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3), angle in [0, pi], of quaternions (x, y, z, w)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., 3:] < 0, -q, q)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-300, angle / s, 2.0 / q[..., 3])
    return v * k[..., None]


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a b`` (x, y, z, w): the rotation ``b`` followed by ``a``."""
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv),
                           aw * bw - np.sum(av * bv, axis=-1, keepdims=True)], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (n, 3) by unit quaternions q (n, 4)."""
    u, w = q[..., :3], q[..., 3:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def nominal_interval(t: np.ndarray) -> float:
    """Median sample interval of a time series, s (robust against a few gaps)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"need at least two time stamps to find a sample interval, got {t.shape}")
    return float(np.median(np.diff(t)))


def _check_inputs(t, a, b, names):
    t = np.asarray(t, dtype=float)
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError(f"t must be 1-D with at least two samples, got shape {t.shape}")
    for name, arr in zip(names, (a, b), strict=True):
        if arr.shape != (len(t), 3):
            raise ValueError(f"{name} must have shape ({len(t)}, 3), got {arr.shape}")
    dt = np.diff(t)
    if not np.all(dt > 0):
        i = int(np.flatnonzero(~(dt > 0))[0])
        raise ValueError(f"t must be strictly increasing; t[{i}] = {t[i]!r}, "
                         f"t[{i + 1}] = {t[i + 1]!r}")
    return t, a, b


def rates_to_increments(t, gyro_b, accel_b) -> tuple[np.ndarray, np.ndarray]:
    """Angular rates and specific force averaged over ``(t[i-1], t[i]]`` to increments.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s (row 0 only marks the start time).
    gyro_b : array_like, shape (n, 3)
        Mean angular rate over each sample interval, rad/s, body frame FRD.
    accel_b : array_like, shape (n, 3)
        Mean specific force over each sample interval, m/s^2.

    Returns
    -------
    dtheta_b, dvel_b : ndarray, shape (n, 3)
        ``gyro_b * dt`` (rad) and ``accel_b * dt`` (m/s); row 0 is zero. Exact for the
        definition "average over the interval" (the integral in the moving body frame).
    """
    t, gyro_b, accel_b = _check_inputs(t, gyro_b, accel_b, ("gyro_b", "accel_b"))
    dt = np.concatenate([[0.0], np.diff(t)])[:, None]
    dtheta = gyro_b * dt
    dvel = accel_b * dt
    dtheta[0] = 0.0
    dvel[0] = 0.0
    return dtheta, dvel


def increments_to_gtsam_rates(dtheta_b, dvel_b, dt, *, start_referred: bool = False):
    """Convert increments of single intervals to the (acc, omega) that GTSAM integrates.

    GTSAM's ``PreintegratedImuMeasurements.integrateMeasurement(acc, omega, dt)`` rotates
    ``acc * dt`` with the attitude at the start of the step and advances the attitude by
    ``Exp(omega dt)``. It is therefore exact for constant body rates when ``omega = phi / dt``
    (``phi`` the interval's rotation vector) and ``acc = u / dt`` with ``u`` the velocity increment
    referred to the start of the interval.

    Parameters
    ----------
    dtheta_b, dvel_b : array_like, shape (..., 3)
        Increments of each interval, rad and m/s.
    dt : array_like, shape (...)
        Interval durations, s.
    start_referred : bool, keyword-only
        False (default) for raw sensor increments (integrals in the moving body frame): the
        constant-rate rotation compensation ``u = J(dtheta) dvel`` (``= dvel + 0.5 dtheta x
        dvel + ...``) is applied. True for the output of :func:`resample_increments`, whose
        ``dvel_b`` is already referred to the interval start and whose ``dtheta_b`` is already a
        rotation vector.

    Returns
    -------
    acc_b : ndarray, shape (..., 3)
        m/s^2.
    omega_b : ndarray, shape (..., 3)
        rad/s.
    """
    dtheta_b = np.asarray(dtheta_b, dtype=float)
    dvel_b = np.asarray(dvel_b, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if dtheta_b.shape != dvel_b.shape or dtheta_b.shape[-1:] != (3,):
        raise ValueError(f"dtheta_b {dtheta_b.shape} and dvel_b {dvel_b.shape} must both have "
                         "shape (..., 3)")
    if start_referred:
        u = dvel_b
    else:
        shape = dtheta_b.shape
        x = dtheta_b.reshape(-1, 3)
        c1, c2, _, _ = so3_left_jacobian_coefficients(np.linalg.norm(x, axis=1))
        u = _apply_kernel(x, dvel_b.reshape(-1, 3), 1.0, c1, c2).reshape(shape)
    return u / dt[..., None], dtheta_b / dt[..., None]


@numba.njit(cache=True, error_model="numpy")
def _combine_kernel(h, th, dv, bad, has_prev, out, second_order, quat, vel, pos):
    """Compose the sub-intervals into their output intervals (see the module docstring).

    Per sub-interval i (skipped when ``bad``): phi = dtheta (+ coning), u = J(dtheta) dvel
    (+ sculling), w = h (dvel/2 + d1 [dtheta]x dvel + d2 [dtheta]x^2 dvel); then in the output
    interval o: P += V h + R w, V += R u, R = R Exp(phi) with R a quaternion (x, y, z, w).
    """
    last = -1
    qx = qy = qz = 0.0
    qw = 1.0
    vx = vy = vz = px = py = pz = 0.0
    for i in range(h.shape[0]):
        if bad[i]:
            continue
        o = out[i]
        if o != last:
            if last >= 0:
                quat[last, 0], quat[last, 1], quat[last, 2], quat[last, 3] = qx, qy, qz, qw
                vel[last, 0], vel[last, 1], vel[last, 2] = vx, vy, vz
                pos[last, 0], pos[last, 1], pos[last, 2] = px, py, pz
            qx = qy = qz = 0.0
            qw = 1.0
            vx = vy = vz = px = py = pz = 0.0
            last = o
        tx, ty, tz = th[i, 0], th[i, 1], th[i, 2]
        ax, ay, az = dv[i, 0], dv[i, 1], dv[i, 2]
        a2 = tx * tx + ty * ty + tz * tz
        a = np.sqrt(a2)
        if a < SERIES_ANGLE:
            c1 = 0.5 - a2 / 24.0 + a2 * a2 / 720.0
            c2 = 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0
            d2 = 1.0 / 24.0 - a2 / 720.0 + a2 * a2 / 40320.0
        else:
            sh = np.sin(0.5 * a)
            c1 = 2.0 * sh * sh / a2
            c2 = (a - np.sin(a)) / (a2 * a)
            d2 = (0.5 * a2 - 2.0 * sh * sh) / (a2 * a2)
        # t x dv and t x (t x dv)
        cx, cy, cz = ty * az - tz * ay, tz * ax - tx * az, tx * ay - ty * ax
        ccx, ccy, ccz = ty * cz - tz * cy, tz * cx - tx * cz, tx * cy - ty * cx
        ux, uy, uz = ax + c1 * cx + c2 * ccx, ay + c1 * cy + c2 * ccy, az + c1 * cz + c2 * ccz
        hi = h[i]
        wx = hi * (0.5 * ax + c2 * cx + d2 * ccx)
        wy = hi * (0.5 * ay + c2 * cy + d2 * ccy)
        wz = hi * (0.5 * az + c2 * cz + d2 * ccz)
        fx, fy, fz = tx, ty, tz
        if second_order and has_prev[i]:
            sx, sy, sz = th[i - 1, 0], th[i - 1, 1], th[i - 1, 2]
            bx, by, bz = dv[i - 1, 0], dv[i - 1, 1], dv[i - 1, 2]
            fx += (sy * tz - sz * ty) / 12.0
            fy += (sz * tx - sx * tz) / 12.0
            fz += (sx * ty - sy * tx) / 12.0
            ux += ((sy * az - sz * ay) + (by * tz - bz * ty)) / 12.0
            uy += ((sz * ax - sx * az) + (bz * tx - bx * tz)) / 12.0
            uz += ((sx * ay - sy * ax) + (bx * ty - by * tx)) / 12.0
        # P += V h + R w ; V += R u   (R v = v + 2 qw (q x v) + 2 q x (q x v))
        for k in range(2):
            if k == 0:
                ex, ey, ez = wx, wy, wz
            else:
                ex, ey, ez = ux, uy, uz
            gx, gy, gz = qy * ez - qz * ey, qz * ex - qx * ez, qx * ey - qy * ex
            rx = ex + 2.0 * (qw * gx + (qy * gz - qz * gy))
            ry = ey + 2.0 * (qw * gy + (qz * gx - qx * gz))
            rz = ez + 2.0 * (qw * gz + (qx * gy - qy * gx))
            if k == 0:
                px += vx * hi + rx
                py += vy * hi + ry
                pz += vz * hi + rz
            else:
                vx += rx
                vy += ry
                vz += rz
        # R = R Exp(phi)
        half = 0.5 * np.sqrt(fx * fx + fy * fy + fz * fz)
        sk = 0.5 - half * half / 12.0 if half < 1e-4 else 0.5 * np.sin(half) / half
        ex, ey, ez, ew = fx * sk, fy * sk, fz * sk, np.cos(half)
        nx = qw * ex + ew * qx + (qy * ez - qz * ey)
        ny = qw * ey + ew * qy + (qz * ex - qx * ez)
        nz = qw * ez + ew * qz + (qx * ey - qy * ex)
        nw = qw * ew - (qx * ex + qy * ey + qz * ez)
        norm = np.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        qx, qy, qz, qw = nx / norm, ny / norm, nz / norm, nw / norm
    if last >= 0:
        quat[last, 0], quat[last, 1], quat[last, 2], quat[last, 3] = qx, qy, qz, qw
        vel[last, 0], vel[last, 1], vel[last, 2] = vx, vy, vz
        pos[last, 0], pos[last, 1], pos[last, 2] = px, py, pz



def resample_increments(t, dtheta_b, dvel_b, *, factor: int, nominal_dt: float | None = None,
                        gap_factor: float = DEFAULT_GAP_FACTOR,
                        second_order: bool = True) -> Resampled:
    """Combine ``factor`` consecutive IMU increments into one interval (e.g. 200 Hz -> 10 Hz).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s, strictly increasing. Row 0 only marks the start time.
    dtheta_b : array_like, shape (n, 3)
        Angle increments over ``(t[j-1], t[j]]``, rad, body frame FRD (integral of the body
        rate in the moving body frame).
    dvel_b : array_like, shape (n, 3)
        Velocity increments over ``(t[j-1], t[j]]``, m/s (integral of specific force in the
        moving body frame).
    factor : int, keyword-only
        Number of input sub-intervals per output interval (>= 1).
    nominal_dt : float, optional, keyword-only
        Nominal input interval, s; default: the median of ``diff(t)``.
    gap_factor : float, keyword-only
        A sub-interval longer than ``gap_factor * nominal_dt`` is a gap (default 1.5).
    second_order : bool, keyword-only
        Apply the coning and sculling corrections (default True; False leaves only the
        constant-rate closed forms, for comparison).

    Returns
    -------
    Resampled
        See :class:`Resampled`. Valid intervals never contain a gap.
    """
    t, dtheta_b, dvel_b = _check_inputs(t, dtheta_b, dvel_b, ("dtheta_b", "dvel_b"))
    if isinstance(factor, bool) or not isinstance(factor, int | np.integer) or factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    factor = int(factor)
    if nominal_dt is None:
        nominal_dt = nominal_interval(t)
    nominal_dt = float(nominal_dt)
    if not (np.isfinite(nominal_dt) and nominal_dt > 0):
        raise ValueError(f"nominal_dt must be positive, got {nominal_dt!r}")
    if not np.all(np.isfinite(dtheta_b[1:])) or not np.all(np.isfinite(dvel_b[1:])):
        raise ValueError("IMU increments must be finite (after row 0)")

    # Sub-intervals j = 1..n-1 -> index i = j - 1.
    h = np.diff(t)
    th = dtheta_b[1:]
    dv = dvel_b[1:]
    bad = h > gap_factor * nominal_dt
    n_in = len(h)
    idx = np.arange(n_in)

    # Position of each sub-interval within its run of good sub-intervals: a run begins at the
    # first sub-interval and right after every gap.
    after_bad = np.concatenate([[False], bad[:-1]])
    run_start = np.maximum.accumulate(np.where(after_bad | (idx == 0), idx, 0))
    pos = idx - run_start
    sub = np.where(bad, 0, pos % factor)
    new_item = bad | (sub == 0) | after_bad
    out = np.cumsum(new_item) - 1
    n_out = int(out[-1]) + 1

    first = np.flatnonzero(new_item)
    last = np.concatenate([first[1:] - 1, [n_in - 1]])
    t_start = t[first]
    t_end = t[last + 1]
    valid = ~bad[first]
    n_sub = np.where(valid, last - first + 1, 0)

    # One sequential pass over the sub-intervals (compiled by numba): a vectorised numpy
    # version spends most of its time in temporaries (about 15 s for 8 h at 200 Hz).
    has_prev = (~bad) & (pos > 0)
    quat = np.zeros((n_out, 4))
    vel = np.zeros((n_out, 3))
    pos_acc = np.zeros((n_out, 3))
    _combine_kernel(h, np.ascontiguousarray(th), np.ascontiguousarray(dv), bad, has_prev,
              out.astype(np.int64), bool(second_order), quat, vel, pos_acc)
    quat[~valid] = [0.0, 0.0, 0.0, 1.0]
    dtheta_out = quat_to_rotvec(quat)
    dtheta_out[~valid] = np.nan
    vel[~valid] = np.nan
    pos_acc[~valid] = np.nan
    return Resampled(t_start=t_start, t_end=t_end, dtheta_b=dtheta_out, dvel_b=vel,
                     dpos_b=pos_acc, valid=valid, n_sub=n_sub, nominal_dt=nominal_dt)
