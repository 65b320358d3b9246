"""The linear systems of the fixture calibration, their least-squares solution and the recovery
of the sensor parameters.

The half-sum ``U1 = (u + u*)/2`` and half-difference ``U2 = (u - u*)/2`` of the two programs
(:mod:`vgrav.surveys.fixture_model`) are linear in two coefficient vectors (18)-(21) that are
solved by least squares (6) or weighted least squares (3); (22)-(25) recover ``K, e, a1, a3``.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgrav.surveys.fixture_model import FixtureDesign, reference_inputs

__all__ = [
    "PARAMS",
    "ConditioningError",
    "LinearSolution",
    "fixture_systems",
    "half_difference_design",
    "half_sum_design",
    "recover_parameters",
    "recovery_jacobian",
    "solve_fixture",
    "solve_ls",
]

#: Order of the per-sensor parameter vector of covariances: K, e1, e2, e3 (fixture frame), a1, a3.
PARAMS = ("K", "e1", "e2", "e3", "a1", "a3")


class ConditioningError(ValueError):
    """The fixture design does not determine the parameters (rank or condition of ``B^T B``)."""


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


def fixture_systems(design: FixtureDesign, nonlinearity: bool, form: str = "identifiable"):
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


def solve_fixture(b, f, u, *, weights=None, **kw) -> LinearSolution:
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


def recovery_jacobian(q1: np.ndarray, q2: np.ndarray, design: FixtureDesign,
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
