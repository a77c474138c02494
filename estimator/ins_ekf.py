"""An IMU-driven error-state EKF of the ArduPilot EKF3 / PX4 EKF2 kind.

Nominal state (what is estimated):
    q          attitude, unit quaternion scalar-first, body -> NED
    v_ned      velocity (m/s)            p_ned   position about the origin (m)
    gyro_bias  (rad/s, body)             accel_bias  (m/s^2, body)
    baro_offset  (m): barometric height error, z_baro = z + baro_offset

Error state dx (16), the filter's covariance P is of these:
    0-2 dtheta   attitude error as a rotation vector in NED: q_true = exp(dtheta) * q
    3-5 dv_ned, 6-8 dp_ned, 9-11 dgyro_bias, 12-14 daccel_bias, 15 dbaro_offset

Prediction at each IMU sample (100 Hz), driven by the gyro and accelerometer of the last two
samples (their mean, trapezoidal):
    q'  = q * exp((w - b_g) dt)              w: gyro
    v'  = v + (R_mid (f - b_a) + g_ned) dt   f: specific force, R_mid the attitude at mid-step
    p'  = p + v dt + (R_mid (f - b_a) + g_ned) dt^2 / 2
and the error-state transition F is the exact Jacobian of this discrete map (tested against
central differences). The process noise comes from the sensor figures: angle and velocity
random walk from the gyro and accelerometer noise densities, bias random walks.

Fused: the magnetometer (3 axes against the world's earth field) at every IMU sample, GNSS
velocity and position (horizontal and vertical as separate channels) at each fix, barometric
height at each baro sample after the ground calibration.

Faults the sensor figures do not describe (a bias step, a drifting barometer): with walks that
small the filter soon holds its biases to a milligravity and a centimetre, so a 0.2 m/s^2 step
builds a velocity error it cannot put anywhere, the gate then rejects the GNSS as a glitch and
the vehicle flies on the diverging solution (4 m seed score, 600 rejected fixes in the Box).
Two rules, EKF2's and EKF3's kind, handle them:
- innovation-bias monitors (base.Channel) on GNSS velocity, baro and GNSS height: while the fused
  innovations have a mean, the states that can explain it get fault-sized random walks
  (fault_*_walk): velocity -> accelerometer bias, gyro bias and attitude; baro -> the
  accelerometer bias along the vertical; GNSS height -> the baro offset;
- resets: GNSS velocity rejected for its timeout resets the velocity and also inflates the
  accelerometer bias (by the bias that explains the disagreement) and the horizontal position
  variance; GNSS height rejected for its timeout resets the height and moves the baro offset with
  it (the baro's prediction unchanged). A position glitch (a jump, the velocity agreeing) is still
  only gated, then accepted by a reset if it persists.
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from quadmodel import atmosphere
from quadmodel.rotation import euler_to_dcm
from quadmodel.params import SEED_WORLD, STANDARD_GRAVITY_M_S2, World
from quadmodel.rotation import euler_to_quat, quat_to_euler, wrap_pi

from quadmodel.jit import njit

from . import kalman
from .base import ACCEL_LIMIT_M_S2, GYRO_LIMIT_RAD_S, MAG_LIMIT_T, MAG_MIN_T, FilterBase
from .kernels import gated_update, sparse_congruence
from .quaternion import (dcm_rows, heading_from_mag, left_jacobian, mat3_mul, quat_exp, quat_mul, quat_normalize,
                         tilt_from_accel)

ERROR_STATE_NAMES = ("dtheta_n", "dtheta_e", "dtheta_d", "vn", "ve", "vd", "pn", "pe", "pd",
                     "bgx", "bgy", "bgz", "bax", "bay", "baz", "baro_offset")
N = 16
ATT, VEL, POS, BG, BA, BB = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15


DEFAULT_GATES = {"mag": 5.0, "gnss_vel": 5.0, "gnss_hpos": 5.0, "gnss_vpos": 5.0, "baro": 5.0}
DEFAULT_RESET_AFTER_S = {"mag": 2.0, "gnss_vel": 5.0, "gnss_hpos": 5.0, "gnss_vpos": 5.0, "baro": 5.0}
# Innovation-bias monitors (base.Channel): time constant (s) and limit (standard deviations of
# the low-pass) per channel. GNSS velocity and baro at 1 s, 5 sigma: a 0.2 m/s^2 accelerometer step
# is found in 1-2 s. GNSS height at 10 s, 3 sigma: its 3 m noise hides a drifting barometer for
# 15-20 s whatever the test, and a shorter time constant false-alarms more (3 sigma: at 5 s in 5
# of 16 synthetic flights, at 10 s in 3, each alarm costing up to 0.015 m of seed score). The
# magnetometer (100 Hz: the monitor would cost 1 us a step) and GNSS position have none: a
# heading or position offset is the gate's and the reset's.
DEFAULT_BIAS_TAU_S = {"gnss_vel": 1.0, "baro": 1.0, "gnss_vpos": 10.0}
DEFAULT_BIAS_LIMIT = {"gnss_vel": 5.0, "baro": 5.0, "gnss_vpos": 3.0}


class InsNominal(NamedTuple):
    q: tuple[float, float, float, float]
    v_ned: tuple[float, float, float]
    p_ned: tuple[float, float, float]
    gyro_bias: tuple[float, float, float]
    accel_bias: tuple[float, float, float]
    baro_offset: float


def _transition_index() -> np.ndarray:
    """Flat indices (row-major 16x16) of the entries of F that change with the state."""
    blocks = ((ATT, BG), (VEL, ATT), (VEL, BG), (VEL, BA), (POS, ATT), (POS, VEL), (POS, BG), (POS, BA))
    return np.array([N * i + j for rows, cols in blocks for i in range(rows.start, rows.stop)
                     for j in range(cols.start, cols.stop)])


# The nominal state as the kernels hold it: q (4), v_ned, p_ned, gyro_bias, accel_bias (3 each), baro_offset.
NOMINAL_SIZE = 17


def nominal_array(nominal: InsNominal) -> np.ndarray:
    q, v, p, bg, ba, bb = nominal
    return np.array((*q, *v, *p, *bg, *ba, bb), dtype=float)


def nominal_of(x) -> InsNominal:
    q0, q1, q2, q3, vn, ve, vd, pn, pe, pd, gx, gy, gz, ax, ay, az, bb = x.tolist()
    return InsNominal((q0, q1, q2, q3), (vn, ve, vd), (pn, pe, pd), (gx, gy, gz), (ax, ay, az), bb)


@njit
def propagate_state(x, gyro_prev, gyro, accel_prev, accel, dt, g_ned, out, values):
    """One prediction step of the nominal state x (NOMINAL_SIZE) into out, and the state-dependent
    entries of F (at `_transition_index()`) into values (72). Compiled (quadmodel.jit)."""
    q = (x[0], x[1], x[2], x[3])
    v = (x[4], x[5], x[6])
    p = (x[7], x[8], x[9])
    bg = (x[10], x[11], x[12])
    ba = (x[13], x[14], x[15])
    wx = 0.5 * (gyro_prev[0] + gyro[0]) - bg[0]
    wy = 0.5 * (gyro_prev[1] + gyro[1]) - bg[1]
    wz = 0.5 * (gyro_prev[2] + gyro[2]) - bg[2]
    fx = 0.5 * (accel_prev[0] + accel[0]) - ba[0]
    fy = 0.5 * (accel_prev[1] + accel[1]) - ba[1]
    fz = 0.5 * (accel_prev[2] + accel[2]) - ba[2]
    rx, ry, rz = wx * dt, wy * dt, wz * dt
    half = quat_exp(0.5 * rx, 0.5 * ry, 0.5 * rz)
    q_mid = quat_mul(q, half)
    q_new = quat_normalize(quat_mul(q_mid, half))
    r = dcm_rows(q)
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = dcm_rows(q_mid)
    # specific force in NED at mid-step, and the acceleration
    an = m0 * fx + m1 * fy + m2 * fz
    ae = m3 * fx + m4 * fy + m5 * fz
    ad = m6 * fx + m7 * fy + m8 * fz
    gn, ge, gd = g_ned
    dvn, dve, dvd = (an + gn) * dt, (ae + ge) * dt, (ad + gd) * dt
    v_new = (v[0] + dvn, v[1] + dve, v[2] + dvd)
    hdt = 0.5 * dt
    p_new = (p[0] + (v[0] + 0.5 * dvn) * dt, p[1] + (v[1] + 0.5 * dve) * dt, p[2] + (v[2] + 0.5 * dvd) * dt)

    # --- exact Jacobian of this map w.r.t. the error state ---
    # (Written for CPython: 3x3 blocks unpacked into locals, each negated factor taken once;
    # (-a) b and -(a b) are the same double. 6.8 us -> 6.4 us per step.)
    M0, M1, M2, M3, M4, M5, M6, M7, M8 = mat3_mul(r, left_jacobian(rx, ry, rz))  # d dtheta' / d dbg = -dt M
    # mid-step attitude error per dbg: -dt/2 Mh
    h0, h1, h2, h3, h4, h5, h6, h7, h8 = mat3_mul(r, left_jacobian(0.5 * rx, 0.5 * ry, 0.5 * rz))
    # C = [a]x Mh, with a the NED specific force
    c0 = -ad * h3 + ae * h6
    c1 = -ad * h4 + ae * h7
    c2 = -ad * h5 + ae * h8
    c3 = ad * h0 - an * h6
    c4 = ad * h1 - an * h7
    c5 = ad * h2 - an * h8
    c6 = -ae * h0 + an * h3
    c7 = -ae * h1 + an * h4
    c8 = -ae * h2 + an * h5
    dt2 = dt * hdt  # dt^2 / 2
    k_vbg, k_pbg = dt2, dt2 * hdt  # dt^2/2, dt^3/4
    ndt, ndt2 = -dt, -dt2
    vn_, ve_, vd_ = dt * an, dt * ae, dt * ad
    pn_, pe_, pd_ = dt2 * an, dt2 * ae, dt2 * ad
    f = (
        # (ATT, BG) = -dt M
        ndt * M0, ndt * M1, ndt * M2, ndt * M3, ndt * M4, ndt * M5, ndt * M6, ndt * M7, ndt * M8,
        # (VEL, ATT) = -dt [a]x
        0.0, vd_, -ve_, -vd_, 0.0, vn_, ve_, -vn_, 0.0,
        # (VEL, BG) = dt^2/2 [a]x Mh
        k_vbg * c0, k_vbg * c1, k_vbg * c2, k_vbg * c3, k_vbg * c4, k_vbg * c5, k_vbg * c6, k_vbg * c7, k_vbg * c8,
        # (VEL, BA) = -dt R_mid
        ndt * m0, ndt * m1, ndt * m2, ndt * m3, ndt * m4, ndt * m5, ndt * m6, ndt * m7, ndt * m8,
        # (POS, ATT) = -dt^2/2 [a]x
        0.0, pd_, -pe_, -pd_, 0.0, pn_, pe_, -pn_, 0.0,
        # (POS, VEL) = dt I
        dt, 0.0, 0.0, 0.0, dt, 0.0, 0.0, 0.0, dt,
        # (POS, BG) = dt^3/4 [a]x Mh
        k_pbg * c0, k_pbg * c1, k_pbg * c2, k_pbg * c3, k_pbg * c4, k_pbg * c5, k_pbg * c6, k_pbg * c7, k_pbg * c8,
        # (POS, BA) = -dt^2/2 R_mid
        ndt2 * m0, ndt2 * m1, ndt2 * m2, ndt2 * m3, ndt2 * m4, ndt2 * m5, ndt2 * m6, ndt2 * m7, ndt2 * m8,
    )
    for i in range(72):
        values[i] = f[i]
    out[0], out[1], out[2], out[3] = q_new
    out[4], out[5], out[6] = v_new
    out[7], out[8], out[9] = p_new
    for i in range(10, NOMINAL_SIZE):  # the biases and the baro offset are constant over a step
        out[i] = x[i]


@njit
def predict_state(x, gyro_prev, gyro, accel_prev, accel, dt, g_ned, P, f_rows, f_cols, q_step):
    """(x', P'): propagate_state, and F P F^T + Q with F = I + its state-dependent entries."""
    out = np.empty(NOMINAL_SIZE)
    values = np.empty(72)
    propagate_state(x, gyro_prev, gyro, accel_prev, accel, dt, g_ned, out, values)
    return out, sparse_congruence(P, f_rows, f_cols, values, q_step)


@njit
def imu_step(x, P, gyro_prev, gyro, accel_prev, accel, dt, g_ned, f_rows, f_cols, q_step, mag, mag_ned, H_mag,
             innovation, mag_var, gate_sq, dx, s_out, nis_out):
    """One IMU sample of `InsEkf._imu` in one call: `predict_state`, then the magnetometer's model
    at the predicted attitude (`mag_model`: its Jacobian into H_mag's attitude block, mag - h into
    innovation) and `kernels.gated_update` of it. Returns (x', P', P_updated, status): the
    prediction, and the update's covariance and status (OK: every component passed its gate and
    dx is the correction; otherwise P' stands and the Python path takes the update)."""
    x_new, P_new = predict_state(x, gyro_prev, gyro, accel_prev, accel, dt, g_ned, P, f_rows, f_cols, q_step)
    h, H = mag_model((x_new[0], x_new[1], x_new[2], x_new[3]), mag_ned)
    for i in range(3):
        innovation[i] = mag[i] - h[i]
        H_mag[i, 0], H_mag[i, 1], H_mag[i, 2] = H[3 * i], H[3 * i + 1], H[3 * i + 2]
    P_updated, status = gated_update(P_new, H_mag, innovation, mag_var, gate_sq, dx, s_out, nis_out)
    return x_new, P_new, P_updated, status


