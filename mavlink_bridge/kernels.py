"""The wire's compiled parts (numba): the tlog's split, and the per-tick frames written.

`tlog.TlogBuffer` keeps each datagram of an in-process flight as it comes and splits them all
here at the end, in one pass: the records `TlogWriter.write_datagram` would have written one
datagram at a time (an 8-byte big-endian stamp, then one frame; a malformed tail of a datagram
as one record), for a fraction of the Python per datagram.

`codec.pack_hil_actuator_controls` and `codec.pack_position_attitude` have the frames of every
tick written here (the writers below), to pymavlink's bytes.
"""
from __future__ import annotations

import math

from quadmodel.jit import njit


@njit
def _frame_size(data, i: int, end: int) -> int:
    """The size of the record that starts at data[i] in a datagram ending at end: its frame's
    length (MAVLink 2: 12 + payload, 13 more when signed; MAVLink 1: 8 + payload), or the rest of
    the datagram when no whole frame starts there (`codec.frame_length` and `write_datagram`)."""
    size = 0
    if end - i >= 8:
        marker = data[i]
        plen = int(data[i + 1])  # as an int: uint8 arithmetic would wrap when run as Python
        if marker == 0xFD:
            size = 12 + plen + (13 if data[i + 2] & 1 else 0)
        elif marker == 0xFE:
            size = 8 + plen
    if size == 0 or i + size > end:
        size = end - i
    return size


@njit
def count_records(data, ends) -> int:
    """How many records the datagrams make: data holds them one after another, datagram k
    ending at ends[k] (the first starts at 0)."""
    n, start = 0, 0
    for k in range(ends.shape[0]):
        end = ends[k]
        i = start
        while i < end:
            i += _frame_size(data, i, end)
            n += 1
        start = end
    return n


@njit
def split_records(data, ends, stamps, out) -> None:
    """The records of the datagrams into out (len(data) + 8 bytes per record, `count_records`):
    each frame of datagram k, in order, after the big-endian 8-byte stamps[k] (int64 holding
    the bits of the unsigned stamp: each byte is masked out of the shifted value)."""
    o, start = 0, 0
    for k in range(ends.shape[0]):
        end = ends[k]
        stamp = stamps[k]
        i = start
        while i < end:
            size = _frame_size(data, i, end)
            for b in range(8):
                out[o + b] = (stamp >> (56 - 8 * b)) & 0xFF
            o += 8
            out[o:o + size] = data[i:i + size]
            o += size
            i += size
        start = end


# --- the per-tick frames, written here (the vehicle's command, the estimate) --------------------------
# MAVLink 2, unsigned: marker 0xFD, payload length, incompat and compat flags, sequence, system,
# component, message id (3 bytes, little-endian), the payload (little-endian fields in wire order,
# trailing zero bytes trimmed down to one), then CRC-16/MCRF4XX of everything after the marker and
# of the type's CRC extra. Each writer returns the frame's length, or -1 when a finite value does
# not fit a float32 field (struct refuses those, and the caller refuses them as struct does).
MAV2_HEADER_LEN = 10  # codec's _MAV2_HEADER_LEN, a constant of this module for the compiled code
F32_OVERFLOW = 3.4028235677973366e38  # halfway from float32's largest to 2^128: from here a float rounds to inf


@njit
def _crc_byte(crc: int, byte: int) -> int:
    """MAVLink's CRC (CRC-16/MCRF4XX, pymavlink's x25crc) continued by one byte."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@njit
def crc_accumulate(buf, start: int, end: int, crc: int) -> int:
    """MAVLink's CRC of buf[start:end], continued from crc."""
    for i in range(start, end):
        crc = _crc_byte(crc, int(buf[i]))  # an int: uint8 arithmetic would wrap when run as Python
    return crc


@njit
def frame_crc(buf, start: int, end: int, crc_extra: int) -> int:
    """The CRC of the MAVLink 2 frame whose marker is at buf[start - 1] and whose CRC starts at
    buf[end]: of buf[start:end], then of the type's CRC extra."""
    return _crc_byte(crc_accumulate(buf, start, end, 0xFFFF), crc_extra)


@njit
def _put_uint(buf, i: int, v: int, n: int) -> None:
    for k in range(n):
        buf[i + k] = (v >> (8 * k)) & 0xFF


@njit
def _put_f32(buf, i: int, v: float, f32, u32) -> bool:
    """The float32 nearest v (struct's "f") at buf[i:i + 4]; False, and nothing written, when v
    is finite and beyond float32 (rounds to inf, which struct refuses). f32 and u32: one float32
    and its uint32 view, the conversion's scratch."""
    if abs(v) >= F32_OVERFLOW and math.isfinite(v):
        return False
    f32[0] = v
    _put_uint(buf, i, int(u32[0]), 4)
    return True


@njit
def _frame(buf, start: int, full_len: int, seq: int, sysid: int, compid: int, msgid: int, crc_extra: int) -> int:
    """Header and CRC around the payload written at buf[start + 10:start + 10 + full_len]: the
    frame's length, its payload's trailing zeros trimmed."""
    p0 = start + MAV2_HEADER_LEN
    plen = full_len
    while plen > 1 and buf[p0 + plen - 1] == 0:
        plen -= 1
    buf[start] = 0xFD
    buf[start + 1] = plen
    buf[start + 2] = 0
    buf[start + 3] = 0
    buf[start + 4] = seq & 0xFF
    buf[start + 5] = sysid
    buf[start + 6] = compid
    _put_uint(buf, start + 7, msgid, 3)
    end = p0 + plen
    crc = frame_crc(buf, start + 1, end, crc_extra)
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2 - start


