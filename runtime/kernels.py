"""The nodes' compiled chains (numba): a whole tick of one node in one call, where it is quiet.

`imu_frame` is the simulator node's: its IMU's reading and HIGHRES_IMU frame in one call when
that sample alone is due (`SimNode.publish`).

`ins_imu_datagram` is an estimator core's tick, for an `InsEkf` flown or beside the flown filter,
when the simulator's datagram holds nothing but one HIGHRES_IMU (after the forwarded command,
which an IMU-driven filter does not read) and no slower output is due: the frame's checks and fields (`codec.FrameDecoder`, `wire.imu_sample`),
the filter's checks of the sample (`FilterBase.on_imu`, `EstimatorCore._imu`), the IMU step with
the magnetometer's update (`ins_ekf.imu_step`, as `InsEkf._imu_compiled` calls it, and the
correction of `FilterBase._gated` when every component passes its gate), the 100 Hz values
(`InsEkf.estimate_values`) and the estimate's two frames (`mavlink_bridge.kernels`). Of the
filter it writes only the work arrays `imu_step` writes on the Python path too (the
magnetometer's Jacobian and the update's outputs), which that path writes before it reads them:
it returns the new state, and the caller keeps it (`InsEkf.keep_imu_chain`) only when the kernel
says the tick was quiet. Any other datagram, and any sample that would take
another path there (a check that fails, a gap, a rejected component, a value that is not finite),
returns a code and leaves the tick to the Python path, which then does it as always.
`tests/test_estimator_chain.py` holds the two paths to the same bytes and the same filter.

`seed_imu_datagram` is the same for a `SeedEkf`, which also reads the forwarded command before
the sample (the wrench through the core's motors and mixer, `on_control`'s checks), and steps its
attitude reference. `IMU_CHAINS` names each filter's kernel (by its `IMU_CHAIN`).

`vehicle_sim_datagram` and `vehicle_estimate_datagram` are the vehicle node's reads of its two
quiet datagrams (`VehicleNode.receive_sim`, `receive_estimator`): the simulator's forwarded
command and HIGHRES_IMU, the estimator's LOCAL_POSITION_NED and ATTITUDE, with the checks of
`codec.FrameDecoder`, to what `wire.imu_sample` and the face make of them; anything else, a
code, and the node parses it (`tests/test_vehicle_chain.py`).
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from estimator import kernels as filter_kernels
from estimator.attitude_reference import quat_to_euler_kernel, reference_step, wrap_pi_kernel
from estimator.ins_ekf import imu_step, inject_state
from estimator.seed_ekf import imu_step as seed_imu_step
from mavlink_bridge.kernels import (HIGHRES_IMU_CRC_EXTRA, HIGHRES_IMU_ID, HIGHRES_IMU_LAYOUT, HIGHRES_IMU_LEN,
                                    MAV2_HEADER_LEN, crc_ok, highres_imu_frame, payload_f32, payload_uint,
                                    position_attitude_frames)
from quadmodel.jit import njit
from quadmodel.rotation import euler_to_quat
from sitl.kernels import imu_reading

# Where HIGHRES_IMU's fields are in its payload (mavlink_bridge.kernels.HIGHRES_IMU_LAYOUT, checked
# against the dialect when this module is imported: below)
HIGHRES_IMU_FLOATS_AT = 8
HIGHRES_IMU_UPDATED_AT = 60
# wire's, written here rather than imported: numba freezes a kernel's globals into its cache, which
# is keyed by the kernel modules' sources (quadmodel.jit), and wire is none (the tests hold them equal)
GAUSS_PER_TESLA = 1e4  # wire.GAUSS_PER_TESLA
UPDATED_ACC, UPDATED_GYRO, UPDATED_MAG = 0b111, 0b111 << 3, 0b111 << 6  # wire.IMU_UPDATED_*

# What the kernels return first: QUIET (done; keep the state), else why the Python path must
# take the tick (the vehicle's reads return QUIET, NOT_QUIET or SAMPLE_REFUSED).
QUIET, NOT_QUIET, SAMPLE_REFUSED, OTHER_STEP, NOT_FUSED, NOT_FINITE = 0, 1, 2, 3, 4, 5


@njit
def _frame_end(data, i: int, n: int) -> int:
    """The end of the unsigned MAVLink 2 frame at data[i], or -1 when there is none whole there
    (`codec.FrameDecoder.parse`'s test before it hands the rest to pymavlink)."""
    if data[i] != 253 or i + 12 > n or data[i + 2] != 0:
        return -1
    end = i + 12 + int(data[i + 1])
    return end if end <= n else -1


@njit
def _msgid(data, i: int) -> int:
    return int(data[i + 7]) | int(data[i + 8]) << 8 | int(data[i + 9]) << 16


@njit
def imu_and_command_at(data, skip_a: int, skip_b: int, command_first: bool):
    """Where a quiet simulator datagram's one HIGHRES_IMU and at most one HIL_ACTUATOR_CONTROLS
    are: (imu, imu_end, command), the frames' starts (command -1 without one); imu -1 when the
    datagram holds anything else but frames of the two skipped ids, a frame not whole, unsigned
    and of a right CRC and length, or (command_first) a command after the IMU."""
    n = data.shape[0]
    i = 0
    at = end_imu = hac = -1
    while i < n:
        end = _frame_end(data, i, n)
        if end < 0:
            return -1, -1, -1
        plen = int(data[i + 1])
        msgid = _msgid(data, i)
        if msgid == skip_a or msgid == skip_b:
            i = end
            continue
        if msgid == HIGHRES_IMU_ID and at < 0 and plen <= HIGHRES_IMU_LEN and crc_ok(data, i, end, HIGHRES_IMU_CRC_EXTRA):
            at, end_imu = i, end
        elif (msgid == HAC_ID and hac < 0 and not (command_first and at >= 0) and plen <= HAC_LEN
              and crc_ok(data, i, end, HAC_CRC_EXTRA)):
            hac = i
        else:
            return -1, -1, -1
        i = end
    return at, end_imu, hac


@njit
def imu_frame_at(data, skip_a: int, skip_b: int) -> int:
    """Where the one HIGHRES_IMU of a datagram starts, when the datagram is whole unsigned
    MAVLink 2 frames of that HIGHRES_IMU (its CRC right) and of the two skipped ids, nothing
    else; -1 otherwise."""
    at, _, command = imu_and_command_at(data, skip_a, skip_b, False)
    return at if command < 0 else -1


@njit
def _imu_flags_ok(upd: int) -> bool:
    """wire.imu_sample gives accelerometer, gyro and magnetometer (not NaN) for these flags."""
    return ((upd & UPDATED_ACC) == UPDATED_ACC and (upd & UPDATED_GYRO) == UPDATED_GYRO
            and (upd & UPDATED_MAG) == UPDATED_MAG)


@njit
def _imu_fields(data, p0: int, plen: int, f32, u32):
    """HIGHRES_IMU's accelerometer (m/s^2), gyro (rad/s) and magnetometer (T) as `wire.imu_sample`
    reads them, from the payload at data[p0:] of length plen."""
    f = HIGHRES_IMU_FLOATS_AT
    accel = (payload_f32(data, p0, plen, f, f32, u32), payload_f32(data, p0, plen, f + 4, f32, u32),
             payload_f32(data, p0, plen, f + 8, f32, u32))
    gyro = (payload_f32(data, p0, plen, f + 12, f32, u32), payload_f32(data, p0, plen, f + 16, f32, u32),
            payload_f32(data, p0, plen, f + 20, f32, u32))
    mag = (payload_f32(data, p0, plen, f + 24, f32, u32) / GAUSS_PER_TESLA,
           payload_f32(data, p0, plen, f + 28, f32, u32) / GAUSS_PER_TESLA,
           payload_f32(data, p0, plen, f + 32, f32, u32) / GAUSS_PER_TESLA)
    return accel, gyro, mag


@njit
def checked_sample(data, at: int, limits, book_last_us: int, core_last_us: int, clock_back_us: int,
                   clock_forward_us: int, filter_us: int, f32, u32):
    """The HIGHRES_IMU at data[at:] read and checked as `wire.imu_sample`, `FilterBase.on_imu`
    (in range, NaN is not; in order; a magnetometer reading in range), `EstimatorCore._imu` (no
    jump of the IMU clock) and one prediction step of at most limits[4] s take it: (code, t,
    dt, accel, gyro, mag), code QUIET when it passes, else SAMPLE_REFUSED or OTHER_STEP. limits:
    the gyro's, the accelerometer's and the magnetometer's, the smallest field squared, the
    longest step (`InsEkf.imu_chain`'s first five, `SeedEkf.imu_chain`'s)."""
    plen = int(data[at + 1])
    p0 = at + MAV2_HEADER_LEN
    if not _imu_flags_ok(payload_uint(data, p0, plen, HIGHRES_IMU_UPDATED_AT, 2)):
        return SAMPLE_REFUSED, 0, 0.0, NAN3, NAN3, NAN3
    t_bits = payload_uint(data, p0, plen, 0, 8)
    if t_bits >> 63:  # beyond int64
        return SAMPLE_REFUSED, 0, 0.0, NAN3, NAN3, NAN3
    t = t_bits
    accel, gyro, mag = _imu_fields(data, p0, plen, f32, u32)
    (ax, ay, az), (gx, gy, gz), (mx, my, mz) = accel, gyro, mag
    glim, alim, mlim = limits[0], limits[1], limits[2]
    if not (abs(gx) <= glim and abs(gy) <= glim and abs(gz) <= glim
            and abs(ax) <= alim and abs(ay) <= alim and abs(az) <= alim):
        return SAMPLE_REFUSED, 0, 0.0, NAN3, NAN3, NAN3
    if t <= book_last_us:
        return SAMPLE_REFUSED, 0, 0.0, NAN3, NAN3, NAN3
    if not (abs(mx) <= mlim and abs(my) <= mlim and abs(mz) <= mlim and mx * mx + my * my + mz * mz >= limits[3]):
        return SAMPLE_REFUSED, 0, 0.0, NAN3, NAN3, NAN3
    # the step's check below covers the clock while the core's and the filter's clocks agree, as they do
    if not (-clock_back_us <= t - core_last_us <= clock_forward_us):
        return OTHER_STEP, 0, 0.0, NAN3, NAN3, NAN3
    dt = (t - filter_us) * 1e-6
    if not dt <= limits[4]:  # more than one step
        return OTHER_STEP, 0, 0.0, NAN3, NAN3, NAN3
    return QUIET, t, dt, accel, gyro, mag


@njit
def ins_imu_datagram(data, skip_a, skip_b, core_last_us, clock_back_us, clock_forward_us, book_last_us, filter_us,
                     limits, x, P, gyro_prev, accel_prev, g_ned, f_rows, f_cols, q_rate, mag_ned, H_mag, innovation,
                     mag_var, gate_sq, dx, s_out, nis_out, readings, buf, seq, sysid, compid, f32, u32):
    """One quiet tick of an estimator core running an `InsEkf`: (code, t_us, frames' length, x, P).

    data: the simulator's datagram (uint8); skip_a, skip_b: the ids the node's codec skips;
    core_last_us: the core's last IMU time, and the jumps of the IMU clock it takes
    (`EstimatorCore._imu`); from book_last_us to nis_out, `InsEkf.imu_chain`'s tuple: the IMU
    book's last sample, the filter's time, the limits (gyro, accelerometer, magnetometer, the
    smallest field squared, max_imu_step_s, IMU_GAP_S), then `imu_step`'s arguments (q_rate: the
    process noise per second, `_step_noise`'s); the rest, the outputs and the frame writer's. On QUIET: x and P are the filter's new state,
    readings holds the sample's gyro, accel, mag (T) and the body rates (12 floats), the work
    arrays innovation, s_out and nis_out the magnetometer's record, and buf[:length] the
    estimate's frames (sequence seq, seq + 1). Otherwise nothing of the caller's state changed."""
    at = imu_frame_at(data, skip_a, skip_b)
    if at < 0:
        return NOT_QUIET, 0, 0, x, P
    code, t, dt, accel, gyro, mag = checked_sample(data, at, limits, book_last_us, core_last_us, clock_back_us,
                                                   clock_forward_us, filter_us, f32, u32)
    if code != QUIET:
        return code, 0, 0, x, P
    if dt > limits[5]:  # InsEkf._imu: a gap (IMU_GAP_S), which the Python path bridges
        return OTHER_STEP, 0, 0, x, P
    (ax, ay, az), (gx, gy, gz), (mx, my, mz) = accel, gyro, mag
    x_new, P_new, P_updated, status = imu_step(x, P, gyro_prev, gyro, accel_prev, accel, dt, g_ned, f_rows, f_cols,
                                               q_rate * dt, mag, mag_ned, H_mag, innovation, mag_var, gate_sq, dx,
                                               s_out, nis_out)
    if status != filter_kernels.OK:  # gated or a numerical failure: FilterBase._gated's other branches
        return NOT_FUSED, 0, 0, x, P
    # InsEkf._stepped's body rates, from the predicted biases; then the correction (InsEkf._correct)
    p, q, r = gx - x_new[10], gy - x_new[11], gz - x_new[12]
    inject_state(x_new, dx)
    q0, q1, q2, q3 = x_new[0], x_new[1], x_new[2], x_new[3]
    vn, ve, vd, pn, pe, pd = x_new[4], x_new[5], x_new[6], x_new[7], x_new[8], x_new[9]
    phi, theta, psi = quat_to_euler_kernel((q0, q1, q2, q3))
    # EstimatorCore.datagram's check, its sum in the same order
    total = 0.0
    for v in (pn, pe, pd, vn, ve, vd, phi, theta, psi, q0, q1, q2, q3, p, q, r):
        total += v
    if not math.isfinite(total):
        return NOT_FINITE, 0, 0, x, P
    n = position_attitude_frames(buf, seq, sysid, compid, (t // 1000) & 0xFFFFFFFF, pn, pe, pd, vn, ve, vd,
                                 phi, theta, psi, p, q, r, f32, u32)
    if n < 0:  # beyond float32: the Python path raises struct's error
        return NOT_FINITE, 0, 0, x, P
    readings[0], readings[1], readings[2], readings[3], readings[4], readings[5] = gx, gy, gz, ax, ay, az
    readings[6], readings[7], readings[8], readings[9], readings[10], readings[11] = mx, my, mz, p, q, r
    return QUIET, t, n, x_new, P_updated


# `seed_imu_datagram`'s limits (SeedEkf.imu_chain's array) by index
(SEED_GYRO_LIM, SEED_ACCEL_LIM, SEED_MAG_LIM, SEED_MAG_MIN_SQ, SEED_MAX_STEP_S, SEED_THRUST_LIM, SEED_TORQUE_LIM,
 SEED_LAG_S, SEED_WEIGHT_N, SEED_GROUND_CONTACT, SEED_GROUND_MARGIN_M, SEED_Q_DT) = range(12)
HAC_CONTROLS_AT, HAC_MODE_AT = 16, 80  # HIL_ACTUATOR_CONTROLS: controls[16] (float32), mode (uint8)
MODE_FLAG_SAFETY_ARMED = 128  # mavlink.MAV_MODE_FLAG_SAFETY_ARMED (wire.armed_commands)
euler_to_quat_kernel = njit(euler_to_quat)


@njit
def seed_values(mu):
    """`SeedEkf._snapshot`'s 16 values of the state mu, the same operations in the same order."""
    phi, theta, psi = mu[0], mu[1], mu[2]
    u, v, w = mu[6], mu[7], mu[8]
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    sps, cps = math.sin(psi), math.cos(psi)
    a1, a2 = cph * v - sph * w, sph * v + cph * w
    b0, b2 = cth * u + sth * a2, -sth * u + cth * a2
    vn, ve = cps * b0 - sps * a1, sps * b0 + cps * a1
    q0, q1, q2, q3 = euler_to_quat_kernel(phi, theta, psi)
    return (mu[9], mu[10], mu[11], vn, ve, b2, phi, theta, psi, q0, q1, q2, q3, mu[3], mu[4], mu[5])


@njit
def seed_imu_datagram(data, skip_a, skip_b, core_last_us, clock_back_us, clock_forward_us, mixer_rows,
                      rotor_speed_max, two, control_last_us, book_last_us, filter_us, limits, mu, P, u, u_applied,
                      model, g_index, q_rate, q_step, ref_q, ref_bias, ref_params, H, meas_var, gate_sq, mean,
                      innovation, dx, s_out, nis_out, ints, readings, buf, seq, sysid, compid, f32, u32):
    """One quiet tick of a core running a `SeedEkf`: (code, t_us, frames' length, mu, P), as
    `ins_imu_datagram` is for an `InsEkf`.

    data: the simulator's datagram (uint8): at most one HIL_ACTUATOR_CONTROLS (the command the
    simulator flew, which the seed filter takes as its input) before one HIGHRES_IMU, frames of
    the two skipped ids, nothing else. The command's way to the filter (`EstimatorCore._control`:
    `wire.motor_commands`, `commanded_wrench` through the core's mixer_rows and rotor_speed_max,
    the square as `** two`, `FilterBase.on_control`'s checks); the sample's (`FilterBase.on_imu`'s
    checks, `EstimatorCore._imu`'s clock, one prediction step of `SeedEkf._imu`); the attitude
    reference's step (`reference_step`), `SeedEkf._input`, `imu_step` and `_gated`'s correction
    when every component passes; `EstimatorCore.datagram`'s check and frames. From
    control_last_us to ints, `SeedEkf.imu_chain`'s tuple; ints (int64, 1) and readings
    (float64, 32) take what the caller keeps (`SeedEkf.keep_imu_chain`): ints[0] the command's
    time (-1 without one); readings the gyro, accel, mag (T), the reference's Euler angles and the
    rates (its observation), its quaternion and bias, the input u and the lagged one, dt. On
    QUIET mu and P are the filter's new state; otherwise nothing of the caller's state changed
    but the work arrays."""
    at, _, hac = imu_and_command_at(data, skip_a, skip_b, True)
    if at < 0:
        return NOT_QUIET, 0, 0, mean, P
    # the command (fed before the sample, as it comes first): the wrench it asks for, its checks
    u0, u1, u2, u3 = u[0], u[1], u[2], u[3]
    t_control = -1
    if hac >= 0:
        p0, plen = hac + MAV2_HEADER_LEN, int(data[hac + 1])
        bits = payload_uint(data, p0, plen, 0, 8)
        if bits >> 63:  # beyond int64
            return SAMPLE_REFUSED, 0, 0, mean, P
        t_control = bits
        armed = payload_uint(data, p0, plen, HAC_MODE_AT, 1) & MODE_FLAG_SAFETY_ARMED
        sq = np.empty(4)
        for k in range(4):
            c = payload_f32(data, p0, plen, HAC_CONTROLS_AT + 4 * k, f32, u32) if armed else 0.0
            sq[k] = (min(1.0, max(0.0, c)) * rotor_speed_max) ** two if c == c else math.nan
        r = mixer_rows
        u0 = r[0, 0] * sq[0] + r[0, 1] * sq[1] + r[0, 2] * sq[2] + r[0, 3] * sq[3]
        u1 = r[1, 0] * sq[0] + r[1, 1] * sq[1] + r[1, 2] * sq[2] + r[1, 3] * sq[3]
        u2 = r[2, 0] * sq[0] + r[2, 1] * sq[1] + r[2, 2] * sq[2] + r[2, 3] * sq[3]
        u3 = r[3, 0] * sq[0] + r[3, 1] * sq[1] + r[3, 2] * sq[2] + r[3, 3] * sq[3]
        tlim, qlim = limits[SEED_THRUST_LIM], limits[SEED_TORQUE_LIM]
        if not (0.0 <= u0 <= tlim and abs(u1) <= qlim and abs(u2) <= qlim and abs(u3) <= qlim):
            return SAMPLE_REFUSED, 0, 0, mean, P
        if t_control < control_last_us:
            return SAMPLE_REFUSED, 0, 0, mean, P
    # the sample, as ins_imu_datagram reads and checks it (one step: SeedEkf._imu_steps)
    code, t, dt, accel, gyro, mag = checked_sample(data, at, limits, book_last_us, core_last_us, clock_back_us,
                                                   clock_forward_us, filter_us, f32, u32)
    if code != QUIET:
        return code, 0, 0, mean, P
    (ax, ay, az), (gx, gy, gz), (mx, my, mz) = accel, gyro, mag
    # ComplementaryAttitude.update, then SeedEkf._input
    qw, qx, qy, qz, b0, b1, b2, phi, theta, psi = reference_step(
        (ref_q[0], ref_q[1], ref_q[2], ref_q[3]), (ref_bias[0], ref_bias[1], ref_bias[2]), dt, gyro, accel, mag, True,
        ref_params[0], ref_params[1], ref_params[2], ref_params[3], ref_params[4])
    lag = limits[SEED_LAG_S]
    if lag > 0.0:
        a = 1.0 - math.exp(-dt / lag)
        v0, v1, v2, v3 = u_applied[0], u_applied[1], u_applied[2], u_applied[3]
        w0, w1, w2, w3 = v0 + (u0 - v0) * a, v1 + (u1 - v1) * a, v2 + (u2 - v2) * a, v3 + (u3 - v3) * a
    else:
        w0, w1, w2, w3 = u0, u1, u2, u3
    f_t, tx, ty, tz = w0, w1, w2, w3
    if f_t < limits[SEED_WEIGHT_N] and limits[SEED_GROUND_CONTACT] != 0.0 and mu[11] > -limits[SEED_GROUND_MARGIN_M]:
        f_t, tx, ty, tz = limits[SEED_WEIGHT_N], 0.0, 0.0, 0.0
    step_noise = q_step if dt == limits[SEED_Q_DT] else q_rate * dt
    p, q, r_ = gx - b0, gy - b1, gz - b2
    P_pred, finite, P_updated, status = seed_imu_step(
        mu, f_t, tx, ty, tz, dt, model[0], model[1], model[2], model[3], model[4], g_index, P, step_noise,
        (phi, theta, psi, p, q, r_), H, meas_var, gate_sq, mean, innovation, dx, s_out, nis_out)
    if not finite:  # counted on the Python path
        return NOT_FINITE, 0, 0, mean, P
    if status != filter_kernels.OK:
        return NOT_FUSED, 0, 0, mean, P
    # SeedEkf._correct of the predicted mean
    mu_new = np.empty(12)
    for k in range(12):
        mu_new[k] = mean[k] + dx[k]
    if not -math.pi <= mu_new[2] < math.pi:
        mu_new[2] = wrap_pi_kernel(mu_new[2])
    v = seed_values(mu_new)
    total = 0.0
    for x in v:
        total += x
    if not math.isfinite(total):
        return NOT_FINITE, 0, 0, mean, P
    n = position_attitude_frames(buf, seq, sysid, compid, (t // 1000) & 0xFFFFFFFF, v[0], v[1], v[2], v[3], v[4],
                                 v[5], v[6], v[7], v[8], v[13], v[14], v[15], f32, u32)
    if n < 0:
        return NOT_FINITE, 0, 0, mean, P
    ints[0] = t_control
    readings[0], readings[1], readings[2], readings[3], readings[4], readings[5] = gx, gy, gz, ax, ay, az
    readings[6], readings[7], readings[8] = mx, my, mz
    readings[9], readings[10], readings[11], readings[12], readings[13], readings[14] = phi, theta, psi, p, q, r_
    readings[15], readings[16], readings[17], readings[18] = qw, qx, qy, qz
    readings[19], readings[20], readings[21] = b0, b1, b2
    readings[22], readings[23], readings[24], readings[25] = u0, u1, u2, u3
    readings[26], readings[27], readings[28], readings[29] = w0, w1, w2, w3
    readings[30] = dt
    return QUIET, t, n, mu_new, P_updated


# The vehicle node's two inputs (below): ids, CRC extras and payload lengths, checked against the
# dialect when this module is imported
HAC_ID, HAC_CRC_EXTRA, HAC_LEN = 93, 47, 81  # HIL_ACTUATOR_CONTROLS: time_usec, flags (uint64), 16 float32, mode
LPN_ID, LPN_CRC_EXTRA = 32, 185  # LOCAL_POSITION_NED: time_boot_ms (uint32), x y z vx vy vz (float32)
ATTITUDE_ID, ATTITUDE_CRC_EXTRA = 30, 39  # ATTITUDE: time_boot_ms, roll pitch yaw rollspeed pitchspeed yawspeed
SIX_FLOATS_LEN = 28
HIGHRES_IMU_TEMPERATURE_AT = 56
UPDATED_TEMPERATURE = 1 << 12  # wire.IMU_UPDATED_TEMPERATURE
KELVIN_OFFSET = 273.15  # wire.KELVIN_OFFSET
NAN3 = (math.nan, math.nan, math.nan)


@njit
def vehicle_sim_datagram(data, skip_a, skip_b, f32, u32):
    """The vehicle node's read of a quiet simulator datagram: one HIGHRES_IMU with accelerometer,
    gyro and magnetometer flagged, at most one HIL_ACTUATOR_CONTROLS (the command the simulator
    flew over the last tick), frames of the two skipped ids (truth), nothing else, every frame
    whole, unsigned and of a right CRC and length. Returns (code, time_us, stamp_us, at, end,
    gyro, accel, mag, temperature_k): QUIET with the IMU's sample as `wire.imu_sample` makes it
    (its frame at data[at:end]) and the command's time_usec (-1 without one); otherwise NOT_QUIET
    (another datagram, or a command's time beyond int64) or SAMPLE_REFUSED (a sample
    `wire.imu_sample` would make NaN, or an IMU clock beyond int64), and the caller parses the
    datagram as always."""
    at, end_imu, hac = imu_and_command_at(data, skip_a, skip_b, False)
    if at < 0:
        return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
    stamp = -1
    if hac >= 0:
        bits = payload_uint(data, hac + MAV2_HEADER_LEN, int(data[hac + 1]), 0, 8)
        if bits >> 63:  # beyond int64
            return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
        stamp = bits
    plen = int(data[at + 1])
    p0 = at + MAV2_HEADER_LEN
    upd = payload_uint(data, p0, plen, HIGHRES_IMU_UPDATED_AT, 2)
    t_bits = payload_uint(data, p0, plen, 0, 8)
    if not _imu_flags_ok(upd) or t_bits >> 63:
        return SAMPLE_REFUSED, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
    accel, gyro, mag = _imu_fields(data, p0, plen, f32, u32)
    temperature = math.nan
    if upd & UPDATED_TEMPERATURE:
        temperature = payload_f32(data, p0, plen, HIGHRES_IMU_TEMPERATURE_AT, f32, u32) + KELVIN_OFFSET
    return QUIET, t_bits, stamp, at, end_imu, gyro, accel, mag, temperature


@njit
def _six_floats_at(data, i: int, f32, u32):
    p0, plen = i + MAV2_HEADER_LEN, int(data[i + 1])
    return ((payload_f32(data, p0, plen, 4, f32, u32), payload_f32(data, p0, plen, 8, f32, u32),
             payload_f32(data, p0, plen, 12, f32, u32)),
            (payload_f32(data, p0, plen, 16, f32, u32), payload_f32(data, p0, plen, 20, f32, u32),
             payload_f32(data, p0, plen, 24, f32, u32)))


@njit
def vehicle_estimate_datagram(data, skip_a, skip_b, f32, u32):
    """The vehicle node's read of a quiet estimator datagram: a LOCAL_POSITION_NED, then an
    ATTITUDE of the same time_boot_ms, frames of the two skipped ids, nothing else, every frame
    whole, unsigned and of a right CRC and length. Returns (code, time_boot_ms, p_ned, v_ned,
    euler, omega_body): QUIET with the fields of `mavlink_bridge.vehicle`'s Estimate; otherwise
    NOT_QUIET, and the caller parses the datagram as always."""
    n = data.shape[0]
    i = 0
    lpn = att = -1
    while i < n:
        end = _frame_end(data, i, n)
        if end < 0:
            return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
        plen = int(data[i + 1])
        msgid = _msgid(data, i)
        if msgid == skip_a or msgid == skip_b:
            i = end
            continue
        if msgid == LPN_ID and lpn < 0 and plen <= SIX_FLOATS_LEN and crc_ok(data, i, end, LPN_CRC_EXTRA):
            lpn = i
        elif (msgid == ATTITUDE_ID and lpn >= 0 and att < 0 and plen <= SIX_FLOATS_LEN
              and crc_ok(data, i, end, ATTITUDE_CRC_EXTRA)):
            att = i
        else:
            return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
        i = end
    if att < 0:
        return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
    ms = payload_uint(data, lpn + MAV2_HEADER_LEN, int(data[lpn + 1]), 0, 4)
    if ms != payload_uint(data, att + MAV2_HEADER_LEN, int(data[att + 1]), 0, 4):
        return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
    p_ned, v_ned = _six_floats_at(data, lpn, f32, u32)
    euler, omega = _six_floats_at(data, att, f32, u32)
    return QUIET, ms, p_ned, v_ned, euler, omega


HIGHRES_IMU_FIELDS = ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
                      "abs_pressure", "diff_pressure", "pressure_alt", "temperature", "fields_updated", "id")


@njit
def imu_frame(x, omega, mix, c, contact, gust, noise, walk, bias, sigmas, mag_ned, force, out, time_us,
              temperature_c, fields_updated, buf, seq, sysid, compid, f32, u32) -> int:
    """The simulator node's quiet tick (its IMU's sample alone is due): the IMU's reading of the
    plant (`sitl.kernels.imu_reading`, as `Imu.reading` calls it: the plant's arrays, then
    `Imu.reading_inputs`) and its HIGHRES_IMU frame (`wire.highres_imu_fields`' values, the
    magnetometer in gauss) at buf[0:], in one call: the frame's length, or -1 when a value does
    not fit float32 (the reading is taken either way, as it is on the Python path)."""
    imu_reading(x, omega, gust, mix, c, contact, noise, walk, bias, sigmas, mag_ned, force, out)
    return highres_imu_frame(buf, seq, sysid, compid, time_us, out[3], out[4], out[5], out[0], out[1], out[2],
                             out[6] * GAUSS_PER_TESLA, out[7] * GAUSS_PER_TESLA, out[8] * GAUSS_PER_TESLA,
                             temperature_c, fields_updated, f32, u32)


def highres_imu_layout_ok(msg_class) -> bool:
    """The dialect's HIGHRES_IMU is the one the kernel reads (its id, CRC extra, wire order and types)."""
    return (msg_class.id, msg_class.crc_extra, msg_class.unpacker.format.lstrip("<"),
            tuple(msg_class.ordered_fieldnames)) == (HIGHRES_IMU_ID, HIGHRES_IMU_CRC_EXTRA, HIGHRES_IMU_LAYOUT,
                                                      HIGHRES_IMU_FIELDS)


def vehicle_layouts_ok(hac, lpn, att) -> bool:
    """The dialect's HIL_ACTUATOR_CONTROLS, LOCAL_POSITION_NED and ATTITUDE message classes are the
    ones the vehicle's kernels read (ids, CRC extras, lengths, and the fields they read where
    they read them)."""
    return ((hac.id, hac.crc_extra, hac.unpacker.size, hac.unpacker.format.lstrip("<")[0], hac.ordered_fieldnames[0])
            == (HAC_ID, HAC_CRC_EXTRA, HAC_LEN, "Q", "time_usec")
            and (lpn.id, lpn.crc_extra, lpn.unpacker.format.lstrip("<"), tuple(lpn.ordered_fieldnames))
            == (LPN_ID, LPN_CRC_EXTRA, "Iffffff", ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"))
            and (att.id, att.crc_extra, att.unpacker.format.lstrip("<"), tuple(att.ordered_fieldnames))
            == (ATTITUDE_ID, ATTITUDE_CRC_EXTRA, "Iffffff",
                ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")))


if not vehicle_layouts_ok(mavlink.MAVLink_hil_actuator_controls_message, mavlink.MAVLink_local_position_ned_message,
                         mavlink.MAVLink_attitude_message):
    raise ImportError("HIL_ACTUATOR_CONTROLS, LOCAL_POSITION_NED or ATTITUDE changed in the dialect; "
                      "runtime.kernels' vehicle_sim_datagram and vehicle_estimate_datagram read the old ones")
_hac = mavlink.MAVLink_hil_actuator_controls_message
if (_hac.unpacker.format.lstrip("<"), tuple(_hac.ordered_fieldnames)) != ("QQ16fB", ("time_usec", "flags", "controls",
                                                                                   "mode")):
    raise ImportError("HIL_ACTUATOR_CONTROLS changed in the dialect; runtime.kernels.seed_imu_datagram reads its "
                      f"controls at byte {HAC_CONTROLS_AT} and its mode at byte {HAC_MODE_AT}")
if not highres_imu_layout_ok(mavlink.MAVLink_highres_imu_message):
    raise ImportError(f"HIGHRES_IMU changed in the dialect; runtime.kernels reads and writes {HIGHRES_IMU_FIELDS} "
                      f"as {HIGHRES_IMU_LAYOUT}, id {HIGHRES_IMU_ID}, CRC extra {HIGHRES_IMU_CRC_EXTRA}")


def warm_up() -> None:
    """Load (or compile, the first time) the nodes' kernels for the types of their calls (the
    fallback attitude's is `quadmodel.jit.warm_up`'s, part "vehicle"):
    `quadsitl fly` and `quadsitl run` call this before they start the processes, so that a first
    run compiles once, there (each node loads its own again when it is made)."""
    import estimator
    from runtime.estimator_node import EstimatorNode

    # the flown filter's warm_up_chain and the one beside it: the ins and the seed filter's chains
    EstimatorNode(lambda **kw: estimator.make("ins", **kw), also=(lambda **kw: estimator.make("seed", **kw),))
    warm_up_imu_frame()
    warm_up_vehicle()


def warm_up_vehicle() -> None:
    """The vehicle node's two reads loaded (or compiled) for the types of its calls, on an empty
    datagram: `VehicleNode` does this when it is made."""
    import numpy as np
    f32 = np.zeros(1, dtype=np.float32)
    empty = np.frombuffer(b"", np.uint8)  # read-only, as the node's datagrams are: numba types it apart
    vehicle_sim_datagram(empty, 0, 0, f32, f32.view(np.uint32))
    vehicle_estimate_datagram(empty, 0, 0, f32, f32.view(np.uint32))


_warm = set()


def warm_up_imu_frame() -> None:
    """imu_frame loaded (or compiled) for the types of `SimNode`'s calls, on a throwaway plant and
    IMU, once per process: a simulator node does this when it is made."""
    if "imu_frame" in _warm:
        return
    import numpy as np

    from sitl.plant import Plant, hovering
    from sitl.sensors import Imu, ImuConfig
    plant = Plant(state=hovering(-10.0, 900.0))
    imu = Imu(ImuConfig(), np.random.default_rng(0), np.random.default_rng(1))
    f32 = np.zeros(1, dtype=np.float32)
    imu_frame(*plant.arrays, *imu.reading_inputs((0.0, 0.0, 0.0)), 10_000, 25.0, 0, np.zeros(80, dtype=np.uint8), 0, 1,
              25, f32, f32.view(np.uint32))
    _warm.add("imu_frame")


# The chains of the built-in filters by their IMU_CHAIN name: (kernel, whether it takes the
# forwarded commands through the core's mixer; `EstimatorCore.chain_datagram`)
IMU_CHAINS = {"ins": (ins_imu_datagram, False), "seed": (seed_imu_datagram, True)}
