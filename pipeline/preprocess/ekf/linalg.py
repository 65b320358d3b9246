"""Small dense linear algebra for the EKF kernels, as numba loops into preallocated arrays.

Why explicit loops: numba types and lowers every array expression, slice assignment and `@`
separately, and its BLAS/LAPACK-backed `@`, np.outer, np.diag and np.linalg.solve each pull in a
large implementation; written as loops over small dense arrays the kernels compile in a fraction
of the time (cold cache) and run as fast at 3x3 and 25x25. The helpers write into preallocated
C-contiguous float arrays so that each is compiled for one type signature.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _matmul_into(a, b, out):
    """``out = a @ b`` (``out`` must not alias ``a`` or ``b``).

    Zero entries of ``a`` are skipped: they only add exact zeros (the transition matrices are
    sparse)."""
    n, m = a.shape
    p = b.shape[1]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
        for k in range(m):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(p):
                    out[i, j] += aik * b[k, j]


@numba.njit(cache=True)
def _matmul_t_into(a, b, out):
    """``out = a @ b.T`` (``out`` must not alias ``a`` or ``b``).

    Zero entries of ``b`` are skipped (exact: see :func:`_matmul_into`); the sum over k runs in
    the same order as in ``_matmul_into(a, b_transposed, out)``."""
    n, m = a.shape
    p = b.shape[0]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
    for j in range(p):
        for k in range(m):
            bjk = b[j, k]
            if bjk != 0.0:
                for i in range(n):
                    out[i, j] += a[i, k] * bjk


@numba.njit(cache=True)
def _matvec_into(a, x, out):
    """``out = a @ x`` (``out`` must not alias ``x``)."""
    n, m = a.shape
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += a[i, j] * x[j]
        out[i] = s


@numba.njit(cache=True)
def _transpose_into(a, out):
    n, m = a.shape
    for i in range(n):
        for j in range(m):
            out[j, i] = a[i, j]


@numba.njit(cache=True)
def _copy_vec(src, dst):
    for i in range(src.size):
        dst[i] = src[i]


@numba.njit(cache=True)
def _copy_mat(src, dst):
    n, m = src.shape
    for i in range(n):
        for j in range(m):
            dst[i, j] = src[i, j]


@numba.njit(cache=True)
def _dot(a, b):
    s = 0.0
    for i in range(a.size):
        s += a[i] * b[i]
    return s


@numba.njit(cache=True)
def _quad(P, h):
    """``h @ P @ h``; zero entries of ``h`` are skipped (exact)."""
    n = h.size
    s = 0.0
    for j in range(n):
        t = 0.0
        for i in range(n):
            if h[i] != 0.0:
                t += h[i] * P[i, j]
        s += t * h[j]
    return s


@numba.njit(cache=True)
def _symmetrise(P):
    """``P = (P + P^T) / 2`` in place."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@numba.njit(cache=True)
def _skew(v):
    m = np.zeros((3, 3))
    m[0, 1] = -v[2]
    m[0, 2] = v[1]
    m[1, 0] = v[2]
    m[1, 2] = -v[0]
    m[2, 0] = -v[1]
    m[2, 1] = v[0]
    return m


@numba.njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@numba.njit(cache=True)
def _exp_so3(phi):
    """Rodrigues' formula: the rotation matrix of the rotation vector ``phi`` (rad)."""
    a = math.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
    k = _skew(phi)
    kk = np.empty((3, 3))
    _matmul_into(k, k, kk)
    if a < 1e-8:
        c1, c2 = 1.0, 0.5
    else:
        c1, c2 = math.sin(a) / a, (1.0 - math.cos(a)) / (a * a)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) + c1 * k[i, j] + c2 * kk[i, j]
    return out


@numba.njit(cache=True)
def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.zeros((3, 3))
    m[0, 0] = c
    m[0, 1] = -s
    m[1, 0] = s
    m[1, 1] = c
    m[2, 2] = 1.0
    return m


@numba.njit(cache=True)
def _solve_into(a, b, x):
    """Solve ``a x = b`` (square ``a``, matrix ``b``) by LU with partial pivoting; ``a`` is
    left untouched. Raises LinAlgError as np.linalg.solve does."""
    n, m = b.shape
    nonfinite = 0.0  # stays 0 unless an entry is inf or nan (0 * inf is nan)
    for i in range(n):
        for j in range(n):
            nonfinite += 0.0 * a[i, j]
        for j in range(m):
            nonfinite += 0.0 * b[i, j]
    if nonfinite != 0.0:
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    lu = a.copy()
    _copy_mat(b, x)
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(lu[r, c]) > abs(lu[p, c]):
                p = r
        if lu[p, c] == 0.0:
            raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
        if p != c:
            for j in range(n):
                lu[c, j], lu[p, j] = lu[p, j], lu[c, j]
            for j in range(m):
                x[c, j], x[p, j] = x[p, j], x[c, j]
        for r in range(c + 1, n):
            f = lu[r, c] / lu[c, c]
            if f != 0.0:
                for j in range(c + 1, n):
                    lu[r, j] -= f * lu[c, j]
                for j in range(m):
                    x[r, j] -= f * x[c, j]
    for c in range(n - 1, -1, -1):
        for r in range(c + 1, n):
            f = lu[c, r]
            if f != 0.0:
                for j in range(m):
                    x[c, j] -= f * x[r, j]
        for j in range(m):
            x[c, j] /= lu[c, c]
