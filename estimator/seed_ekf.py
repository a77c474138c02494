"""The seed's EKF: report Algorithm 1, eqs. (5)-(14), with the corrected model (SEED.md errata 1-5).

State mu = [phi theta psi p q r u v w X Y Z] (Z-Y-X Euler angles rad, body rates rad/s, body
velocity m/s FRD, NED position m). Input u = commanded [f_t tau_x tau_y tau_z] (N, N m), held
from the last `on_control`. Measurement z = [phi theta psi p q r X Y P]:

- attitude (phi, theta, psi) and rates (p, q, r) at every IMU sample (100 Hz): the rates are the
  gyro minus the attitude reference's bias, the angles come from the attitude reference
  (`attitude_reference.ComplementaryAttitude`, standing in for the BNO055's on-chip fusion);
- X, Y from each GNSS fix (10 Hz), lat/lon -> NED about the origin;
- P, static pressure in Pa, from each baro sample (10 Hz) after the ground calibration.

Algorithm 1 in the report's (Thrun's) notation, with R_t the *process* noise and Q_t the
*measurement* noise; here they are `process_noise` and `meas_noise`:

    1: mu_bar = g(u, mu) = mu + dt f(mu, u)       Euler step of quadmodel.dynamics, no drag
    2: Sigma_bar = G Sigma G^T + R_t              G = I + dt df/dmu
       (both generated from quadmodel.dynamics by derive_seed_jacobian.py into _seed_jacobian.py)
    3-5: Kalman gain, mean and covariance update  estimator.kalman (Joseph form), gated per channel

Process noise is given per step at `nominal_dt_s` (the tuned values are per 10 ms step) and
scaled with the actual step. Deviations from the report, all documented in estimator/README.md:
measurements are fused when their sensor delivers (not all nine at once), innovations are gated,
the input is the commanded wrench through the motors' first-order lag (`input_lag_s`), and on the ground (commanded thrust below the weight and Z within `ground_margin_m` of the
ground) the model's input is replaced by the ground's reaction (hover equilibrium), since the
report's model knows no ground and would predict free fall before take-off.
"""
from __future__ import annotations

import math

import numpy as np

from quadmodel import atmosphere
from quadmodel.dynamics import STATE_NAMES
from quadmodel.jit import njit
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World
from quadmodel.rotation import euler_to_dcm, euler_to_quat, wrap_pi

from ._seed_jacobian import G_FLAT_INDEX, seed_step
from .kernels import gated_update, jacobian_congruence
from . import kalman
from .attitude_reference import ComplementaryAttitude, wrap_pi_kernel
from .base import (ACCEL_LIMIT_M_S2, CONTROL_THRUST_LIMIT_N, CONTROL_TORQUE_LIMIT_NM, GYRO_LIMIT_RAD_S, MAG_LIMIT_T,
                   MAG_MIN_T, FilterBase)

# Tuned diagonals of the authors' repository (SEED.md, `System Parameters/*.mat`).
SEED_PROCESS_NOISE = (1e-6,) * 6 + (1e-4,) * 3 + (1e-2, 1e-2, 1e-4)  # per 10 ms step
HPA2_TO_PA2 = 1e4
SEED_MEAS_NOISE = (3.0462e-4,) * 3 + (1.9e-3,) * 3 + (10.0, 10.0, 6.4e-3 * HPA2_TO_PA2)  # rad^2, (rad/s)^2, m^2, Pa^2
MEAS_NAMES = ("phi", "theta", "psi", "p", "q", "r", "X", "Y", "P")

