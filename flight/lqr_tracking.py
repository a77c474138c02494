"""The seed's gain-scheduled LQR as a tracking controller (CTRL_TYPE 0).

The seed's law regulates to stationary points: u = [m g, 0, 0, 0] - K (x - x_ref) with x_ref a
position and a yaw. This one keeps its weights, its 360-gain schedule by estimated yaw and its
model, and adds what tracking a moving reference needs:

    u_k = u_ff - K_x[psi] (x_k - x_ref) - K_i[psi] xi_k - K_w[psi] (w_k - u_ff) - K_c[psi] (u_{k-1} - u_ff)

- x_ref, u_ff: the state and input the reference needs, by differential flatness (`flat_state`):
  from the reference acceleration, velocity (the seed's drag C|v|v, report eq. 10) and yaw, the
  rotor force F = m (a - g e_z) + C |v| v; its size is the thrust, its direction the body z axis,
  which with the yaw gives roll and pitch; the body velocity is the reference velocity rotated
  into that attitude; the body rates follow from the force's rate of change (the jerk) and the
  yaw rate; the torques are the gyroscopic ones of those rates (the navigator's references are
  piecewise cubic: no angular acceleration within a segment).
- xi: integrals of the position and yaw errors (m s, rad s), designed in with the same Riccati
  machinery as the rest: the model is augmented with xi_dot = (X, Y, Z, psi) - reference, weighted
  by `LqrSettings.integral_weight`. A steady wind, a weak rotor or a mass error leaves no steady
  error. Anti-windup: conditional integration, no step while the mixer cuts the command
  (saturated rotors), none that takes what the integrals add to an input beyond `integral_limit`
  (5 N of thrust, 2 N m of roll and pitch torque, 0.3 N m of yaw: a rotor at 70 % takes about
  1 N m, its trim and what the motor model's expectation of the trim adds), and none while the
  thrust is below half the weight (on the ground, at idle), as the tracking controller's.
- w_k: the wrench the rotors give, by the controller's own model of the motors (their 20 ms lag,
  `Vehicle.motor_time_constant_s`), which the design carries as states too.
- u_{k-1}: the command decided one tick ago, which is the one acting now. The vehicle decides the
  command for tick k+1 from the sensors of tick k (the report's unit delay,
  `runtime.vehicle_node`), and the seed's gains designed without that delay make the sampled loop
  unstable (spectral radius 1.10 at 10 ms: the rotors chatter on the ground and the vehicle never
  leaves it). The design here augments the model with the previous command (`delay_ticks` 1) and
  minimises the same continuous cost over the inputs as they act; `delay_ticks` 0 drops it.

- a lossy link (real time): a command may not act in its tick (the simulator then holds the
  last one); with `arrival` below 1 the law is the LQ design for a command that acts with that
  probability (`lossy_link_gain`), with one more term, on the command that acted last.

Each gain of the schedule is the sampled-data LQR of the linearisation at hover with yaw psi0
(`flight.lqr.hover_linearisation`), Van Loan's discretisation of the cost
(`flight.lqr.zoh_cost_discretisation`), then the discrete Riccati equation of the augmented model.
"""
from __future__ import annotations

import hashlib
import math
import os
import tempfile
from functools import lru_cache

import numpy as np
import scipy
import scipy.linalg

from quadmodel import user_cache

from . import kernels
from .interface import ControlInput
from .lqr import N_INPUTS, N_STATES, YAW_GAINS, LqrSettings, gain_index, hover_linearisation, zoh_cost_discretisation
from .trajectory import Reference, reference_into

INTEGRATED = kernels.INTEGRATED  # the states whose errors are integrated: X, Y, Z, psi
N_INTEGRALS = len(INTEGRATED)
YAW_RATE_MAX_RAD_S = 2.0  # a reference yaw that jumps gives no rate beyond this
DISTURBANCE_MAX = 0.5  # the external force estimate is held within this fraction of the weight, per axis
DELAY_REGULARISATION = 1e-9  # the delayed design has no cost on the decision itself: R = this x Rd
# a namedtuple made by tuple.__new__ itself: what its class's __new__ (a Python function, 0.1 us a
# call) would make, for the tuples made every tick
_new_tuple = tuple.__new__


