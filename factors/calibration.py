"""Analytic alignment and calibration of a redundant sensor block on a two-axis fixture.

The source's sections 1.2-1.3 (seed/DIGEST.md section 3; equation numbers below are the source's).
A block of M single-axis sensors (accelerometers or gyros) is mounted in the adaptor of a
dividing head whose spindle is tilted by ``alpha`` above the plane perpendicular to the reference
vector (the horizon for accelerometers, the equatorial plane for gyros) and is turned about the
spindle to ``beta_j = 360 deg (j - 1) / N`` (8). The program is run twice: block mounted normally
(orientation 0) and turned by 180 deg in the adaptor (orientation 180, ``e* = [-e1, -e2, e3]``,
(11)). Each sensor obeys (1), (12), (13)::

    u = K (e . n + a0 + a1 + a3 (e . n)^2) + Delta

with ``n`` the reference input in the fixture frame P (specific force ``g_T`` times the local up
direction for accelerometers, the Earth-rate vector for gyros), ``K`` the scale factor (output per
input unit; the scale error ``a2`` is absorbed in ``K``), ``e`` the unit axis in P, ``a1`` the bias
and ``a3`` the non-linearity (per input unit), ``a0`` the zero-signal variation (random, per
reading).

The half-sum ``U1 = (u + u*)/2`` and half-difference ``U2 = (u - u*)/2`` of the two programs are
linear in two coefficient vectors (18)-(21) that are solved by least squares (6) or weighted least
squares (3); (22)-(25) recover ``K, e, a1, a3``.

Our reading of the source, where the printed text is damaged or singular (docs/calibration.md):

* (18) as printed has five columns ``1, n1, n3, n1^2, n3^2``; on the fixture
  ``n1^2 + n3^2 = g_T^2 cos^2 alpha`` for every ``beta``, so ``B^T B`` is singular (rank 4 of 5)
  for every N. We eliminate ``n3^2`` and solve the identifiable four-column system
  ``[1, n1, n3, n1^2]`` with coefficients ``p11 = q11 + q15 g_T^2 cos^2 alpha``, ``q12``, ``q13``,
  ``p14 = q14 - q15``. The printed five-column form is available (``form="source"``) and is
  rejected by the conditioning check.
* (24)-(25) then generalise: ``K a3`` is the least-squares fit of the two second-harmonic
  coefficients ``p14 = K a3 (e1^2 - e3^2)`` and ``q24 = 2 K a3 e1 e3``, and
  ``a1 = (p11 - K a3 (e2^2 n2^2 + e3^2 g_T^2 cos^2 alpha)) / K``. With ``e3 = 0`` these are
  exactly the source's (24), (25). The first-harmonic coefficients ``q12`` and ``q23`` are kept in
  the fit as nuisance terms but not used: a constant rotation about the spindle (levelling error
  ``theta_y``, a turn-angle zero offset) cancels between the two orientations and lands in them.
* (7) is read as ``tan^4 alpha_opt = (D_thx + D_da + D_db / N) / (2 D_thx + 2 D_da + D_thy)``.
* (26) is read as
  ``D a1 = D_du / (2 N K^2) + D_p0 / (2 N) + g^2 cos^2 alpha (1 - r2^2) D_db / (4 N)``
  (our derivation gives the same). For (27), (28) see :func:`closed_form_accuracy` (our derivation
  for this estimator) and :func:`source_accuracy` (our reading of the printed formulas).
* (29) for gyros: ``D_da -> D_dchi + D_dphi``, ``D_thy -> D_thy sin^2 phi + D_dpsi cos^2 phi``.

Angles are radians throughout this module; the file formats and the CLI use degrees/arcsec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "ARCSEC",
    "BLOCK_TO_FIXTURE",
    "EARTH_RATE",
    "KINDS",
    "PARAMS",
    "REVERSAL",
    "SOURCE_HEIGHT_M",
    "SOURCE_LATITUDE_DEG",
    "BlockEstimate",
    "BlockParameters",
    "ConditioningError",
    "FixtureDesign",
    "FixtureErrors",
    "LinearSolution",
    "MonteCarloResult",
    "accuracy_summary",
    "closed_form_accuracy",
    "cone_axes",
    "estimate_block",
    "half_difference_design",
    "half_sum_design",
    "monte_carlo",
    "optimal_alpha",
    "optimal_alpha_numeric",
    "predicted_covariance",
    "quantile_95",
    "recover_parameters",
    "reference_inputs",
    "simulate_readings",
    "source_errors",
    "solve_ls",
    "source_accuracy",
    "turn_angles",
]

#: One arcsecond in radians.
ARCSEC = math.pi / (180.0 * 3600.0)
#: Earth rotation rate, rad/s (PZ-90.11, WGS84, GRS80).
EARTH_RATE = 7.292115e-5
KINDS = ("accel", "gyro")
#: A_{o/P} of (10): block frame O to fixture frame P, ``e_P = A e_O``.
BLOCK_TO_FIXTURE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: The 180 deg turn in the adaptor (11): ``e*_P = REVERSAL @ e_P``.
REVERSAL = np.diag([-1.0, -1.0, 1.0])
#: Order of the per-sensor parameter vector of covariances: K, e1, e2, e3 (fixture frame), a1, a3.
PARAMS = ("K", "e1", "e2", "e3", "a1", "a3")


class ConditioningError(ValueError):
    """The fixture design does not determine the parameters (rank or condition of ``B^T B``)."""


# --------------------------------------------------------------------------------------------
# Design and errors
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FixtureDesign:
    """Geometry of one fixture program.

    Parameters
    ----------
    kind : {"accel", "gyro"}
    alpha : float
        Spindle tilt, rad, above the horizon (accel) or the equatorial plane (gyro).
    beta : ndarray, shape (N,)
        Turn angles, rad; the same set is used in both block orientations.
    magnitude : float
        ``|n|``: local gravity g_T of (9) in m/s^2, or the Earth rate in rad/s.
    latitude : float
        Geodetic latitude of the site, rad (sets the gyro fixture's polar alignment and (29)).
    duration : float
        Duration of one reading, s.
    block_to_fixture : ndarray, shape (3, 3)
        A_{o/P} of (10) in the normal orientation.
    """

    kind: str
    alpha: float
    beta: np.ndarray
    magnitude: float
    latitude: float = 0.0
    duration: float = 1.0
    block_to_fixture: np.ndarray = field(default_factory=lambda: BLOCK_TO_FIXTURE.copy())

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        object.__setattr__(self, "beta", np.atleast_1d(np.asarray(self.beta, dtype=float)))

    @property
    def n_turns(self) -> int:
        return int(self.beta.size)

    @classmethod
    def uniform(cls, kind: str, alpha: float, n_turns: int, magnitude: float, **kw):
        """The source's design (8): ``beta_j = 2 pi (j - 1) / N``."""
        return cls(kind=kind, alpha=alpha, beta=turn_angles(n_turns), magnitude=magnitude, **kw)


@dataclass(frozen=True)
class FixtureErrors:
    """One-sigma errors of the fixture and of the sensor readings.

    Angles in rad. ``delta_alpha`` is the error of the spindle tilt (``delta_chi`` of (29) for
    gyros); ``delta_beta`` the error of each turn-angle setting, independent between settings and
    between the two orientation programs; ``delta_psi`` (meridian alignment) and ``delta_phi``
    (latitude) apply to gyros only. ``zero_signal`` is the zero-signal variation a0 per reading
    (input units), ``readout`` a white readout error per reading (output units), ``quantum`` the
    output pulse weight (output units times s; a reading's count error has variance 1/6 pulse^2),
    ``timing`` the error of a reading's duration (s).
    """

    theta_x: float = 0.0
    theta_y: float = 0.0
    delta_alpha: float = 0.0
    delta_beta: float = 0.0
    delta_psi: float = 0.0
    delta_phi: float = 0.0
    zero_signal: float = 0.0
    readout: float = 0.0
    quantum: float = 0.0
    timing: float = 0.0

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"FixtureErrors.{name} must be a finite sigma >= 0, got {value!r}")

    def equivalent(self, kind: str, latitude: float) -> tuple[float, float, float]:
        """Variances (D_thx, D_da, D_thy) in the accelerometer form; (29) maps the gyro errors."""
        d_thx, d_da, d_thy = self.theta_x**2, self.delta_alpha**2, self.theta_y**2
        if kind == "gyro":
            d_da = d_da + self.delta_phi**2
            d_thy = d_thy * math.sin(latitude) ** 2 + self.delta_psi**2 * math.cos(latitude) ** 2
        return d_thx, d_da, d_thy

    def reading_variance(self, scale: float | np.ndarray, duration: float) -> np.ndarray:
        """Variance of the white part of one reading, output units squared."""
        return (self.readout**2 + (np.asarray(scale) * self.zero_signal) ** 2
                + self.quantum**2 / (6.0 * duration**2))


