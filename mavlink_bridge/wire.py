"""The one place where SI values become MAVLink fields and back: the sensors and truth of the
simulator, the estimate, and the vehicle's telemetry and what ground stations send (below the table).

| message | direction | fields and units on the wire |
|---|---|---|
| HIGHRES_IMU | sim -> | time_usec (sim us); acc m/s^2 (specific force, body FRD); gyro rad/s; mag gauss (1 G = 1e-4 T); temperature degC; fields_updated = acc, gyro, mag, temperature bits |
| SCALED_PRESSURE | sim -> | time_boot_ms (sim ms); press_abs hPa; temperature cdegC |
| GPS_RAW_INT | sim -> | time_usec; lat/lon degE7; alt mm (MSL = ellipsoid here); eph/epv = HDOP/VDOP x 100; vel cm/s ground speed; cog cdeg; h_acc/v_acc mm; vel_acc mm/s |
| HIL_STATE_QUATERNION | sim -> | ground truth for evaluation tools only: quaternion (w,x,y,z) body->NED; rates rad/s; lat/lon degE7; alt mm; vx/vy/vz NED cm/s; acc body mG |
| HIL_ACTUATOR_CONTROLS | -> sim | time_usec = sim time of the tick the command drives; controls[0..3] = rotors 1..4 in [0, 1] (Omega_cmd = c Omega_max); mode must have MAV_MODE_FLAG_SAFETY_ARMED or the motors stop |

GPS_RAW_INT has no vertical velocity: decoded GNSS samples carry NaN for v_down.

The sensors' codecs are registered by sensor name (`CODECS`, `register_codec`, after the decoders
below): the simulator's node encodes, and the estimator's core decodes, whatever is registered
there, so a new sensor's units convert here too (docs/sensors.md).
"""
from __future__ import annotations

import math
import operator
from typing import Callable, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadmodel.params import STANDARD_GRAVITY_M_S2
from quadmodel.rotation import euler_to_quat
from quadmodel.samples import BaroSample, GnssSample, ImuSample, sensor_kind

GAUSS_PER_TESLA = 1e4
KELVIN_OFFSET = 273.15
PA_PER_HPA = 100.0
G0 = STANDARD_GRAVITY_M_S2  # mG in HIL_STATE_QUATERNION and RAW_IMU are of standard gravity

# HIGHRES_IMU.fields_updated bits (MAVLink HIGHRES_IMU_UPDATED_FLAGS)
IMU_UPDATED_ACC = 0b111
IMU_UPDATED_GYRO = 0b111 << 3
IMU_UPDATED_MAG = 0b111 << 6
IMU_UPDATED_TEMPERATURE = 1 << 12
IMU_FIELDS = IMU_UPDATED_ACC | IMU_UPDATED_GYRO | IMU_UPDATED_MAG | IMU_UPDATED_TEMPERATURE

UINT16_MAX = 65535


def clamp_int(value: float, lo: int, hi: int) -> int:
    """value rounded to an int in [lo, hi]; NaN and +-inf give hi.

    A value within [lo, hi] rounds within it (the bounds are ints), so only one outside needs
    clamping: two comparisons instead of isfinite, min and max (0.45 -> 0.26 us a call,
    microbenchmark; the simulator's 10 Hz tick makes thirteen). The results are those of the
    clamp of the rounded value (tests/test_sim_frames.py)."""
    if lo <= value <= hi:
        return int(round(value))
    if not math.isfinite(value):  # (an int too large for a float raises here, as it did)
        return hi
    return lo if value < lo else hi


# --- encode (sim side) --------------------------------------------------------------------------
def highres_imu(s: ImuSample) -> mavlink.MAVLink_highres_imu_message:
    return mavlink.MAVLink_highres_imu_message(*highres_imu_fields(s))


def highres_imu_fields(s: ImuSample) -> tuple:
    """HIGHRES_IMU's fields of s, in the message's order (`codec.pack_fields` frames them)."""
    g, a, m = s.gyro_body_rad_s, s.accel_body_m_s2, s.mag_body_t
    return (s.time_us, a[0], a[1], a[2], g[0], g[1], g[2],
            m[0] * GAUSS_PER_TESLA, m[1] * GAUSS_PER_TESLA, m[2] * GAUSS_PER_TESLA,
            0.0, 0.0, 0.0, s.temperature_k - KELVIN_OFFSET, IMU_FIELDS, 0)


