"""The autopilot's compiled numerics (numba): the fallback attitude's IMU step.

`fallback_imu_step` is `FallbackEstimator.on_imu`'s integration, once a sample has passed the
filter's checks (range, order, the field's size) and the filter has a state to move on: the
vertical channel's prediction, the tilt and heading corrections, the gyro bias integral and the
attitude's step, written in place into the filter's state array. Its arithmetic is the one
`on_imu` had in Python, in the same order, so the filter gives the same floats as before to the
bit (checked against the Python of d05e046 on a stream of 18 000 samples when it was written;
`tests/test_autopilot_fallback.py` holds the compiled kernel to the plain Python it is).
`fallback_imu_sample` is the step with the sample's checks before it (the ranges, the field's
norm, a gap), for the common sample: in order, after the filter's first, of an int time and
float fields.
"""
from __future__ import annotations

import math

from quadmodel.jit import njit
from quadmodel.rotation import quat_step

quat_step_kernel = njit(quat_step)

# Where FallbackEstimator keeps its state (`state_array`) and its constants (`_o`)
Q, BIAS, ACCEL_BIAS, Z, VZ, P11, P12, P22, OMEGA, A_D, ACCEL_WEIGHT, STATE_SIZE = 0, 4, 7, 10, 11, 12, 13, 14, 15, 18, 19, 20
(G, Q_ACC, A_TOL, KA, KM, DECL, KI, B_LIM, ERR_CLIP, GYRO_LIM, ACCEL_LIM, MAG_SQ_MIN, MAG_SQ_MAX,
 OPTIONS_SIZE) = range(14)
# what `fallback_imu_sample` did with a sample (bits)
SAMPLE_USED, SAMPLE_GAP, SAMPLE_NO_FIELD = 1, 2, 4


@njit
def fallback_imu_step(s, o, dt: float, gap: bool, vertical: bool, gx: float, gy: float, gz: float, ax: float,
                      ay: float, az: float, mx: float, my: float, mz: float, mag_ok: bool) -> None:
    """Move the state s (`FallbackEstimator`'s array: q, gyro bias, accelerometer bias, z, vz, the
    (z, vz) covariance, body rates, vertical acceleration, the tilt correction's weight) over
    dt (s) to a sample of gyro g (rad/s), specific force a (m/s^2) and field m (T; mag_ok False:
    none), with the constants o. gap: the interval is a gap (coasted, not integrated);
    vertical: the vertical channel has a state."""
    qw, qx, qy, qz = s[Q], s[Q + 1], s[Q + 2], s[Q + 3]
    # third row of R_ned_body: the NED down axis in body coordinates
    r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
    fx, fy, fz = ax - s[ACCEL_BIAS], ay - s[ACCEL_BIAS + 1], az - s[ACCEL_BIAS + 2]
    g = o[G]
    a_d = r20 * fx + r21 * fy + r22 * fz + g
    s[A_D] = a_d
    if vertical:
        # over a gap the acceleration is unknown: coast on vz (the process noise covers it)
        a = 0.0 if gap else a_d
        z, vz = s[Z], s[VZ]
        s[Z] = z + dt * (vz + 0.5 * dt * a)
        s[VZ] = vz + dt * a
        # P <- F P F^T + Q, F = [[1, dt], [0, 1]], Q of a white acceleration of PSD q
        q = o[Q_ACC]
        p12, p22 = s[P12], s[P22]
        s[P11] += dt * (2.0 * p12 + dt * p22) + q * dt * dt * dt / 3.0
        s[P12] = p12 + dt * p22 + 0.5 * q * dt * dt
        s[P22] = p22 + q * dt
    if gap:  # the rotation over the gap is unknown: not integrated
        s[OMEGA], s[OMEGA + 1], s[OMEGA + 2] = gx - s[BIAS], gy - s[BIAS + 1], gz - s[BIAS + 2]
        return
    # tilt: measured "up" (the specific force's direction) x predicted "up" (-r2), in rad,
    # weighted by how close |f| is to g
    ex = ey = ez = 0.0
    an = math.sqrt(fx * fx + fy * fy + fz * fz)
    dev = an - g
    if dev < 0.0:
        dev = -dev
    a_tol = o[A_TOL]
    w = 1.0 - dev / a_tol if dev < a_tol else 0.0
    s[ACCEL_WEIGHT] = w
    if w > 0.0:
        k = -w / an
        ex, ey, ez = k * (fy * r22 - fz * r21), k * (fz * r20 - fx * r22), k * (fx * r21 - fy * r20)
    ka = o[KA]
    cx, cy, cz = ka * ex, ka * ey, ka * ez  # correction rates, rad/s
    km = o[KM]
    if mag_ok and km > 0.0:
        # heading error about the NED vertical, from the field rotated into NED by the estimate
        hn = (1.0 - 2.0 * (qy * qy + qz * qz)) * mx + 2.0 * (qx * qy - qw * qz) * my + 2.0 * (qx * qz + qw * qy) * mz
        he = 2.0 * (qx * qy + qw * qz) * mx + (1.0 - 2.0 * (qx * qx + qz * qz)) * my + 2.0 * (qy * qz - qw * qx) * mz
        if hn != 0.0 or he != 0.0:
            e_psi = o[DECL] - math.atan2(he, hn)
            if not -math.pi <= e_psi < math.pi:
                e_psi = (e_psi + math.pi) % (2.0 * math.pi) - math.pi
            ex += e_psi * r20
            ey += e_psi * r21
            ez += e_psi * r22
            e_psi *= km
            cx += e_psi * r20
            cy += e_psi * r21
            cz += e_psi * r22
    ki = o[KI]
    if ki > 0.0:
        # the error each axis feeds the integral is clipped at ERR_CLIP: a large error (a wrong
        # seed, a tumble) winds the bias up at a bounded rate only
        kb, c, lim = ki * dt, o[ERR_CLIP], o[B_LIM]
        s[BIAS] = min(lim, max(-lim, s[BIAS] - kb * (c if ex > c else -c if ex < -c else ex)))
        s[BIAS + 1] = min(lim, max(-lim, s[BIAS + 1] - kb * (c if ey > c else -c if ey < -c else ey)))
        s[BIAS + 2] = min(lim, max(-lim, s[BIAS + 2] - kb * (c if ez > c else -c if ez < -c else ez)))
    wx, wy, wz = gx - s[BIAS], gy - s[BIAS + 1], gz - s[BIAS + 2]
    s[OMEGA], s[OMEGA + 1], s[OMEGA + 2] = wx, wy, wz
    # q <- q * exp(w dt / 2) to second order, then normalised (|w dt| < 0.35 rad at 35 rad/s)
    s[Q], s[Q + 1], s[Q + 2], s[Q + 3] = quat_step_kernel((qw, qx, qy, qz), 0.5 * dt * (wx + cx), 0.5 * dt * (wy + cy),
                                                          0.5 * dt * (wz + cz))