HAC_ID, HAC_CRC_EXTRA, HAC_LEN = 93, 47, 81  # HIL_ACTUATOR_CONTROLS: time_usec, flags (uint64), controls[16], mode


@njit
def hil_actuator_controls_frame(buf, seq: int, sysid: int, compid: int, time_us: int, c0: float, c1: float,
                                c2: float, c3: float, mode: int, f32, u32) -> int:
    """The HIL_ACTUATOR_CONTROLS frame of four controls (the other twelve zero, flags zero) at
    buf[0:]: its length, or -1 (a control beyond float32)."""
    p = MAV2_HEADER_LEN
    _put_uint(buf, p, time_us, 8)
    _put_uint(buf, p + 8, 0, 8)
    ok = (_put_f32(buf, p + 16, c0, f32, u32) & _put_f32(buf, p + 20, c1, f32, u32)
          & _put_f32(buf, p + 24, c2, f32, u32) & _put_f32(buf, p + 28, c3, f32, u32))
    for i in range(p + 32, p + 80):
        buf[i] = 0
    buf[p + 80] = mode
    if not ok:
        return -1
    return _frame(buf, 0, HAC_LEN, seq, sysid, compid, HAC_ID, HAC_CRC_EXTRA)


LPN_ID, LPN_CRC_EXTRA = 32, 185  # LOCAL_POSITION_NED: time_boot_ms (uint32), x, y, z, vx, vy, vz
ATT_ID, ATT_CRC_EXTRA = 30, 39  # ATTITUDE: time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed
_SIX_FLOATS_LEN = 28  # both: a uint32 and six float32


@njit
def _six_floats(buf, start: int, ms: int, a: float, b: float, c: float, d: float, e: float, f: float,
                f32, u32) -> bool:
    p = start + MAV2_HEADER_LEN
    _put_uint(buf, p, ms, 4)
    return (_put_f32(buf, p + 4, a, f32, u32) & _put_f32(buf, p + 8, b, f32, u32) & _put_f32(buf, p + 12, c, f32, u32)
            & _put_f32(buf, p + 16, d, f32, u32) & _put_f32(buf, p + 20, e, f32, u32)
            & _put_f32(buf, p + 24, f, f32, u32))


@njit
def position_attitude_frames(buf, seq: int, sysid: int, compid: int, ms: int, pn: float, pe: float, pd: float,
                             vn: float, ve: float, vd: float, phi: float, theta: float, psi: float, p: float,
                             q: float, r: float, f32, u32) -> int:
    """LOCAL_POSITION_NED (sequence seq) then ATTITUDE (seq + 1) of one estimate at buf[0:]: their
    length, or -1 (a value beyond float32)."""
    if not _six_floats(buf, 0, ms, pn, pe, pd, vn, ve, vd, f32, u32):
        return -1
    n = _frame(buf, 0, _SIX_FLOATS_LEN, seq, sysid, compid, LPN_ID, LPN_CRC_EXTRA)
    if not _six_floats(buf, n, ms, phi, theta, psi, p, q, r, f32, u32):
        return -1
    return n + _frame(buf, n, _SIX_FLOATS_LEN, seq + 1, sysid, compid, ATT_ID, ATT_CRC_EXTRA)


HIGHRES_IMU_ID, HIGHRES_IMU_CRC_EXTRA, HIGHRES_IMU_LEN = 105, 93, 63
# HIGHRES_IMU's payload in wire order: time_usec (uint64), 13 float32 (xacc, yacc, zacc, xgyro,
# ygyro, zgyro, xmag, ymag, zmag, abs_pressure, diff_pressure, pressure_alt, temperature),
# fields_updated (uint16), id (uint8)
HIGHRES_IMU_LAYOUT = "Q" + "f" * 13 + "HB"


@njit
def highres_imu_frame(buf, seq: int, sysid: int, compid: int, time_us: int, ax: float, ay: float, az: float,
                      gx: float, gy: float, gz: float, mx: float, my: float, mz: float, temperature: float,
                      fields_updated: int, f32, u32) -> int:
    """The simulator's HIGHRES_IMU (pressures zero, id 0; `wire.highres_imu_fields`' values) at
    buf[0:]: its length, or -1 (a value beyond float32). For compiled callers, which give it
    scalars without a dispatch (`runtime.kernels.imu_frame`)."""
    p = MAV2_HEADER_LEN
    _put_uint(buf, p, time_us, 8)
    ok = (_put_f32(buf, p + 8, ax, f32, u32) & _put_f32(buf, p + 12, ay, f32, u32)
          & _put_f32(buf, p + 16, az, f32, u32) & _put_f32(buf, p + 20, gx, f32, u32)
          & _put_f32(buf, p + 24, gy, f32, u32) & _put_f32(buf, p + 28, gz, f32, u32)
          & _put_f32(buf, p + 32, mx, f32, u32) & _put_f32(buf, p + 36, my, f32, u32)
          & _put_f32(buf, p + 40, mz, f32, u32) & _put_f32(buf, p + 56, temperature, f32, u32))
    for i in range(p + 44, p + 56):  # abs_pressure, diff_pressure, pressure_alt: 0.0
        buf[i] = 0
    _put_uint(buf, p + 60, fields_updated, 2)
    buf[p + 62] = 0
    if not ok:
        return -1
    return _frame(buf, 0, HIGHRES_IMU_LEN, seq, sysid, compid, HIGHRES_IMU_ID, HIGHRES_IMU_CRC_EXTRA)