@dataclass(frozen=True, eq=False)
class BlockParameters:
    """Calibration parameters of a block of M sensors.

    ``axes`` (M, 3) unit vectors in the block frame O, ``scale`` K (output per input unit),
    ``bias`` a1 (input units), ``nonlinearity`` a3 (per input unit).
    """

    axes: np.ndarray
    scale: np.ndarray
    bias: np.ndarray
    nonlinearity: np.ndarray

    def __post_init__(self):
        axes = np.atleast_2d(np.asarray(self.axes, dtype=float))
        m = axes.shape[0]
        object.__setattr__(self, "axes", axes)
        for name in ("scale", "bias", "nonlinearity"):
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (m,)).copy()
            object.__setattr__(self, name, v)

    @property
    def n_sensors(self) -> int:
        return self.axes.shape[0]


#: Sites assumed for the source's tables (not stated there): Moscow (MAI), 150 m.
SOURCE_LATITUDE_DEG = 55.75
SOURCE_HEIGHT_M = 150.0


def source_errors(kind: str, *, bounds_are: str = "3sigma") -> FixtureErrors:
    """The source's stated fixture and sensor errors for Tables 1 and 2, as one-sigma values.

    Stated: dividing head ODG-1, delta_alpha = delta_beta = 3 arcsec (3 sigma), levelling
    theta_x = theta_y = 1 arcsec; accelerometer zero-signal variation "not above" 2e-5 g; gyros:
    zero-signal variation 0.04 deg/h, pulse weight 0.6 arcsec, 100 s readings, time-interval
    error 10 us, plus meridian and latitude errors of unstated size.

    Our reading (``bounds_are="3sigma"``): every stated error is a 3-sigma bound. Not stated, so
    assumed: meridian alignment 3 arcsec and latitude 1 arcsec (3 sigma) for gyros, and no
    accelerometer readout error beyond the zero-signal variation. ``bounds_are="1sigma"``
    takes the sensor values (zero-signal variation) as one sigma instead, to show the
    sensitivity of the tables to that convention (the fixture angles stay 3 sigma).
    """
    if bounds_are not in ("3sigma", "1sigma"):
        raise ValueError(f"bounds_are must be '3sigma' or '1sigma', got {bounds_are!r}")
    k = 3.0 if bounds_are == "3sigma" else 1.0
    deg_h = math.radians(1.0) / 3600.0
    angles = {"theta_x": ARCSEC / 3, "theta_y": ARCSEC / 3, "delta_alpha": ARCSEC,
              "delta_beta": ARCSEC}
    if kind == "accel":
        return FixtureErrors(**angles, zero_signal=2e-5 * 9.80665 / k)
    if kind == "gyro":
        return FixtureErrors(**angles, delta_psi=ARCSEC, delta_phi=ARCSEC / 3,
                             zero_signal=0.04 * deg_h / k, quantum=0.6 * ARCSEC,
                             timing=10e-6 / 3)
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def turn_angles(n_turns: int) -> np.ndarray:
    """Turn angles of (8), rad: ``2 pi (j - 1) / N``, j = 1..N."""
    if int(n_turns) != n_turns or n_turns < 1:
        raise ValueError(f"number of turn angles must be a positive integer, got {n_turns!r}")
    return 2.0 * np.pi * np.arange(int(n_turns)) / int(n_turns)


def cone_axes(n_sensors: int = 6, half_angle: float = math.acos(1.0 / math.sqrt(3.0)),
              *, clock: float = 0.0) -> np.ndarray:
    """Unit axes of sensors equally spaced on a cone about the block z axis (block frame O).

    The default half-angle arccos(1/sqrt 3) = 54.7356 deg makes sensors 120 deg apart mutually
    orthogonal (the source's "54.7 deg" cone).
    """
    psi = clock + 2.0 * np.pi * np.arange(n_sensors) / n_sensors
    s, c = math.sin(half_angle), math.cos(half_angle)
    return np.column_stack([s * np.cos(psi), s * np.sin(psi), np.full(n_sensors, c)])