def scaled_pressure(s: BaroSample) -> mavlink.MAVLink_scaled_pressure_message:
    return mavlink.MAVLink_scaled_pressure_message(*scaled_pressure_fields(s))


def scaled_pressure_fields(s: BaroSample) -> tuple:
    """SCALED_PRESSURE's fields of s, in the message's order (`codec.pack_fields` frames them)."""
    return (s.time_us // 1000, s.pressure_pa / PA_PER_HPA, 0.0,
            clamp_int((s.temperature_k - KELVIN_OFFSET) * 100.0, -32768, 32767), 0)


# The payloads below are written in the wire's order of their message types (`codec.pack_payload`
# frames them without the message object, its fields' reordering or its arrays' flattening: the
# simulator's 10 Hz GPS_RAW_INT and HIL_STATE_QUATERNION). The layouts they assume (the fields in
# the wire's order, each one's count of elements), checked against the dialect at import:
PAYLOAD_LAYOUTS = {
    mavlink.MAVLink_gps_raw_int_message: (
        ("time_usec", "lat", "lon", "alt", "eph", "epv", "vel", "cog", "fix_type", "satellites_visible",
         "alt_ellipsoid", "h_acc", "v_acc", "vel_acc", "hdg_acc", "yaw"), (1,) * 16),
    mavlink.MAVLink_hil_state_quaternion_message: (
        ("time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat", "lon", "alt",
         "vx", "vy", "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc", "zacc"), (1, 4) + (1,) * 14),
}


def _check_payload_layouts() -> None:
    for message, (names, lengths) in PAYLOAD_LAYOUTS.items():
        if tuple(message.ordered_fieldnames) != names or tuple(message.lengths) != lengths:
            raise ImportError(f"{message.msgname} changed in the dialect: wire order {message.ordered_fieldnames}, "
                              f"lengths {message.lengths}; mavlink_bridge.wire writes {names}, {lengths}")


_check_payload_layouts()
_gps_raw_int_declared = operator.itemgetter(*mavlink.MAVLink_gps_raw_int_message.orders)  # payload -> fields


def gps_raw_int(s: GnssSample) -> mavlink.MAVLink_gps_raw_int_message:
    return mavlink.MAVLink_gps_raw_int_message(*_gps_raw_int_declared(gps_raw_int_payload(s)))


def gps_raw_int_payload(s: GnssSample) -> tuple:
    """GPS_RAW_INT's payload of s: its fields in the wire's order (`codec.pack_payload`)."""
    vn, ve = s.v_ned_m_s[0], s.v_ned_m_s[1]
    speed = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    alt_mm = int(round(s.alt_m * 1000.0))
    return (s.time_us, deg_e7(s.lat_deg), deg_e7(s.lon_deg), alt_mm,
            clamp_int(s.hdop * 100.0, 0, UINT16_MAX - 1), clamp_int(s.vdop * 100.0, 0, UINT16_MAX - 1),
            clamp_int(speed * 100.0, 0, UINT16_MAX - 1), cog_cdeg, s.fix_type, s.satellites,
            alt_mm, clamp_int(s.eph_m * 1000.0, 0, 2 ** 32 - 1), clamp_int(s.epv_m * 1000.0, 0, 2 ** 32 - 1),
            clamp_int(s.speed_acc_m_s * 1000.0, 0, 2 ** 32 - 1), 0, 0)


def hil_state_quaternion(time_us: int, x, v_ned, specific_force_body, lat_deg: float, lon_deg: float,
                         alt_m: float) -> mavlink.MAVLink_hil_state_quaternion_message:
    p = hil_state_quaternion_payload(time_us, x, v_ned, specific_force_body, lat_deg, lon_deg, alt_m)
    return mavlink.MAVLink_hil_state_quaternion_message(p[0], list(p[1:5]), *p[5:])


