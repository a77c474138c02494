"""The one place where SI samples become MAVLink fields and back.

| message | direction | fields and units on the wire |
|---|---|---|
| HIGHRES_IMU | sim -> | time_usec (sim us); acc m/s^2 (specific force, body FRD); gyro rad/s; mag gauss (1 G = 1e-4 T); temperature degC; fields_updated = acc, gyro, mag, temperature bits |
| SCALED_PRESSURE | sim -> | time_boot_ms (sim ms); press_abs hPa; temperature cdegC |
| GPS_RAW_INT | sim -> | time_usec; lat/lon degE7; alt mm (MSL = ellipsoid here); eph/epv = HDOP/VDOP x 100; vel cm/s ground speed; cog cdeg; h_acc/v_acc mm; vel_acc mm/s |
| HIL_STATE_QUATERNION | sim -> | ground truth for evaluation tools only: quaternion (w,x,y,z) body->NED; rates rad/s; lat/lon degE7; alt mm; vx/vy/vz NED cm/s; acc body mG |
| HIL_ACTUATOR_CONTROLS | -> sim | time_usec = sim time of the tick the command drives; controls[0..3] = rotors 1..4 in [0, 1] (Omega_cmd = c Omega_max); mode must have MAV_MODE_FLAG_SAFETY_ARMED or the motors stop |

GPS_RAW_INT has no vertical velocity: decoded GNSS samples carry NaN for v_down.
"""
from __future__ import annotations

import collections
import math
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadmodel.rotation import euler_to_quat
from quadmodel.samples import BaroSample, GnssSample, ImuSample

GAUSS_PER_TESLA = 1e4
KELVIN_OFFSET = 273.15
PA_PER_HPA = 100.0
G0 = 9.80665  # mG in HIL_STATE_QUATERNION are of standard gravity

# HIGHRES_IMU.fields_updated bits (MAVLink HIGHRES_IMU_UPDATED_FLAGS)
IMU_UPDATED_ACC = 0b111
IMU_UPDATED_GYRO = 0b111 << 3
IMU_UPDATED_MAG = 0b111 << 6
IMU_UPDATED_TEMPERATURE = 1 << 12
IMU_FIELDS = IMU_UPDATED_ACC | IMU_UPDATED_GYRO | IMU_UPDATED_MAG | IMU_UPDATED_TEMPERATURE

UINT16_MAX = 65535


def _clamp_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return hi
    return max(lo, min(hi, int(round(value))))


# --- encode (sim side) --------------------------------------------------------------------------
def highres_imu(s: ImuSample) -> mavlink.MAVLink_highres_imu_message:
    g, a, m = s.gyro_body_rad_s, s.accel_body_m_s2, s.mag_body_t
    return mavlink.MAVLink_highres_imu_message(
        s.time_us, a[0], a[1], a[2], g[0], g[1], g[2],
        m[0] * GAUSS_PER_TESLA, m[1] * GAUSS_PER_TESLA, m[2] * GAUSS_PER_TESLA,
        0.0, 0.0, 0.0, s.temperature_k - KELVIN_OFFSET, IMU_FIELDS, 0)


def scaled_pressure(s: BaroSample) -> mavlink.MAVLink_scaled_pressure_message:
    return mavlink.MAVLink_scaled_pressure_message(
        s.time_us // 1000, s.pressure_pa / PA_PER_HPA, 0.0,
        _clamp_int((s.temperature_k - KELVIN_OFFSET) * 100.0, -32768, 32767), 0)


def gps_raw_int(s: GnssSample) -> mavlink.MAVLink_gps_raw_int_message:
    vn, ve = s.v_ned_m_s[0], s.v_ned_m_s[1]
    speed = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    alt_mm = int(round(s.alt_m * 1000.0))
    return mavlink.MAVLink_gps_raw_int_message(
        s.time_us, s.fix_type, int(round(s.lat_deg * 1e7)), int(round(s.lon_deg * 1e7)), alt_mm,
        _clamp_int(s.hdop * 100.0, 0, UINT16_MAX - 1), _clamp_int(s.vdop * 100.0, 0, UINT16_MAX - 1),
        _clamp_int(speed * 100.0, 0, UINT16_MAX - 1), cog_cdeg, s.satellites,
        alt_mm, _clamp_int(s.eph_m * 1000.0, 0, 2 ** 32 - 1), _clamp_int(s.epv_m * 1000.0, 0, 2 ** 32 - 1),
        _clamp_int(s.speed_acc_m_s * 1000.0, 0, 2 ** 32 - 1), 0, 0)


