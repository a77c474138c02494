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

import math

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