def flat_state(a_ned, v_ned, yaw_rad: float, yaw_rate_rad_s: float = 0.0, j_ned=(0.0, 0.0, 0.0), *,
               mass_kg: float, gravity_m_s2: float, inertia_kgm2, drag_coeff: float, force_ned=(0.0, 0.0, 0.0)):
    """The 12-state attitude, rates and body velocity, and the input, a reference needs
    (`flight.kernels.flat`, the controller's own arithmetic).

    a_ned, v_ned, j_ned: the reference's acceleration, velocity and jerk (NED, m/s^2, m/s, m/s^3);
    yaw and its rate (rad, rad/s); force_ned: an external force besides gravity and the drag (N,
    the disturbance estimate). Returns (x_ref without the position: [phi theta psi p q r u v w]
    (9,), u_ff [f_t tau_x tau_y tau_z] (4,)).

    The rotor force F = m (a - g e_z) + C |v| v - d cancels gravity, the drag -C |v| v and the
    external force d and leaves m a: its size is the thrust, along body -z, so z_b = -F / |F|, which with the yaw gives roll
    and pitch in the heading frame (phi = asin(F_y' / |F|), theta = atan2(-F_x', -F_z)); the body
    velocity is R^T v. The body z axis turns as dz_b/dt = -(I - z_b z_b^T) dF/dt / |F| with
    dF/dt = m j + C d(|v| v)/dt, which is R [q, -p, 0]: the roll and pitch rates; the yaw rate's
    Euler relation psi_dot = (q sin phi + r cos phi) / cos theta gives r; the torques are the
    gyroscopic omega x I omega."""
    k = kernels
    p = np.zeros(k.N_LQR_PARAMS)
    p[k.L_MASS], p[k.L_GRAVITY], p[k.L_DRAG] = mass_kg, gravity_m_s2, drag_coeff
    p[k.L_IXX:k.L_IXX + 3] = inertia_kgm2
    out = np.empty(13)
    k.flat(*(float(c) for c in a_ned), *(float(c) for c in v_ned), float(yaw_rad), float(yaw_rate_rad_s),
           *(float(c) for c in j_ned), *(float(c) for c in force_ned), p, out)
    return out[:9], out[9:]


def augmented_model(psi0_rad: float, settings: LqrSettings, integrals: bool = True):
    """A, B, Q, R of the hover model at yaw psi0 with the error integrals (if `integrals`) and the
    motors' lag: state [x (12), xi (4), w (4)], w the wrench the rotors give (deviation from
    hover), which follows the commanded one c with the motors' time constant (rotor speed
    Omega_dot = (Omega_cmd - Omega) / tau, linearised: the wrench lags as Omega does); input c."""
    A, B = hover_linearisation(psi0_rad, settings.vehicle, settings.world)
    tau = settings.vehicle.motor_time_constant_s
    ni, m = (N_INTEGRALS if integrals else 0), N_INPUTS
    nw = m if tau > 0.0 else 0  # ideal motors: no wrench states, the command is the wrench
    n = N_STATES + ni + nw
    Aa = np.zeros((n, n))
    Aa[:N_STATES, :N_STATES] = A
    for i, state in enumerate(INTEGRATED[:ni]):
        Aa[N_STATES + i, state] = 1.0
    Ba = np.zeros((n, m))
    if tau > 0.0:
        Aa[:N_STATES, N_STATES + ni:] = B
        Aa[N_STATES + ni:, N_STATES + ni:] = -np.eye(m) / tau
        Ba[N_STATES + ni:, :] = np.eye(m) / tau
    else:
        Ba[:N_STATES, :] = B
    Q = np.diag(settings.state_weight + (settings.integral_weight if integrals else ()) + (0.0,) * nw)
    return Aa, Ba, Q, np.diag(settings.input_weight)