def hil_state_quaternion_payload(time_us: int, x, v_ned, specific_force_body, lat_deg: float, lon_deg: float,
                                 alt_m: float) -> tuple:
    """HIL_STATE_QUATERNION's payload: its fields in the wire's (and declared) order, the
    quaternion's four elements in line (`codec.pack_payload`)."""
    f = specific_force_body
    return (time_us, *euler_to_quat(x[0], x[1], x[2]), x[3], x[4], x[5],
            deg_e7(lat_deg), deg_e7(lon_deg), int(round(alt_m * 1000.0)),
            clamp_int(v_ned[0] * 100.0, -32768, 32767), clamp_int(v_ned[1] * 100.0, -32768, 32767),
            clamp_int(v_ned[2] * 100.0, -32768, 32767), 0, 0,
            clamp_int(f[0] / G0 * 1000.0, -32768, 32767), clamp_int(f[1] / G0 * 1000.0, -32768, 32767),
            clamp_int(f[2] / G0 * 1000.0, -32768, 32767))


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
        int(msg.time_usec), from_deg_e7(msg.lat), from_deg_e7(msg.lon), msg.alt / 1000.0,
        (speed * math.cos(cog), speed * math.sin(cog), math.nan), int(msg.fix_type), int(msg.satellites_visible),
        h_acc / 1000.0 if h_acc else math.nan, v_acc / 1000.0 if v_acc else math.nan,
        vel_acc / 1000.0 if vel_acc else math.nan, hdop, vdop)


# --- the sensors' codecs, by sensor name ----------------------------------------------------------
def plain_fields(message: type) -> bool:
    """Whether a pymavlink message class's fields go on the wire in the order they are declared,
    without arrays or strings: then a tuple of its fields in that order is its payload's, as
    `codec.pack_fields` and the codec's struct paths frame it."""
    return (list(message.orders) == list(range(len(message.orders))) and all(n == 1 for n in message.lengths)
            and not any(t.startswith("char") for t in message.fieldtypes))


class SensorCodec(NamedTuple):
    """How sensor `sensor`'s samples travel: as `message` (a pymavlink message class), made by
    encode(sample) -> message and read back by decode(message) -> sample (SI units, time_us).
    fields(sample) -> the message's field values (optional, for a message type whose fields go
    on the wire in declared order): then the simulator frames them without making the message
    (`codec.pack_fields`), to the same bytes as encode's. payload(sample) -> the values of the
    message's payload in the wire's order, arrays' elements in line (optional, for any message
    type without strings): the simulator frames those (`codec.pack_payload`), to encode's bytes."""

    sensor: str
    message: type
    encode: Callable
    decode: Callable
    fields: Callable | None = None
    payload: Callable | None = None


CODECS: dict[str, SensorCodec] = {}  # by sensor name, in registration order: the order of the simulator's frames


def register_codec(sensor: str, message: type, encode: Callable, decode: Callable,
                   fields: Callable | None = None, payload: Callable | None = None) -> SensorCodec:
    """Register the wire codec of a registered sensor type; ValueError naming the value when the
    sensor is unknown or has a codec already, or the message type is not one or is taken."""
    try:
        sensor_kind(sensor)
    except ValueError as err:
        raise ValueError(f"a codec for an unknown sensor: {err}") from None
    if sensor in CODECS:
        raise ValueError(f"sensor {sensor!r} has a codec already (as {CODECS[sensor].message.__name__}); "
                         f"unregister_codec({sensor!r}) first to replace it")
    if not (isinstance(message, type) and hasattr(message, "msgname") and hasattr(message, "id")):
        raise ValueError(f"sensor {sensor!r}: message must be a pymavlink message class such as "
                         f"mavlink.MAVLink_distance_sensor_message, got {message!r}")
    for other in CODECS.values():
        if other.message.id == message.id:
            raise ValueError(f"sensor {sensor!r}: {message.msgname} carries sensor {other.sensor!r} already; "
                             f"one message type per sensor")
    if not (callable(encode) and callable(decode)):
        raise ValueError(f"sensor {sensor!r}: encode and decode must be callable, got {encode!r}, {decode!r}")
    if fields is not None:
        if not callable(fields) or not plain_fields(message):
            raise ValueError(f"sensor {sensor!r}: fields must be callable, for a message whose fields go on the "
                             f"wire in declared order without arrays or strings; got {fields!r} for "
                             f"{message.msgname}")
    if payload is not None:
        if not callable(payload) or any(t.startswith("char") for t in message.fieldtypes):
            raise ValueError(f"sensor {sensor!r}: payload must be callable, for a message without strings; got "
                             f"{payload!r} for {message.msgname}")
    codec = CODECS[sensor] = SensorCodec(sensor, message, encode, decode, fields, payload)
    return codec


