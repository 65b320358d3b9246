"""Variables of the survey graph: GTSAM keys and the numpy view of an estimate.

Keys (``gtsam.symbol``):

========  ==============================  ==========================================
symbol    variable                        type / units
========  ==============================  ==========================================
``x k``   pose of keyframe k              ``Pose3``: R_eb (body FRD -> ECEF), p_e (m)
``v k``   velocity of keyframe k          vel_e (m/s, ECEF)
``b j``   IMU bias of bias epoch j        ``imuBias.ConstantBias``: [accel m/s^2, gyro rad/s]
``g k``   gravitation over interval k     grav_e (m/s^2, ECEF), interval k -> k+1
``m j``   disturbance at map node j       delta_g (east, north, up) in mGal, reference depth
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

__all__ = ["A", "B", "C", "G", "M", "S", "V", "X", "Estimate", "keys"]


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
    bias : (n_bias, 6)  [accel (m/s^2), gyro (rad/s)] per bias epoch
    grav_e : (K-1, 3)  gravitation per interval (NaN where the interval has no variable)
    map_enu : (n_nodes, 3)  mGal
    dvl_scale : float
    bias_model : (12,)
    dvl_misalignment : (3,)  rad
    """

    rot_eb: np.ndarray
    pos_e: np.ndarray
    vel_e: np.ndarray
    bias: np.ndarray
    grav_e: np.ndarray
    map_enu: np.ndarray
    dvl_scale: float
    bias_model: np.ndarray
    dvl_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_values(cls, values: gtsam.Values, *, n_key: int, n_nodes: int,
                    grav_index: np.ndarray, n_bias: int | None = None) -> Estimate:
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
        map_enu = (gtsam.utilities.extractVectors(values, "m") if n_nodes
                   else np.zeros((0, 3)))
        dvl_scale = float(values.atVector(S(0))[0]) if values.exists(S(0)) else 0.0
        bias_model = values.atVector(C(0)) if values.exists(C(0)) else np.zeros(12)
        mis = values.atVector(A(0)) if values.exists(A(0)) else np.zeros(3)
        return cls(rot_eb=rot_eb, pos_e=pos_e, vel_e=vel_e, bias=bias, grav_e=grav,
                   map_enu=map_enu, dvl_scale=dvl_scale, bias_model=np.asarray(bias_model),
                   dvl_misalignment=np.asarray(mis))
