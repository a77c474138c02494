"""Sensor samples as the simulator produces them and the estimator consumes them, in SI units.

These are the contract between `sitl`, `estimator` and `mavlink_bridge`: the bridge converts
them to and from MAVLink units (HIGHRES_IMU, SCALED_PRESSURE, GPS_RAW_INT) in one place.
Times are simulated time in integer microseconds since the start of the run.

The sensor registry (`SENSORS`, `register_sensor`) says what sensor types there are: a name, the
sample type and the filter's handler. Each layer registers its part under the name (the
simulator's model in `sitl.sensors`, the wire codec in `mavlink_bridge.wire`), and the nodes loop
over the registrations: adding a sensor is one declaration per layer (docs/sensors.md).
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


# --- the sensor registry: what a sensor is, for every layer ----------------------------------------
class SensorKind(NamedTuple):
    """A sensor type, the key of each layer's registration (docs/sensors.md).

    name: short, lower case ("imu", "baro", "gnss", ...): the simulator's model
    (`sitl.sensors.register_model`) and the wire codec (`mavlink_bridge.wire.register_codec`) are
    registered under it. sample: the NamedTuple of one sample, SI units, `time_us` (int, sim us)
    its first field. handler: the name of the filter method that takes one sample ("on_baro"); a
    filter without that method ignores the sensor.
    """

    name: str
    sample: type
    handler: str


SENSORS: dict[str, SensorKind] = {}
_RESERVED = frozenset({"time_us", "samples", "names", "get", "count", "index"})  # sitl's SensorFrame has these  # by name, in registration order (the order of every layer's loop)


def register_sensor(name: str, sample: type, handler: str) -> SensorKind:
    """Declare a sensor type; ValueError naming the value when it is registered already or malformed."""
    if not (isinstance(name, str) and name.isidentifier() and name == name.lower()):
        raise ValueError(f"sensor name must be a lower-case identifier such as 'range', got {name!r}")
    if name in _RESERVED:
        raise ValueError(f"sensor name {name!r} is taken by the sensor frame's own fields: choose another than "
                         f"{sorted(_RESERVED)}")
    if name in SENSORS:
        raise ValueError(f"sensor {name!r} is registered already (as {SENSORS[name]}); "
                         f"unregister_sensor({name!r}) first to replace it")
    fields = getattr(sample, "_fields", None)
    if not (isinstance(sample, type) and fields and fields[0] == "time_us"):
        raise ValueError(f"sensor {name!r}: sample must be a NamedTuple whose first field is time_us, got {sample!r}")
    if not (isinstance(handler, str) and handler.startswith("on_") and handler.isidentifier()):
        raise ValueError(f"sensor {name!r}: handler must be a method name starting with 'on_', got {handler!r}")
    kind = SENSORS[name] = SensorKind(name, sample, handler)
    return kind


def unregister_sensor(name: str) -> None:
    """Remove a sensor type (the other layers' registrations of it go with their own unregister)."""
    sensor_kind(name)
    del SENSORS[name]


def sensor_kind(name: str) -> SensorKind:
    """The registered sensor type of that name; ValueError naming the registered ones otherwise."""
    kind = SENSORS.get(name)
    if kind is None:
        raise ValueError(f"unknown sensor {name!r}: expected one of {list(SENSORS)} "
                         f"(declare it with quadmodel.samples.register_sensor)")
    return kind


register_sensor("imu", ImuSample, "on_imu")
register_sensor("baro", BaroSample, "on_baro")
register_sensor("gnss", GnssSample, "on_gnss")