@njit
def inject_state(x, dx):
    """x (+) dx in place: the error state added to the nominal state (q <- exp(dtheta) * q)."""
    q = quat_normalize(quat_mul(quat_exp(dx[0], dx[1], dx[2]), (x[0], x[1], x[2], x[3])))
    x[0], x[1], x[2], x[3] = q
    for i in range(3, 16):
        x[i + 1] += dx[i]


def propagate(nominal: InsNominal, gyro_prev, gyro, accel_prev, accel, dt: float, g_ned) -> tuple[InsNominal, list]:
    """One prediction step of the nominal state and the state-dependent entries of F:
    (new nominal, values at `_transition_index()`), by `propagate_state` (the filter's kernel)."""
    out, values = np.empty(NOMINAL_SIZE), np.empty(72)
    propagate_state(nominal_array(nominal), tuple(map(float, gyro_prev)), tuple(map(float, gyro)),
                    tuple(map(float, accel_prev)), tuple(map(float, accel)), float(dt), tuple(map(float, g_ned)),
                    out, values)
    return nominal_of(out), values.tolist()


def inject(nominal: InsNominal, dx) -> InsNominal:
    """nominal (+) dx: the error state added to the nominal state (q <- exp(dtheta) * q)."""
    x = nominal_array(nominal)
    inject_state(x, np.asarray(dx, dtype=float))
    return nominal_of(x)