def hil_state_quaternion(time_us: int, x, v_ned, specific_force_body, lat_deg: float, lon_deg: float,
                         alt_m: float) -> mavlink.MAVLink_hil_state_quaternion_message:
    q = euler_to_quat(x[0], x[1], x[2])
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_us, list(q), x[3], x[4], x[5], int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
        int(round(alt_m * 1000.0)),
        _clamp_int(v_ned[0] * 100.0, -32768, 32767), _clamp_int(v_ned[1] * 100.0, -32768, 32767),
        _clamp_int(v_ned[2] * 100.0, -32768, 32767), 0, 0,
        _clamp_int(specific_force_body[0] / G0 * 1000.0, -32768, 32767),
        _clamp_int(specific_force_body[1] / G0 * 1000.0, -32768, 32767),
        _clamp_int(specific_force_body[2] / G0 * 1000.0, -32768, 32767))


def hil_actuator_controls(time_us: int, motor_commands, armed: bool = True) -> mavlink.MAVLink_hil_actuator_controls_message:
    controls = [float(c) for c in motor_commands] + [0.0] * (16 - len(motor_commands))
    mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return mavlink.MAVLink_hil_actuator_controls_message(time_us, controls, mode, 0)


# --- decode (estimator and vehicle side) ---------------------------------------------------------
def imu_sample(msg) -> ImuSample:
    """ImuSample from HIGHRES_IMU (fields not flagged in fields_updated become NaN)."""
    upd = msg.fields_updated
    nan = math.nan
    acc = (msg.xacc, msg.yacc, msg.zacc) if upd & IMU_UPDATED_ACC == IMU_UPDATED_ACC else (nan, nan, nan)
    gyro = (msg.xgyro, msg.ygyro, msg.zgyro) if upd & IMU_UPDATED_GYRO == IMU_UPDATED_GYRO else (nan, nan, nan)
    mag = ((msg.xmag / GAUSS_PER_TESLA, msg.ymag / GAUSS_PER_TESLA, msg.zmag / GAUSS_PER_TESLA)
           if upd & IMU_UPDATED_MAG == IMU_UPDATED_MAG else (nan, nan, nan))
    temp = msg.temperature + KELVIN_OFFSET if upd & IMU_UPDATED_TEMPERATURE else nan
    return ImuSample(int(msg.time_usec), gyro, acc, mag, temp)


def baro_sample(msg) -> BaroSample:
    return BaroSample(int(msg.time_boot_ms) * 1000, msg.press_abs * PA_PER_HPA, msg.temperature / 100.0 + KELVIN_OFFSET)


def gnss_sample(msg) -> GnssSample:
    """GnssSample from GPS_RAW_INT. v_down is NaN: the message has no vertical velocity."""
    speed = msg.vel / 100.0 if msg.vel != UINT16_MAX else math.nan
    cog = math.radians(msg.cog / 100.0) if msg.cog != UINT16_MAX else math.nan
    h_acc = getattr(msg, "h_acc", 0)
    v_acc = getattr(msg, "v_acc", 0)
    vel_acc = getattr(msg, "vel_acc", 0)
    hdop = msg.eph / 100.0 if msg.eph != UINT16_MAX else math.nan
    vdop = msg.epv / 100.0 if msg.epv != UINT16_MAX else math.nan
    return GnssSample(
        int(msg.time_usec), msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0,
        (speed * math.cos(cog), speed * math.sin(cog), math.nan), int(msg.fix_type), int(msg.satellites_visible),
        h_acc / 1000.0 if h_acc else math.nan, v_acc / 1000.0 if v_acc else math.nan,
        vel_acc / 1000.0 if vel_acc else math.nan, hdop, vdop)


def motor_commands(msg) -> tuple[int, list]:
    """(time_us, four commands) of HIL_ACTUATOR_CONTROLS; all zero when the mode is not armed."""
    if not msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        return int(msg.time_usec), [0.0, 0.0, 0.0, 0.0]
    return int(msg.time_usec), list(msg.controls[:4])


