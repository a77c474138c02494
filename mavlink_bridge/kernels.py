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

import numpy as np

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
def crc_ok(data, i: int, end: int, crc_extra: int) -> bool:
    """Whether the CRC of the unsigned MAVLink 2 frame at data[i:end] is right (`codec.crc_matches`)."""
    return frame_crc(data, i + 1, end - 2, crc_extra) == (int(data[end - 2]) | int(data[end - 1]) << 8)


@njit
def payload_uint(data, p0: int, plen: int, offset: int, size: int) -> int:
    """A little-endian unsigned field of a payload at data[p0:] of length plen, MAVLink 2's trimmed
    trailing zeros restored."""
    v = 0
    for k in range(size):
        if offset + k < plen:
            v |= int(data[p0 + offset + k]) << (8 * k)
    return v


@njit
def payload_f32(data, p0: int, plen: int, offset: int, f32, u32) -> float:
    """A float32 field as a float64 (numba's float() of a float32 stays a float32, and arithmetic
    on two of them rounds to float32, where the Python path computes with the field's double).
    f32 and u32: one float32 of scratch and its bits."""
    u32[0] = payload_uint(data, p0, plen, offset, 4)
    return np.float64(f32[0])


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


# --- a flight's tlog read back (quadsitl.flightdata.FlightData.from_tlog_components) --------------
# The records read_flight_records reads itself (the 100 Hz estimates and the commands), by kind
DIRECT_LPN, DIRECT_ATT, DIRECT_HAC = 0, 1, 2
_STATUSTEXT_ID, _GCS_SYSTEM = 253, 255
_ESTIMATORS_FIRST, _ESTIMATORS_LAST = 26, 35


@njit
def read_flight_records(data, fill, skip, lane_of, py_start, py_size, py_lane, py_touch, d_rec, d_kind, d_lane, d_t,
                        d_v, f32, u32):
    """The records of a tlog (8-byte stamp, one MAVLink frame; walked as `TlogReader.records`
    walks them) sorted as `FlightData.from_tlog_components` sorts them: frames of the ids skip
    marks and the estimates of estimators not scored, dropped; the scored estimators'
    LOCAL_POSITION_NED and ATTITUDE and the vehicle's commands with a right CRC and length,
    read here into d_* (record index, kind, lane, the key in us, six floats; a command's four
    controls and armed as 0 or 1); every other record left to the caller's Python, in order, in
    py_* (start, size, -1 for every flight or the lane of its own flight's, whether `add` may
    write it into the dicts the direct records write: its place among them then matters). lane_of: the lane of each component (-1: not scored).
    Returns (the records left to Python, the direct ones); with fill False, only counts them
    (the caller sizes the arrays), and -1, -1 when a command's time is beyond int64."""
    n = data.shape[0]
    i = 0
    n_py = n_d = 0
    while i + 8 < n:
        j = i + 8
        size = 0
        if n - j >= 8:
            if data[j] == 0xFD:
                size = 12 + int(data[j + 1]) + (13 if data[j + 2] & 1 else 0)
            elif data[j] == 0xFE:
                size = 8 + int(data[j + 1])
        if size == 0:  # not a record here: the next byte
            i += 1
            continue
        if j + size > n:  # cut short
            break
        i = j + size
        kind = -1  # a direct record's kind; -1: Python's (own: its lane; touch: it may write what they write)
        own = -1
        touch = True
        if data[j] == 0xFD and size > 11 and data[j + 2] == 0:
            mid = int(data[j + 7]) | int(data[j + 8]) << 8 | int(data[j + 9]) << 16
            if mid < skip.shape[0] and skip[mid]:
                continue
            comp, sysid, plen = int(data[j + 6]), int(data[j + 5]), int(data[j + 1])
            # what FlightData.add would write of it into the dicts the direct records write: a
            # scored estimator's estimate, anyone's command but a ground station's
            touch = (((mid == LPN_ID or mid == ATT_ID) and lane_of[comp] >= 0) or mid == HAC_ID) \
                and sysid != _GCS_SYSTEM
            if _ESTIMATORS_FIRST <= comp <= _ESTIMATORS_LAST and sysid != _GCS_SYSTEM:
                if mid == LPN_ID or mid == ATT_ID:
                    lane = lane_of[comp]
                    if lane < 0:
                        continue  # another estimator's estimate: no score reads it
                    if plen <= _SIX_FLOATS_LEN and crc_ok(data, j, j + size, LPN_CRC_EXTRA if mid == LPN_ID else ATT_CRC_EXTRA):
                        kind, own = (DIRECT_LPN if mid == LPN_ID else DIRECT_ATT), lane
                elif mid != _STATUSTEXT_ID and mid != HAC_ID:
                    own = lane_of[comp]
                    if own < 0:
                        continue  # another estimator's: only its STATUSTEXT is read
                    if fill:
                        py_start[n_py], py_size[n_py], py_lane[n_py], py_touch[n_py] = j, size, own, False
                    n_py += 1
                    continue
            elif mid == HAC_ID and sysid != _GCS_SYSTEM:
                if plen <= HAC_LEN and crc_ok(data, j, j + size, HAC_CRC_EXTRA):
                    if payload_uint(data, j + MAV2_HEADER_LEN, plen, 0, 8) >> 63:
                        return -1, -1
                    kind = DIRECT_HAC
        if kind < 0:
            if fill:
                py_start[n_py], py_size[n_py], py_lane[n_py], py_touch[n_py] = j, size, -1, touch
            n_py += 1
            continue
        if fill:
            plen = int(data[j + 1])
            d_rec[n_d], d_kind[n_d], d_lane[n_d] = n_py, kind, own
            if kind == DIRECT_HAC:
                d_t[n_d] = payload_uint(data, j + MAV2_HEADER_LEN, plen, 0, 8)
                for k in range(4):
                    d_v[n_d, k] = payload_f32(data, j + MAV2_HEADER_LEN, plen, 16 + 4 * k, f32, u32)
                d_v[n_d, 4] = 1.0 if payload_uint(data, j + MAV2_HEADER_LEN, plen, 80, 1) & 128 else 0.0
                d_v[n_d, 5] = 0.0
            else:
                d_t[n_d] = payload_uint(data, j + MAV2_HEADER_LEN, plen, 0, 4) * 1000
                for k in range(6):
                    d_v[n_d, k] = payload_f32(data, j + MAV2_HEADER_LEN, plen, 4 + 4 * k, f32, u32)
        n_d += 1
    return n_py, n_d
