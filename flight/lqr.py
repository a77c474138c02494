"""The seed's gain-scheduled LQR (repository `Functions/generate360LQR.m`, report Figure 6).

One LQR per yaw angle psi0 = 0, 1, ..., 359 degrees, each designed on the 12-state model
linearised at hover with that yaw. The control law is

    u = [m g, 0, 0, 0] - K[i] @ (x - x_ref),    i = yaw estimate rounded to the nearest degree,

with the yaw error wrapped into [-pi, pi). x_ref = [0, 0, psi_ref, 0, 0, 0, 0, 0, 0, X, Y, Z]:
the seed's set of stationary points; it does not use the reference velocity or acceleration.

Two designs of K share these weights (`LqrSettings.design`):

- "continuous": K = R^-1 B^T P with P from the continuous algebraic Riccati equation, exactly
  as generate360LQR.m. Its roll and pitch rate loops have closed-loop poles near -527 rad/s,
  which a 100 Hz zero-order-hold loop cannot realise: sampled at 10 ms the closed loop has
  spectral radius 4.35 and the vehicle falls. It is stable only for sample times below ~2 ms.
- "sampled" (default): the same continuous-time cost integral, minimised exactly over
  piecewise-constant inputs held for sample_time_s (Van Loan discretisation of the cost, then
  the discrete Riccati equation with its state-input cross term). At 10 ms this is the seed's
  LQR as a 100 Hz controller can realise it; as sample_time_s -> 0 it tends to "continuous".
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

from .interface import ControlInput
from .kernels import YAW_GAINS  # one gain per degree of yaw (the compiled tick indexes the schedule too)
from .trajectory import Reference

N_STATES = 12
N_INPUTS = 4

# Repository `System Parameters/CostState.mat` and `CostInput.mat` (SEED.md).
SEED_STATE_WEIGHT = (1000.0, 1000.0, 100.0, 1000.0, 1000.0, 10.0, 10.0, 10.0, 10.0, 100.0, 100.0, 120.0)
SEED_INPUT_WEIGHT = (1000.0, 100.0, 100.0, 10000.0)
DESIGNS = ("continuous", "sampled")
# Not the seed's: the tracking LQR's integral states (X, Y, Z, psi), chosen on the Box and the
# Hover flown on truth (flight/README.md): twice the seed's position weight horizontally (more
# makes the Box's waypoints ring), twenty times vertically, where the seed's weights are softest.
SEED_INTEGRAL_WEIGHT = (200.0, 200.0, 2400.0, 10.0)


@dataclass(frozen=True)
class LqrSettings:
    """Everything the gain schedule depends on. Frozen and hashable: schedules are cached per value.

    state_weight: diag(Q), 12 entries in state order [phi theta psi p q r u v w X Y Z], weights
    per (state unit)^2. input_weight: diag(R), 4 entries [f_t tau_x tau_y tau_z], per N^2 or
    (N m)^2. vehicle/world: the model the controller assumes (mass, inertia, g).
    """

    state_weight: tuple[float, ...] = SEED_STATE_WEIGHT
    input_weight: tuple[float, ...] = SEED_INPUT_WEIGHT
    vehicle: Vehicle = SEED_VEHICLE
    world: World = SEED_WORLD
    design: str = "sampled"
    sample_time_s: float = 0.01  # controller tick; used by the "sampled" design
    # The tracking LQR's (flight.lqr_tracking): weights of the error integrals of X, Y, Z (per
    # (m s)^2) and yaw (per (rad s)^2); the most the integrals may add to f_t (N), tau_x, tau_y,
    # tau_z (N m); the loop's delay in ticks between the sensors and the command acting
    # (runtime.vehicle_node's); the drag it feeds forward.
    integral_weight: tuple[float, ...] = SEED_INTEGRAL_WEIGHT
    integral_limit: tuple[float, ...] = (5.0, 2.0, 2.0, 0.3)
    delay_ticks: int = 1
    drag_coeff: float = SEED_VEHICLE.drag_coeff
    # the tracking LQR's estimate of the external force (gusts, wind, a weak rotor's lost thrust),
    # from the accelerometer, fed forward: its low-pass cut-off (Hz; 0 = none)
    disturbance_hz: float = 8.0

    def __post_init__(self) -> None:
        q = tuple(float(v) for v in self.state_weight)
        r = tuple(float(v) for v in self.input_weight)
        if len(q) != N_STATES or not all(v >= 0.0 and math.isfinite(v) for v in q):
            raise ValueError(f"state_weight must be 12 finite values >= 0, got {self.state_weight}")
        if len(r) != N_INPUTS or not all(v > 0.0 and math.isfinite(v) for v in r):
            raise ValueError(f"input_weight must be 4 finite values > 0, got {self.input_weight}")
        if self.design not in DESIGNS:
            raise ValueError(f"design must be one of {DESIGNS}, got {self.design!r}")
        if not (0.0 < self.sample_time_s <= 1.0):
            raise ValueError(f"sample_time_s must be in (0, 1] s, got {self.sample_time_s}")
        qi = tuple(float(v) for v in self.integral_weight)
        li = tuple(float(v) for v in self.integral_limit)
        if len(qi) != 4 or not all(v >= 0.0 and math.isfinite(v) for v in qi):
            raise ValueError(f"integral_weight must be 4 finite values >= 0 (X, Y, Z, yaw), got {self.integral_weight}")
        if len(li) != 4 or not all(v >= 0.0 and math.isfinite(v) for v in li):
            raise ValueError(f"integral_limit must be 4 finite values >= 0 (f_t N, tau_x, tau_y, tau_z N m), got "
                             f"{self.integral_limit}")
        if self.delay_ticks not in (0, 1):
            raise ValueError(f"delay_ticks must be 0 or 1, got {self.delay_ticks!r}")
        if not (0.0 <= self.disturbance_hz < 0.5 / self.sample_time_s):
            raise ValueError(f"disturbance_hz must be in [0, {0.5 / self.sample_time_s:g}) Hz (0 = off, below "
                             f"the loop's Nyquist rate), got {self.disturbance_hz}")
        if not (self.drag_coeff >= 0.0 and math.isfinite(self.drag_coeff)):
            raise ValueError(f"drag_coeff must be finite and >= 0, got {self.drag_coeff}")
        object.__setattr__(self, "integral_weight", qi)
        object.__setattr__(self, "integral_limit", li)
        object.__setattr__(self, "state_weight", q)
        object.__setattr__(self, "input_weight", r)


def hover_linearisation(psi0_rad: float, vehicle: Vehicle = SEED_VEHICLE,
                        world: World = SEED_WORLD) -> tuple[np.ndarray, np.ndarray]:
    """A (12x12), B (12x4) of the 12-state model at hover with yaw psi0_rad.

    Input deviation is [f_t - m g, tau_x, tau_y, tau_z] (N, N m).
    """
    g = world.gravity_m_s2
    ixx, iyy, izz = vehicle.inertia_kgm2
    c, s = math.cos(psi0_rad), math.sin(psi0_rad)
    A = np.zeros((N_STATES, N_STATES))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0  # Euler rates = body rates at level attitude
    A[6, 1] = -g  # u_dot = -g Theta
    A[7, 0] = g  # v_dot = g Phi
    A[9, 6], A[9, 7] = c, -s  # X_dot = cos(psi0) u - sin(psi0) v
    A[10, 6], A[10, 7] = s, c  # Y_dot = sin(psi0) u + cos(psi0) v
    A[11, 8] = 1.0  # Z_dot = w
    B = np.zeros((N_STATES, N_INPUTS))
    B[3, 1], B[4, 2], B[5, 3] = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
    B[8, 0] = -1.0 / vehicle.mass_kg  # thrust acts along -z body
    return A, B


def continuous_lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K (m x n) minimising the integral of x'Qx + u'Ru for x_dot = Ax + Bu (u = -Kx)."""
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def zoh_cost_discretisation(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float):
    """Exact sampled-data equivalent of the continuous cost with u held over each period dt.

    Returns (Ad, Bd, Qd, Rd, Nd) with x[k+1] = Ad x[k] + Bd u[k] and
    integral over one period of x'Qx + u'Ru = x[k]'Qd x[k] + 2 x[k]'Nd u[k] + u[k]'Rd u[k].
    Van Loan's method on the augmented state z = [x; u] (u constant): F = [[A, B], [0, 0]],
    W = integral_0^dt e^{F't} blkdiag(Q, R) e^{Ft} dt = E22' E12 with
    E = expm([[-F', blkdiag(Q, R)], [0, F]] dt).
    """
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    Qz = scipy.linalg.block_diag(Q, R)
    H = np.block([[-F.T, Qz], [np.zeros_like(F), F]])
    E = scipy.linalg.expm(H * dt)
    Phi = E[n + m:, n + m:]
    W = Phi.T @ E[:n + m, n + m:]
    W = 0.5 * (W + W.T)
    return Phi[:n, :n], Phi[:n, n:], W[:n, :n], W[n:, n:], W[:n, n:]