# --- foreign IMU messages (tlog replay) -----------------------------------------------------------
# RAW_IMU as ArduPilot fills it, and SCALED_IMU/2/3 as the MAVLink spec defines them: accelerometer
# in milli-g (of standard gravity), gyro in mrad/s, magnetometer in milligauss, body FRD.
MILLI_G = G0 / 1000.0
MILLIGAUSS_T = 1e-7


def scaled_imu_sample(msg, time_us: int) -> ImuSample:
    """ImuSample from RAW_IMU (ArduPilot units) or SCALED_IMU* (spec units), stamped time_us."""
    temp = getattr(msg, "temperature", 0)
    return ImuSample(
        time_us,
        (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3),
        (msg.xacc * MILLI_G, msg.yacc * MILLI_G, msg.zacc * MILLI_G),
        (msg.xmag * MILLIGAUSS_T, msg.ymag * MILLIGAUSS_T, msg.zmag * MILLIGAUSS_T),
        temp / 100.0 + KELVIN_OFFSET if temp else math.nan)


# --- estimator outputs ------------------------------------------------------------------------------
def _upper_triangle(blocks: list, n: int = 6) -> list:
    """Row-major upper triangle (21 floats) of a block-diagonal 6x6 from two 3x3 blocks (or None = unknown)."""
    full = [[0.0] * n for _ in range(n)]
    for b, block in enumerate(blocks):
        for i in range(3):
            for j in range(3):
                full[3 * b + i][3 * b + j] = math.nan if block is None else float(block[i][j])
    return [full[i][j] for i in range(n) for j in range(i, n)]