@njit
def mag_model(q, mag_ned) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """(h, H_theta): predicted body field R^T m_ned and its Jacobian w.r.t. dtheta (row-major 3x3).
    Compiled (quadmodel.jit): `imu_step` and the Python path of `InsEkf._imu` both call it.

    R_true = exp([dtheta]x) R gives R_true^T m = R^T m + R^T [m]x dtheta; row i of R^T [m]x is
    (column i of R) x m.
    """
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = dcm_rows(q)
    mn, me, md = mag_ned
    h = (r0 * mn + r3 * me + r6 * md, r1 * mn + r4 * me + r7 * md, r2 * mn + r5 * me + r8 * md)
    H = (r3 * md - r6 * me, r6 * mn - r0 * md, r0 * me - r3 * mn,
         r4 * md - r7 * me, r7 * mn - r1 * md, r1 * me - r4 * mn,
         r5 * md - r8 * me, r8 * mn - r2 * md, r2 * me - r5 * mn)
    return h, H


# The methods whose work a compiled caller of `InsEkf.imu_chain` does for a quiet sample
CHAIN_METHODS = ("on_imu", "_imu", "_imu_compiled", "predict", "_step_noise", "_stepped", "_gated", "_correct",
                 "estimate_values")
INT64_MIN, INT64_END = -(1 << 63), 1 << 63  # the times a compiled caller takes (int64)