# Gates in standard deviations of the innovation. Wider than the ins filter's 5: the seed's
# covariance does not cover its model's errors (no drag: 2 N at 4.5 m/s), so in the Box a 5-sigma
# gate rejects good fixes and pressures for seconds at a time (measured in the simulator: seed
# score 60 m with 5, 8.6 m with 10, the same as without gates). 10 still rejects a 50 m jump.
DEFAULT_GATES = {"attitude": 10.0, "rates": 10.0, "gnss_hpos": 10.0, "baro": 10.0}
# The rates are reset to the gyro after 5 samples out of the gate: the model's rates come from its
# torque input, which the ground's reaction (or an unmodelled torque) can make wrong by 100 deg/s
# within a tenth of a second, and a filter that shuts the gyro out for 0.5 s while the vehicle
# flies on its rates flips it (measured: Hover landings, 2 of 3 seeds, before this was 0.05 s).
DEFAULT_RESET_AFTER_S = {"attitude": 0.5, "rates": 0.05, "gnss_hpos": 5.0, "baro": 5.0}


def seed_measurement(mu, world: World = SEED_WORLD) -> tuple[np.ndarray, np.ndarray]:
    """(h(mu), H): the report's full 9-component measurement model, eq. (11), and its Jacobian.

    Pressure in Pa. The filter fuses these rows in groups as sensors deliver; this function is
    the whole model in one piece, for tests and for anyone fusing all nine at once.
    """
    z = mu[11]
    h = np.array([mu[0], mu[1], mu[2], mu[3], mu[4], mu[5], mu[9], mu[10], atmosphere.pressure_pa(z, world)])
    H = np.eye(12)[[0, 1, 2, 3, 4, 5, 9, 10, 11]]
    H[8, 11] = atmosphere.dpressure_dz(z, world)
    return h, H


@njit
def predict_step(x, f_t, tau_x, tau_y, tau_z, dt, ixx, iyy, izz, inv_m, g, g_index, P, q_step):
    """Algorithm 1 steps 1-2 in one compiled call: the Euler step of the mean (`seed_step`) and,
    when every component of it is finite (their sum, left to right), G P G^T + Q
    (`jacobian_congruence`). Returns (mean, P_new, finite); P when not finite."""
    new, entries = seed_step(x, f_t, tau_x, tau_y, tau_z, dt, ixx, iyy, izz, inv_m, g)
    total = 0.0
    for v in new:
        total += v
    if not math.isfinite(total):
        return new, P, False
    return new, jacobian_congruence(np.array(entries), g_index, P, q_step), True


@njit
def imu_step(mu, f_t, tau_x, tau_y, tau_z, dt, ixx, iyy, izz, inv_m, g, g_index, P, q_step, observation, H,
             meas_var, gate_sq, mean, innovation, dx, s_out, nis_out):
    """One IMU sample of `SeedEkf._imu` after the attitude reference's step, in one call:
    `predict_step` (a ZeroDivisionError counts as not finite, as `SeedEkf.predict` has it), psi
    wrapped, the mean into `mean`; then the innovations of observation (phi, theta, psi, p, q, r:
    the reference's attitude and the gyro less its bias) with d_psi wrapped, and
    `kernels.gated_update` of them. Returns (P', finite, P_updated, status): the prediction's
    covariance (P when not finite; the mean is then mu), and the update's covariance and status
    (OK: every component passed its gate and dx is the correction)."""
    finite = False
    try:
        new, P_new, finite = predict_step(mu, f_t, tau_x, tau_y, tau_z, dt, ixx, iyy, izz, inv_m, g, g_index, P,
                                          q_step)
    except Exception:  # nopython catches no narrower class; predict_step can raise only ZeroDivisionError
        finite = False
    if finite:
        for i in range(12):
            mean[i] = new[i]
        psi = mean[2]
        if not -math.pi <= psi < math.pi:
            mean[2] = wrap_pi_kernel(psi)
    else:
        P_new = P
        for i in range(12):
            mean[i] = mu[i]
    for i in range(6):
        innovation[i] = observation[i] - mean[i]
    d_psi = innovation[2]
    if not -math.pi <= d_psi < math.pi:
        innovation[2] = wrap_pi_kernel(d_psi)
    P_updated, status = gated_update(P_new, H, innovation, meas_var, gate_sq, dx, s_out, nis_out)
    return P_new, finite, P_updated, status