def unregister_codec(sensor: str) -> None:
    codec_of(sensor)
    del CODECS[sensor]


def codec_of(sensor: str) -> SensorCodec:
    """The codec of sensor `sensor`; ValueError naming the sensors that have one otherwise."""
    codec = CODECS.get(sensor)
    if codec is None:
        raise ValueError(f"sensor {sensor!r} has no wire codec: expected one of {list(CODECS)} "
                         f"(register one with mavlink_bridge.wire.register_codec)")
    return codec


register_codec("imu", mavlink.MAVLink_highres_imu_message, highres_imu, imu_sample, highres_imu_fields)
register_codec("baro", mavlink.MAVLink_scaled_pressure_message, scaled_pressure, baro_sample, scaled_pressure_fields)
register_codec("gnss", mavlink.MAVLink_gps_raw_int_message, gps_raw_int, gnss_sample, payload=gps_raw_int_payload)


def motor_commands(msg) -> tuple[int, list]:
    """(time_us, four commands) of HIL_ACTUATOR_CONTROLS; all zero when the mode is not armed."""
    return armed_commands(int(msg.time_usec), msg.controls[:4], msg.mode)


def armed_commands(time_us: int, controls, mode: int) -> tuple[int, list]:
    """`motor_commands` of the fields time_usec, controls[:4] and mode."""
    if not mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
        return time_us, [0.0, 0.0, 0.0, 0.0]
    return time_us, list(controls)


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
def _upper_triangle(blocks: list) -> list:
    """Row-major upper triangle (21 floats) of a block-diagonal 6x6 from two 3x3 blocks (or None = unknown)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = _block_rows(blocks[0])
    (b00, b01, b02), (_, b11, b12), (_, _, b22) = _block_rows(blocks[1])
    return [a00, a01, a02, 0.0, 0.0, 0.0, a11, a12, 0.0, 0.0, 0.0, a22, 0.0, 0.0, 0.0,
            b00, b01, b02, b11, b12, b22]


def _block_rows(block) -> list:
    """A 3x3 block (an array, nested sequences, or None = unknown: NaN) as rows of Python floats."""
    if block is None:
        return [[math.nan] * 3] * 3
    if getattr(block, "shape", None) == (3, 3) and getattr(block, "dtype", None) == "float64":
        return block.tolist()  # Python floats already (an estimate's covariances: 2.2 -> 0.3 us)
    rows = block.tolist() if hasattr(block, "tolist") else block
    return [[float(v) for v in row[:3]] for row in rows[:3]]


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
        deg_e7(lat_deg), deg_e7(lon_deg), int(round(alt_m * 1000.0)), time_us)


# --- the vehicle's telemetry and what ground stations send ----------------------------------------
DEG_E7 = 1e7  # lat/lon as int degrees * 1e7


def deg_e7(deg: float) -> int:
    """Degrees as MAVLink's int degE7, rounded."""
    return int(round(deg * DEG_E7))


def from_deg_e7(value: float) -> float:
    """MAVLink's degE7 (int, or a COMMAND_INT's x/y) as degrees (times 1e-7, as every decoder
    here has always done it: a replay must convert as the live estimator did, bit for bit)."""
    return value * 1e-7