def sampled_lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float) -> np.ndarray:
    """K (m x n) minimising the continuous cost over inputs u = -K x[k] held for dt."""
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, dt)
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Qd, Rd, s=Nd)
    return np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Nd.T)


def lqr_gain(psi0_rad: float, settings: LqrSettings = LqrSettings()) -> np.ndarray:
    """K (4x12) of the LQR designed at hover with yaw psi0_rad."""
    A, B = hover_linearisation(psi0_rad, settings.vehicle, settings.world)
    Q, R = np.diag(settings.state_weight), np.diag(settings.input_weight)
    if settings.design == "continuous":
        return continuous_lqr_gain(A, B, Q, R)
    return sampled_lqr_gain(A, B, Q, R, settings.sample_time_s)


@lru_cache(maxsize=16)
def gain_schedule(settings: LqrSettings = LqrSettings()) -> np.ndarray:
    """K for psi0 = 0, 1, ..., 359 degrees: read-only array (360, 4, 12), computed once per settings.

    Costs ~0.3 s (360 Riccati solutions). If that ever matters: with equal X and Y weights
    K(psi0) = K(0) T(psi0), T rotating the (X, Y) block by -psi0, so one solve would do.
    """
    K = np.stack([lqr_gain(math.radians(d), settings) for d in range(YAW_GAINS)])
    K.flags.writeable = False
    return K


