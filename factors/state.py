"""Variables of the survey graph: GTSAM keys and the numpy view of an estimate.

Keys (``gtsam.symbol``):

========  ==============================  ==========================================
symbol    variable                        type / units
========  ==============================  ==========================================
``x k``   pose of keyframe k              ``Pose3``: R_eb (body FRD -> ECEF), p_e (m)
``v k``   velocity of keyframe k          vel_e (m/s, ECEF)
``b j``   IMU bias of bias epoch j        ``imuBias.ConstantBias``: [accel m/s^2, gyro rad/s]
``g k``   gravitation over interval k     grav_e (m/s^2, ECEF), interval k -> k+1
``f i``   field at knot i                 delta_g (O-frame east, north, up), mGal
``q 0``   equivalent sources              strengths (mGal at distance D), n_src-vector
``l 0``   level and regional gradient     c (O-frame east, north, up), mGal; gradient
                                          [gxx, gxy, gxz, gyy, gyz] mGal/km
``w i``   sea-level offset at knot i      [level (m), rate (m/s)] from the survey's ssh
``k 0``   accelerometer scale and         E of f_m = (I + E) f + b, 9-vector (factors/
          misalignment                    bias_model.TRIAD_ERROR_INDEX; rad, dimensionless)
``m 0``   gyro scale and misalignment     E of w_m = (I + E) w + b, 9-vector (the same order)
``s 0``   DVL scale error                 relative (dimensionless), 1-vector
``a 0``   DVL mounting misalignment       rotation vector (rad) of the DVL frame, 3-vector
``c 0``   bias model                      [accel const (3), gyro const (3),
                                          accel drift (3, m/s^2/s), gyro drift (3, rad/s^2)]
========  ==============================  ==========================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

__all__ = ["A", "B", "C", "F", "G", "K", "L", "M", "Q", "S", "V", "W", "X", "Estimate", "keys"]


def _symbol_fn(char: str):
    def key(index):
        if np.ndim(index) == 0:
            return gtsam.symbol(char, int(index))
        return np.array([gtsam.symbol(char, int(i)) for i in np.ravel(index)], dtype=np.uint64)

    key.__doc__ = f"GTSAM key(s) of variable(s) ``{char} index``."
    return key


X = _symbol_fn("x")
V = _symbol_fn("v")
B = _symbol_fn("b")
G = _symbol_fn("g")
F = _symbol_fn("f")
Q = _symbol_fn("q")
L = _symbol_fn("l")
W = _symbol_fn("w")
K = _symbol_fn("k")
M = _symbol_fn("m")
S = _symbol_fn("s")
C = _symbol_fn("c")
A = _symbol_fn("a")


def keys(char: str, index) -> np.ndarray:
    """Vector of keys ``char index`` as uint64 (for batch key tables)."""
    return np.atleast_1d(_symbol_fn(char)(np.atleast_1d(index)))


@dataclass
class Estimate:
    """The current estimate as numpy arrays (read-only view for the factor families).

    Attributes
    ----------
    rot_eb : (K, 3, 3)
    pos_e, vel_e : (K, 3)
    bias : (n_bias, 6)  [accel (m/s^2), gyro (rad/s)] per bias epoch, as the IMU factors use
        them (each includes its triad's E times the epoch's mean specific force or rate)
    grav_e : (K-1, 3)  gravitation per interval (NaN where the interval has no variable)
    knots : (n_knot, 3)  mGal, O frame
    sources : (n_src,)  mGal
    level : (8,)  level (mGal, O frame) and regional gradient (mGal/km)
    sea_level : (n_sea, 2)  m, m/s
    accel_error : (9,)  the accelerometer triad's scale errors and misalignments (``k 0``)
    gyro_error : (9,)  the gyro triad's scale errors and misalignments (``m 0``)
    dvl_scale : float
    bias_model : (12,)
    dvl_misalignment : (3,)  rad
    """

    rot_eb: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    bias: np.ndarray
    grav_e: np.ndarray
    dvl_scale: float = 0.0
    bias_model: np.ndarray = field(default_factory=lambda: np.zeros(12))
    dvl_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    knots: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sources: np.ndarray = field(default_factory=lambda: np.zeros(0))
    level: np.ndarray = field(default_factory=lambda: np.zeros(8))
    sea_level: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    accel_error: np.ndarray = field(default_factory=lambda: np.zeros(9))
    gyro_error: np.ndarray = field(default_factory=lambda: np.zeros(9))

    @classmethod
    def from_values(cls, values: gtsam.Values, *, n_key: int, grav_index: np.ndarray,
                    n_bias: int | None = None) -> Estimate:
        """Extract the numpy view from GTSAM ``values``.

        ``grav_index`` lists the intervals that have a gravitation variable; ``n_bias`` is the
        number of bias variables (default one per keyframe).
        """
        poses = gtsam.utilities.extractPose3(values)
        if poses.shape[0] != n_key:
            raise ValueError(f"expected {n_key} poses, found {poses.shape[0]}")
        rot_eb = poses[:, :9].reshape(-1, 3, 3)
        pos_e = poses[:, 9:].copy()
        vel_e = gtsam.utilities.extractVectors(values, "v")
        grav = np.full((max(n_key - 1, 0), 3), np.nan)
        if len(grav_index):
            grav[grav_index] = gtsam.utilities.extractVectors(values, "g")
        n_bias = n_key if n_bias is None else n_bias
        bias = np.array([values.atConstantBias(B(j)).vector() for j in range(n_bias)])

        def vec(key, default):
            return np.asarray(values.atVector(key)) if values.exists(key) else default

        knots = (gtsam.utilities.extractVectors(values, "f") if values.exists(F(0))
                 else np.zeros((0, 3)))
        sea = (gtsam.utilities.extractVectors(values, "w") if values.exists(W(0))
               else np.zeros((0, 2)))
        return cls(rot_eb=rot_eb, pos_e=pos_e, vel_e=vel_e, bias=bias, grav_e=grav,
                   dvl_scale=float(vec(S(0), np.zeros(1))[0]),
                   bias_model=vec(C(0), np.zeros(12)), dvl_misalignment=vec(A(0), np.zeros(3)),
                   knots=knots, sources=vec(Q(0), np.zeros(0)), level=vec(L(0), np.zeros(8)),
                   sea_level=sea, accel_error=vec(K(0), np.zeros(9)),
                   gyro_error=vec(M(0), np.zeros(9)))