def geodetic(msg) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m) of a GPS_GLOBAL_ORIGIN (latitude/longitude/altitude) or a
    GLOBAL_POSITION_INT / HOME_POSITION-like message (lat/lon/alt): degE7 and mm on the wire."""
    if hasattr(msg, "latitude"):
        return from_deg_e7(msg.latitude), from_deg_e7(msg.longitude), msg.altitude / 1000.0
    return from_deg_e7(msg.lat), from_deg_e7(msg.lon), msg.alt / 1000.0


def heading_cdeg(yaw_rad: float) -> int:
    """A heading in [0, 36000) cdeg (GLOBAL_POSITION_INT.hdg) from a yaw in rad."""
    return int(round(math.degrees(yaw_rad) * 100)) % 36000


def global_position_int(time_us: int, lat_deg: float, lon_deg: float, alt_m: float, relative_alt_m: float,
                        v_ned, yaw_rad: float) -> mavlink.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT: degE7, mm (alt AMSL and above home), cm/s NED, heading cdeg."""
    vn, ve, vd = v_ned
    return mavlink.MAVLink_global_position_int_message(
        time_us // 1000, deg_e7(lat_deg), deg_e7(lon_deg), int(round(alt_m * 1000)), int(round(relative_alt_m * 1000)),
        clamp_int(vn * 100, -32768, 32767), clamp_int(ve * 100, -32768, 32767), clamp_int(vd * 100, -32768, 32767),
        heading_cdeg(yaw_rad))


def vfr_hud(v_ned, yaw_rad: float, throttle_fraction: float, alt_m: float) -> mavlink.MAVLink_vfr_hud_message:
    """VFR_HUD: ground speed m/s (as air speed: no wind is known), heading deg, throttle %, climb m/s."""
    vn, ve, vd = v_ned
    gs = math.hypot(vn, ve)
    return mavlink.MAVLink_vfr_hud_message(gs, gs, int(round(math.degrees(yaw_rad))) % 360,
                                           int(round(100 * throttle_fraction)), alt_m, -vd)


def home_position(time_us: int, lat_deg: float, lon_deg: float, alt_m: float, home_ned):
    """HOME_POSITION: degE7 and mm, the local position of home in m, no approach vector."""
    x, y, z = home_ned
    return mavlink.MAVLink_home_position_message(deg_e7(lat_deg), deg_e7(lon_deg), int(round(alt_m * 1000)),
                                                 x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_us)


def battery_fields(voltage_v: float, current_a: float, remaining_fraction: float) -> tuple[int, int, int]:
    """SYS_STATUS's battery fields: voltage mV, current cA, remaining %."""
    return (clamp_int(voltage_v * 1000, 0, 65535), clamp_int(current_a * 100, -1, 32767),
            clamp_int(remaining_fraction * 100, 0, 100))


def battery_status(cell_voltages_v, current_a: float, consumed_mah: float, remaining_fraction: float):
    """BATTERY_STATUS of a LiPo pack: cell voltages mV (10 slots, 65535 unused), cA, mAh, %."""
    cells = [clamp_int(v * 1000, 0, 65534) for v in cell_voltages_v][:10]
    cells += [UINT16_MAX] * (10 - len(cells))
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
        clamp_int(current_a * 100, -1, 32767), clamp_int(consumed_mah, -1, 2**31 - 1), -1,
        clamp_int(remaining_fraction * 100, 0, 100), 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)


def manual_control_sticks(x: int, y: int, z: int, r: int) -> tuple[float, float, float, float]:
    """MANUAL_CONTROL's axes (x pitch forward +, y roll right +, z throttle 0..1000 as ArduPilot
    reads it, r yaw clockwise +; each in [-1000, 1000]) as (roll, pitch, throttle, yaw), throttle
    in [0, 1], the rest in [-1, 1]."""
    return y / 1000.0, x / 1000.0, max(z, 0) / 1000.0, r / 1000.0


def rc_sticks(pwm) -> tuple[float, float, float, float]:
    """RC1-4 pulse widths (us; roll, pitch, throttle, yaw) as (roll, pitch, throttle, yaw): 1500 us
    is centre, throttle 1000-2000 us is 0-1, RC2 low is stick forward (ArduCopter's default)."""
    return (pwm[0] - 1500) / 500.0, (1500 - pwm[1]) / 500.0, (pwm[2] - 1000) / 1000.0, (pwm[3] - 1500) / 500.0
