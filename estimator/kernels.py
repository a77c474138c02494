"""The filters' per-sample linear algebra, compiled (numba): the measurement update and the
covariance prediction with a sparse transition.

Plain functions over float64 arrays, `@njit(cache=True)` without fastmath (IEEE, the same
every run). `estimator.kalman` is their readable face, with the formulas and why; the filters
call them through it and through `FilterBase`. At a filter's sizes (n = 12 or 16 states, m <= 9
components) explicit loops beat numpy's calls, whose overhead is most of their cost.

Shapes: P (n, n), H (m, n), HP (m, n), S (m, m), meas_var (m,), innovation (m,).
"""
from __future__ import annotations

import math

import numpy as np

from quadmodel.jit import njit

OK, NOT_POSITIVE_DEFINITE, NOT_FINITE, GATED = 0, 1, 2, 3


@njit
def left_product(H, P):
    """H P, skipping H's zeros (a measurement or transition matrix is mostly zeros)."""
    m, n = H.shape
    out = np.zeros((m, P.shape[1]))
    for i in range(m):
        for k in range(n):
            h = H[i, k]
            if h != 0.0:
                for j in range(P.shape[1]):
                    out[i, j] += h * P[k, j]
    return out


@njit
def right_product_transposed(A, H):
    """A H^T, skipping H's zeros."""
    out = np.zeros((A.shape[0], H.shape[0]))
    for i in range(A.shape[0]):
        for j in range(H.shape[0]):
            s = 0.0
            for k in range(H.shape[1]):
                h = H[j, k]
                if h != 0.0:
                    s += A[i, k] * h
            out[i, j] = s
    return out


@njit
def innovation_covariance(P, H, meas_var):
    """(HP, S): HP = H P and S = H P H^T + diag(meas_var)."""
    HP = left_product(H, P)
    S = right_product_transposed(HP, H)
    for i in range(S.shape[0]):
        S[i, i] += meas_var[i]
    return HP, S


@njit
def cholesky_solve(S, B, X):
    """X = S^-1 B for a symmetric positive-definite S (m, m) and B (m, n), by Cholesky.
    Returns False (X undefined) when S is not positive definite."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also NaN
            return False
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    n = B.shape[1]
    for c in range(n):  # forward then backward substitution, column by column
        for i in range(m):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = X[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]
    return True


@njit
def gain(HP, S, K):
    """K = P H^T S^-1 (n, m) into K, from HP = H P (P symmetric). False when S is not positive definite."""
    m, n = HP.shape
    X = np.empty((m, n))
    if not cholesky_solve(S, HP, X):
        return False
    for i in range(n):
        for j in range(m):
            K[i, j] = X[j, i]
    return True


@njit
def joseph_covariance(P, K, H, meas_var, HP):
    """(I - K H) P (I - K H)^T + K R K^T, exactly symmetric, in the factored order of
    `kalman.joseph_covariance`: L = P - K (H P); L - (L H^T) K^T + (K R) K^T."""
    n, m = K.shape
    L = P.copy()
    for i in range(n):
        for k in range(m):
            kik = K[i, k]
            if kik != 0.0:
                for j in range(n):
                    L[i, j] -= kik * HP[k, j]
    # A = K R - L H^T (n, m)
    A = np.empty((n, m))
    for i in range(n):
        for k in range(m):
            s = 0.0
            for j in range(n):
                h = H[k, j]
                if h != 0.0:
                    s += L[i, j] * h
            A[i, k] = K[i, k] * meas_var[k] - s
    out = L
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += A[i, k] * K[j, k]
            out[i, j] += s
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = v
            out[j, i] = v
    return out


@njit
def correct(P, H, HP, S, innovation, meas_var, dx):
    """The Kalman correction dx = K innovation (into dx) and the Joseph posterior of P, from
    HP = H P and S. Returns (P_new, status): status OK, NOT_POSITIVE_DEFINITE (S) or NOT_FINITE
    (dx), P_new then P unchanged."""
    m, n = HP.shape
    K = np.empty((n, m))
    if not gain(HP, S, K):
        return P, NOT_POSITIVE_DEFINITE
    total = 0.0
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += K[i, k] * innovation[k]
        dx[i] = s
        total += s
    if not math.isfinite(total):
        return P, NOT_FINITE
    return joseph_covariance(P, K, H, meas_var, HP), OK


@njit
def gated_update(P, H, innovation, meas_var, gate_sq, dx, s_out, nis_out):
    """`FilterBase._fuse`'s update when every component passes its gate, in one call:
    innovation_covariance, then per component s = S[i, i] and NIS = v^2 / s (into s_out and
    nis_out, the Python's expressions), then, if every NIS / gate_sq[i] (its channel's gate
    squared) is <= 1, `correct`. Returns (P_new, status): OK, NOT_POSITIVE_DEFINITE or NOT_FINITE
    (correct's), or GATED when a component fails its gate, an s is 0 or a NIS is NaN: nothing is
    done then (P returned), and the caller's Python path, which handles those, takes the update."""
    HP, S = innovation_covariance(P, H, meas_var)
    for i in range(S.shape[0]):
        s = S[i, i]
        s_out[i] = s
        if s == 0.0:
            return P, GATED
        v = innovation[i]
        nis = v * v / s
        nis_out[i] = nis
        if not nis / gate_sq[i] <= 1.0:  # fails, or NaN
            return P, GATED
    return correct(P, H, HP, S, innovation, meas_var, dx)


@njit
def sparse_congruence(P, rows, cols, values, q_diag):
    """F P F^T + diag(q_diag) for F = I + the entries values at (rows, cols) (off the diagonal),
    as a new array: A = F P, then A F^T, touching only the nonzero entries of F."""
    n = P.shape[0]
    A = P.copy()
    for e in range(rows.shape[0]):
        f = values[e]
        if f != 0.0:
            i, k = rows[e], cols[e]
            for j in range(n):
                A[i, j] += f * P[k, j]
    out = A.copy()
    for e in range(rows.shape[0]):
        f = values[e]
        if f != 0.0:
            j, k = rows[e], cols[e]
            for i in range(n):
                out[i, j] += A[i, k] * f
    for i in range(n):
        out[i, i] += q_diag[i]
    return out


@njit
def jacobian_congruence(values, flat_index, P, q_diag):
    """G P G^T + diag(q_diag) for G the identity with `values` at the row-major `flat_index`
    (diagonal entries included), as a new array."""
    n = P.shape[0]
    G = np.eye(n)
    for e in range(flat_index.shape[0]):
        G[flat_index[e] // n, flat_index[e] % n] = values[e]
    out = right_product_transposed(left_product(G, P), G)
    for i in range(n):
        out[i, i] += q_diag[i]
    return out