class InsEkf(FilterBase):
    IMU_GAP_S = 0.05  # an IMU interval longer than this is a gap, not a sample period
    GAP_ACCEL_STD_M_S2 = 5.0  # unknown acceleration of a quadcopter over a gap
    """16-state error-state EKF driven by the IMU (see module docstring and estimator/README.md)."""

    name = "ins"
    # Each IMU sample with a magnetometer reading in one compiled call (`_imu_compiled`); False:
    # the Python path of `_imu` (the same numbers, slower; for tests and for reading the filter).
    # A subclass that overrides predict gets the Python path, which calls it.
    compiled_imu_step = True
    uses_control = False  # driven by the IMU; the commanded wrench is not an input
    SHARES_FLIGHTS = True  # each instance's state is its own (FilterBase)
    error_state_names = ERROR_STATE_NAMES

    def __init__(self, *, world: World = SEED_WORLD, gyro_noise_density: float = math.radians(0.014),
                 accel_noise_density: float = 150e-6 * STANDARD_GRAVITY_M_S2, gyro_bias_walk: float = 1e-5,
                 accel_bias_walk: float = 1e-4, baro_offset_walk: float = 2e-3, mag_noise_t: float = 0.3e-6,
                 baro_noise_pa: float = 6.0, gnss_hpos_noise_m: float = 2.0, gnss_vpos_noise_m: float = 3.0,
                 gnss_vel_noise_m_s: float = 0.1, use_gnss_accuracy: bool = True, mag_fusion: bool = True,
                 gnss_velocity_fusion: bool = True, gnss_height_fusion: bool = True, learn_mag_field: bool = False,
                 tilt_std0: float = 0.05, yaw_std0: float = 0.2, vel_std0: float = 0.5, hpos_std0: float = 100.0,
                 vpos_std0: float = 1.0, gyro_bias_std0: float = 0.02, accel_bias_std0: float = 0.05,
                 baro_offset_std0: float = 0.5, gates=None, reset_after_s=None, bias_tau_s=None, bias_limit=None,
                 fault_accel_bias_walk: float = 1.0, fault_gyro_bias_walk: float = 0.03,
                 fault_attitude_walk: float = 0.03, fault_baro_offset_walk: float = 0.3, **options) -> None:
        super().__init__(world=world, **options)
        params = dict(gyro_noise_density=gyro_noise_density, accel_noise_density=accel_noise_density,
                      gyro_bias_walk=gyro_bias_walk, accel_bias_walk=accel_bias_walk, baro_offset_walk=baro_offset_walk,
                      fault_accel_bias_walk=fault_accel_bias_walk, fault_gyro_bias_walk=fault_gyro_bias_walk,
                      fault_attitude_walk=fault_attitude_walk, fault_baro_offset_walk=fault_baro_offset_walk)
        for name, value in params.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        sigmas = dict(mag_noise_t=mag_noise_t, baro_noise_pa=baro_noise_pa, gnss_hpos_noise_m=gnss_hpos_noise_m,
                      gnss_vpos_noise_m=gnss_vpos_noise_m, gnss_vel_noise_m_s=gnss_vel_noise_m_s,
                      tilt_std0=tilt_std0, yaw_std0=yaw_std0, vel_std0=vel_std0, hpos_std0=hpos_std0,
                      vpos_std0=vpos_std0, gyro_bias_std0=gyro_bias_std0, accel_bias_std0=accel_bias_std0,
                      baro_offset_std0=baro_offset_std0)
        for name, value in sigmas.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        self.noise = dict(params, **sigmas)
        # Continuous-time process noise densities (variance per second) of the error state.
        self._q_rate = np.array([gyro_noise_density ** 2] * 3 + [accel_noise_density ** 2] * 3 + [0.0] * 3
                                + [gyro_bias_walk ** 2] * 3 + [accel_bias_walk ** 2] * 3 + [baro_offset_walk ** 2])
        self._q_dt, self._q_step = None, None  # the dt of _q_step, and Q = q_rate dt (the diagonal)
        self._g_ned = (0.0, 0.0, world.gravity_m_s2)
        self._mag_ned = tuple(world.mag_ned_t)
        self._mag_var = [mag_noise_t ** 2] * 3
        self._mag_var_array = np.array(self._mag_var)
        self._R_mag = np.diag(self._mag_var)
        self.mag_fusion = bool(mag_fusion)
        # True for logs from elsewhere: the earth field is taken from the first sample at rest
        # (its inclination and strength; magnetic north stands for north), not from the world.
        self.learn_mag_field = bool(learn_mag_field)
        self.gnss_velocity_fusion = bool(gnss_velocity_fusion)
        self.gnss_height_fusion = bool(gnss_height_fusion)
        self.use_gnss_accuracy = bool(use_gnss_accuracy)
        self._p0_std = (tilt_std0, yaw_std0, vel_std0, hpos_std0, vpos_std0, gyro_bias_std0, accel_bias_std0,
                        baro_offset_std0)
        # The nominal state, as the kernels hold it (NOMINAL_SIZE floats; `nominal` reads it as an
        # InsNominal); None until the first IMU sample aligns the filter.
        self._x: np.ndarray | None = None
        self.P = np.zeros((N, N))
        self._f_rows, self._f_cols = np.divmod(_transition_index(), N)  # where F's state-dependent entries are
        self._H_mag = np.zeros((3, N))
        # H_mag's 3x3 attitude block packed straight into its memory, the zeros after each row as
        # padding (pack_into writes pad bytes as zeros): 0.27 us instead of 0.53 us by index.
        self._h_mag_pack = struct.Struct(f"=3d{8 * (N - 3)}x3d{8 * (N - 3)}x3d").pack_into
        self._plain_steps = type(self).predict is InsEkf.predict  # else the Python path, which calls it
        # imu_chain's caller does what these do for a quiet sample: a subclass overriding any of
        # them gets the Python path, which calls its methods
        self._plain_chain = all(getattr(type(self), name) is getattr(InsEkf, name) for name in CHAIN_METHODS)
        self._mag_gates = np.full(3, math.nan)  # the magnetometer channel's gate^2 per component (imu_step)
        # imu_step's outputs (innovation, dx, S's diagonal, NIS), read at once: reused every sample
        self._imu_work = (np.empty(3), np.empty(N), np.empty(3), np.empty(3))
        self._chain_limits = None  # imu_chain's limits, made at its first call
        self._H_baro = np.zeros((1, N))
        self._H_baro[0, 8] = 1.0
        self._H_baro[0, 15] = 1.0
        self._H_baro_ground = np.zeros((1, N))
        self._H_baro_ground[0, 8] = 1.0
        self._prev_imu = None
        self._selections = {}
        self._omega_body = (0.0, 0.0, 0.0)
        self._baro_offset_initialised = False
        g = self.channel_options("gates", DEFAULT_GATES, gates)
        ra = self.channel_options("reset_after_s", DEFAULT_RESET_AFTER_S, reset_after_s)
        # bias_tau_s={"gnss_vel": None} switches a monitor off
        bt = self.channel_options("bias_tau_s", {name: DEFAULT_BIAS_TAU_S.get(name) for name in DEFAULT_GATES},
                                  bias_tau_s)
        bl = self.channel_options("bias_limit", {name: DEFAULT_BIAS_LIMIT.get(name, 5.0) for name in DEFAULT_GATES},
                                  bias_limit)
        # While a monitor finds its innovations biased, the states that can explain the bias get
        # these random walks on top of the sensor figures' (variance per second; _innovation_bias).
        self._fault_q_vel = np.array([fault_attitude_walk ** 2] * 3 + [0.0] * 6 + [fault_gyro_bias_walk ** 2] * 3
                                     + [fault_accel_bias_walk ** 2] * 3 + [0.0])
        self._fault_q_accel = fault_accel_bias_walk ** 2
        self._fault_q_baro = fault_baro_offset_walk ** 2
        self._mag_ch, self._vel_ch, self._hpos_ch, self._vpos_ch, self._baro_ch = (
            self.add_channel(name, g[name], ra[name], bt[name], bl[name])
            for name in ("mag", "gnss_vel", "gnss_hpos", "gnss_vpos", "baro"))

    @property
    def nominal(self) -> InsNominal | None:
        """The nominal state (a copy: the filter's own lives in an array)."""
        return None if self._x is None else nominal_of(self._x)

    @nominal.setter
    def nominal(self, nominal: InsNominal | None) -> None:
        self._x = None if nominal is None else nominal_array(nominal)

    # ---- initialisation -----------------------------------------------------------------------
    def _align(self, accel, mag) -> None:
        """Attitude from one sample at rest (tilt from the specific force, yaw from the field);
        velocity zero, position at the origin (or the calibration's ground height); biases zero."""
        phi, theta = tilt_from_accel(*accel)
        if mag is not None and self.learn_mag_field:
            m_level = euler_to_dcm(phi, theta, 0.0) @ np.asarray(mag, dtype=float)  # body -> level, heading kept
            self._mag_ned = (math.hypot(m_level[0], m_level[1]), 0.0, float(m_level[2]))
        psi = heading_from_mag(phi, theta, *mag, self._mag_ned) if mag is not None else 0.0
        q = quat_normalize(euler_to_quat(phi, theta, psi))
        z0 = self.calibration.ground_z_m
        self.nominal = InsNominal(q, (0.0, 0.0, 0.0), (0.0, 0.0, z0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        tilt, yaw, vel, hpos, vpos, bg, ba, bb = self._p0_std
        self.P = np.diag([tilt ** 2, tilt ** 2, (yaw if mag is not None else math.pi) ** 2] + [vel ** 2] * 3
                         + [hpos ** 2] * 2 + [vpos ** 2] + [bg ** 2] * 3 + [ba ** 2] * 3 + [bb ** 2])

    # ---- prediction ---------------------------------------------------------------------------
    def predict(self, dt: float, gyro_prev, gyro, accel_prev, accel) -> None:
        """Propagate the nominal state and the error covariance over dt (s): one compiled call
        (`predict_state`: `propagate_state`, then F P F^T + Q touching only F's nonzero entries)."""
        self._x, self.P = predict_state(self._x, gyro_prev, gyro, accel_prev, accel, dt, self._g_ned, self.P,
                                        self._f_rows, self._f_cols, self._step_noise(dt))

    def _step_noise(self, dt: float) -> np.ndarray:
        """The diagonal of Q for a step of dt (s), made again only when dt changes."""
        if dt != self._q_dt:
            self._q_dt, self._q_step = dt, self._q_rate * dt
        return self._q_step

    def _stepped(self, t: int, gyro, accel) -> None:
        """The book-keeping of an IMU sample once the state is at t: its readings kept for the
        next step, the clock, and the body rates (the gyro less the estimated bias)."""
        self._prev_imu = (gyro, accel)
        self.time_us = t
        x = self._x
        self._omega_body = (gyro[0] - float(x[10]), gyro[1] - float(x[11]), gyro[2] - float(x[12]))

    # ---- sensors ------------------------------------------------------------------------------
    def _imu(self, t, gyro, accel, mag) -> None:
        if mag is not None and self.mag_fusion and self._x is not None and self.compiled_imu_step and self._plain_steps:
            dt = (t - self.time_us) * 1e-6
            if dt <= self.max_imu_step_s and not dt > self.IMU_GAP_S:  # one step, no gap: the path below's
                self._imu_compiled(t, dt, gyro, accel, mag)
                return
        if self._x is None:
            self._align(accel, mag)
        else:
            n, dt = self._imu_steps(t)
            g0, a0 = self._prev_imu
            for _ in range(n):
                self.predict(dt, g0, gyro, a0, accel)
                g0, a0 = gyro, accel
            gap_s = n * dt
            if gap_s > self.IMU_GAP_S:
                # Samples missing (a telemetry-rate log, a dropped link): two readings say nothing
                # about the manoeuvre between them, so the interval's velocity and position get
                # the variance of an unknown acceleration and the aiding sensors take over.
                q = self.GAP_ACCEL_STD_M_S2 ** 2
                P = self.P
                for i in range(3):
                    P[3 + i, 3 + i] += q * gap_s
                    P[6 + i, 6 + i] += q * gap_s ** 3 / 3.0
        self._stepped(t, gyro, accel)
        x = self._x
        if mag is not None and self.mag_fusion:
            h, H = mag_model((float(x[0]), float(x[1]), float(x[2]), float(x[3])), self._mag_ned)
            self._h_mag_pack(self._H_mag, 0, *H)
            mx, my, mz = mag
            self._fuse(t, self._H_mag, ((self._mag_ch, mag, (mx - h[0], my - h[1], mz - h[2]), self._mag_var),),
                       self._mag_var_array, self._R_mag)

    def _imu_compiled(self, t, dt, gyro, accel, mag) -> None:
        """What the path of `_imu` does for one prediction step and a magnetometer sample (almost
        every sample), with the arithmetic in one compiled call (`imu_step`) and the magnetometer
        channel's gate, counts and record by `_gated`, as `_fuse` would: the same state, covariance
        and records to the bit (tests/test_estimator_kalman.py flies both)."""
        g0, a0 = self._prev_imu
        ch = self._mag_ch
        gate_sq = self._mag_gates
        if gate_sq[0] != ch.gate_sq:  # the channel's gate was changed
            gate_sq = self._mag_gates = np.full(3, ch.gate_sq)
        innovation, dx, s_out, nis_out = self._imu_work
        x, self.P, P_new, status = imu_step(self._x, self.P, g0, gyro, a0, accel, dt, self._g_ned, self._f_rows,
                                            self._f_cols, self._step_noise(dt), mag, self._mag_ned, self._H_mag, innovation,
                                            self._mag_var_array, gate_sq, dx, s_out, nis_out)
        self._x = x
        self._stepped(t, gyro, accel)
        innov = tuple(innovation.tolist())
        self._gated(t, self._H_mag, self._H_mag, ((ch, mag, innov, self._mag_var),), innov, self._mag_var_array,
                    P_new, status, dx, s_out, nis_out)

    # ---- a whole IMU sample in a caller's compiled call (runtime.kernels.ins_imu_datagram) -----
    IMU_CHAIN = "ins"  # the compiled caller's name for this filter's chain (runtime.kernels.IMU_CHAINS)

    def imu_chain(self) -> tuple | None:
        """What a compiled caller needs of this filter to run its next IMU sample's whole step
        (`runtime.kernels.ins_imu_datagram`: on_imu's checks, `_imu_compiled` and `_gated`'s
        correction), or None when the sample takes another path whatever it holds: no state yet,
        the ground calibration still running (its motion check), the magnetometer off or its
        channel's bias monitored or its gate changed, a clock beyond int64, a subclass that
        overrides any method of the sample's path (`CHAIN_METHODS`: it gets the Python path for
        every sample), the Python path asked for (`compiled_imu_step`). The tuple: the IMU book's last time and the filter's
        (us), the limits (gyro, accel, mag, the smallest field squared, `max_imu_step_s`,
        `IMU_GAP_S`), then `imu_step`'s arguments but the sample's (q_rate: `_step_noise`'s per
        second). The caller changes none of them but the work arrays, and hands what it made to
        `keep_imu_chain`."""
        ch = self._mag_ch
        last, now = self.imu_book.last_time_us, self.time_us
        if (self._x is None or last is None or self._prev_imu is None or not self.mag_fusion
                or not self.compiled_imu_step or not self._plain_chain or not self.calibration.done
                or ch.bias_tau_us is not None or self._mag_gates[0] != ch.gate_sq
                or not (INT64_MIN <= last < INT64_END and INT64_MIN <= now < INT64_END)):
            return None
        g0, a0 = self._prev_imu
        return self._chain_arguments(last, now, self._x, self.P, g0, a0)

    def imu_chain_template(self) -> tuple:
        """`imu_chain`'s tuple with a throwaway state (zeros) of the same types, for compiling
        the caller's kernel before a flight (its warm-up)."""
        zeros = (0.0, 0.0, 0.0)
        return self._chain_arguments(0, 0, np.zeros(NOMINAL_SIZE), np.zeros((N, N)), zeros, zeros)

    def _chain_arguments(self, last_us, time_us, x, P, g0, a0) -> tuple:
        limits = self._chain_limits
        if limits is None or limits[4] != self.max_imu_step_s or limits[5] != self.IMU_GAP_S:
            limits = self._chain_limits = np.array((GYRO_LIMIT_RAD_S, ACCEL_LIMIT_M_S2, MAG_LIMIT_T, MAG_MIN_T ** 2,
                                                    self.max_imu_step_s, self.IMU_GAP_S))
        innovation, dx, s_out, nis_out = self._imu_work
        return (last_us, time_us, limits, x, P, g0, a0, self._g_ned, self._f_rows, self._f_cols, self._q_rate,
                self._mag_ned, self._H_mag, innovation, self._mag_var_array, self._mag_gates, dx, s_out, nis_out)

    def keep_imu_chain(self, t: int, x, P, readings) -> None:
        """The IMU sample at t that a compiled caller stepped from `imu_chain`: its new state x
        and P, and readings (the gyro, accel, mag and body rates, 12 floats; the magnetometer's
        innovation, S and NIS in the work arrays), kept as on_imu, `_imu_compiled` and `_gated`
        keep them when every component passes its gate (tests/test_estimator_chain.py holds the
        two to the same filter)."""
        r = readings.tolist()
        gyro, accel, mag = (r[0], r[1], r[2]), (r[3], r[4], r[5]), (r[6], r[7], r[8])
        for book in (self.imu_book, self.mag_book):
            book.received += 1
            book.last_time_us = t
        self._x, self.P = x, P
        self._prev_imu = (gyro, accel)
        self.time_us = t
        self._omega_body = (r[9], r[10], r[11])
        innovation, _, s_out, nis_out = self._imu_work
        ch = self._mag_ch
        ch.rejecting_since_us = None
        ch.fused_count += 1
        ch.last = (t, mag, self._mag_var, tuple(innovation.tolist()), s_out.tolist(), nis_out.tolist(), True, False)

    def _baro(self, t, pressure_pa) -> None:
        cal = self.calibration
        world = cal.world
        nom = self.nominal
        if not cal.done:
            # On the ground, calibrating: the reference is the ground itself, so the baro measures
            # z without offset (H_baro_ground has no offset column).
            H, offset = self._H_baro_ground, 0.0
        else:
            H, offset = self._H_baro, nom.baro_offset
            if not self._baro_offset_initialised:
                # From now on the offset is the calibration's error, known to its own precision.
                self._baro_offset_initialised = True
                if cal.samples > 0:
                    dpdz = atmosphere.dpressure_dz(cal.ground_z_m, world)
                    std = cal.pressure_std_pa(self.noise["baro_noise_pa"]) / dpdz
                    self._reset_states((BB,), (max(std, 1e-3) ** 2,))
                else:
                    # No ground calibration (a filter started in the air): the height comes from
                    # the first pressure through the world's constants, not from the ground.
                    z0 = atmosphere.z_ned_from_pressure(pressure_pa, world)
                    self._reset_channel("baro", (z0,), ((self.noise["baro_noise_pa"]
                                                         / atmosphere.dpressure_dz(z0, world)) ** 2,))
                    nom = self.nominal
        z = atmosphere.z_ned_from_pressure(pressure_pa, world)
        var = (self.noise["baro_noise_pa"] / atmosphere.dpressure_dz(z, world)) ** 2
        self._fuse(t, H, ((self._baro_ch, (z,), (z - nom.p_ned[2] - offset,), (var,)),))

    def _gnss(self, t, p_ned, v_ned, accuracy) -> None:
        eph, epv, sacc = accuracy
        n = self.noise
        if self.use_gnss_accuracy:
            # The receiver's own 1-sigma figures when it gives them (PX4 floors them with its
            # parameters; here the parameters stand in only when the figure is missing).
            sh = eph if math.isfinite(eph) and eph > 0.0 else n["gnss_hpos_noise_m"]
            sv = epv if math.isfinite(epv) and epv > 0.0 else n["gnss_vpos_noise_m"]
            svel = sacc if math.isfinite(sacc) and sacc > 0.0 else n["gnss_vel_noise_m_s"]
        else:
            sh, sv, svel = n["gnss_hpos_noise_m"], n["gnss_vpos_noise_m"], n["gnss_vel_noise_m_s"]
        nom = self.nominal
        v, p = nom.v_ned, nom.p_ned
        parts, rows = [], []
        if self.gnss_velocity_fusion:
            axes = [i for i in range(3) if v_ned[i] == v_ned[i]]  # the components the receiver gave
            if axes:
                parts.append((self._vel_ch, tuple(v_ned[i] for i in axes), tuple(v_ned[i] - v[i] for i in axes),
                              [svel * svel] * len(axes)))
                rows += [3 + i for i in axes]
        parts.append((self._hpos_ch, p_ned[0:2], (p_ned[0] - p[0], p_ned[1] - p[1]), [sh * sh] * 2))
        rows += [6, 7]
        if self.gnss_height_fusion:
            parts.append((self._vpos_ch, p_ned[2:3], (p_ned[2] - p[2],), [sv * sv]))
            rows.append(8)
        self._fuse(t, self._selection(tuple(rows)), parts)

    def _selection(self, rows: tuple):
        """H of direct measurements of these states: a slice when contiguous, else (cached) rows of I."""
        H = self._selections.get(rows)
        if H is None:
            if rows == tuple(range(rows[0], rows[-1] + 1)):
                H = slice(rows[0], rows[-1] + 1)
            else:
                H = kalman.as_matrix(slice(0, N), N)[list(rows)]
            self._selections[rows] = H
        return H

    # ---- corrections --------------------------------------------------------------------------
    def _correct(self, dx) -> None:
        # The error-state reset Jacobian (I + [dtheta/2]x on the attitude block) is left out:
        # at the corrections seen here (< 1e-3 rad) it changes P by less than 1e-6 relative.
        inject_state(self._x, dx)

    def _reset_channel(self, name, observation, variance) -> None:
        nom = self.nominal
        if name == "gnss_hpos":
            self.nominal = nom._replace(p_ned=(observation[0], observation[1], nom.p_ned[2]))
            self._reset_states((6, 7), variance)
        elif name == "gnss_vpos":
            # GNSS height is the reference and the baro offset is estimated against it (EKF2 moves
            # its baro bias with a height reset): z + offset, what the baro predicts, stays as it
            # was, so the baro does not see a jump and reset the height back 5 s later.
            dz = observation[0] - nom.p_ned[2]
            self.nominal = nom._replace(p_ned=(nom.p_ned[0], nom.p_ned[1], observation[0]),
                                        baro_offset=nom.baro_offset - dz)
            var_zb = self.P[BB, BB]
            self._reset_states((8, BB), (variance[0], variance[0] + var_zb))
            P = self.P  # a copy made by _reset_states: z and the offset now err in opposite ways
            P[8, BB] = P[BB, 8] = -variance[0]
        elif name == "gnss_vel":
            if len(observation) == 3:
                self.nominal = nom._replace(v_ned=tuple(observation))
                self._reset_states((3, 4, 5), variance)
            elif len(observation) == 2:  # horizontal only (GPS_RAW_INT)
                self.nominal = nom._replace(v_ned=(observation[0], observation[1], nom.v_ned[2]))
                self._reset_states((3, 4), variance)
            # Rejected for reset_after_s: the inertial solution has run off, and what ran it off
            # (EKF3 and EKF2 reset velocity and position together here) is most likely an
            # accelerometer bias the filter was sure of. Make it uncertain by at least the bias that
            # explains the velocity disagreement over the timeout, and the horizontal position by
            # a fix's variance, so that the following fixes pull both in at once.
            timeout_s = self._vel_ch.reset_after_us * 1e-6
            dv_sq = sum((o - v) ** 2 for o, v in zip(observation, nom.v_ned))
            q_ba = max(self._p0_std[6] ** 2, dv_sq / timeout_s ** 2)
            P = self.P.copy()
            P[12, 12] += q_ba
            P[13, 13] += q_ba
            P[14, 14] += q_ba
            hpos = self._hpos_ch.last
            if hpos is not None:
                P[6, 6] += hpos[2][0]
                P[7, 7] += hpos[2][1]
            self.P = P
        elif name == "baro":
            self.nominal = nom._replace(p_ned=(nom.p_ned[0], nom.p_ned[1], observation[0] - nom.baro_offset))
            self._reset_states((8,), variance)
        elif name == "mag":
            # Yaw reset (EKF2 style): heading from the field with the current tilt.
            phi, theta, psi = quat_to_euler(nom.q)
            psi_mag = heading_from_mag(phi, theta, *observation, self._mag_ned)
            dpsi = wrap_pi(psi_mag - psi)
            self.nominal = nom._replace(q=quat_normalize(quat_mul(quat_exp(0.0, 0.0, dpsi), nom.q)))
            horizontal = math.hypot(self._mag_ned[0], self._mag_ned[1])
            self._reset_states((2,), (variance[0] / horizontal ** 2,))

    def _innovation_bias(self, name, dt_s) -> None:
        # On a copy of P (an Estimate may hold the current one).
        # GNSS velocity biased: the inertial solution is off. An accelerometer bias on any body
        # axis (seen through an attitude that is itself uncertain), a gyro bias, or the attitude
        # error a gyro bias has already built up, all bias the velocity: all three walk. (Only
        # the accelerometer axes along the biased components learn the 0.2 m/s^2 x step slower,
        # 0.69 m error instead of 0.49 m; without the attitude, a 0.01 rad/s yaw-rate step leaves
        # 40 mrad of yaw traded against a horizontal accelerometer bias for a minute.)
        # Baro biased: the accelerometer bias along the body's direction of the vertical,
        # u = R^T e_down (the third row of R). GNSS height biased: the baro offset.
        P = self.P.copy()
        if name == "gnss_vel":
            P.flat[::N + 1] += self._fault_q_vel * dt_s
        elif name == "baro":
            u = np.array(dcm_rows(self.nominal.q)[6:9])
            P[BA, BA] += (self._fault_q_accel * dt_s) * np.outer(u, u)
        elif name == "gnss_vpos":
            P[BB, BB] += self._fault_q_baro * dt_s
        self.P = P

    # ---- output -------------------------------------------------------------------------------
    def estimate_values(self) -> tuple:
        # straight from the nominal state, without _snapshot's closure (the 100 Hz output's path)
        if self._x is None:
            return (math.nan,) * 16
        q0, q1, q2, q3, vn, ve, vd, pn, pe, pd = self._x[:10].tolist()
        q = (q0, q1, q2, q3)
        return (pn, pe, pd, vn, ve, vd, *quat_to_euler(q), *q, *self._omega_body)

    def _snapshot(self):
        nom, P = self.nominal, self.P
        values = self.estimate_values()
        if nom is None:
            return values, lambda: (np.full((3, 3), math.nan),) * 3
        phi, theta = values[6], values[7]

        def covariances():
            # Euler angles from the NED rotation error: d(euler) = W(phi, theta) R^T dtheta, W the
            # map of body rates to Euler rates (SEED.md erratum 1); row i of J = W R^T is
            # sum_k W[i][k] (column k of R)^T.
            sph, cph, tth, cth = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
            r0, r1, r2, r3, r4, r5, r6, r7, r8 = dcm_rows(nom.q)
            a, b = sph * tth, cph * tth
            c, d = sph / cth, cph / cth
            J = np.array(((r0 + a * r1 + b * r2, r3 + a * r4 + b * r5, r6 + a * r7 + b * r8),
                          (cph * r1 - sph * r2, cph * r4 - sph * r5, cph * r7 - sph * r8),
                          (c * r1 + d * r2, c * r4 + d * r5, c * r7 + d * r8)))
            return P[POS, POS], P[VEL, VEL], np.dot(np.dot(J, P[ATT, ATT]), J.T)

        return values, covariances
