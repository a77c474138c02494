"""The plant's per-tick arithmetic, compiled (numba): the rigid body's derivative and one RK4 tick
with the motor lag, the drag, the gust and the ground; and the IMU's reading of it (`imu_model`,
`imu_reading`: the former Python of `sitl.sensors.Imu.sample` and `sitl.simulation.ImuFeed.sample`).

Plain functions over float64 arrays, `@njit(cache=True)` without fastmath, so that the results
are IEEE and the same run after run. Each does, operation for operation, what the Python it
replaced did (`quadmodel.dynamics.make_derivative`, the former `Plant.step`): with
NUMBA_DISABLE_JIT=1 they run as that Python, and the two agree (tests/test_kernels.py).
`sitl.plant.Plant` keeps the readable face: its state, its outcome names, its fault factors.

Layouts:
    x       (12,) [phi theta psi p q r u v w X Y Z]
    omega   (4,) rotor speeds (rad/s)
    c       (9,) the model's constants (quadmodel.dynamics.model_constants)
    mix     (4, 4) rows f_t, tau_x, tau_y, tau_z per rotor speed squared
    decay   (substeps, 3) rotor-speed error left at each stage time (0, h/2, h) of each substep
    p       (6,) the tick: substep h (s), tick (s), weight (N), hard touchdown speed (m/s), pitch
            limit (rad), rotor-speed error left after the tick
    state   (7,) landed (0/1), contact accel x y z (body, m/s^2), contact rates p q r (rad/s)
Outcome codes: 0 none, 1 CRASHED_HARD_TOUCHDOWN, 2 CRASHED_FLIPPED, 3 PITCH_BEYOND_MODEL,
4 NUMERICAL_FAILURE.
"""
from __future__ import annotations

import math

import numpy as np

from quadmodel.dynamics import derivative
from quadmodel.jit import njit
from quadmodel.rotation import euler_to_dcm_rows

euler_dcm_rows = njit(euler_to_dcm_rows)

OUTCOME_NONE, HARD_TOUCHDOWN, FLIPPED, PITCH_BEYOND, NUMERICAL = 0, 1, 2, 3, 4
LANDED, CONTACT_ACCEL, CONTACT_RATE = 0, 1, 4
STATE_SIZE = 7


@njit
def mix_squares(mix, s1, s2, s3, s4, out):
    """out = mix (4x4) @ (s1, s2, s3, s4), summed left to right."""
    for i in range(4):
        out[i] = mix[i, 0] * s1 + mix[i, 1] * s2 + mix[i, 2] * s3 + mix[i, 3] * s4


@njit
def specific_force(x, omega, gust, mix, c, state, out):
    """What an ideal accelerometer at the centre of mass reads (m/s^2, body FRD) into out."""
    g = c[4]
    phi, th = x[0], x[1]
    if state[LANDED] != 0.0:
        # The ground carries the weight: a = 0, so the reading is -g rotated into the body.
        out[0] = g * math.sin(th) + state[CONTACT_ACCEL]
        out[1] = -g * math.sin(phi) * math.cos(th) + state[CONTACT_ACCEL + 1]
        out[2] = -g * math.cos(phi) * math.cos(th) + state[CONTACT_ACCEL + 2]
        return
    w = np.empty(4)
    mix_squares(mix, omega[0] * omega[0], omega[1] * omega[1], omega[2] * omega[2], omega[3] * omega[3], w)
    d = np.empty(12)
    derivative(x, w[0], w[1], w[2], w[3], gust[0], gust[1], gust[2], c, d)
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    pp, q, r, u, v, ww = x[3], x[4], x[5], x[6], x[7], x[8]
    out[0] = d[6] - (r * v - q * ww) + sth * g + state[CONTACT_ACCEL]
    out[1] = d[7] - (pp * ww - r * u) - sph * cth * g + state[CONTACT_ACCEL + 1]
    out[2] = d[8] - (q * u - pp * v) - cph * cth * g + state[CONTACT_ACCEL + 2]