@njit("int64(float64[::1], float64[::1], int64, int64, boolean, float64, float64, float64, float64, float64, float64,"
      " float64, float64, float64)")
def fallback_imu_sample(s, o, dt_us, gap_us, vertical, gx, gy, gz, ax, ay, az, mx, my, mz):
    """`FallbackEstimator.on_imu`'s checks of an in-order sample dt_us after the state's time, and
    its step: 0 (and nothing changed) when a rate or a specific force is beyond its limit (or
    NaN); else the step of `fallback_imu_step` taken, and SAMPLE_USED, with SAMPLE_GAP when dt_us
    is beyond gap_us (coasted) and SAMPLE_NO_FIELD when the field's norm is outside its range
    (the sample used without it). The signature is explicit: an argument of another type is a
    TypeError at the call, never a compilation (`on_imu` then takes its Python path)."""
    lim, alim = o[GYRO_LIM], o[ACCEL_LIM]
    # comparisons are False for NaN: this one test refuses NaN, inf and out-of-range values
    if not (-lim < gx < lim and -lim < gy < lim and -lim < gz < lim
            and -alim < ax < alim and -alim < ay < alim and -alim < az < alim):
        return 0
    code = SAMPLE_USED
    m2 = mx * mx + my * my + mz * mz
    mag_ok = o[MAG_SQ_MIN] < m2 < o[MAG_SQ_MAX]  # NaN fails too
    if not mag_ok:
        mx = my = mz = 0.0
        code |= SAMPLE_NO_FIELD
    gap = dt_us > gap_us
    if gap:
        code |= SAMPLE_GAP
    fallback_imu_step(s, o, dt_us * 1e-6, gap, vertical, gx, gy, gz, ax, ay, az, mx, my, mz, mag_ok)
    return code
