"""The measurement update of an (error-state) EKF: the *how* of fusion, shared by both filters.

The *when* (timing, gating, timeouts, resets) is in `estimator.base`.

Shapes: n states, m measurement components. `P` (n, n), `H` (m, n), `innovation` (m,),
`meas_var` (m,): the measurement noise is diagonal (independent components), as in both filters.
`H` may also be a `slice` of the state vector: a direct measurement of contiguous states (rows
of the identity). Innovation = observation - predicted observation.

The arithmetic is `estimator.kernels` (compiled with numba): at these sizes a loop that skips
H's zeros beats numpy's calls, whose overhead is most of their cost.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import kernels

dot = np.dot


@lru_cache(maxsize=256)
def _selection(start: int, stop: int, n: int) -> np.ndarray:
    rows = np.eye(n)[start:stop].copy()
    rows.flags.writeable = False
    return rows


def dense(H, n: int) -> np.ndarray:
    """H as a float64 (m, n) array; a `slice` becomes its rows of the identity (cached)."""
    if isinstance(H, slice):
        return _selection(*H.indices(n)[:2], n)
    H = np.asarray(H, dtype=float)
    if H.ndim != 2 or H.shape[1] != n:
        raise ValueError(f"H must be (m, {n}), got shape {H.shape}")
    return H


def _vector(values, m: int, what: str) -> np.ndarray:
    """values (a number, or m of them) as a contiguous float64 (m,): the compiled kernels read
    exactly m, unchecked."""
    try:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=float), (m,)))
    except ValueError:
        raise ValueError(f"{what} must be a number or {m} of them, got shape {np.shape(values)}") from None


def _square(P) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ValueError(f"P must be square, got shape {P.shape}")
    return P


def innovation_covariance(P: np.ndarray, H: np.ndarray, meas_var, R: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(HP, S) with HP = H P (m, n) and S = H P H^T + diag(meas_var) (m, m).

    R: ignored (the diagonal is meas_var); kept for the callers that pass it."""
    P = _square(P)
    H = dense(H, P.shape[0])
    return kernels.innovation_covariance(P, H, _vector(meas_var, H.shape[0], "meas_var"))


def gain(HP: np.ndarray, S: np.ndarray) -> np.ndarray:
    """K = P H^T S^-1 (n, m), from HP = H P and a symmetric positive-definite S.

    By a Cholesky solve of S X = HP; K = X^T since P is symmetric. Raises LinAlgError if S is not
    positive definite.
    """
    HP, S = np.asarray(HP, dtype=float), np.asarray(S, dtype=float)
    if HP.ndim != 2 or S.shape != (HP.shape[0], HP.shape[0]):
        raise ValueError(f"want HP (m, n) and S (m, m), got shapes {HP.shape} and {S.shape}")
    K = np.empty((HP.shape[1], HP.shape[0]))
    if not kernels.gain(np.ascontiguousarray(HP), np.ascontiguousarray(S), K):
        raise np.linalg.LinAlgError(f"S is not positive definite: {S.tolist()}")
    return K


def joseph_covariance(P: np.ndarray, K: np.ndarray, H: np.ndarray, meas_var, HP: np.ndarray | None = None) -> np.ndarray:
    """Posterior covariance (I - K H) P (I - K H)^T + K R K^T, returned symmetric.

    Why the Joseph form rather than (I - K H) P: the short form is right only for the exactly
    optimal K and, in floating point, loses symmetry and can lose positive definiteness when a
    precise sensor (the 0.3 uT magnetometer, 0.1 m/s GNSS velocity) meets a large prior. The
    Joseph form is a congruence of P plus a positive term, so it stays positive semi-definite
    for any gain (also the gains of a gated subset), and an error in K changes it only to second
    order. Evaluated in factored order without forming I - K H:
    L = (I - K H) P = P - K (H P);  L (I - K H)^T = L - (L H^T) K^T;  plus K R K^T. Rounding leaves the
    last bits asymmetric; the result is made exactly symmetric. (`kernels.joseph_covariance`.)
    """
    P = _square(P)
    n = P.shape[0]
    H = dense(H, n)
    m = H.shape[0]
    if HP is None:
        HP = dot(H, P)
    K, HP = np.asarray(K, dtype=float), np.asarray(HP, dtype=float)
    if K.shape != (n, m) or HP.shape != (m, n):
        raise ValueError(f"want K ({n}, {m}) and HP ({m}, {n}), got shapes {K.shape} and {HP.shape}")
    return kernels.joseph_covariance(P, np.ascontiguousarray(K), H, _vector(meas_var, m, "meas_var"),
                                     np.ascontiguousarray(HP))


def kalman_update(P: np.ndarray, H: np.ndarray, innovation, meas_var) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dx, P_new, S): the state correction K @ innovation, the Joseph posterior and S."""
    HP, S = innovation_covariance(P, H, meas_var)
    K = gain(HP, S)
    return dot(K, np.asarray(innovation, dtype=float)), joseph_covariance(P, K, H, meas_var, HP), S


def sequential_update(P: np.ndarray, H: np.ndarray, innovation, meas_var) -> tuple[np.ndarray, np.ndarray]:
    """The same update as `kalman_update`, one scalar component at a time (diagonal R).

    Each component's innovation is re-linearised about the running correction:
    innovation_i - H_i dx. For a linear (or linearised) model this equals the batch update.
    """
    innovation = np.asarray(innovation, dtype=float)
    meas_var = np.broadcast_to(np.asarray(meas_var, dtype=float), innovation.shape)
    H = as_matrix(H, P.shape[0])
    dx = np.zeros(P.shape[0])
    for i in range(H.shape[0]):
        Hi = H[i : i + 1]
        d, P, _ = kalman_update(P, Hi, innovation[i : i + 1] - Hi @ dx, meas_var[i : i + 1])
        dx = dx + d
    return dx, P


def nis(innovation, S: np.ndarray) -> float:
    """Normalised innovation squared nu^T S^-1 nu (chi-square with m dof if consistent)."""
    nu = np.asarray(innovation, dtype=float)
    return float(nu @ np.linalg.solve(S, nu))


def as_matrix(H, n: int) -> np.ndarray:
    """H as an (m, n) array (a `slice` becomes its rows of the identity), a copy the caller may change."""
    return np.array(dense(H, n))