def gain_index(psi_rad: float) -> int:
    """Index of the gain for yaw psi_rad: nearest whole degree, modulo 360 (half-degrees round up).
    `flight.kernels.lqr_segment_mixed` indexes the schedule so too, compiled (the tests hold the two
    to the same gain)."""
    return int(math.floor(math.degrees(psi_rad) + 0.5)) % YAW_GAINS


class SeedLqrController:
    """The seed's controller: u = [m g, 0, 0, 0] - K[gain_index(psi)] @ (x - x_ref).

    Stateless; works on whatever state it is given (estimate or truth).
    """

    def __init__(self, settings: LqrSettings = LqrSettings()) -> None:
        self.settings = settings
        self.sample_time_s = settings.sample_time_s
        self._gains = gain_schedule(settings)
        self._f_hover = settings.vehicle.mass_kg * settings.world.gravity_m_s2
        self._err = np.zeros(N_STATES)

    def reset(self) -> None:
        pass

    def state_error(self, x, ref: Reference) -> np.ndarray:
        """x - x_ref (12,), yaw error wrapped into [-pi, pi). Reuses one buffer: copy to keep it."""
        e = self._err
        e[:] = x
        e[2] = (x[2] - ref.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
        px, py, pz = ref.p_ned
        e[9] -= px
        e[10] -= py
        e[11] -= pz
        return e

    def control(self, x, ref: Reference) -> ControlInput:
        """x: (12,) state [phi theta psi p q r u v w X Y Z]; ref: only p_ned and yaw_rad are used."""
        du = self._gains[gain_index(x[2])].dot(self.state_error(x, ref))
        df, tx, ty, tz = du.tolist()
        return ControlInput(self._f_hover - df, -tx, -ty, -tz)