def delayed_sampled_lqr_gain(A, B, Q, R, dt: float, delay_ticks: int) -> np.ndarray:
    """The gain minimising the continuous cost of x_dot = A x + B u over inputs held for dt and
    decided delay_ticks (0 or 1) periods before they act: K (m x n) for u = -K x, or with the
    delay [K_x K_u] (m x (n + m)) for u_next = -K_x x - K_u u_now, u_now being the input acting
    over this period."""
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, dt)
    if delay_ticks == 0:
        P = scipy.linalg.solve_discrete_are(Ad, Bd, Qd, Rd, s=Nd)
        return np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Nd.T)
    n, m = Bd.shape
    Az = np.block([[Ad, Bd], [np.zeros((m, n)), np.zeros((m, m))]])
    Bz = np.vstack([np.zeros((n, m)), np.eye(m)])
    Qz = np.block([[Qd, Nd], [Nd.T, Rd]])  # the cost of a period is that of x and the input acting in it
    Rz = DELAY_REGULARISATION * Rd
    P = scipy.linalg.solve_discrete_are(Az, Bz, Qz, Rz)
    return np.linalg.solve(Rz + Bz.T @ P @ Bz, Bz.T @ P @ Az)


def lossy_link_gain(A, B, Q, R, dt: float, arrival: float, tol: float = 1e-12, max_iter: int = 20000) -> np.ndarray:
    """The delayed design (`delayed_sampled_lqr_gain`, one tick) for a link that delivers each
    command in time with probability `arrival`; otherwise the actuators hold the one that acted
    last (an ESC's zero-order hold). State z = [x, u_prev, a_prev]: u_prev the command decided
    one tick ago, a_prev the one that acted over the last tick; the input acting now is
    a = u_prev with probability `arrival`, else a_prev. The gain minimises the expected cost:
    the Riccati equation of a system with a random (Bernoulli, independent per tick) matrix,
    P = Q + E[A' P A] - E[A]' P B (R + B' P B)^-1 B' P E[A], solved by iteration (the LQ design
    for control over a lossy network with acknowledgements, as in Schenato et al., Proc. IEEE
    2007, with a hold instead of a zero input). arrival 1 is the one-tick design, K
    (m x (n + 2m)) with zero a_prev columns; below 1 the law hedges against commands that do not
    act: softer (at 0.6 under a quarter of the roll rate and attitude gains). Returns [K_x K_u K_a] for
    u_next = -K_x x - K_u u_prev - K_a a_prev."""
    if not 0.0 < arrival <= 1.0:
        raise ValueError(f"arrival must be in (0, 1], got {arrival!r}")
    key = _design_key(A, B, Q, R, dt, arrival, tol, max_iter)
    n, m = np.shape(B)
    K = _kept_design(key, (m, n + 2 * m))
    if K is None:
        K = _lossy_link_gain(A, B, Q, R, dt, arrival, tol, max_iter)
        _keep_design(key, K)
    return K


def _lossy_link_gain(A, B, Q, R, dt: float, arrival: float, tol: float, max_iter: int) -> np.ndarray:
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, dt)
    n, m = Bd.shape
    N = n + 2 * m
    iu, ia = n, n + m

    def acting(on_time: float):  # a = on_time u_prev + (1 - on_time) a_prev, as a row block of z
        S = np.zeros((m, N))
        S[:, iu:iu + m] = on_time * np.eye(m)
        S[:, ia:ia + m] = (1.0 - on_time) * np.eye(m)
        return S

    def model(on_time: float):
        S = acting(on_time)
        Az = np.zeros((N, N))
        Az[:n, :n] = Ad
        Az[:n] += Bd @ S
        Az[ia:ia + m] = S  # the one acting now is the next tick's a_prev
        X = np.zeros((n, N))
        X[:, :n] = np.eye(n)
        Qz = X.T @ Qd @ X + X.T @ Nd @ S + S.T @ Nd.T @ X + S.T @ Rd @ S  # the cost of x and what acts
        return Az, Qz

    (A1, Q1), (A0, Q0) = model(1.0), model(0.0)
    p = arrival
    EA, EQ = p * A1 + (1.0 - p) * A0, p * Q1 + (1.0 - p) * Q0
    Bz = np.zeros((N, m))
    Bz[iu:iu + m] = np.eye(m)  # the decision is the next tick's u_prev
    Rz = DELAY_REGULARISATION * Rd
    P = EQ.copy()
    for _ in range(max_iter):
        K = np.linalg.solve(Rz + Bz.T @ P @ Bz, Bz.T @ P @ EA)
        P_next = EQ + p * A1.T @ P @ A1 + (1.0 - p) * A0.T @ P @ A0 - EA.T @ P @ Bz @ K
        P_next = 0.5 * (P_next + P_next.T)
        done = np.max(np.abs(P_next - P)) <= tol * np.max(np.abs(P_next))
        P = P_next
        if done:
            break
    else:
        raise ValueError(f"no stabilising law for a command arrival of {arrival:g} (the Riccati iteration did not "
                         "converge): the link loses too much for these weights")
    return np.linalg.solve(Rz + Bz.T @ P @ Bz, Bz.T @ P @ EA)