def local_position_ned(time_us: int, p_ned, v_ned) -> mavlink.MAVLink_local_position_ned_message:
    return mavlink.MAVLink_local_position_ned_message(
        (time_us // 1000) & 0xFFFFFFFF, float(p_ned[0]), float(p_ned[1]), float(p_ned[2]),
        float(v_ned[0]), float(v_ned[1]), float(v_ned[2]))


def attitude(time_us: int, euler, omega_body) -> mavlink.MAVLink_attitude_message:
    return mavlink.MAVLink_attitude_message(
        (time_us // 1000) & 0xFFFFFFFF, float(euler[0]), float(euler[1]), float(euler[2]),
        float(omega_body[0]), float(omega_body[1]), float(omega_body[2]))


def odometry(time_us: int, p_ned, quaternion, v_ned, omega_body, position_cov, attitude_cov, velocity_cov,
             reset_counter: int = 0) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY in LOCAL_NED with NED velocity; covariances: pose (x y z roll pitch yaw) and
    velocity (vx vy vz + body rates, whose variance is not estimated: NaN)."""
    return mavlink.MAVLink_odometry_message(
        time_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
        float(p_ned[0]), float(p_ned[1]), float(p_ned[2]), [float(q) for q in quaternion],
        float(v_ned[0]), float(v_ned[1]), float(v_ned[2]),
        float(omega_body[0]), float(omega_body[1]), float(omega_body[2]),
        _upper_triangle([position_cov, attitude_cov]), _upper_triangle([velocity_cov, None]),
        reset_counter & 0xFF, mavlink.MAV_ESTIMATOR_TYPE_GPS_INS, 100)


def covariance_from_upper_triangle(values, n: int = 6):
    """Inverse of the packing above: a full n x n nested list."""
    full = [[0.0] * n for _ in range(n)]
    it = iter(values)
    for i in range(n):
        for j in range(i, n):
            full[i][j] = full[j][i] = next(it)
    return full


def estimator_status(time_us: int, flags: int, vel_ratio: float, pos_horiz_ratio: float, pos_vert_ratio: float,
                     mag_ratio: float, pos_horiz_accuracy_m: float, pos_vert_accuracy_m: float):
    return mavlink.MAVLink_estimator_status_message(
        time_us, flags, vel_ratio, pos_horiz_ratio, pos_vert_ratio, mag_ratio, 0.0, 0.0,
        pos_horiz_accuracy_m, pos_vert_accuracy_m)


def gps_global_origin(time_us: int, lat_deg: float, lon_deg: float, alt_m: float):
    return mavlink.MAVLink_gps_global_origin_message(
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), int(round(alt_m * 1000.0)), time_us)


# --- fast framing of the estimator's 100 Hz traffic -----------------------------------------------
# Why: pymavlink frames a message in ~4 us (a message object, a header object, a bytearray grown
# four times) and parses ~7 us per frame (a state machine fed the datagram slice by slice, then a
# message object). The estimator process does both at every tick for the same few message types:
# 32 of its 93 us per tick (bench/bench_estimator.py, Box). For those types the frames are packed
# and unpacked here with precompiled structs; the bytes and the decoded fields are pymavlink's
# (tests/test_wire_fast.py: header, sequence number, trailing-zero trimming, CRC extra), and
# anything these paths do not cover (signing, MAVLink 1, trailing zeros when packing, a bad CRC,
# an unknown id, an extended payload) is handed to pymavlink. Measured in isolation: 8.8 us ->
# 1.4 us to pack LOCAL_POSITION_NED and ATTITUDE; 8.1 us -> 1.6 us to parse the ins filter's
# datagram (HIGHRES_IMU, the forwarded command skipped), 15.7 us -> 3.1 us the seed's (both).
_MAV2_HEADER = "<BBBBBBBHB"  # marker, len, incompat, compat, seq, sysid, compid, id (low 16, high 8)
_MAV2_HEADER_LEN = 10
_new_tuple = tuple.__new__
_CRC_FORMAT = struct.Struct("<H")

if mavlink.mcrf4xx is not None:  # fastcrc, as pymavlink itself uses when it is installed
    _crc16 = mavlink.mcrf4xx
else:
    def _crc16(buf: bytes, crc: int) -> int:
        x = mavlink.x25crc()
        x.crc = crc
        x.accumulate(bytes(buf))
        return x.crc


def _plain_payload(msg_class) -> str:
    """The struct format of msg_class's payload, refused if its fields are reordered on the wire or
    include arrays (the packer below passes the fields in their declared order)."""
    if list(msg_class.orders) != list(range(len(msg_class.orders))) or any(n != 1 for n in msg_class.lengths):
        raise ValueError(f"{msg_class.msgname}: fields reordered on the wire or arrays; not supported here")
    return msg_class.unpacker.format.lstrip("<")


_LPN, _ATT = mavlink.MAVLink_local_position_ned_message, mavlink.MAVLink_attitude_message
_LPN_END = _MAV2_HEADER_LEN + _LPN.unpacker.size  # the first frame without its CRC
# both frames in one struct, each without its CRC (spliced in after)
_POSITION_ATTITUDE = struct.Struct(_MAV2_HEADER + _plain_payload(_LPN) + _MAV2_HEADER[1:] + _plain_payload(_ATT))
_LPN_CRC_EXTRA, _ATT_CRC_EXTRA = bytes((_LPN.crc_extra,)), bytes((_ATT.crc_extra,))
_LPN_LEN, _LPN_ID_LOW, _LPN_ID_HIGH = _LPN.unpacker.size, _LPN.id & 0xFFFF, _LPN.id >> 16
_ATT_LEN, _ATT_ID_LOW, _ATT_ID_HIGH = _ATT.unpacker.size, _ATT.id & 0xFFFF, _ATT.id >> 16


def pack_position_attitude(mav, time_us: int, values) -> bytes:
    """The frames of LOCAL_POSITION_NED and ATTITUDE of an estimate's `values` (16 floats:
    position, velocity, euler, quaternion, omega) packed by mav: the bytes of
    local_position_ned(time_us, values[0:3], values[3:6]).pack(mav)
    + attitude(time_us, values[6:9], values[13:16]).pack(mav), without the message objects.

    The frames take the sequence numbers mav.seq and mav.seq + 1, and mav.seq is advanced past
    both, as two `pack_next` calls would. A signed link and a payload ending in a zero byte
    (which MAVLink 2 trims) are left to pymavlink.
    """
    ms = (time_us // 1000) & 0xFFFFFFFF
    if not mav.signing.sign_outgoing:
        seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
        pn, pe, pd, vn, ve, vd, phi, theta, psi, _, _, _, _, p, q, r = values
        f = _POSITION_ATTITUDE.pack(253, _LPN_LEN, 0, 0, seq, sysid, compid, _LPN_ID_LOW, _LPN_ID_HIGH,
                                    ms, pn, pe, pd, vn, ve, vd,
                                    253, _ATT_LEN, 0, 0, (seq + 1) & 0xFF, sysid, compid, _ATT_ID_LOW, _ATT_ID_HIGH,
                                    ms, phi, theta, psi, p, q, r)
        if f[_LPN_END - 1] and f[-1]:
            mav.seq = (seq + 2) & 0xFF
            return b"".join((f[:_LPN_END], _CRC_FORMAT.pack(_crc16(_LPN_CRC_EXTRA, _crc16(f[1:_LPN_END], 0xFFFF))),
                             f[_LPN_END:], _CRC_FORMAT.pack(_crc16(_ATT_CRC_EXTRA, _crc16(f[_LPN_END + 1:], 0xFFFF)))))
    return (pack_next(local_position_ned(time_us, values[0:3], values[3:6]), mav)
            + pack_next(attitude(time_us, values[6:9], values[13:16]), mav))


def pack_next(msg, mav) -> bytes:
    """msg framed by mav with the next sequence number. pymavlink's `msg.pack(mav)` uses mav.seq
    but only `MAVLink.send` advances it; without this every frame would carry the same number,
    and a ground station reads sequence gaps as packet loss."""
    data = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return data


_HAC = mavlink.MAVLink_hil_actuator_controls_message
if _HAC.unpacker.format.lstrip("<") != "QQ16fB":  # time_usec, flags, controls[16], mode (wire order)
    raise ImportError(f"HIL_ACTUATOR_CONTROLS wire layout changed: {_HAC.unpacker.format}")
_HAC_STRUCT = struct.Struct(_MAV2_HEADER + "QQ16fB")
_HAC_LEN, _HAC_ID_LOW, _HAC_ID_HIGH = _HAC.unpacker.size, _HAC.id & 0xFFFF, _HAC.id >> 16
_HAC_CRC_EXTRA = bytes((_HAC.crc_extra,))


def pack_hil_actuator_controls(mav, time_us: int, motor_commands, armed: bool = True) -> bytes:
    """The frame of hil_actuator_controls(time_us, motor_commands, armed) packed by `pack_next`,
    without the message object (the vehicle sends one every tick): 7 us -> 1.5 us. A disarmed
    command (mode 0, the payload's last byte, trimmed by MAVLink 2) and a signed link are left to
    pymavlink."""
    if not armed or mav.signing.sign_outgoing:
        return pack_next(hil_actuator_controls(time_us, motor_commands, armed), mav)
    controls = [float(c) for c in motor_commands] + [0.0] * (16 - len(motor_commands))
    seq = mav.seq
    f = _HAC_STRUCT.pack(253, _HAC_LEN, 0, 0, seq, mav.srcSystem, mav.srcComponent, _HAC_ID_LOW, _HAC_ID_HIGH,
                         time_us, 0, *controls, mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    mav.seq = (seq + 1) & 0xFF
    return f + _CRC_FORMAT.pack(_crc16(_HAC_CRC_EXTRA, _crc16(f[1:], 0xFFFF)))


def _record_class(msg_class):
    """A namedtuple of msg_class's fields (pymavlink's names, in its constructor's order, arrays as
    lists) and the frame's header bytes, with the getters of a pymavlink message its readers use."""
    name, msgid = msg_class.msgname, msg_class.id

    class Record(collections.namedtuple(name, list(msg_class.fieldnames) + ["frame_header"])):
        __slots__ = ()

        def get_type(self) -> str:
            return name

        def get_msgId(self) -> int:
            return msgid

        def get_seq(self) -> int:
            return self.frame_header[0]

        def get_srcSystem(self) -> int:
            return self.frame_header[1]

        def get_srcComponent(self) -> int:
            return self.frame_header[2]

    Record.__name__ = Record.__qualname__ = f"{name}_record"
    return Record


class _FrameType:
    """How to decode one message type's MAVLink 2 payload, as pymavlink's `decode` does."""

    __slots__ = ("record", "size", "crc_extra", "unpack", "unpack_from", "fields")

    def __init__(self, msg_class) -> None:
        if any(t.startswith("char") for t in msg_class.fieldtypes):
            raise ValueError(f"{msg_class.msgname}: string fields are not supported here")
        self.record = _record_class(msg_class)
        self.size = msg_class.unpacker.size
        self.crc_extra = bytes((msg_class.crc_extra,))
        self.unpack = msg_class.unpacker.unpack
        self.unpack_from = msg_class.unpacker.unpack_from
        lengths = msg_class.lengths
        # per field, (start, count) in the unpacked wire-order tuple (decode's rule); None when
        # the two orders agree and there are no arrays
        fields = [(sum(lengths[:o]), lengths[o]) for o in msg_class.orders]
        self.fields = None if fields == [(i, 1) for i in range(len(fields))] else fields

    def make(self, values: tuple, header: bytes):
        if self.fields is None:
            return _new_tuple(self.record, values + (header,))
        return _new_tuple(self.record, [values[i] if n == 1 else list(values[i:i + n]) for i, n in self.fields]
                          + [header])


class FrameDecoder:
    """Decodes the unsigned MAVLink 2 frames of some message types in a datagram without pymavlink's
    byte-wise parser; everything else goes to `fallback` (pymavlink), which also counts bad frames.

    The CRC (with the type's CRC extra) is checked before a frame is decoded; a frame that fails
    it is left to the fallback, to be counted there. A decoded frame is a light record rather
    than a pymavlink message (0.25 us to make instead of 1.6 us): a namedtuple of the fields
    pymavlink's `decode` gives (same names, values and order; arrays as lists), `frame_header`
    (the seq, system and component bytes), and get_type(), get_msgId(), get_seq(),
    get_srcSystem(), get_srcComponent(). Messages and records come in datagram order.
    """

    def __init__(self, msg_classes) -> None:
        self.types = {c.id: _FrameType(c) for c in msg_classes}
        self._zeros = bytes(256)

    def parse(self, data: bytes, skip_ids: frozenset, fallback) -> list:
        """Records and messages of one datagram; fallback(chunk, skip_ids) -> list parses what is
        not ours. skip_ids: message ids not to decode (their frames are cut out, as
        MavLink2Udp.parse does)."""
        out = []
        i, n = 0, len(data)
        types = self.types
        while i < n:
            if data[i] != 253 or i + 12 > n or data[i + 2] != 0:  # not an unsigned MAVLink 2 frame
                out += fallback(data[i:], skip_ids)
                break
            plen = data[i + 1]
            end = i + 12 + plen
            if end > n:  # truncated
                out += fallback(data[i:], skip_ids)
                break
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if msgid in skip_ids:
                i = end
                continue
            ft = types.get(msgid)
            if (ft is None or plen > ft.size
                    or _crc16(ft.crc_extra, _crc16(data[i + 1:end - 2], 0xFFFF)) != data[end - 2] | data[end - 1] << 8):
                out += fallback(data[i:end], skip_ids)
                i = end
                continue
            if plen == ft.size:
                values = ft.unpack_from(data, i + _MAV2_HEADER_LEN)
            else:  # MAVLink 2 trimmed the payload's trailing zeros
                values = ft.unpack(data[i + _MAV2_HEADER_LEN:end - 2] + self._zeros[:ft.size - plen])
            out.append(ft.make(values, data[i + 4:i + 7]))
            i = end
        return out


class Loopback:
    """Samples as a receiver of our MAVLink frames decodes them (float32 fields, integer units).

    In-process runs pass their samples through this so that they see exactly what the estimator
    process sees on the wire: same quantisation, no vertical GNSS velocity.
    """

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None, 1, 25)
        self._parser = mavlink.MAVLink(None, 0, 0)

    def _through(self, msg):
        return self._parser.decode(bytearray(msg.pack(self._mav)))

    def imu(self, s: ImuSample) -> ImuSample:
        return imu_sample(self._through(highres_imu(s)))

    def baro(self, s: BaroSample) -> BaroSample:
        return baro_sample(self._through(scaled_pressure(s)))

    def gnss(self, s: GnssSample) -> GnssSample:
        return gnss_sample(self._through(gps_raw_int(s)))

    def commands(self, time_us: int, commands) -> list:
        return motor_commands(self._through(hil_actuator_controls(time_us, commands)))[1]