# The methods whose work a compiled caller of `SeedEkf.imu_chain` does for a quiet sample
CHAIN_METHODS = ("on_imu", "on_control", "_control", "_imu", "_imu_compiled", "_imu_steps", "_input", "predict",
                 "_gated", "_correct", "estimate_values", "_snapshot")
INT64_MIN, INT64_END = -(1 << 63), 1 << 63  # the times a compiled caller takes (int64)


class SeedEkf(FilterBase):
    """The report's 12-state EKF behind the common filter interface (see estimator/base.py)."""

    name = "seed"
    # Each IMU sample's prediction and update in one compiled call (`_imu_compiled`); False: the
    # Python path of `_imu` (the same numbers, slower; for tests and for reading the filter). A
    # subclass that overrides predict gets the Python path, which calls it.
    compiled_imu_step = True
    state_names = STATE_NAMES
    SHARES_FLIGHTS = True  # each instance's state is its own (FilterBase)

    def __init__(self, *, vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD,
                 process_noise=SEED_PROCESS_NOISE, meas_noise=SEED_MEAS_NOISE, mu0=None, sigma0=None,
                 nominal_dt_s: float = 0.01, gates=None, reset_after_s=None, attitude_ref_kp: float = 0.5,
                 attitude_ref_ki: float = 0.02, ground_contact: bool = True, ground_margin_m: float = 0.5,
                 input_lag_s: float | None = None, **options) -> None:
        super().__init__(world=world, **options)
        self.vehicle = vehicle
        q = np.asarray(process_noise, dtype=float)
        r = np.asarray(meas_noise, dtype=float)
        if q.shape != (12,) or not np.all(np.isfinite(q)) or np.any(q < 0):
            raise ValueError(f"process_noise must be 12 finite variances >= 0 (per {nominal_dt_s} s step), got {process_noise}")
        if r.shape != (9,) or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(f"meas_noise must be 9 finite variances > 0 ({', '.join(MEAS_NAMES)}), got {meas_noise}")
        if not (nominal_dt_s > 0.0):
            raise ValueError(f"nominal_dt_s must be > 0, got {nominal_dt_s}")
        self.process_noise = q  # per nominal step (the report's R_t)
        self.meas_noise = r  # the report's Q_t, pressure in Pa^2
        self._q_rate = q / nominal_dt_s
        self._q_dt, self._q_step = nominal_dt_s, np.array(q, dtype=float)  # the diagonal of Q for a step of _q_dt
        self.mu = [0.0] * 12 if mu0 is None else [float(v) for v in mu0]
        if len(self.mu) != 12:
            raise ValueError(f"mu0 must have 12 entries ({', '.join(STATE_NAMES)}), got {len(self.mu)}")
        if sigma0 is None:
            self.P = np.eye(12)
        else:
            s0 = np.asarray(sigma0, dtype=float)
            self.P = np.diag(s0) if s0.ndim == 1 else s0.copy()
            if self.P.shape != (12, 12):
                raise ValueError(f"sigma0 must be 12 variances or a 12x12 covariance, got shape {s0.shape}")
        self._model_constants = (*vehicle.inertia_kgm2, 1.0 / vehicle.mass_kg, world.gravity_m_s2)
        self._weight_n = vehicle.mass_kg * world.gravity_m_s2
        self.ground_contact = bool(ground_contact)
        self.ground_margin_m = float(ground_margin_m)
        self._g_index = np.array(G_FLAT_INDEX)
        self.u = (0.0, 0.0, 0.0, 0.0)  # [f_t, tau_x, tau_y, tau_z] held from on_control
        # The wrench the rotors give lags the commanded one by the motors' time constant; the
        # model's input is that lagged wrench (input_lag_s 0: the report's, the command at once).
        lag = vehicle.motor_time_constant_s if input_lag_s is None else float(input_lag_s)
        if not (math.isfinite(lag) and 0.0 <= lag <= 1.0):
            raise ValueError(f"input_lag_s must be in [0, 1] s, got {input_lag_s}")
        self.input_lag_s = lag
        self.u_applied = self.u  # the lagged input the model flies
        self.attitude_ref = ComplementaryAttitude(world.mag_ned_t, world.gravity_m_s2, attitude_ref_kp, attitude_ref_ki)
        g = self.channel_options("gates", DEFAULT_GATES, gates)
        ra = self.channel_options("reset_after_s", DEFAULT_RESET_AFTER_S, reset_after_s)
        self._att = self.add_channel("attitude", g["attitude"], ra["attitude"])
        self._rates = self.add_channel("rates", g["rates"], ra["rates"])
        self._hpos = self.add_channel("gnss_hpos", g["gnss_hpos"], ra["gnss_hpos"])
        self._baro_ch = self.add_channel("baro", g["baro"], ra["baro"])
        self._H_imu = slice(0, 6)  # attitude rows, then rates rows
        self._H_imu_dense = kalman.dense(self._H_imu, 12)
        self._plain_steps = type(self).predict is SeedEkf.predict  # else the Python path, which calls it
        # imu_chain's caller does what these do for a quiet sample: a subclass overriding any of
        # them gets the Python path, which calls its methods
        self._plain_chain = all(getattr(type(self), name) is getattr(SeedEkf, name) for name in CHAIN_METHODS)
        self._chain_constants = None  # imu_chain's limits and the reference's constants, made at its first call
        self._chain_ints = np.zeros(1, dtype=np.int64)  # the command's time the caller read (imu_chain)
        self._imu_gates = np.full(6, math.nan)  # the attitude's and the rates' gate^2 per component (imu_step)
        # imu_step's outputs (mean, innovation, dx, S's diagonal, NIS), read at once: reused every sample
        self._imu_work = (np.empty(12), np.empty(6), np.empty(12), np.empty(6), np.empty(6))
        self._H_hpos = slice(9, 11)
        self._H_baro = np.zeros((1, 12))
        self._var_att = r[0:3].tolist()
        self._var_rates = r[3:6].tolist()
        self._var_imu = r[0:6].copy()
        self._R_imu = np.diag(self._var_imu)
        self._var_hpos = r[6:8].tolist()
        self._var_baro = [float(r[8])]

    # ---- prediction ---------------------------------------------------------------------------
    def predict(self, dt: float) -> None:
        """Algorithm 1 steps 1-2 over dt (s) with the held input."""
        f_t, tx, ty, tz = self._input(dt)
        mu = self.mu
        try:
            new, P, finite = predict_step(tuple(mu), f_t, tx, ty, tz, dt, *self._model_constants, self._g_index,
                                          self.P, self._q_step)
        except ZeroDivisionError:
            finite = False
        if not finite:
            self.numerical_errors += 1  # e.g. theta at +-90 deg, where Euler angles are singular
            return
        new = list(new)
        psi = new[2]
        if not -math.pi <= psi < math.pi:
            new[2] = wrap_pi(psi)
        self.mu = new
        self.P = P

    def _input(self, dt: float) -> tuple:
        """The wrench the model flies over the next dt (s): the held command through the input
        lag (`u_applied`, advanced), the vehicle's weight while the ground carries it; and the
        process noise of a step of dt made ready."""
        mu = self.mu
        if self.input_lag_s > 0.0:
            a = 1.0 - math.exp(-dt / self.input_lag_s)
            (v0, v1, v2, v3), (c0, c1, c2, c3) = self.u_applied, self.u
            self.u_applied = (v0 + (c0 - v0) * a, v1 + (c1 - v1) * a, v2 + (c2 - v2) * a, v3 + (c3 - v3) * a)
        else:
            self.u_applied = self.u
        f_t, tx, ty, tz = self.u_applied
        if f_t < self._weight_n and self.ground_contact and mu[11] > -self.ground_margin_m:
            f_t, tx, ty, tz = self._weight_n, 0.0, 0.0, 0.0  # the ground carries the vehicle
        if dt != self._q_dt:
            self._q_dt, self._q_step = dt, self._q_rate * dt
        return f_t, tx, ty, tz

    # ---- sensors ------------------------------------------------------------------------------
    def _imu(self, t, gyro, accel, mag) -> None:
        ref = self.attitude_ref
        if self.time_us is None:
            ref.reset(accel, mag)
        else:
            n, dt = self._imu_steps(t)
            if n == 1 and self.compiled_imu_step and self._plain_steps:
                ref.update(dt, gyro, accel, mag)
                self._imu_compiled(t, dt, gyro)
                return
            for _ in range(n):
                ref.update(dt, gyro, accel, mag)
                self.predict(dt)
        self.time_us = t
        mu = self.mu
        phi, theta, psi = ref.euler()
        p, q, r = ref.rates(gyro)
        d_psi = psi - mu[2]
        if not -math.pi <= d_psi < math.pi:
            d_psi = wrap_pi(d_psi)
        self._fuse(t, self._H_imu, (
            (self._att, (phi, theta, psi), (phi - mu[0], theta - mu[1], d_psi), self._var_att),
            (self._rates, (p, q, r), (p - mu[3], q - mu[4], r - mu[5]), self._var_rates),
        ), self._var_imu, self._R_imu)

    def _imu_compiled(self, t, dt, gyro) -> None:
        """What the path of `_imu` does after the reference's step for one prediction step (almost
        every sample), with the prediction, the innovations and the update in one compiled call
        (`imu_step`) and the channels' gates, counts and records by `_gated`, as `_fuse` would:
        the same state, covariance and records to the bit (tests/test_estimator_kalman.py)."""
        ref = self.attitude_ref
        f_t, tx, ty, tz = self._input(dt)
        phi, theta, psi = ref.euler()
        p, q, r = ref.rates(gyro)
        att, rates = self._att, self._rates
        gate_sq = self._imu_gates
        if gate_sq[0] != att.gate_sq or gate_sq[3] != rates.gate_sq:  # a channel's gate was changed
            gate_sq = self._imu_gates = np.array([att.gate_sq] * 3 + [rates.gate_sq] * 3)
        mean, innovation, dx, s_out, nis_out = self._imu_work
        P, finite, P_new, status = imu_step(tuple(self.mu), f_t, tx, ty, tz, dt, *self._model_constants,
                                            self._g_index, self.P, self._q_step, (phi, theta, psi, p, q, r),
                                            self._H_imu_dense, self._var_imu, gate_sq, mean, innovation, dx, s_out,
                                            nis_out)
        if not finite:
            self.numerical_errors += 1  # e.g. theta at +-90 deg, where Euler angles are singular
        self.mu, self.P = mean.tolist(), P
        self.time_us = t
        v = innovation.tolist()
        self._gated(t, self._H_imu, self._H_imu_dense, (
            (att, (phi, theta, psi), (v[0], v[1], v[2]), self._var_att),
            (rates, (p, q, r), (v[3], v[4], v[5]), self._var_rates),
        ), v, self._var_imu, P_new, status, dx, s_out, nis_out)

    # ---- a whole IMU sample in a caller's compiled call (runtime.kernels.seed_imu_datagram) ----
    IMU_CHAIN = "seed"  # the compiled caller's name for this filter's chain (runtime.kernels.IMU_CHAINS)

    def imu_chain(self) -> tuple | None:
        """What a compiled caller needs of this filter to run a quiet tick's command and IMU
        sample whole (`runtime.kernels.seed_imu_datagram`: on_control's and on_imu's checks, the
        reference's step, `_imu_compiled` and `_gated`'s correction), or None when the sample
        takes another path whatever it holds: no state yet, no command yet, the ground
        calibration still running (its motion check), a channel's bias monitored or its gate
        changed, a clock beyond int64, a subclass that overrides any method of the sample's path
        (`CHAIN_METHODS`) or an attitude reference of another class, the Python path asked for
        (`compiled_imu_step`). The caller changes
        none of it but the work arrays, and hands what it made to `keep_imu_chain`."""
        att, rates = self._att, self._rates
        last, now, control = self.imu_book.last_time_us, self.time_us, self.control_book.last_time_us
        gates = self._imu_gates
        if (now is None or last is None or control is None or not self.compiled_imu_step or not self._plain_steps
                or not self._plain_chain or type(self.attitude_ref) is not ComplementaryAttitude
                or not self.calibration.done
                or att.bias_tau_us is not None or rates.bias_tau_us is not None
                or gates[0] != att.gate_sq or gates[3] != rates.gate_sq
                or not (INT64_MIN <= last < INT64_END and INT64_MIN <= now < INT64_END
                        and INT64_MIN <= control < INT64_END)):
            return None
        ref = self.attitude_ref
        b = ref.bias
        return self._chain_arguments(control, last, now, tuple(self.mu), self.P, self.u, self.u_applied,
                                     ref.q if type(ref.q) is tuple else tuple(float(c) for c in ref.q),
                                     (float(b[0]), float(b[1]), float(b[2])))

    def imu_chain_template(self) -> tuple:
        """`imu_chain`'s tuple with a throwaway state (zeros) of the same types, for compiling
        the caller's kernel before a flight (its warm-up)."""
        return self._chain_arguments(0, 0, 0, (0.0,) * 12, np.zeros((12, 12)), (0.0,) * 4, (0.0,) * 4,
                                     (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def _chain_arguments(self, control_us, last_us, time_us, mu, P, u, u_applied, ref_q, ref_bias) -> tuple:
        ref = self.attitude_ref  # the object itself in the key (its field and gravity are its own)
        wanted = (self.max_imu_step_s, self.input_lag_s, self.ground_contact, self.ground_margin_m, self._q_dt,
                  ref, ref.kp, ref.ki, ref.bias_limit)
        if self._chain_constants is None or self._chain_constants[0] != wanted:
            limits = np.array((GYRO_LIMIT_RAD_S, ACCEL_LIMIT_M_S2, MAG_LIMIT_T, MAG_MIN_T ** 2, self.max_imu_step_s,
                               CONTROL_THRUST_LIMIT_N, CONTROL_TORQUE_LIMIT_NM, self.input_lag_s, self._weight_n,
                               1.0 if self.ground_contact else 0.0, self.ground_margin_m, self._q_dt))
            self._chain_constants = (wanted, limits, ref.step_constants())
        _, limits, ref_params = self._chain_constants
        mean, innovation, dx, s_out, nis_out = self._imu_work
        return (control_us, last_us, time_us, limits, mu, P, u, u_applied, self._model_constants, self._g_index,
                self._q_rate, self._q_step, ref_q, ref_bias, ref_params, self._H_imu_dense, self._var_imu,
                self._imu_gates, mean, innovation, dx, s_out, nis_out, self._chain_ints)

    def keep_imu_chain(self, t: int, mu, P, readings) -> None:
        """The quiet tick at t a compiled caller ran from `imu_chain`: the command's wrench (its
        time in the chain's ints, -1 when the datagram had none), the sample, the reference's
        step, the new state mu and P, and the attitude's and the rates' records, kept as
        on_control, on_imu, `_imu_compiled` and `_gated` keep them when every component passes
        its gate (tests/test_estimator_chain.py holds the two to the same filter)."""
        r = readings.tolist()
        t_control = int(self._chain_ints[0])
        if t_control >= 0:
            book = self.control_book
            book.received += 1
            book.last_time_us = t_control
            self.u = (r[22], r[23], r[24], r[25])
        for book in (self.imu_book, self.mag_book):
            book.received += 1
            book.last_time_us = t
        self.attitude_ref.keep_step((r[15], r[16], r[17], r[18]), (r[19], r[20], r[21]), (r[9], r[10], r[11]))
        self.u_applied = (r[26], r[27], r[28], r[29]) if self.input_lag_s > 0.0 else self.u
        dt = r[30]
        if dt != self._q_dt:
            self._q_dt, self._q_step = dt, self._q_rate * dt
        self.mu, self.P = mu.tolist(), P
        self.time_us = t
        _, innovation, _, s_out, nis_out = self._imu_work
        v, s, nis = innovation.tolist(), s_out.tolist(), nis_out.tolist()
        for ch, obs, var, lo in ((self._att, (r[9], r[10], r[11]), self._var_att, 0),
                                 (self._rates, (r[12], r[13], r[14]), self._var_rates, 3)):
            ch.rejecting_since_us = None
            ch.fused_count += 1
            ch.last = (t, obs, var, (v[lo], v[lo + 1], v[lo + 2]), s[lo:lo + 3], nis[lo:lo + 3], True, False)

    def _baro(self, t, pressure_pa) -> None:
        world = self.calibration.world
        z = self.mu[11]
        self._H_baro[0, 11] = atmosphere.dpressure_dz(z, world)
        innovation = pressure_pa - atmosphere.pressure_pa(z, world)
        self._fuse(t, self._H_baro, ((self._baro_ch, (pressure_pa,), (innovation,), self._var_baro),))

    def _gnss(self, t, p_ned, v_ned, accuracy) -> None:
        n, e = p_ned[0], p_ned[1]
        self._fuse(t, self._H_hpos, ((self._hpos, (n, e), (n - self.mu[9], e - self.mu[10]), self._var_hpos),))

    def _control(self, t, u) -> None:
        self.u = u

    # ---- corrections --------------------------------------------------------------------------
    def _correct(self, dx) -> None:
        mu = [m + d for m, d in zip(self.mu, dx.tolist())]
        if not -math.pi <= mu[2] < math.pi:
            mu[2] = wrap_pi(mu[2])
        self.mu = mu

    def _reset_channel(self, name, observation, variance) -> None:
        if name == "baro":
            world = self.calibration.world
            z = atmosphere.z_ned_from_pressure(observation[0], world)
            self.mu[11] = z
            self._reset_states((11,), (variance[0] / atmosphere.dpressure_dz(z, world) ** 2,))
            return
        idx = {"attitude": (0, 1, 2), "rates": (3, 4, 5), "gnss_hpos": (9, 10)}[name]
        for i, v in zip(idx, observation):
            self.mu[i] = v
        self._reset_states(idx, variance)

    # ---- output -------------------------------------------------------------------------------
    def _snapshot(self):
        mu, P = self.mu, self.P  # mu is read here at once, not kept
        phi, theta, psi = mu[0], mu[1], mu[2]
        u, v, w = mu[6], mu[7], mu[8]
        sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        sps, cps = math.sin(psi), math.cos(psi)
        # v_ned = R_z(psi) R_y(theta) R_x(phi) v_body, built up stage by stage
        a1, a2 = cph * v - sph * w, sph * v + cph * w  # R_x v_body (x component u)
        b0, b2 = cth * u + sth * a2, -sth * u + cth * a2  # R_y R_x v_body (y component a1)
        vn, ve = cps * b0 - sps * a1, sps * b0 + cps * a1  # v_ned, with b2

        def covariances():
            # v_ned's covariance through J = [d v_ned / d(phi, theta, psi) | R] on (angles, v_body)
            d_phi1, d_phi2 = -sph * v - cph * w, cph * v - sph * w  # d(R_x v_body)/dphi, y and z
            dphi0, dphi2 = sth * d_phi2, cth * d_phi2
            dth0, dth2 = -sth * u + cth * a2, -cth * u - sth * a2
            J = np.zeros((3, 12))
            J[:, 0:3] = ((cps * dphi0 - sps * d_phi1, cps * dth0, -sps * b0 - cps * a1),
                         (sps * dphi0 + cps * d_phi1, sps * dth0, cps * b0 - sps * a1),
                         (dphi2, dth2, 0.0))
            J[:, 6:9] = euler_to_dcm(phi, theta, psi)
            return P[9:12, 9:12], np.dot(np.dot(J, P), J.T), P[0:3, 0:3]

        return (mu[9], mu[10], mu[11], vn, ve, b2, phi, theta, psi, *euler_to_quat(phi, theta, psi),
                mu[3], mu[4], mu[5]), covariances