# The lossy-link designs are kept in the user's cache folder (0.2-0.3 s each to compute, and a
# real-time vehicle designs every ARRIVALS level before it starts): one .npy a design, named by a
# hash of its inputs, in a folder named by a hash of numpy's and scipy's versions and of this
# module's and flight/lqr.py's sources as they were imported, so that an edit of the design or of
# the model it discretises is a fresh design (and a process running the old code never writes
# into the new code's folder).
_DESIGN_SOURCES = user_cache.sources_hash(f"numpy {np.__version__} scipy {scipy.__version__}",
                                          (__file__, os.path.join(os.path.dirname(__file__), "lqr.py")))


def _find_design_folder() -> str | None:
    return user_cache.folder(f"lqr-{_DESIGN_SOURCES}") if _DESIGN_SOURCES else None


_design_folder = lru_cache(maxsize=1)(_find_design_folder)  # made and checked once a process


def _design_key(A, B, Q, R, dt: float, arrival: float, tol: float, max_iter: int) -> str:
    h = hashlib.sha256(repr((float(dt), float(arrival), float(tol), int(max_iter))).encode())
    for M_ in (A, B, Q, R):
        a = np.ascontiguousarray(M_, dtype=float)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def _kept_design(key: str, shape: tuple) -> np.ndarray | None:
    """The design kept under key, or None: none kept, no cache folder, or a file that is not a
    finite gain of this shape (empty, cut short, another array): it is designed again then, and
    rewritten."""
    folder = _design_folder()
    if folder is None:
        return None
    try:
        K = np.load(os.path.join(folder, key + ".npy"), allow_pickle=False)
    except Exception:  # noqa: BLE001 - OSError, ValueError, EOFError (an empty file): not kept, then
        return None
    ok = isinstance(K, np.ndarray) and K.shape == shape and K.dtype == np.float64 and np.isfinite(K).all()
    return K if ok else None


def _keep_design(key: str, K: np.ndarray) -> None:
    folder = _design_folder()
    if folder is None:
        return
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    except OSError:
        return
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, K, allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, os.path.join(folder, key + ".npy"))  # whole or not at all, for a reader now
    except OSError:
        try:
            os.remove(tmp)
        except OSError:
            pass


def closed_loop_radius(A, B, Q, R, dt: float, delay_ticks: int, K) -> float:
    """The spectral radius of the sampled loop the gain K was designed for."""
    Ad, Bd, *_ = zoh_cost_discretisation(A, B, Q, R, dt)
    n, m = Bd.shape
    if delay_ticks == 0:
        return float(max(abs(np.linalg.eigvals(Ad - Bd @ K))))
    loop = np.block([[Ad, Bd], [-K[:, :n], -K[:, n:]]])
    return float(max(abs(np.linalg.eigvals(loop))))


ARRIVALS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4)  # the link's command arrival rates with a law of their own
ARRIVAL_HYSTERESIS = 0.015  # beyond half the grid's spacing before the law changes


