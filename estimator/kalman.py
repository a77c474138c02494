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
    return np.asarray(H, dtype=float)


def innovation_covariance(P: np.ndarray, H: np.ndarray, meas_var, R: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(HP, S) with HP = H P (m, n) and S = H P H^T + diag(meas_var) (m, m).

    R: ignored (the diagonal is meas_var); kept for the callers that pass it."""
    return kernels.innovation_covariance(P, dense(H, P.shape[0]), np.asarray(meas_var, dtype=float))


def gain(HP: np.ndarray, S: np.ndarray) -> np.ndarray:
    """K = P H^T S^-1 (n, m), from HP = H P and a symmetric positive-definite S.

    By a Cholesky solve of S X = HP; K = X^T since P is symmetric. Raises LinAlgError if S is not
    positive definite.
    """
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
    L = (I - K H) P = P - K (H P);  L (I - K H)^T = L - (L H^T) K^T;  plus K R K^T.
    """
    if HP is None:
        HP = P[H] if isinstance(H, slice) else dot(H, P)
    L = P - dot(K, HP)
    LHt = L[:, H] if isinstance(H, slice) else dot(L, H.T)
    P_new = L + dot(K * meas_var - LHt, K.T)
    # Rounding leaves the last bits asymmetric; keep P exactly symmetric.
    return 0.5 * (P_new + P_new.T)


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