@njit
def imu_model(phi, theta, psi, p, q, r, fx, fy, fz, noise, walk, bias, s, mag_ned, out):
    """One IMU reading into out (9): gyro (rad/s), accelerometer (m/s^2), magnetometer (T), body
    FRD, of the attitude phi, theta, psi, the body rates p, q, r and the specific force fx, fy, fz:
    gyro = rates + bias + noise, accel = force + bias + noise, mag = R^T mag_ned + noise.

    noise (9,) and walk (6,, or empty: no bias walk) are standard normal draws; bias (6,) the
    gyro's then the accelerometer's bias, advanced by the walk first, in place; s (5,) the noise
    sigmas of gyro, accel and mag, then the walk's steps of gyro and accel bias."""
    if walk.shape[0]:
        for i in range(3):
            bias[i] += s[3] * walk[i]
            bias[3 + i] += s[4] * walk[3 + i]
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_dcm_rows(phi, theta, psi)
    mn, me, md = mag_ned[0], mag_ned[1], mag_ned[2]
    sg, sa, sm = s[0], s[1], s[2]
    out[0] = p + bias[0] + sg * noise[0]
    out[1] = q + bias[1] + sg * noise[1]
    out[2] = r + bias[2] + sg * noise[2]
    out[3] = fx + bias[3] + sa * noise[3]
    out[4] = fy + bias[4] + sa * noise[4]
    out[5] = fz + bias[5] + sa * noise[5]
    # mag_body = R_ned_body^T @ mag_ned
    out[6] = (r11 * mn + r21 * me + r31 * md) + sm * noise[6]
    out[7] = (r12 * mn + r22 * me + r32 * md) + sm * noise[7]
    out[8] = (r13 * mn + r23 * me + r33 * md) + sm * noise[8]


@njit
def imu_reading(x, omega, gust, mix, c, state, noise, walk, bias, s, mag_ned, force, out):
    """`imu_model` of the plant now: its attitude, its body rates with the levelling of the last
    tick's touchdown (state's contact rates, added only when one is not zero), and its specific
    force with the gust (`specific_force`, into force)."""
    specific_force(x, omega, gust, mix, c, state, force)
    p, q, r = x[3], x[4], x[5]
    cp, cq, cr = state[CONTACT_RATE], state[CONTACT_RATE + 1], state[CONTACT_RATE + 2]
    if not (cp == 0.0 and cq == 0.0 and cr == 0.0):
        p, q, r = p + cp, q + cq, r + cr
    imu_model(x[0], x[1], x[2], p, q, r, force[0], force[1], force[2], noise, walk, bias, s, mag_ned, out)


@njit
def _ground_contact(x, thrust_n, weight_n, tick_s, hard_touchdown_m_s, state):
    """The ground applied to x at or below z = 0 (in place); returns the outcome code."""
    phi, th = x[0], x[1]
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(th), math.cos(th)
    r31, r32, r33 = -sth, sph * cth, cph * cth
    u, v, w = x[6], x[7], x[8]
    vz_ned = r31 * u + r32 * v + r33 * w
    outcome = OUTCOME_NONE
    if state[LANDED] == 0.0 and vz_ned > hard_touchdown_m_s:
        outcome = HARD_TOUCHDOWN
    k = 1.0 / tick_s
    if thrust_n > weight_n and outcome == OUTCOME_NONE:
        state[LANDED] = 0.0
        if vz_ned <= 0.0:
            x[11] = 0.0
            return outcome
        # remove the downward NED velocity: v_body -= R^T (0, 0, vz_ned)
        state[CONTACT_ACCEL] += -r31 * vz_ned * k
        state[CONTACT_ACCEL + 1] += -r32 * vz_ned * k
        state[CONTACT_ACCEL + 2] += -r33 * vz_ned * k
        x[6], x[7], x[8] = u - r31 * vz_ned, v - r32 * vz_ned, w - r33 * vz_ned
        x[11] = 0.0
        return outcome
    if state[LANDED] == 0.0:
        # Settling: stopped (the accelerometer sees -v_body over the tick) and levelled (the
        # gyro sees the small-angle rates -phi/dt, -theta/dt; touchdowns are near level).
        state[CONTACT_ACCEL] += -u * k
        state[CONTACT_ACCEL + 1] += -v * k
        state[CONTACT_ACCEL + 2] += -w * k
        state[CONTACT_RATE] += -x[0] * k
        state[CONTACT_RATE + 1] += -x[1] * k
    state[LANDED] = 1.0
    x[0], x[1] = 0.0, 0.0
    for i in range(3, 9):
        x[i] = 0.0
    x[11] = 0.0
    return outcome