def arrival_level(measured: float, current: float) -> float:
    """The ARRIVALS grid value whose law flies a link that delivers `measured` of the commands in
    time, given the one flying now (`current`): the nearest, changed only once the measurement
    is ARRIVAL_HYSTERESIS beyond the midpoint, so that its noise does not flip the law."""
    if not math.isfinite(measured):
        return current
    if abs(measured - current) <= 0.05 + ARRIVAL_HYSTERESIS:
        return current
    return min(ARRIVALS, key=lambda a: abs(a - measured))


@lru_cache(maxsize=32)
def lossy_gain_schedule(settings: LqrSettings = LqrSettings(), integrals: bool = True,
                        arrival: float = 1.0) -> np.ndarray:
    """[K_x K_i K_w K_c K_a] by yaw, (360, 4, nz + 4): `tracking_gain_schedule`'s with the gain
    on the command that acted last (K_a, `lossy_link_gain`) for a link that delivers `arrival`
    of the commands in time. At arrival 1, K_a is zero and the rest is `tracking_gain_schedule`'s
    unchanged (bit for bit)."""
    K = tracking_gain_schedule(settings, integrals)
    if settings.delay_ticks != 1:
        return K  # the same tick: nothing is on its way to be lost
    q, qi = settings.state_weight, settings.integral_weight
    if arrival != 1.0 and not (q[9] == q[10] and (qi[0] == qi[1] or not integrals)):
        raise ValueError("a lossy link's law needs equal X and Y weights (LQR_Q_X = LQR_Q_Y, and their integrals'): "
                         "one design turned by the yaw, not 360 of 0.3 s each")
    if arrival == 1.0:
        out = np.concatenate([K, np.zeros(K.shape[:2] + (4,))], axis=2)
    else:
        # its Riccati iteration converging is its check (mean-square stable)
        out = _schedule(settings, integrals, lambda A, B, Q, R: lossy_link_gain(A, B, Q, R, settings.sample_time_s,
                                                                                   arrival), check_radius=False)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=8)
def tracking_gain_schedule(settings: LqrSettings = LqrSettings(), integrals: bool = True) -> np.ndarray:
    """[K_x K_i K_w K_c] for psi0 = 0, 1, ..., 359 degrees: read-only (360, 4, 12 + 4 integrals +
    4 + 4 delay_ticks); without `integrals`, no K_i."""
    K = _schedule(settings, integrals, lambda A, B, Q, R: delayed_sampled_lqr_gain(
        A, B, Q, R, settings.sample_time_s, settings.delay_ticks))
    K.flags.writeable = False
    return K


def _schedule(settings: LqrSettings, integrals: bool, design, check_radius: bool = True) -> np.ndarray:
    """design(A, B, Q, R) -> K at each yaw of the schedule (360, 4, nz); with check_radius, its
    one-tick loop checked stabilising."""
    if settings.design != "sampled":
        raise ValueError(f"the tracking LQR is designed for the loop's sample time: design 'sampled', got "
                         f"{settings.design!r}")

    def gain(psi0_rad):
        A, B, Q, R = augmented_model(psi0_rad, settings, integrals)
        # Hautus: every mode at s = 0 (the hover model's integrators) must show in the cost, or the
        # Riccati solution leaves it unstable (a position weight of 0 with no integral of it)
        if np.linalg.matrix_rank(np.vstack([A, Q])) < A.shape[0]:
            raise ValueError("these LQR weights leave a drifting state out of the cost (a weight of 0 on a "
                             "position or the yaw, with no integral of it): no stabilising controller")
        K = design(A, B, Q, R)
        if not check_radius:
            return K
        rho = closed_loop_radius(A, B, Q, R, settings.sample_time_s, settings.delay_ticks, K)
        if not rho < 1.0:  # a weight of 0 on a state that needs one (a position): no stabilising gain
            raise ValueError(f"these LQR weights give no stabilising controller (closed-loop spectral radius "
                             f"{rho:.4f}, want < 1)")
        return K

    q, qi = settings.state_weight, settings.integral_weight
    if q[9] == q[10] and (qi[0] == qi[1] or not integrals):
        # The model at yaw psi0 is the one at 0 in axes turned by psi0, and with equal X and Y
        # weights so is the cost: K(psi0) = K(0) T(psi0), T turning (X, Y) and their integrals
        # into those axes. One Riccati solution instead of 360 (2.9 s -> 0.03 s, bench_flight).
        K0 = gain(0.0)
        gains = []
        for d in range(YAW_GAINS):
            c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
            T = np.eye(K0.shape[1])
            for i, j in ((9, 10), (N_STATES, N_STATES + 1)) if integrals else ((9, 10),):
                T[i, i], T[i, j], T[j, i], T[j, j] = c, s, -s, c
            gains.append(K0 @ T)
    else:
        gains = [gain(math.radians(d)) for d in range(YAW_GAINS)]
    return np.stack(gains)


