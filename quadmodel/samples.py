"""Sensor samples as the simulator produces them and the estimator consumes them, in SI units.

These are the contract between `sitl`, `estimator` and `mavlink_bridge`: the bridge converts
them to and from MAVLink units (HIGHRES_IMU, SCALED_PRESSURE, GPS_RAW_INT) in one place.
Times are simulated time in integer microseconds since the start of the run.
"""
from __future__ import annotations

from typing import NamedTuple


class ImuSample(NamedTuple):
    time_us: int
    gyro_body_rad_s: tuple[float, float, float]  # omega_body, FRD
    accel_body_m_s2: tuple[float, float, float]  # specific force (a - g) in body FRD; -g on z when level at rest
    mag_body_t: tuple[float, float, float]  # earth field in body FRD, tesla
    temperature_k: float


class BaroSample(NamedTuple):
    time_us: int
    pressure_pa: float
    temperature_k: float


class GnssSample(NamedTuple):
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # above the WGS84 ellipsoid (= MSL here: the geoid separation is taken as zero)
    v_ned_m_s: tuple[float, float, float]
    fix_type: int  # MAVLink GPS_FIX_TYPE: 0 none, 3 3D
    satellites: int
    eph_m: float  # horizontal position accuracy (1 sigma, m)
    epv_m: float  # vertical position accuracy (1 sigma, m)
    speed_acc_m_s: float
    hdop: float
    vdop: float
