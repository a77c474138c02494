"""The nodes' compiled chains (numba): a whole tick of one node in one call, where it is quiet.

`imu_frame` is the simulator node's: its IMU's reading and HIGHRES_IMU frame in one call when
that sample alone is due (`SimNode.publish`).

`ins_imu_datagram` is the estimator node's tick when the simulator's datagram holds nothing but
one HIGHRES_IMU (after the forwarded command, which an IMU-driven filter does not read) and no
slower output is due: the frame's checks and fields (`codec.FrameDecoder`, `wire.imu_sample`),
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

`vehicle_sim_datagram` and `vehicle_estimate_datagram` are the vehicle node's reads of its two
quiet datagrams (`VehicleNode.receive_sim`, `receive_estimator`): the simulator's forwarded
command and HIGHRES_IMU, the estimator's LOCAL_POSITION_NED and ATTITUDE, with the checks of
`codec.FrameDecoder`, to what `wire.imu_sample` and the face make of them; anything else, a
code, and the node parses it (`tests/test_vehicle_chain.py`).
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from estimator import kernels as filter_kernels
from estimator.attitude_reference import quat_to_euler_kernel
from estimator.ins_ekf import imu_step, inject_state
from mavlink_bridge.kernels import (HIGHRES_IMU_CRC_EXTRA, HIGHRES_IMU_ID, HIGHRES_IMU_LAYOUT, HIGHRES_IMU_LEN,
                                    MAV2_HEADER_LEN, frame_crc, highres_imu_frame, position_attitude_frames)
from quadmodel.jit import njit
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
def _payload_uint(data, p0: int, plen: int, offset: int, size: int) -> int:
    """A little-endian unsigned field of a payload whose trailing zeros may have been trimmed."""
    v = 0
    for k in range(size):
        if offset + k < plen:
            v |= int(data[p0 + offset + k]) << (8 * k)
    return v


@njit
def _payload_f32(data, p0: int, plen: int, offset: int, f32, u32) -> float:
    u32[0] = _payload_uint(data, p0, plen, offset, 4)
    return float(f32[0])


@njit
def _frame_end(data, i: int, n: int) -> int:
    """The end of the unsigned MAVLink 2 frame at data[i], or -1 when there is none whole there
    (`codec.FrameDecoder.parse`'s test before it hands the rest to pymavlink)."""
    if data[i] != 253 or i + 12 > n or data[i + 2] != 0:
        return -1
    end = i + 12 + int(data[i + 1])
    return end if end <= n else -1


@njit
def _crc_ok(data, i: int, end: int, crc_extra: int) -> bool:
    return frame_crc(data, i + 1, end - 2, crc_extra) == (int(data[end - 2]) | int(data[end - 1]) << 8)


@njit
def _msgid(data, i: int) -> int:
    return int(data[i + 7]) | int(data[i + 8]) << 8 | int(data[i + 9]) << 16


@njit
def imu_frame_at(data, skip_a: int, skip_b: int) -> int:
    """Where the one HIGHRES_IMU of a datagram starts, when the datagram is whole unsigned
    MAVLink 2 frames of that HIGHRES_IMU (its CRC right) and of the two skipped ids, nothing
    else; -1 otherwise."""
    n = data.shape[0]
    i = 0
    at = -1
    while i < n:
        end = _frame_end(data, i, n)
        if end < 0:
            return -1
        msgid = _msgid(data, i)
        if msgid != skip_a and msgid != skip_b:
            if (msgid != HIGHRES_IMU_ID or at >= 0 or int(data[i + 1]) > HIGHRES_IMU_LEN
                    or not _crc_ok(data, i, end, HIGHRES_IMU_CRC_EXTRA)):
                return -1
            at = i
        i = end
    return at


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
    accel = (_payload_f32(data, p0, plen, f, f32, u32), _payload_f32(data, p0, plen, f + 4, f32, u32),
             _payload_f32(data, p0, plen, f + 8, f32, u32))
    gyro = (_payload_f32(data, p0, plen, f + 12, f32, u32), _payload_f32(data, p0, plen, f + 16, f32, u32),
            _payload_f32(data, p0, plen, f + 20, f32, u32))
    mag = (_payload_f32(data, p0, plen, f + 24, f32, u32) / GAUSS_PER_TESLA,
           _payload_f32(data, p0, plen, f + 28, f32, u32) / GAUSS_PER_TESLA,
           _payload_f32(data, p0, plen, f + 32, f32, u32) / GAUSS_PER_TESLA)
    return accel, gyro, mag


@njit
def ins_imu_datagram(data, skip_a, skip_b, core_last_us, clock_back_us, clock_forward_us, book_last_us, filter_us,
                     limits, x, P, gyro_prev, accel_prev, g_ned, f_rows, f_cols, q_rate, mag_ned, H_mag, innovation,
                     mag_var, gate_sq, dx, s_out, nis_out, readings, buf, seq, sysid, compid, f32, u32):
    """One quiet tick of the estimator node flying an `InsEkf`: (code, t_us, frames' length, x, P).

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
    plen = int(data[at + 1])
    p0 = at + MAV2_HEADER_LEN
    if not _imu_flags_ok(_payload_uint(data, p0, plen, HIGHRES_IMU_UPDATED_AT, 2)):
        return SAMPLE_REFUSED, 0, 0, x, P
    t_bits = _payload_uint(data, p0, plen, 0, 8)
    if t_bits >> 63:  # beyond int64
        return SAMPLE_REFUSED, 0, 0, x, P
    t = t_bits
    accel, gyro, mag = _imu_fields(data, p0, plen, f32, u32)
    (ax, ay, az), (gx, gy, gz), (mx, my, mz) = accel, gyro, mag
    # FilterBase.on_imu: in range (NaN is not), in order, a magnetometer reading in range
    glim, alim, mlim, mmin_sq, max_step_s, gap_s = limits[0], limits[1], limits[2], limits[3], limits[4], limits[5]
    if not (abs(gx) <= glim and abs(gy) <= glim and abs(gz) <= glim
            and abs(ax) <= alim and abs(ay) <= alim and abs(az) <= alim):
        return SAMPLE_REFUSED, 0, 0, x, P
    if t <= book_last_us:
        return SAMPLE_REFUSED, 0, 0, x, P
    if not (abs(mx) <= mlim and abs(my) <= mlim and abs(mz) <= mlim and mx * mx + my * my + mz * mz >= mmin_sq):
        return SAMPLE_REFUSED, 0, 0, x, P
    # EstimatorCore._imu: no jump of the IMU clock (the step's check below covers it while the
    # core's and the filter's clocks agree, as they do); InsEkf._imu: one step, no gap
    if not (-clock_back_us <= t - core_last_us <= clock_forward_us):
        return OTHER_STEP, 0, 0, x, P
    dt = (t - filter_us) * 1e-6
    if not (dt <= max_step_s and not dt > gap_s):
        return OTHER_STEP, 0, 0, x, P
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
    n = data.shape[0]
    i = 0
    at = end_imu = -1
    stamp = -1
    while i < n:
        end = _frame_end(data, i, n)
        if end < 0:
            return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
        plen = int(data[i + 1])
        msgid = _msgid(data, i)
        if msgid == skip_a or msgid == skip_b:
            i = end
            continue
        if msgid == HIGHRES_IMU_ID and at < 0 and plen <= HIGHRES_IMU_LEN and _crc_ok(data, i, end, HIGHRES_IMU_CRC_EXTRA):
            at, end_imu = i, end
        elif msgid == HAC_ID and stamp < 0 and plen <= HAC_LEN and _crc_ok(data, i, end, HAC_CRC_EXTRA):
            bits = _payload_uint(data, i + MAV2_HEADER_LEN, plen, 0, 8)
            if bits >> 63:  # beyond int64
                return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
            stamp = bits
        else:
            return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
        i = end
    if at < 0:
        return NOT_QUIET, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
    plen = int(data[at + 1])
    p0 = at + MAV2_HEADER_LEN
    upd = _payload_uint(data, p0, plen, HIGHRES_IMU_UPDATED_AT, 2)
    t_bits = _payload_uint(data, p0, plen, 0, 8)
    if not _imu_flags_ok(upd) or t_bits >> 63:
        return SAMPLE_REFUSED, 0, 0, 0, 0, NAN3, NAN3, NAN3, math.nan
    accel, gyro, mag = _imu_fields(data, p0, plen, f32, u32)
    temperature = math.nan
    if upd & UPDATED_TEMPERATURE:
        temperature = _payload_f32(data, p0, plen, HIGHRES_IMU_TEMPERATURE_AT, f32, u32) + KELVIN_OFFSET
    return QUIET, t_bits, stamp, at, end_imu, gyro, accel, mag, temperature


@njit
def _six_floats_at(data, i: int, f32, u32):
    p0, plen = i + MAV2_HEADER_LEN, int(data[i + 1])
    return ((_payload_f32(data, p0, plen, 4, f32, u32), _payload_f32(data, p0, plen, 8, f32, u32),
             _payload_f32(data, p0, plen, 12, f32, u32)),
            (_payload_f32(data, p0, plen, 16, f32, u32), _payload_f32(data, p0, plen, 20, f32, u32),
             _payload_f32(data, p0, plen, 24, f32, u32)))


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
        if msgid == LPN_ID and lpn < 0 and plen <= SIX_FLOATS_LEN and _crc_ok(data, i, end, LPN_CRC_EXTRA):
            lpn = i
        elif (msgid == ATTITUDE_ID and lpn >= 0 and att < 0 and plen <= SIX_FLOATS_LEN
              and _crc_ok(data, i, end, ATTITUDE_CRC_EXTRA)):
            att = i
        else:
            return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
        i = end
    if att < 0:
        return NOT_QUIET, 0, NAN3, NAN3, NAN3, NAN3
    ms = _payload_uint(data, lpn + MAV2_HEADER_LEN, int(data[lpn + 1]), 0, 4)
    if ms != _payload_uint(data, att + MAV2_HEADER_LEN, int(data[att + 1]), 0, 4):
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

    EstimatorNode(lambda **kw: estimator.make("ins", **kw))  # its warm_up_chain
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
