"""The Rauch-Tung-Striebel smoother backwards over the keyframes (:func:`_smoother_kernel`).

The standard closed-loop form: with ``u_k`` the correction the filter applied at keyframe k,
``x_s(k) = C_k (x_s(k+1) + u_(k+1))`` relative to the filtered nominal,
``C_k = P_k|k Phi^T P_(k+1|k)^-1``, ``P_s(k) = P_k|k + C_k (P_s(k+1) - P_(k+1|k)) C_k^T``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vgrav.pipeline.preprocess.ekf.linalg import (
    _matmul_into,
    _matmul_t_into,
    _matvec_into,
    _solve_into,
    _transpose_into,
)


@numba.njit(cache=True)
def _smoother_kernel(P_f, P_p, Phi, U):
    """RTS smoother in place: returns the smoothed error corrections; P_f becomes P_s."""
    n_key, n = U.shape
    xs = np.zeros((n_key, n))
    d = np.empty(n)
    w = np.empty(n)
    Pn = np.empty((n, n))
    A = np.empty((n, n))
    Bt = np.empty((n, n))
    X = np.empty((n, n))
    G = np.empty((n, n))
    G_t = np.empty((n, n))
    D = np.empty((n, n))
    T = np.empty((n, n))
    Ps = np.empty((n, n))
    for k in range(n_key - 2, -1, -1):
        Pp = P_p[k + 1]
        # G = P_f[k] Phi^T Pp^-1, solved on the correlation matrix of Pp (its scales differ by
        # many orders of magnitude)
        for i in range(n):
            d[i] = math.sqrt(Pp[i, i])
        for i in range(n):
            for j in range(n):
                Pn[i, j] = Pp[i, j] / (d[i] * d[j])
        _matmul_t_into(P_f[k], Phi[k + 1], A)
        for i in range(n):
            for j in range(n):
                Bt[j, i] = A[i, j] / d[j]
        _solve_into(Pn, Bt, X)
        for i in range(n):
            for j in range(n):
                G[i, j] = X[j, i] / d[j]
            w[i] = xs[k + 1, i] + U[k + 1, i]
        _matvec_into(G, w, xs[k])
        for i in range(n):
            for j in range(n):
                D[i, j] = P_f[k + 1, i, j] - Pp[i, j]
        _matmul_into(G, D, T)
        _transpose_into(G, G_t)
        _matmul_into(T, G_t, Ps)
        for i in range(n):
            for j in range(n):
                Ps[i, j] += P_f[k, i, j]
        for i in range(n):
            for j in range(n):
                P_f[k, i, j] = 0.5 * (Ps[i, j] + Ps[j, i])
    return xs