@njit
def tick(x, omega, cmd, gust, mix, decay, p, c, state):
    """Advance x and omega one tick with rotor-speed commands cmd and a body gust held constant:
    the motor lag exactly, the rigid body by RK4 (`decay.shape[0]` substeps of h), the ground.
    Returns the outcome code (0 while the run goes on)."""
    h, tick_s, weight_n, hard_touchdown_m_s, pitch_limit_rad, decay_tick = p[0], p[1], p[2], p[3], p[4], p[5]
    c1, c2, c3, c4 = cmd[0], cmd[1], cmd[2], cmd[3]
    o1, o2, o3, o4 = omega[0], omega[1], omega[2], omega[3]
    e1, e2, e3, e4 = o1 - c1, o2 - c2, o3 - c3, o4 - c4
    # Omega_i(t)^2 = c_i^2 + 2 c_i e_i d(t) + e_i^2 d(t)^2 with d(t) the decay factor, so the
    # wrench at any stage is a fixed combination of three mixed vectors.
    a = np.empty(4)
    b = np.empty(4)
    gg = np.empty(4)
    w0 = np.empty(4)
    mix_squares(mix, c1 * c1, c2 * c2, c3 * c3, c4 * c4, a)
    mix_squares(mix, 2.0 * c1 * e1, 2.0 * c2 * e2, 2.0 * c3 * e3, 2.0 * c4 * e4, b)
    mix_squares(mix, e1 * e1, e2 * e2, e3 * e3, e4 * e4, gg)
    gx, gy, gz = gust[0], gust[1], gust[2]
    h2, h6 = 0.5 * h, h / 6.0
    for i in range(CONTACT_ACCEL, CONTACT_RATE + 3):
        state[i] = 0.0
    k1, k2, k3, k4 = np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    xs = np.empty(12)
    outcome = OUTCOME_NONE
    for i in range(decay.shape[0]):
        d0, dm, d1 = decay[i, 0], decay[i, 1], decay[i, 2]
        dd0, ddm, dd1 = d0 * d0, dm * dm, d1 * d1
        if i == 0:
            # the tick's first stage sees the rotor speeds of now (the accelerometer's sample)
            mix_squares(mix, o1 * o1, o2 * o2, o3 * o3, o4 * o4, w0)
            ft0, tx0, ty0, tz0 = w0[0], w0[1], w0[2], w0[3]
        else:
            ft0, tx0, ty0, tz0 = (a[0] + b[0] * d0 + gg[0] * dd0, a[1] + b[1] * d0 + gg[1] * dd0,
                                  a[2] + b[2] * d0 + gg[2] * dd0, a[3] + b[3] * d0 + gg[3] * dd0)
        ftm, ft1 = a[0] + b[0] * dm + gg[0] * ddm, a[0] + b[0] * d1 + gg[0] * dd1
        if state[LANDED] != 0.0 and max(ft0, ftm, ft1) <= weight_n:
            continue  # resting on the ground: the ground reaction balances the weight
        txm, tym, tzm = a[1] + b[1] * dm + gg[1] * ddm, a[2] + b[2] * dm + gg[2] * ddm, a[3] + b[3] * dm + gg[3] * ddm
        derivative(x, ft0, tx0, ty0, tz0, gx, gy, gz, c, k1)
        for j in range(12):
            xs[j] = x[j] + h2 * k1[j]
        derivative(xs, ftm, txm, tym, tzm, gx, gy, gz, c, k2)
        for j in range(12):
            xs[j] = x[j] + h2 * k2[j]
        derivative(xs, ftm, txm, tym, tzm, gx, gy, gz, c, k3)
        for j in range(12):
            xs[j] = x[j] + h * k3[j]
        derivative(xs, ft1, a[1] + b[1] * d1 + gg[1] * dd1, a[2] + b[2] * d1 + gg[2] * dd1,
                   a[3] + b[3] * d1 + gg[3] * dd1, gx, gy, gz, c, k4)
        for j in range(12):
            x[j] = x[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
        if x[11] >= 0.0:
            outcome = _ground_contact(x, ft1, weight_n, tick_s, hard_touchdown_m_s, state)
            if outcome != OUTCOME_NONE:
                break
        else:
            state[LANDED] = 0.0
    omega[0], omega[1], omega[2], omega[3] = c1 + e1 * decay_tick, c2 + e2 * decay_tick, c3 + e3 * decay_tick, \
        c4 + e4 * decay_tick
    if outcome == OUTCOME_NONE:
        total = 0.0
        for j in range(12):
            total += x[j]
        if not math.isfinite(total):  # any NaN or inf poisons the sum
            outcome = NUMERICAL
        elif math.cos(x[0]) * math.cos(x[1]) < 0.0:  # body z axis points up: tilt beyond 90 deg
            outcome = FLIPPED
        elif abs(x[1]) > pitch_limit_rad:
            outcome = PITCH_BEYOND
    return outcome


def butter2_lowpass(cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """The 2nd-order Butterworth low-pass (b, a), a[0] = 1, by the bilinear transform with the
    cut-off prewarped: what scipy.signal.butter(2, cutoff_hz, fs=fs_hz) gives (to rounding,
    tests/test_gust_and_wire.py), without the 1.5 s that importing scipy.signal adds to every
    simulator start. With K = tan(pi fc / fs), H(z) = K^2 (1 + z^-1)^2 / n(z),
    n = (1 + sqrt2 K + K^2) + 2 (K^2 - 1) z^-1 + (1 - sqrt2 K + K^2) z^-2."""
    k = math.tan(math.pi * cutoff_hz / fs_hz)
    r2 = math.sqrt(2.0)
    norm = 1.0 + r2 * k + k * k
    b0 = k * k / norm
    b = np.array([b0, 2.0 * b0, b0])
    a = np.array([1.0, 2.0 * (k * k - 1.0) / norm, (1.0 - r2 * k + k * k) / norm])
    return b, a


@njit
def iir2_filter(b, a, x, z, y):
    """y[i, :] = x[i, :] through the 2nd-order filter (b, a) with a[0] = 1, each row on its own,
    in direct form II transposed (scipy.signal.lfilter's): per sample
    y = z0 + b0 x, z0 = (z1 + b1 x) - a1 y, z1 = b2 x - a2 y, associated as lfilter's C loop.
    z (rows, 2): the rows' states, carried in and out (zeros: at rest)."""
    b0, b1, b2, a1, a2 = b[0], b[1], b[2], a[1], a[2]
    for r in range(x.shape[0]):
        z0, z1 = z[r, 0], z[r, 1]
        for i in range(x.shape[1]):
            xi = x[r, i]
            yi = z0 + b0 * xi
            z0 = z1 + b1 * xi - a1 * yi
            z1 = b2 * xi - a2 * yi
            y[r, i] = yi
        z[r, 0], z[r, 1] = z0, z1
