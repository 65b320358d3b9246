"""Static alignment (levelling + gyrocompassing) and detection of stationary periods.

At rest the accelerometers measure the specific force ``f_b = -rot_nb^T g_n`` (``g_n`` = (0, 0, g)
in NED, so that ``f_n = (0, 0, -g)``) and the gyros the Earth rate
``w_b = rot_nb^T w_ie_n`` with ``w_ie_n = Omega (cos lat, 0, -sin lat)``. Levelling gives roll and
pitch from the direction of ``f_b``::

    roll  = atan2(-f_y, -f_z),      pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))

and gyrocompassing gives the heading from the Earth rate brought into the levelled frame
(``w_l = Ry(pitch) Rx(roll) w_b = Rz(heading)^T w_ie_n``)::

    heading = atan2(-w_l_y, w_l_x)

Error propagation (Titterton & Weston 2004, *Strapdown Inertial Navigation Technology*, 2nd ed.,
section 10.3.2; Britting 1971): an accelerometer error ``da`` tilts the solution by ``da / g``; a
horizontal gyro error ``dw`` turns the heading by ``dw / (Omega cos lat)``, and the tilt about
north adds ``tilt tan(lat)`` to the heading error. The error of a sensor over an averaging period
of length T is its bias plus white noise ``N / sqrt(T)`` (ARW / VRW)::

    sigma_tilt    = sqrt(sigma_ab^2 + VRW^2 / T) / g
    sigma_heading = sqrt((sigma_gb^2 + ARW^2 / T) / (Omega cos lat)^2 + sigma_tilt^2 tan^2 lat)

Stationary periods are found from the IMU alone (windows in which the spread of ``|f|`` and
``|w|`` and the mean ``|w|`` are small) or declared by the survey (``[[gravity_tie]]`` periods).
A vehicle in steady straight motion can look as quiet as one at rest, so the detection also
takes an optional speed series (DVL) and rejects windows in which the vehicle moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vgrav.factors.earth.rotations import euler_from_rot_nb, rot_e_ned, rot_nb_from_euler
from vgrav.pipeline.preprocess.imu_resample import so3_left_jacobian_coefficients

__all__ = [
    "Alignment",
    "StationaryOptions",
    "align_increments",
    "detect_stationary",
    "static_alignment",
]

#: Earth rotation rate used when none is given, rad/s (PZ-90.11, WGS84 and GRS80 agree).
EARTH_RATE = 7.292115e-5


@dataclass(frozen=True, eq=False)
class Alignment:
    """Result of a static alignment.

    Attributes
    ----------
    rot_nb : ndarray, shape (3, 3)
        Body (FRD) to NED rotation (``v_n = rot_nb @ v_b``).
    roll, pitch, heading : float
        Degrees (SURVEY_FORMAT.md conventions).
    sigma_roll, sigma_pitch, sigma_heading : float
        1-sigma errors from the error propagation above, degrees.
    f_b, w_b : ndarray, shape (3,)
        Mean specific force (m/s^2) and angular rate (rad/s) used.
    gravity : float
        Measured ``|f_b|``, m/s^2 (compare with normal gravity at the site).
    earth_rate_north, earth_rate_down : float
        Measured Earth-rate components in the solved NED frame, rad/s; at rest they equal
        ``Omega cos lat`` and ``-Omega sin lat`` (the east component is 0 by construction).
    duration : float
        Length of the averaging period, s.
    """

    rot_nb: np.ndarray
    roll: float
    pitch: float
    heading: float
    sigma_roll: float
    sigma_pitch: float
    sigma_heading: float
    f_b: np.ndarray
    w_b: np.ndarray
    gravity: float
    earth_rate_north: float
    earth_rate_down: float
    duration: float

    def rot_eb(self, lat: float, lon: float) -> np.ndarray:
        """Body to ECEF rotation at the site (``rot_e_ned(lat, lon) @ rot_nb``)."""
        return rot_e_ned(lat, lon) @ self.rot_nb

    def earth_rate_residual(self, lat: float, *, omega: float = EARTH_RATE) -> np.ndarray:
        """Measured minus expected Earth rate (north, down), rad/s: a check of the rest."""
        phi = np.radians(lat)
        return np.array([self.earth_rate_north - omega * np.cos(phi),
                         self.earth_rate_down + omega * np.sin(phi)])


def static_alignment(f_b, w_b, lat: float, *, duration: float = np.inf,
                     omega: float = EARTH_RATE, accel_bias_sigma: float = 0.0,
                     gyro_bias_sigma: float = 0.0, accel_vrw: float = 0.0,
                     gyro_arw: float = 0.0) -> Alignment:
    """Roll, pitch and heading of a vehicle at rest from mean specific force and angular rate.

    Parameters
    ----------
    f_b : array_like, shape (3,)
        Mean specific force over the stationary period, m/s^2, body FRD.
    w_b : array_like, shape (3,)
        Mean angular rate over the period, rad/s.
    lat : float
        Geodetic latitude of the site, degrees (used for the error propagation and the checks;
        the heading solution itself needs only the direction of the horizontal Earth rate).
    duration : float, keyword-only
        Length of the averaging period, s (for the white-noise part of the sigmas).
    omega : float, keyword-only
        Earth rotation rate, rad/s.
    accel_bias_sigma : float, keyword-only
        Accelerometer bias uncertainty, m/s^2.
    gyro_bias_sigma : float, keyword-only
        Gyro bias uncertainty, rad/s.
    accel_vrw : float, keyword-only
        Velocity random walk, m/s/sqrt(s).
    gyro_arw : float, keyword-only
        Angle random walk, rad/sqrt(s).

    Returns
    -------
    Alignment

    Raises
    ------
    ValueError
        If the inputs are not finite, ``|f_b|`` is far from gravity, or the site is so close to a
        pole that the horizontal Earth rate cannot define north.
    """
    f_b = np.asarray(f_b, dtype=float).reshape(3)
    w_b = np.asarray(w_b, dtype=float).reshape(3)
    if not (np.all(np.isfinite(f_b)) and np.all(np.isfinite(w_b))):
        raise ValueError(f"mean specific force {f_b} and rate {w_b} must be finite")
    g = float(np.linalg.norm(f_b))
    # A real stationary period has |f| within a few percent of g; anything else is not one.
    if not 9.0 < g < 10.5:
        raise ValueError(f"mean specific force |f_b| = {g:.4f} m/s^2 is not gravity: the period "
                         "is not stationary or the accelerometer units are wrong")
    if abs(lat) > 89.0:
        raise ValueError(f"gyrocompassing needs a horizontal Earth rate; latitude {lat} deg is too "
                         "close to a pole")
    roll = np.degrees(np.arctan2(-f_b[1], -f_b[2]))
    pitch = np.degrees(np.arctan2(f_b[0], np.hypot(f_b[1], f_b[2])))
    level = rot_nb_from_euler(roll, pitch, 0.0)
    w_l = level @ w_b
    heading = np.mod(np.degrees(np.arctan2(-w_l[1], w_l[0])), 360.0)
    rot_nb = rot_nb_from_euler(roll, pitch, heading)
    roll, pitch, heading = (float(x) for x in euler_from_rot_nb(rot_nb))
    w_n = rot_nb @ w_b

    duration = float(duration)
    phi = np.radians(lat)
    tilt = np.sqrt(accel_bias_sigma**2 + accel_vrw**2 / duration) / g
    gyro = np.sqrt(gyro_bias_sigma**2 + gyro_arw**2 / duration)
    sigma_heading = np.hypot(gyro / (omega * np.cos(phi)), tilt * np.tan(phi))
    return Alignment(rot_nb=rot_nb, roll=roll, pitch=pitch, heading=heading,
                     sigma_roll=float(np.degrees(tilt)), sigma_pitch=float(np.degrees(tilt)),
                     sigma_heading=float(np.degrees(sigma_heading)), f_b=f_b, w_b=w_b, gravity=g,
                     earth_rate_north=float(w_n[0]), earth_rate_down=float(w_n[2]),
                     duration=duration)


def align_increments(t_start, t_end, dtheta_b, dvel_b, lat: float, *, period: tuple[float, float],
                     valid=None, start_referred: bool = False, **sigmas) -> Alignment:
    """Static alignment over ``period`` from IMU increments (summed, then divided by time).

    Parameters
    ----------
    t_start, t_end : array_like, shape (n,)
        Interval limits of the increments, s.
    dtheta_b, dvel_b : array_like, shape (n, 3)
        Increments over each interval, rad and m/s. At rest the body does not turn relative to
        the Earth, so the sum of the body-frame increments is exactly the time integral of the
        (constant) specific force and rate.
    lat : float
        Site latitude, degrees.
    period : (float, float), keyword-only
        Stationary period (start, end), s; intervals lying wholly inside it are used.
    valid : array_like of bool, optional
        Intervals to use (e.g. ``Resampled.valid``); invalid ones are skipped.
    start_referred : bool, keyword-only
        True when ``dvel_b`` is referred to the start of each interval (the output of
        :func:`~vgrav.pipeline.preprocess.imu_resample.resample_increments`). Even at rest the body
        turns with the Earth (7.3e-5 rad/s) relative to inertial space, so a start-referred
        increment is ``J(dtheta) f_b dt`` rather than ``f_b dt``; the rotation compensation is
        undone (exactly, for the constant rate of a vehicle at rest) before summing. Ignoring it
        would tilt the solution by about ``0.5 Omega dt`` (3.6e-6 rad for 0.1 s intervals).
    **sigmas
        ``accel_bias_sigma``, ``gyro_bias_sigma``, ``accel_vrw``, ``gyro_arw``, ``omega`` as for
        :func:`static_alignment`.
    """
    t_start = np.asarray(t_start, dtype=float)
    t_end = np.asarray(t_end, dtype=float)
    use = (t_start >= period[0]) & (t_end <= period[1])
    if valid is not None:
        use &= np.asarray(valid, dtype=bool)
    if not use.any():
        raise ValueError(f"no valid IMU interval lies inside the period {period}")
    total = float(np.sum(t_end[use] - t_start[use]))
    dv = np.asarray(dvel_b, dtype=float)[use]
    th = np.asarray(dtheta_b, dtype=float)[use]
    if start_referred:
        c1, c2, _, _ = so3_left_jacobian_coefficients(np.linalg.norm(th, axis=1))
        k = np.zeros((len(th), 3, 3))
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -th[:, 2], th[:, 1], -th[:, 0]
        k -= np.transpose(k, (0, 2, 1))
        jac = np.eye(3) + c1[:, None, None] * k + c2[:, None, None] * (k @ k)
        dv = np.linalg.solve(jac, dv[..., None])[..., 0]
    f_b = np.sum(dv, axis=0) / total
    w_b = np.sum(np.asarray(dtheta_b)[use], axis=0) / total
    return static_alignment(f_b, w_b, lat, duration=total, **sigmas)


@dataclass(frozen=True)
class StationaryOptions:
    """Thresholds of :func:`detect_stationary`.

    Attributes
    ----------
    window : float
        Window length, s (default 10).
    accel_std_max : float
        Largest standard deviation of ``|f|`` within a window, m/s^2 (default 0.01, 1 Gal:
        well above navigation-grade noise at 10 Hz, well below wave or manoeuvre accelerations).
    gyro_std_max : float
        Largest standard deviation of ``|w|``, rad/s (default 5e-4, 0.03 deg/s).
    gyro_mean_max : float
        Largest mean ``|w|``, rad/s (default 1e-3; at rest it is the Earth rate, 7.3e-5).
    speed_max : float
        Largest median speed (DVL) in a window when a speed series is given, m/s (default 0.05).
    min_duration : float
        Shortest period returned, s (default 60).
    """

    window: float = 10.0
    accel_std_max: float = 0.01
    gyro_std_max: float = 5e-4
    gyro_mean_max: float = 1e-3
    speed_max: float = 0.05
    min_duration: float = 60.0


def detect_stationary(t_start, t_end, dtheta_b, dvel_b, *, valid=None, t_speed=None, speed=None,
                      t_depth=None, depth=None,
                      options: StationaryOptions | None = None) -> np.ndarray:
    """Find periods in which the vehicle is at rest, from the IMU (and optionally the speed).

    Parameters
    ----------
    t_start, t_end : array_like, shape (n,)
        IMU interval limits, s (e.g. :class:`~vgrav.pipeline.preprocess.imu_resample.Resampled`).
    dtheta_b, dvel_b : array_like, shape (n, 3)
        Increments, rad and m/s.
    valid : array_like of bool, optional
        Invalid intervals (gaps) make their window non-stationary.
    t_speed, speed : array_like, optional
        Times (s) and speeds (m/s) of an independent velocity sensor (DVL); a window whose
        median speed exceeds ``options.speed_max`` is not stationary. Windows without speed
        samples are judged by the IMU alone.
    t_depth, depth : array_like, optional
        Times (s) and depths (m) of the depth sensor; a window whose depth rate exceeds
        ``options.speed_max`` is not stationary (least-squares slope per window): a steady dive
        without DVL bottom lock is as quiet to the IMU as rest.
    options : StationaryOptions, optional

    Returns
    -------
    periods : ndarray, shape (m, 2)
        (start, end) in s of each stationary period at least ``options.min_duration`` long, in
        time order. Limits are window boundaries (clipped to the data).
    """
    opt = options or StationaryOptions()
    t_start = np.asarray(t_start, dtype=float)
    t_end = np.asarray(t_end, dtype=float)
    dt = t_end - t_start
    ok = np.ones(len(t_start), bool) if valid is None else np.asarray(valid, dtype=bool).copy()
    dtheta_b = np.asarray(dtheta_b, dtype=float)
    dvel_b = np.asarray(dvel_b, dtype=float)
    if len(t_start) == 0:
        return np.empty((0, 2))
    t0 = t_start[0]
    n_win = int(np.ceil((t_end[-1] - t0) / opt.window))
    win = np.minimum(((0.5 * (t_start + t_end) - t0) // opt.window).astype(int), n_win - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f_abs = np.linalg.norm(dvel_b, axis=1) / dt
        w_abs = np.linalg.norm(dtheta_b, axis=1) / dt
    ok &= np.isfinite(f_abs) & np.isfinite(w_abs)
    bad_count = np.bincount(win, weights=(~ok).astype(float), minlength=n_win)
    count = np.bincount(win[ok], minlength=n_win).astype(float)

    def mean_std(x):
        s1 = np.bincount(win[ok], weights=x[ok], minlength=n_win)
        s2 = np.bincount(win[ok], weights=x[ok] ** 2, minlength=n_win)
        with np.errstate(invalid="ignore", divide="ignore"):
            m = s1 / count
            var = np.maximum(s2 / count - m * m, 0.0)
        return m, np.sqrt(var)

    # |f| ~ 9.8 with a spread of ~1e-4: subtract a reference before squaring (no cancellation).
    f_ref = np.median(f_abs[ok]) if ok.any() else 0.0
    _, f_std = mean_std(f_abs - f_ref)
    w_mean, w_std = mean_std(w_abs)
    quiet = ((bad_count == 0) & (count >= 2) & (f_std <= opt.accel_std_max)
             & (w_std <= opt.gyro_std_max) & (w_mean <= opt.gyro_mean_max))
    def in_windows(t, x):
        """Window index, time within the window and value of the finite samples inside."""
        t = np.asarray(t, dtype=float)
        x = np.asarray(x, dtype=float)
        finite = np.isfinite(x) & np.isfinite(t)
        sw = ((t[finite] - t0) // opt.window).astype(int)
        inside = (sw >= 0) & (sw < n_win)
        sw = sw[inside]
        return sw, (t[finite][inside] - t0) - sw * opt.window, x[finite][inside]

    def window_median(t, x):
        """Median of ``x`` per window (NaN where a window has no finite sample)."""
        sw, _, sv = in_windows(t, x)
        order = np.lexsort((sv, sw))
        sw, sv = sw[order], sv[order]
        first = np.searchsorted(sw, np.arange(n_win), side="left")
        last = np.searchsorted(sw, np.arange(n_win), side="right")
        n_s = last - first
        has = n_s > 0
        med = np.full(n_win, np.nan)
        lo = first[has] + (n_s[has] - 1) // 2
        hi = first[has] + n_s[has] // 2
        med[has] = 0.5 * (sv[lo] + sv[hi])
        return med

    def window_slope(t, x):
        """Least-squares slope of ``x`` against ``t`` per window (NaN with < 3 samples): a
        pointwise difference of a 10 Hz depth with 1 cm noise scatters by 0.07 m/s."""
        sw, tl, xv = in_windows(t, x)
        n = np.bincount(sw, minlength=n_win).astype(float)
        s_t = np.bincount(sw, weights=tl, minlength=n_win)
        s_x = np.bincount(sw, weights=xv, minlength=n_win)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_mean, x_mean = s_t / n, s_x / n
            dt_ = tl - t_mean[sw]
            s_tt = np.bincount(sw, weights=dt_ * dt_, minlength=n_win)
            s_tx = np.bincount(sw, weights=dt_ * (xv - x_mean[sw]), minlength=n_win)
            slope = s_tx / s_tt
        slope[n < 3] = np.nan
        return slope

    with np.errstate(invalid="ignore"):
        if t_speed is not None and speed is not None:
            quiet &= ~(window_median(t_speed, speed) > opt.speed_max)
        if t_depth is not None and depth is not None and len(t_depth) >= 2:
            quiet &= ~(np.abs(window_slope(t_depth, depth)) > opt.speed_max)
    edges = np.diff(np.concatenate([[0], quiet.view(np.int8), [0]]))
    first_w = np.flatnonzero(edges == 1)
    last_w = np.flatnonzero(edges == -1) - 1
    start = t0 + first_w * opt.window
    end = np.minimum(t0 + (last_w + 1) * opt.window, t_end[-1])
    keep = (end - start) >= opt.min_duration
    return np.column_stack([start[keep], end[keep]])