class LqrTrackingController:
    """The seed's LQR tracking the full reference (see the module docstring); with
    `track=False`, the seed's own law: stationary points (position and yaw), hover thrust as the
    only feed-forward, no integrals, on the same delayed, lagged design. Keeps the error
    integrals and its memory of the commands; `reset()` before a flight.

    The autopilot tells it, each tick: `landed` (on the ground: relax, see `control`), `arrival`
    (the share of its commands acting in their tick: below 1, the law for a lossy link), and after
    the mixer `applied(wrench, cut)`, the wrench the clamped rotors will give for the command just
    decided (what will act, when the mixer had to cut it); `resume(wrench)` when it takes over from
    another controller. The per-tick arithmetic is `flight.kernels.lqr_tracking` (compiled; the
    same operations as `flat_state` and the law above)."""

    def __init__(self, settings: LqrSettings = LqrSettings(), track: bool = True) -> None:
        self.settings = settings
        self.track = track
        self.sample_time_s = settings.sample_time_s
        self._gains = lossy_gain_schedule(settings, track, 1.0)
        self._arrival = 1.0
        self.lossy_law_errors: dict[float, str] = {}  # arrival level -> why these weights have no law for it
        v, w = settings.vehicle, settings.world
        self._f_hover = v.mass_kg * w.gravity_m_s2
        tau = v.motor_time_constant_s
        k = kernels
        p = np.zeros(k.N_LQR_PARAMS)
        p[k.L_MASS], p[k.L_GRAVITY], p[k.L_DRAG], p[k.L_DT] = v.mass_kg, w.gravity_m_s2, settings.drag_coeff, \
            settings.sample_time_s
        p[k.L_IXX:k.L_IXX + 3] = v.inertia_kgm2
        p[k.L_LAG] = math.exp(-settings.sample_time_s / tau) if tau > 0.0 else 0.0  # the wrench's, per tick
        p[k.L_F_HOVER], p[k.L_YAW_RATE_MAX] = self._f_hover, YAW_RATE_MAX_RAD_S
        p[k.L_LIMIT:k.L_LIMIT + 4] = settings.integral_limit
        p[k.L_TRACK], p[k.L_NI] = float(track), N_INTEGRALS if track else 0
        p[k.L_NW], p[k.L_DELAY] = N_INPUTS if tau > 0.0 else 0, settings.delay_ticks
        fc = settings.disturbance_hz
        p[k.L_DIST_GAIN] = 1.0 - math.exp(-2.0 * math.pi * fc * settings.sample_time_s) if fc > 0.0 else 0.0
        p[k.L_DIST_MAX] = DISTURBANCE_MAX * self._f_hover
        self._p = p
        self._s = np.zeros(k.N_LQR_STATE)
        self._z = np.zeros(self._gains.shape[2])
        self._f = np.zeros(13)
        self._x = np.zeros(N_STATES)
        self._ref = np.zeros(10)
        self._out = np.zeros(20)
        self._alloc = np.zeros(13)  # `control_and_mix`'s allocation, as `flight.kernels.allocate` gives it
        self._acc = np.full(3, math.nan)
        self.reset()

    # what the kernel keeps, by name
    integrals = property(lambda self: self._s[kernels.S_XI:kernels.S_XI + N_INTEGRALS].copy(),
                         doc="the error integrals X, Y, Z (m s), psi (rad s)")
    wrench = property(lambda self: self._s[kernels.S_WRENCH:kernels.S_WRENCH + 4].copy(),
                      doc="what the rotors give now, by the motors' model (f_t N, tau N m)")
    u_prev = property(lambda self: self._s[kernels.S_ACTING:kernels.S_ACTING + 4].copy(),
                      doc="the command acting over this tick")
    x_ref = property(lambda self: self._out[4:16].copy(), doc="the last tick's reference state")
    u_ff = property(lambda self: self._out[16:20].copy(), doc="the last tick's feed-forward input")

    @property
    def rate_int_rad_s2(self) -> tuple[float, float, float]:
        """The torque it gives beyond its feed-forward now, as angular accelerations (body p, q, r;
        rad/s^2): in a steady hover the trim a weak rotor needs, which the attitude controller's
        rate integrators take over at a switch (the tracking controller's attribute of this name)."""
        k, ixx, iyy, izz = kernels, *self.settings.vehicle.inertia_kgm2
        acting, ff = self._s[k.S_ACTING:k.S_ACTING + 4], self._out[16:20]
        return ((acting[1] - ff[1]) / ixx, (acting[2] - ff[2]) / iyy, (acting[3] - ff[3]) / izz)

    disturbance_ned = property(lambda self: self._s[kernels.S_DIST:kernels.S_DIST + 3].copy(),
                               doc="the external force estimate (NED, N) the feed-forward cancels")

    @property
    def specific_force(self):
        return self._acc.copy()

    @specific_force.setter
    def specific_force(self, accel_body_m_s2) -> None:
        """Set by the autopilot each tick: the accelerometer's last sample (body FRD, m/s^2), from
        which the controller estimates the external force (NaN: none, the estimate held)."""
        self._acc[:] = accel_body_m_s2

    @property
    def landed(self) -> bool:
        return bool(self._s[kernels.S_LANDED])

    @landed.setter
    def landed(self, on_ground: bool) -> None:
        """Set by the autopilot each tick: on the ground, the controller relaxes (`control`)."""
        self._s[kernels.S_LANDED] = 1.0 if on_ground else 0.0

    def reset(self) -> None:
        self._s[:] = 0.0
        self._out[:] = 0.0
        self._out[16] = self._f_hover
        self.resume((self._f_hover, 0.0, 0.0, 0.0))

    def resume(self, wrench) -> None:
        """Take over with the rotors giving `wrench` (f_t N, tau N m) and that command acting; the
        disturbance estimate starts again from zero (the one of before the interlude is stale)."""
        k, st = kernels, self._s
        for i in (k.S_WRENCH, k.S_ACTING, k.S_ACTING_PREV):
            st[i:i + 4] = wrench
        st[k.S_CUT] = 0.0
        st[k.S_DIST:k.S_DIST + 3] = 0.0

    @property
    def arrival(self) -> float:
        """The share of its commands the link delivers in time that the law is designed for
        (`ARRIVALS`; 1 in lockstep)."""
        return self._arrival

    @arrival.setter
    def arrival(self, measured: float) -> None:
        """Set by the autopilot each tick: the share of the commands that acted in their tick, as
        the simulator's datagrams say. The law changes to the `ARRIVALS` level nearest it (with
        hysteresis, `arrival_level`); each level's gains are designed once, when first needed."""
        if measured == self._arrival:
            return  # nearly every tick (all of them in lockstep): arrival_level keeps the law flying
        if self.settings.delay_ticks != 1:
            return  # a command decided for its own tick: nothing on its way to be lost
        level = arrival_level(measured, self._arrival)
        if level != self._arrival:
            gains = self._law(level)
            if gains is not None:  # else these weights have no law for that link: the one flying stays
                self._gains, self._arrival = gains, level

    def prepare_lossy_laws(self) -> dict:
        """Design the law of every `ARRIVALS` level now (0.3 s each), so that none is designed
        in a tick of a real-time flight; {level: why} for those these weights cannot have (the
        controller then keeps the law it flies)."""
        if self.settings.delay_ticks == 1:
            for level in ARRIVALS:
                self._law(level)
        return dict(self.lossy_law_errors)

    def _law(self, level: float):
        """The schedule of the law for `level` (designed once, cached), or None when these weights
        have none (the reason kept in `lossy_law_errors`, and not asked again)."""
        if level in self.lossy_law_errors:
            return None
        try:
            return lossy_gain_schedule(self.settings, self.track, level)
        except ValueError as err:
            self.lossy_law_errors[level] = str(err)
            return None

    def applied(self, wrench, cut: bool) -> None:
        """The wrench the mixer could give for the command just decided: it is what will act.
        cut: the mixer had to cut the command (`Allocation.saturated`), which holds the
        integrals until it does not."""
        k, st = kernels, self._s
        st[k.S_ACTING:k.S_ACTING + 4] = wrench
        st[k.S_CUT] = 1.0 if cut else 0.0

    def control(self, x, ref: Reference) -> ControlInput:
        """x: (12,) state estimate [phi theta psi p q r u v w X Y Z]; ref: NED p, v, a and yaw.

        While `landed` (before lift-off, after touchdown) the ground holds the attitude and the
        position: nothing answers a torque, and the delayed law's memory of its own commands (a
        gain above 1 on the torques) would run away. As ArduCopter relaxes its attitude
        controller while landed: the attitude, rate and horizontal errors are taken as zero, the
        integrals held, the torques the feed-forward's; height and climb rate are flown, which
        is what lifts the vehicle off."""
        xb, rb, out = self._x, self._ref, self._out
        xb[:] = x
        reference_into(ref, rb)
        kernels.lqr_tracking(xb, rb, self._acc, self._gains[gain_index(x[2])], self._p, self._s, self._z, self._f,
                             out)
        return ControlInput(out[0], out[1], out[2], out[3])

    def control_and_mix(self, x, ref: Reference, mixer) -> tuple:
        """`control`, then `mixer.allocate` of its command and `applied` of what the mixer gives,
        in one compiled call (`flight.kernels.lqr_mixed`): (the command, its Allocation). For a
        command that is not finite, (the command, None): nothing allocated or applied, as when
        the mixer refuses it."""
        xb, rb, out = self._x, self._ref, self._out
        xb[:] = x
        reference_into(ref, rb)
        m, up, down = mixer.kernel_arrays
        alloc = self._alloc
        mixed = kernels.lqr_mixed(xb, rb, self._acc, self._gains[gain_index(x[2])], self._p, self._s, self._z, self._f,
                                  out, m, up, down, alloc)
        return ControlInput(out[0], out[1], out[2], out[3]), mixer.allocation(alloc) if mixed else None

    def control_and_mix_segment(self, t_s: float, segment, estimate, mixer):
        """`control_and_mix(x, ref, mixer)` where ref is the cubic segment's reference at t_s
        (`segment`: `flight.kernels.SEG_*`, as `autopilot.navigator.Navigator.segment` keeps it)
        and x the state of the current estimate (`estimate`: p_ned, v_ned, euler, omega_body in
        one float array, `flight.kernels.N_ESTIMATE`), all in one compiled call
        (`flight.kernels.lqr_segment_mixed`): what control_and_mix gives, or None, with nothing
        changed, for a yaw whose gain only the Python path indexes (not finite, or beyond
        1e6 rad)."""
        out, alloc = self._out, self._alloc
        m, up, down = mixer.kernel_arrays
        code = kernels.lqr_segment_mixed(t_s, segment, estimate, self._acc, self._gains, self._p, self._s, self._z,
                                         self._f, self._x, self._ref, out, m, up, down, alloc)
        if code == kernels.SEGMENT_DECLINED:
            return None
        u = _new_tuple(ControlInput, (out[0], out[1], out[2], out[3]))  # ControlInput(...) without its Python __new__
        return u, mixer.allocation(alloc) if code == kernels.SEGMENT_MIXED else None