def _rot(axis: int, angle) -> np.ndarray:
    """Active right-handed rotation about a coordinate axis (0 = x, 1 = y, 2 = z)."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i] = c
    r[j, j] = c
    r[i, j] = -s
    r[j, i] = s
    return r


def _base_direction(design: FixtureDesign, theta_x, theta_y, d_psi, d_phi) -> np.ndarray:
    """Unit reference direction in the fixture base frame (nominally its z axis).

    Accelerometers: the base is levelled with errors theta_x (about x) and theta_y (about y).
    Gyros: the base is polar-aligned, x east, z along the Earth's axis set from the assumed
    latitude ``latitude + d_phi``; theta_x, theta_y are levelling errors about east and north,
    d_psi the meridian (azimuth) error about the vertical. The direction is the true polar axis.
    """
    if design.kind == "accel":
        return _rot(0, theta_x) @ _rot(1, theta_y) @ np.array([0.0, 0.0, 1.0])
    lat = design.latitude
    phi = lat + d_phi
    # Columns: base x (east), y (= z cross x), z (polar axis at the assumed latitude), in ENU.
    base_enu = np.array([[1.0, 0.0, 0.0],
                         [0.0, math.sin(phi), math.cos(phi)],
                         [0.0, -math.cos(phi), math.sin(phi)]])
    rot_enu = _rot(2, d_psi) @ _rot(1, theta_y) @ _rot(0, theta_x) @ base_enu
    polar_enu = np.array([0.0, math.cos(lat), math.sin(lat)])
    return rot_enu.T @ polar_enu


def reference_inputs(design: FixtureDesign, *, theta_x: float = 0.0, theta_y: float = 0.0,
                     d_alpha: float = 0.0, d_beta=0.0, d_psi: float = 0.0,
                     d_phi: float = 0.0) -> np.ndarray:
    """Reference inputs n_jP in the fixture frame, shape (N, 3), exact in the errors.

    With all errors zero this is (8): ``n_jP = G [-cos a sin b_j, sin a, cos a cos b_j]``.
    ``d_beta`` is a scalar or one error per turn angle.
    """
    b = _base_direction(design, theta_x, theta_y, d_psi, d_phi)
    a = design.alpha + d_alpha
    ca, sa = math.cos(a), math.sin(a)
    # Tilt about x: base z -> [0, sin a, cos a].
    bx, by, bz = b[0], ca * b[1] + sa * b[2], -sa * b[1] + ca * b[2]
    beta = design.beta + np.asarray(d_beta, dtype=float)
    cb, sb = np.cos(beta), np.sin(beta)
    n = np.column_stack([cb * bx - sb * bz, np.full_like(beta, by), sb * bx + cb * bz])
    return design.magnitude * n


# --------------------------------------------------------------------------------------------
# Linear systems and least squares
# --------------------------------------------------------------------------------------------
def half_sum_design(n: np.ndarray, *, nonlinearity: bool = True,
                    form: str = "identifiable") -> np.ndarray:
    """Design matrix B of the half-sum system (18).

    ``form="identifiable"``: columns ``1, n1, n3, n1^2`` (``n3^2`` eliminated, module docstring);
    ``form="source"``: the printed ``1, n1, n3, n1^2, n3^2`` (singular on the fixture).
    Without non-linearity: ``1, n1, n3``.
    """
    one = np.ones(n.shape[0])
    cols = [one, n[:, 0], n[:, 2]]
    if nonlinearity:
        cols.append(n[:, 0] ** 2)
        if form == "source":
            cols.append(n[:, 2] ** 2)
        elif form != "identifiable":
            raise ValueError(f"form must be 'identifiable' or 'source', got {form!r}")
    return np.column_stack(cols)


def half_difference_design(n: np.ndarray, *, nonlinearity: bool = True) -> np.ndarray:
    """Design matrix B of the half-difference system (20): ``1, n1, n3, n1 n3``."""
    cols = [np.ones(n.shape[0]), n[:, 0], n[:, 2]]
    if nonlinearity:
        cols.append(n[:, 0] * n[:, 2])
    return np.column_stack(cols)


@dataclass(frozen=True, eq=False)
class LinearSolution:
    """Solution of ``U = B Q + Delta`` for one or several right-hand sides.

    ``coef`` (p,) or (p, M); ``operator`` L with ``coef = L U`` (p, N) (one per sensor for WLS:
    (M, p, N)); ``normal_inverse`` (B^T P B)^-1; ``residual`` U - B Q; ``rank`` and ``condition``
    of the column-scaled B^T P B.
    """

    coef: np.ndarray
    operator: np.ndarray
    normal_inverse: np.ndarray
    residual: np.ndarray
    rank: int
    condition: float


def solve_ls(b: np.ndarray, u: np.ndarray, *, weights: np.ndarray | None = None,
             max_condition: float = 1e10, name: str = "system", hint: str = "",
             scale_columns: bool = True) -> LinearSolution:
    """Least squares (6), or weighted least squares (3) with ``P = diag(weights)``.

    With ``scale_columns`` the columns of ``sqrt(P) B`` are scaled to unit norm before the rank
    and the condition number of ``B^T P B`` are checked, so that the check does not depend on
    the units of the columns; without, B must already be in natural units (the fixture systems
    use inputs divided by |n|, so a column that vanishes physically shows as ill-conditioning).

    Raises
    ------
    ConditioningError
        If ``B^T P B`` is rank deficient or its condition number exceeds ``max_condition``.
    """
    b = np.asarray(b, dtype=float)
    u = np.asarray(u, dtype=float)
    n_rows, p = b.shape
    w = np.ones(n_rows) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (n_rows,) or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"{name}: weights must be {n_rows} positive finite numbers")
    sw = np.sqrt(w)
    a = b * sw[:, None]
    scale = np.linalg.norm(a, axis=0) if scale_columns else np.ones(p)
    safe = np.where(scale > 0, scale, 1.0)
    sv = np.linalg.svd(a / safe, compute_uv=False)
    sv = np.concatenate([sv, np.zeros(p - sv.size)])
    tol = max(n_rows, p) * np.finfo(float).eps * sv[0]
    rank = int(np.sum(sv > tol))
    cond = float(sv[0] ** 2 / sv[-1] ** 2) if sv[-1] > 0 else math.inf
    if rank < p or n_rows < p or cond > max_condition:
        raise ConditioningError(
            f"{name}: B^T B has rank {max(rank, 0)} of {p} with {n_rows} equations "
            f"(condition number {cond:.3g}, limit {max_condition:.3g}); "
            + (hint or "the fixture program does not determine the coefficients"))
    a_s = a / safe
    normal = a_s.T @ a_s
    ninv_s = np.linalg.inv(normal)
    # L = (B^T P B)^-1 B^T P in original units.
    op = (ninv_s @ a_s.T) * sw[None, :] / safe[:, None]
    coef = op @ u
    ninv = ninv_s / np.outer(safe, safe)
    return LinearSolution(coef=coef, operator=op, normal_inverse=ninv, residual=u - b @ coef,
                          rank=rank, condition=cond)


def _fixture_systems(design: FixtureDesign, nonlinearity: bool, form: str = "identifiable"):
    """The two designs in natural units and the factors that convert their coefficients.

    Columns use ``nu = n / |n|``; the half-difference constant column is ``sin alpha`` so that
    its coefficient is ``K e2 |n|`` and a vanishing tilt shows in the condition number.
    Returns ``(b1, f1, b2, f2)`` with ``q = coef * f``.
    """
    g = design.magnitude
    nu = reference_inputs(design) / g
    sa = math.sin(design.alpha)
    b1 = half_sum_design(nu, nonlinearity=nonlinearity, form=form)
    b2 = half_difference_design(nu, nonlinearity=nonlinearity)
    b2[:, 0] = sa
    f1 = np.array([1.0, 1 / g, 1 / g, 1 / g**2, 1 / g**2][:b1.shape[1]])
    f2 = np.array([sa, 1 / g, 1 / g, 1 / g**2][:b2.shape[1]])
    return b1, f1, b2, f2


def _solve_fixture(b, f, u, *, weights=None, **kw) -> LinearSolution:
    s = solve_ls(b, u, weights=weights, scale_columns=False, **kw)
    fc = f if s.coef.ndim == 1 else f[:, None]
    return LinearSolution(coef=s.coef * fc, operator=s.operator * f[:, None],
                          normal_inverse=s.normal_inverse * np.outer(f, f),
                          residual=s.residual, rank=s.rank, condition=s.condition)


# --------------------------------------------------------------------------------------------
# Recovery (22)-(25)
# --------------------------------------------------------------------------------------------
def recover_parameters(q1: np.ndarray, q2: np.ndarray, design: FixtureDesign,
                       *, nonlinearity: bool = True) -> dict[str, np.ndarray]:
    """Recover K, e (fixture frame), a1, a3 from the half-sum and half-difference coefficients.

    ``q1`` rows ``[p11, q12, q13(, p14)]`` and ``q2`` rows ``[q21, q22, q23(, q24)]`` (shape
    (p, M) or (p,)); the arithmetic is complex-step safe (used for the Jacobian).
    """
    n2 = design.magnitude * math.sin(design.alpha)
    qcos2 = (design.magnitude * math.cos(design.alpha)) ** 2
    k1, k2, k3 = q2[1], q2[0] / n2, q1[2]
    scale = np.sqrt(k1 * k1 + k2 * k2 + k3 * k3)                     # (22)
    e = np.stack([k1 / scale, k2 / scale, k3 / scale])                 # (23)
    if nonlinearity:
        rho2 = k1 * k1 + k3 * k3
        # K a3 / K^2 from the second harmonics: generalises (25).
        f = (q1[3] * (k1 * k1 - k3 * k3) + 2.0 * q2[3] * k1 * k3) / (rho2 * rho2)
        a3 = scale * f
        a1 = (q1[0] - f * (k2 * k2 * n2 * n2 + k3 * k3 * qcos2)) / scale   # generalises (24)
    else:
        a3 = 0.0 * scale
        a1 = q1[0] / scale
    return {"scale": scale, "axis": e, "bias": a1, "nonlinearity": a3}


def _param_vector(rec: dict) -> np.ndarray:
    return np.concatenate([rec["scale"][None], rec["axis"], rec["bias"][None],
                           rec["nonlinearity"][None]])


def _recovery_jacobian(q1: np.ndarray, q2: np.ndarray, design: FixtureDesign,
                       nonlinearity: bool) -> np.ndarray:
    """d[K, e1, e2, e3, a1, a3] / d[q1; q2] by complex step, shape (6, p1 + p2) per sensor."""
    q = np.concatenate([q1, q2]).astype(complex)
    p1 = q1.shape[0]
    jac = np.empty((6, q.shape[0]))
    for k in range(q.shape[0]):
        h = 1e-50   # complex step: exact for any tiny h, no cancellation
        qk = q.copy()
        qk[k] += 1j * h
        jac[:, k] = _param_vector(recover_parameters(qk[:p1], qk[p1:], design,
                                                     nonlinearity=nonlinearity)).imag / h
    return jac


# --------------------------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BlockEstimate:
    """Result of :func:`estimate_block` for M sensors.

    ``axes_fixture`` (M, 3) e in P, ``params`` the estimated :class:`BlockParameters` (axes in the
    block frame), ``q1`` (p1, M) and ``q2`` (p2, M) the coefficients, ``residual_sum`` and
    ``residual_difference`` (N, M) the residuals of (18) and (20), ``rms_residual`` (M,) (output
    units, both systems), ``condition`` of the two normal matrices, ``covariance`` (M, 6, 6) the
    predicted covariance of ``[K, e1, e2, e3, a1, a3]`` (None without error statistics).
    """

    design: FixtureDesign
    params: BlockParameters
    axes_fixture: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    residual_sum: np.ndarray
    residual_difference: np.ndarray
    rms_residual: np.ndarray
    condition: tuple[float, float]
    nonlinearity: bool
    weighting: str
    covariance: np.ndarray | None = None


def _design_hint(design: FixtureDesign) -> str:
    deg = math.degrees(design.alpha)
    return (f"N = {design.n_turns} turn angles, alpha = {deg:.6g} deg; the method needs "
            "N >= 5 turn angles spread over the full circle, 0 < alpha < 90 deg, and both block "
            "orientations (0 and 180 deg)")


def _row_weights(design, errors, scale, axis_p, nonlinearity):
    """Inverse variances of the half-sum and half-difference rows for WLS (3), per sensor."""
    sens = _sensitivities(design, scale, axis_p, np.zeros_like(scale), errors)
    var0 = sens["white"][0] + sens["beta"][0] ** 2 * errors.delta_beta**2
    var1 = sens["white"][1] + sens["beta"][1] ** 2 * errors.delta_beta**2
    v = (var0 + var1) / 4.0                        # both U1 and U2: (var0 + var1) / 4
    floor = 1e-30 + 1e-12 * np.max(v, axis=0, keepdims=True)
    return 1.0 / np.maximum(v, floor)


def estimate_block(design: FixtureDesign, u0: np.ndarray, u180: np.ndarray, *,
                   nonlinearity: bool = True, weighting: str = "ls",
                   errors: FixtureErrors | None = None, form: str = "identifiable",
                   max_condition: float = 1e10) -> BlockEstimate:
    """Calibrate a sensor block from its two fixture programs.

    Parameters
    ----------
    design : FixtureDesign
    u0, u180 : ndarray, shape (N, M)
        Readings (output units) of the M sensors at the N turn angles, block in orientation 0
        and turned by 180 deg.
    nonlinearity : bool
        Estimate a3 (the source's model); False fixes a3 = 0 (smaller bias error, see docs).
    weighting : {"ls", "wls"}
        (6), or (3) with weights from ``errors`` and a first LS pass for the axes.
    errors : FixtureErrors, optional
        Error statistics: needed for "wls" and for the predicted covariance.
    form : {"identifiable", "source"}
        Half-sum system columns (see :func:`half_sum_design`).
    max_condition : float
        Largest accepted condition number of the column-scaled ``B^T P B``.
    """
    u0 = np.atleast_2d(np.asarray(u0, dtype=float))
    u180 = np.atleast_2d(np.asarray(u180, dtype=float))
    n_turns = design.n_turns
    if u0.shape != u180.shape or u0.shape[0] != n_turns:
        raise ValueError(f"readings must be (N={n_turns}, M) for both orientations, got "
                         f"{u0.shape} and {u180.shape}")
    if weighting not in ("ls", "wls"):
        raise ValueError(f"weighting must be 'ls' or 'wls', got {weighting!r}")
    if weighting == "wls" and errors is None:
        raise ValueError("weighting='wls' needs the error statistics (errors=...)")
    b1, f1, b2, f2 = _fixture_systems(design, nonlinearity, form)
    u1, u2 = 0.5 * (u0 + u180), 0.5 * (u0 - u180)
    hint = _design_hint(design)
    if form == "source" and nonlinearity:
        hint = ("the printed columns n1^2 and n3^2 of (18) are collinear with the constant "
                "(n1^2 + n3^2 = G^2 cos^2 alpha at every turn angle); use form='identifiable'")
    s1 = _solve_fixture(b1, f1, u1, max_condition=max_condition, name="half-sum system (18)",
                        hint=hint)
    s2 = _solve_fixture(b2, f2, u2, max_condition=max_condition,
                        name="half-difference system (20)", hint=hint)
    q1, q2 = s1.coef, s2.coef
    rec = recover_parameters(q1, q2, design, nonlinearity=nonlinearity)
    _check_recovery(rec, nonlinearity)
    if weighting == "wls":
        w = _row_weights(design, errors, rec["scale"], rec["axis"].T, nonlinearity)
        q1 = np.empty_like(s1.coef)
        q2 = np.empty_like(s2.coef)
        r1 = np.empty_like(u1)
        r2 = np.empty_like(u2)
        for i in range(u1.shape[1]):
            a = _solve_fixture(b1, f1, u1[:, i], weights=w[:, i], max_condition=max_condition,
                               name="half-sum system (18), WLS", hint=hint)
            c = _solve_fixture(b2, f2, u2[:, i], weights=w[:, i], max_condition=max_condition,
                               name="half-difference system (20), WLS", hint=hint)
            q1[:, i], q2[:, i], r1[:, i], r2[:, i] = a.coef, c.coef, a.residual, c.residual
        rec = recover_parameters(q1, q2, design, nonlinearity=nonlinearity)
        _check_recovery(rec, nonlinearity)
    else:
        r1, r2 = s1.residual, s2.residual
    axis_p = rec["axis"].T
    axes_o = axis_p @ design.block_to_fixture          # e_O = A^T e_P, row-wise
    params = BlockParameters(axes=axes_o, scale=rec["scale"], bias=rec["bias"],
                             nonlinearity=rec["nonlinearity"])
    rms = np.sqrt(0.5 * (np.mean(r1**2, axis=0) + np.mean(r2**2, axis=0)))
    cov = None
    if errors is not None:
        cov = predicted_covariance(design, params, errors, nonlinearity=nonlinearity,
                                   weighting=weighting)
    return BlockEstimate(design=design, params=params, axes_fixture=axis_p, q1=q1, q2=q2,
                         residual_sum=r1, residual_difference=r2, rms_residual=rms,
                         condition=(s1.condition, s2.condition), nonlinearity=nonlinearity,
                         weighting=weighting, covariance=cov)


def _check_recovery(rec, nonlinearity):
    e = rec["axis"]
    if nonlinearity:
        rho = np.sqrt(e[0] ** 2 + e[2] ** 2)
        bad = np.flatnonzero(rho < 1e-3)
        if bad.size:
            raise ConditioningError(
                "non-linearity a3 is not identifiable for sensor(s) "
                + ", ".join(str(i + 1) for i in bad)
                + ": the axis is within 0.06 deg of the spindle, so its input does not vary "
                "with the turn angle; mount the block differently or fix a3 = 0")


# --------------------------------------------------------------------------------------------
# Predicted covariance (first-order, all error sources)
# --------------------------------------------------------------------------------------------
def _sensitivities(design, scale, axis_p, nonlin, errors, *, step: float = 1e-6):
    """d(readings)/d(error), per orientation: common angles, each beta, and the white variance.

    Returns a dict: ``common`` {name: (2, N, M)}, ``beta`` (2, N, M), ``white`` (2, N, M).
    """
    n0 = reference_inputs(design)
    scale = np.asarray(scale, dtype=float)
    axes = [axis_p, axis_p @ REVERSAL.T]   # e and e* = R e, one row per sensor

    def readings(n, e):
        x = n @ e.T
        return scale * (x + nonlin * x * x)

    names = ["theta_x", "theta_y", "d_alpha"]
    if design.kind == "gyro":
        names += ["d_psi", "d_phi"]
    common = {}
    for name in names:
        kp = reference_inputs(design, **{name: step})
        km = reference_inputs(design, **{name: -step})
        common[name] = np.stack([(readings(kp, e) - readings(km, e)) / (2 * step) for e in axes])
    bp = reference_inputs(design, d_beta=step)
    bm = reference_inputs(design, d_beta=-step)
    beta = np.stack([(readings(bp, e) - readings(bm, e)) / (2 * step) for e in axes])
    white_one = errors.reading_variance(scale, design.duration)
    timing = np.stack([(readings(n0, e) / design.duration * errors.timing) ** 2 for e in axes])
    white = white_one[None, None, :] + timing
    return {"common": common, "beta": beta, "white": white}


_COMMON_SIGMA = {"theta_x": "theta_x", "theta_y": "theta_y", "d_alpha": "delta_alpha",
                 "d_psi": "delta_psi", "d_phi": "delta_phi"}


def predicted_covariance(design: FixtureDesign, params: BlockParameters, errors: FixtureErrors,
                         *, nonlinearity: bool = True, weighting: str = "ls",
                         max_condition: float = 1e10) -> np.ndarray:
    """First-order covariance of the estimates ``[K, e1, e2, e3, a1, a3]`` (fixture frame e).

    Every error source of :class:`FixtureErrors` is propagated through the same linear systems
    and recovery as :func:`estimate_block` (with weights for "wls"), evaluated at ``params``.

    Returns
    -------
    ndarray, shape (M, 6, 6)
    """
    axis_p = params.axes @ design.block_to_fixture.T
    n = reference_inputs(design)
    sens = _sensitivities(design, params.scale, axis_p, params.nonlinearity, errors)
    b1, f1, b2, f2 = _fixture_systems(design, nonlinearity)
    m = params.n_sensors
    n_turns = design.n_turns
    # Noise-free readings at params give the coefficients for the recovery Jacobian.
    u = [params.scale * (n @ e.T + params.bias
                         + params.nonlinearity * (n @ e.T) ** 2)
         for e in (axis_p, axis_p @ REVERSAL.T)]
    if weighting == "wls":
        w = _row_weights(design, errors, params.scale, axis_p, nonlinearity)
    out = np.empty((m, 6, 6))
    for i in range(m):
        wi = None if weighting == "ls" else w[:, i]
        s1 = _solve_fixture(b1, f1, 0.5 * (u[0][:, i] + u[1][:, i]), weights=wi,
                            max_condition=max_condition, name="half-sum system (18)")
        s2 = _solve_fixture(b2, f2, 0.5 * (u[0][:, i] - u[1][:, i]), weights=wi,
                            max_condition=max_condition, name="half-difference system (20)")
        # q = G (U0; U180)
        g = np.block([[0.5 * s1.operator, 0.5 * s1.operator],
                      [0.5 * s2.operator, -0.5 * s2.operator]])
        cov_u = np.zeros((2 * n_turns, 2 * n_turns))
        for name, d in sens["common"].items():
            sigma = getattr(errors, _COMMON_SIGMA[name])
            v = np.concatenate([d[0][:, i], d[1][:, i]])
            cov_u += sigma**2 * np.outer(v, v)
        diag = np.concatenate([sens["beta"][0][:, i], sens["beta"][1][:, i]]) ** 2 \
            * errors.delta_beta**2 \
            + np.concatenate([sens["white"][0][:, i], sens["white"][1][:, i]])
        cov_u[np.diag_indices_from(cov_u)] += diag
        cov_q = g @ cov_u @ g.T
        jac = _recovery_jacobian(s1.coef, s2.coef, design, nonlinearity)
        out[i] = jac @ cov_q @ jac.T
    return out


# --------------------------------------------------------------------------------------------
# Accuracy summaries
# --------------------------------------------------------------------------------------------
def _prob_norm2d_below(x, lam1, lam2, n_nodes: int = 96):
    """P(|v| <= x) for zero-mean 2-D Gaussians with covariance eigenvalues lam1 <= lam2.

    ``P = int_{-pi/2}^{pi/2} phi(a sin t) erf(x cos t / sqrt(2 lam1)) a cos t dt``,
    ``a = x / sqrt(lam2)`` (condition on the larger component; z = a sin t removes the square
    root at the ends). Gauss-Legendre; exact limits for lam1 = 0.
    """
    from scipy.special import erf

    lo = np.minimum(lam1, lam2)[..., None]
    hi = np.maximum(np.maximum(lam1, lam2), 1e-300)[..., None]
    node, weight = np.polynomial.legendre.leggauss(n_nodes)
    t = 0.5 * np.pi * node
    a = x / np.sqrt(hi)
    with np.errstate(divide="ignore"):
        arg = np.where(lo > 0, x * np.cos(t) / np.sqrt(2.0 * np.where(lo > 0, lo, 1.0)), np.inf)
    z = a * np.sin(t)
    f = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi) * erf(arg) * a * np.cos(t)
    return 0.5 * np.pi * np.sum(f * weight, axis=-1)


def quantile_95(kind: str, var, *, p: float = 0.95) -> float:
    """The value exceeded with probability 1 - p by the pooled error of several sensors.

    ``kind="scalar"``: ``var`` (M,) variances of zero-mean Gaussian scalars, the quantile of
    ``|x|`` over the equal mixture. ``kind="angle"``: ``var`` (M, 2) covariance eigenvalues of the
    axis error (two components perpendicular to the axis), the quantile of the error angle.
    """
    from scipy.optimize import brentq
    from scipy.special import erf

    var = np.asarray(var, dtype=float)
    if kind == "scalar":
        sig = np.sqrt(np.maximum(var, 1e-300))

        def cdf(x):
            return float(np.mean(erf(x / (np.sqrt(2.0) * sig))))
        hi = 10.0 * float(np.max(sig))
    elif kind == "angle":
        lam = np.maximum(var, 1e-300)

        def cdf(x):
            return float(np.mean(_prob_norm2d_below(x, lam[:, 0], lam[:, 1])))
        hi = 10.0 * float(np.sqrt(np.max(lam.sum(axis=1))))
    else:
        raise ValueError(f"kind must be 'scalar' or 'angle', got {kind!r}")
    return brentq(lambda x: cdf(x) - p, 0.0, hi, xtol=hi * 1e-10)


def _perp_eigen(cov_e: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Two largest eigenvalues of the axis covariance projected perpendicular to the axis."""
    proj = np.eye(3) - np.outer(axis, axis)
    lam = np.linalg.eigvalsh(proj @ cov_e @ proj)
    return lam[1:]


def accuracy_summary(covariance: np.ndarray, params: BlockParameters,
                     design: FixtureDesign) -> dict[str, np.ndarray | float]:
    """Per-sensor sigmas and pooled 95 % errors from a covariance of [K, e, a1, a3].

    Returns sigma_bias (input units), sigma_scale (relative), sigma_align (rad, rms angle),
    sigma_nonlinearity, and the pooled 95 % values bias_95, scale_95, align_95.
    """
    axis_p = params.axes @ design.block_to_fixture.T
    lam = np.array([_perp_eigen(c[1:4, 1:4], e) for c, e in zip(covariance, axis_p, strict=True)])
    var_b = covariance[:, 4, 4]
    var_k = covariance[:, 0, 0] / params.scale**2
    return {
        "sigma_bias": np.sqrt(var_b),
        "sigma_scale": np.sqrt(var_k),
        "sigma_align": np.sqrt(lam.sum(axis=1)),
        "sigma_nonlinearity": np.sqrt(covariance[:, 5, 5]),
        "bias_95": quantile_95("scalar", var_b),
        "scale_95": quantile_95("scalar", var_k),
        "align_95": quantile_95("angle", lam),
    }


def closed_form_accuracy(design: FixtureDesign, errors: FixtureErrors, axis_p: np.ndarray, *,
                         scale: float | np.ndarray = 1.0) -> dict[str, np.ndarray]:
    """Our closed-form variances for the uniform design (8), a3 not estimated.

    Derived to first order for this estimator (docs/calibration.md) with ``r = e_P``,
    ``c = cos alpha``, ``s = sin alpha``, ``G = |n|``, ``D_e = D_thx + D_da`` (gyros: (29)),
    ``D_u`` the white reading variance in input units::

        D a1   = D_u / (2N) + G^2 c^2 (1 - r2^2) D_db / (4N)                          (26)
        D K/K^2 = D_e [(1 - r2^2) tan a - r2^2 cot a]^2
                + D_db / (4N) [(1 - r2^2)^2 + r2^2 (1 - r2^2) cot^2 a]
                + D_u / (N G^2) [(1 - r2^2) / c^2 + r2^2 / (2 s^2)]                   (27)
        D th   = D_e r2^2 (1 - r2^2) (tan^2 a + cot^2 a + 2)
                + D_db (1 - r2^2) / (4N) [3 + r2^2 + (1 - r2^2) cot^2 a]
                + D_u / (N G^2) [(1 + r2^2) / c^2 + (1 - r2^2) / (2 s^2)]             (28)

    ``theta_y`` (and the gyro's meridian error) cancel between the two block orientations to first
    order. ``D th`` is the variance of the total error angle of the axis.

    Returns bias (input units^2), scale (relative^2), align (rad^2), each (M,).
    """
    r = np.atleast_2d(np.asarray(axis_p, dtype=float))
    r2 = r[:, 1] ** 2
    n = design.n_turns
    a = design.alpha
    c, s, t = math.cos(a), math.sin(a), math.tan(a)
    g = design.magnitude
    d_thx, d_da, _ = errors.equivalent(design.kind, design.latitude)
    d_e = d_thx + d_da
    d_b = errors.delta_beta**2
    d_u = errors.reading_variance(scale, design.duration) / np.asarray(scale, dtype=float) ** 2
    bias = d_u / (2 * n) + g**2 * c**2 * (1 - r2) * d_b / (4 * n)
    k = (d_e * ((1 - r2) * t - r2 / t) ** 2
         + d_b / (4 * n) * ((1 - r2) ** 2 + r2 * (1 - r2) / t**2)
         + d_u / (n * g**2) * ((1 - r2) / c**2 + r2 / (2 * s**2)))
    th = (d_e * r2 * (1 - r2) * (t**2 + 1 / t**2 + 2)
          + d_b * (1 - r2) / (4 * n) * (3 + r2 + (1 - r2) / t**2)
          + d_u / (n * g**2) * ((1 + r2) / c**2 + (1 - r2) / (2 * s**2)))
    return {"bias": bias, "scale": k, "align": th}


def source_accuracy(design: FixtureDesign, errors: FixtureErrors, axis_p: np.ndarray, *,
                    scale: float | np.ndarray = 1.0) -> dict[str, np.ndarray]:
    """Our reading of the source's printed (26)-(28) with (29) (docs/calibration.md).

    (26) as in :func:`closed_form_accuracy`. (27): the instrument terms as printed, reading the
    first bracket as ``(1 - r2^2)^2 tan^2 a`` (a lost square; without it the term is not a
    perfect square and can go negative); the printed noise term is illegible, ours is used.
    (28): the printed ``D_e``, ``D_thy`` and ``D_db`` terms, reading the last as
    ``D_db/(2N) [(1 - r2^2) cot^2 a / 2 + (1 - r2^2)(3 + r2^2) - 2 r1^2 r3^2]``; noise term ours.
    """
    r = np.atleast_2d(np.asarray(axis_p, dtype=float))
    r1s, r2, r3s = r[:, 0] ** 2, r[:, 1] ** 2, r[:, 2] ** 2
    n = design.n_turns
    a = design.alpha
    c, s, t = math.cos(a), math.sin(a), math.tan(a)
    g = design.magnitude
    d_thx, d_da, d_thy = errors.equivalent(design.kind, design.latitude)
    d_e = d_thx + d_da
    d_b = errors.delta_beta**2
    d_u = errors.reading_variance(scale, design.duration) / np.asarray(scale, dtype=float) ** 2
    bias = d_u / (2 * n) + g**2 * c**2 * (1 - r2) * d_b / (4 * n)
    k = (d_e * ((1 - r2) ** 2 * t**2 + r2 * (r2 / t**2 - 2 * (1 - r2)))
         + d_b / (2 * n) * ((1 - r2) ** 2 + r2 * (1 - r2) / t**2 + 2 * r1s * r3s)
         + d_u / (n * g**2) * ((1 - r2) / c**2 + r2 / (2 * s**2)))
    th = (d_e * r2 * (1 - r2) * (t**2 + 1 / t**2 + 2) + d_thy / c**2 * (1 - r2)
          + d_b / (2 * n) * (0.5 * (1 - r2) / t**2 + (1 - r2) * (3 + r2) - 2 * r1s * r3s)
          + d_u / (n * g**2) * ((1 + r2) / c**2 + (1 - r2) / (2 * s**2)))
    return {"bias": bias, "scale": k, "align": th}


def optimal_alpha(errors: FixtureErrors, n_turns: int, *, kind: str = "accel",
                  latitude: float = 0.0) -> float:
    """Optimal spindle tilt (7), rad, with (29) for gyros.

    ``tan^4 alpha = (D_thx + D_da + D_db / N) / (2 D_thx + 2 D_da + D_thy)``.
    """
    d_thx, d_da, d_thy = errors.equivalent(kind, latitude)
    num = d_thx + d_da + errors.delta_beta**2 / n_turns
    den = 2 * d_thx + 2 * d_da + d_thy
    if den <= 0 or num <= 0:
        raise ValueError("optimal_alpha (7) needs non-zero fixture angle errors")
    return math.atan((num / den) ** 0.25)


def optimal_alpha_numeric(design: FixtureDesign, errors: FixtureErrors, params: BlockParameters,
                          *, quantity: str = "align", nonlinearity: bool = True,
                          bounds_deg: tuple[float, float] = (5.0, 85.0)) -> float:
    """Tilt (rad) that minimises the mean predicted variance of ``quantity`` over the sensors.

    ``quantity`` is "align", "scale" or "bias"; uses :func:`predicted_covariance`, so it
    includes every error source and the a3 estimation. A cross-check of (7).
    """
    from scipy.optimize import minimize_scalar

    def cost(a_deg):
        d = replace(design, alpha=math.radians(a_deg))
        cov = predicted_covariance(d, params, errors, nonlinearity=nonlinearity)
        axis_p = params.axes @ d.block_to_fixture.T
        if quantity == "bias":
            return float(np.mean(cov[:, 4, 4]))
        if quantity == "scale":
            return float(np.mean(cov[:, 0, 0] / params.scale**2))
        return float(np.mean([np.sum(_perp_eigen(c[1:4, 1:4], e))
                              for c, e in zip(cov, axis_p, strict=True)]))

    res = minimize_scalar(cost, bounds=bounds_deg, method="bounded", options={"xatol": 1e-3})
    return math.radians(float(res.x))


# --------------------------------------------------------------------------------------------
# Simulation of the fixture readings and Monte Carlo of the whole procedure
# --------------------------------------------------------------------------------------------
def simulate_readings(design: FixtureDesign, truth: BlockParameters, errors: FixtureErrors,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """Readings of both fixture programs for a block with the given true parameters.

    One realisation of every error of :class:`FixtureErrors`: common fixture angles, one turn
    angle error per setting, zero-signal variation and readout noise per reading and sensor,
    duration error per reading (shared by the sensors), and pulse quantisation with a random
    initial phase. Returns ``(u0, u180, realised_errors)``, readings (N, M) in output units.
    """
    n_turns, m = design.n_turns, truth.n_sensors
    common = {
        "theta_x": rng.normal(0.0, errors.theta_x) if errors.theta_x else 0.0,
        "theta_y": rng.normal(0.0, errors.theta_y) if errors.theta_y else 0.0,
        "d_alpha": rng.normal(0.0, errors.delta_alpha) if errors.delta_alpha else 0.0,
    }
    if design.kind == "gyro":
        common["d_psi"] = rng.normal(0.0, errors.delta_psi) if errors.delta_psi else 0.0
        common["d_phi"] = rng.normal(0.0, errors.delta_phi) if errors.delta_phi else 0.0
    axis_p = truth.axes @ design.block_to_fixture.T
    out = []
    realised = dict(common)
    for o, e in enumerate((axis_p, axis_p @ REVERSAL.T)):
        d_beta = rng.normal(0.0, errors.delta_beta, n_turns) if errors.delta_beta else 0.0
        realised[f"d_beta_{(0, 180)[o]}"] = d_beta
        n = reference_inputs(design, d_beta=d_beta, **common)
        x = n @ e.T
        a0 = rng.normal(0.0, errors.zero_signal, (n_turns, m)) if errors.zero_signal else 0.0
        rate = truth.scale * (x + truth.bias + a0 + truth.nonlinearity * x * x)
        dur = design.duration
        actual = dur + (rng.normal(0.0, errors.timing, (n_turns, 1)) if errors.timing else 0.0)
        acc = rate * actual
        if errors.quantum > 0:
            phase = rng.random((n_turns, m))
            acc = (np.floor(phase + acc / errors.quantum) - np.floor(phase)) * errors.quantum
        u = acc / dur
        if errors.readout:
            u = u + rng.normal(0.0, errors.readout, (n_turns, m))
        out.append(u)
    return out[0], out[1], realised


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Errors of the full procedure over trials: arrays (trials, M).

    ``bias`` (input units), ``scale`` (relative), ``align`` (rad, angle between the estimated and
    the true axis), ``nonlinearity``, and the pooled 95th percentiles of their absolute values.
    """

    bias: np.ndarray
    scale: np.ndarray
    align: np.ndarray
    nonlinearity: np.ndarray
    params: np.ndarray

    def p95(self, name: str) -> float:
        return float(np.quantile(np.abs(getattr(self, name)), 0.95))


def monte_carlo(design: FixtureDesign, truth: BlockParameters, errors: FixtureErrors, *,
                n_trials: int, rng: np.random.Generator, nonlinearity: bool = True,
                weighting: str = "ls") -> MonteCarloResult:
    """Simulate and calibrate ``n_trials`` times; collect the estimation errors."""
    axis_true = truth.axes
    bias, scale, align, nonlin, params = [], [], [], [], []
    for _ in range(n_trials):
        u0, u180, _ = simulate_readings(design, truth, errors, rng)
        est = estimate_block(design, u0, u180, nonlinearity=nonlinearity, weighting=weighting,
                             errors=errors if weighting == "wls" else None)
        p = est.params
        bias.append(p.bias - truth.bias)
        scale.append(p.scale / truth.scale - 1.0)
        cross = np.linalg.norm(np.cross(p.axes, axis_true), axis=1)
        dot = np.sum(p.axes * axis_true, axis=1)
        align.append(np.arctan2(cross, dot))
        nonlin.append(p.nonlinearity - truth.nonlinearity)
        params.append(np.column_stack([p.scale, est.axes_fixture, p.bias, p.nonlinearity]))
    return MonteCarloResult(bias=np.array(bias), scale=np.array(scale), align=np.array(align),
                            nonlinearity=np.array(nonlin), params=np.array(params))
