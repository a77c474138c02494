"""Sensor models: IMU (gyro, accelerometer, magnetometer), barometer, GNSS.

Defaults are the seed's datasheet figures (SEED.md, report Table 2). The report gives no raw
accelerometer or gyro noise; the BNO055 datasheet's noise densities are used and turned into a
per-sample standard deviation as sigma = density * sqrt(rate) (the discrete white noise whose
integral has the density's random walk: the convention of Kalman-filter process models).

Every model draws from its own numpy Generator, so switching one sensor's settings does not
change another sensor's noise sequence for the same seed.

The registry of what the simulator samples (`MODELS`, `register_model`): one `SensorModel` per
sensor type of `quadmodel.samples.SENSORS`, its default configuration (with `rate_hz`) and how to
make its model for a `Simulation`. The built-in IMU, barometer and GNSS are registered by
`sitl.simulation` (their faults are the simulation's); docs/sensors.md shows a new one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from quadmodel import atmosphere
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_WORLD, STANDARD_GRAVITY_M_S2 as G0, World
from quadmodel.samples import BaroSample, GnssSample, ImuSample, sensor_kind
from sitl.kernels import imu_model, imu_reading

DEFAULT_TICK_HZ = 100.0  # SimConfig's tick; registered rates are checked against it


class NormalStream:
    """Standard normal draws of a fixed width, produced in blocks for speed."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 2048) -> None:
        self._rng, self._width, self._block = rng, width, block
        self._array = np.empty((0, width))  # the block drawn (rows of draws), and as lists once asked
        self._rows: list | None = None
        self._i = self._n = 0

    def next(self) -> list:
        """The next draws, as a list of floats."""
        i = self._advance()
        if self._rows is None:
            self._rows = self._array.tolist()
        return self._rows[i]

    def next_array(self) -> np.ndarray:
        """The next draws, as a row (a view) of the block."""
        i = self._advance()  # first: it may draw a new block
        return self._array[i]

    def _advance(self) -> int:
        i = self._i
        if i >= self._n:
            self._array = self._rng.standard_normal((self._block, self._width))
            self._n, self._rows, i = self._block, None, 0
        self._i = i + 1
        return i


def ticks_per_sample(name: str, rate_hz: float, tick_hz: float) -> int:
    """Ticks between samples; the rate must divide the tick rate exactly."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"{name} rate must be a positive number of Hz, got {rate_hz}")
    ratio = tick_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"{name} rate must divide the {tick_hz:g} Hz tick rate exactly, got {rate_hz} Hz")
    return int(round(ratio))


# --- the registry --------------------------------------------------------------------------------
class SensorModel(NamedTuple):
    """The simulator's side of a sensor type.

    name: a registered `quadmodel.samples` sensor type. config: its default configuration, an
    object with `rate_hz` (Hz, dividing the tick rate; a `SimConfig` may give another one under
    the name). make(config, sim) -> the model of one `Simulation`, whose `sample(time_us, x)`
    returns the type's sample at sim time time_us (x: the plant state [phi theta psi p q r u v w
    X Y Z] as a list), or None when it has none then. It is called at the sensor's rate, sensing
    before the tick's step; `sim.rng(name)` gives it a random stream of its own.
    """

    name: str
    config: object
    make: Callable


MODELS: dict[str, SensorModel] = {}  # by name, in registration order: the order of every tick's samples


def register_model(name: str, config, make: Callable, tick_hz: float = DEFAULT_TICK_HZ) -> SensorModel:
    """Register the simulator's model of sensor `name` (see `SensorModel`); ValueError naming the
    value when the sensor is unknown or has a model already, or its rate does not divide tick_hz."""
    sensor_kind(name)
    if name in MODELS:
        raise ValueError(f"sensor {name!r} has a simulator model already ({MODELS[name].make!r}); "
                         f"unregister_model({name!r}) first to replace it")
    rate = getattr(config, "rate_hz", None)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        raise ValueError(f"sensor {name!r}: config must have rate_hz, a number of Hz, got {config!r}")
    ticks_per_sample(f"sensor {name!r}", rate, tick_hz)
    validate = getattr(config, "validate", None)
    if validate is not None:
        validate()
    if not callable(make):
        raise ValueError(f"sensor {name!r}: make must be callable as make(config, sim), got {make!r}")
    model = MODELS[name] = SensorModel(name, config, make)
    return model


def unregister_model(name: str) -> None:
    """Stop simulating sensor `name` (Simulations made from now on have no such samples)."""
    if name not in MODELS:
        raise ValueError(f"sensor {name!r} has no simulator model: expected one of {list(MODELS)}")
    del MODELS[name]


def _check_nonneg(name: str, value) -> None:
    values = value if isinstance(value, (tuple, list)) else (value,)
    for v in values:
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"{name} must be finite and >= 0, got {value}")


# --- IMU ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuConfig:
    rate_hz: float = 100.0
    gyro_noise_density_rad_s_rthz: float = math.radians(0.014)  # BNO055: 0.014 deg/s/sqrt(Hz)
    accel_noise_density_m_s2_rthz: float = 150e-6 * G0  # BNO055: 150 ug/sqrt(Hz)
    mag_noise_t: float = 0.3e-6  # per sample, per axis (BNO055 resolution 0.3 uT)
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # constant part
    gyro_bias_walk_rad_s_rts: float = 0.0  # random walk of the bias, rad/s per sqrt(s)
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias_walk_m_s2_rts: float = 0.0
    temperature_k: float = 298.15  # die temperature reported with each sample

    @property
    def gyro_noise_rad_s(self) -> float:
        return self.gyro_noise_density_rad_s_rthz * math.sqrt(self.rate_hz)

    @property
    def accel_noise_m_s2(self) -> float:
        return self.accel_noise_density_m_s2_rthz * math.sqrt(self.rate_hz)

    def validate(self) -> None:
        for name in ("gyro_noise_density_rad_s_rthz", "accel_noise_density_m_s2_rthz", "mag_noise_t",
                     "gyro_bias_walk_rad_s_rts", "accel_bias_walk_m_s2_rts"):
            _check_nonneg(f"imu.{name}", getattr(self, name))
        for name in ("gyro_bias_rad_s", "accel_bias_m_s2"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"imu.{name} must be three finite numbers, got {v}")


class Imu:
    """Gyro = omega_body + bias + noise; accel = specific force + bias + noise; mag = R^T m_ned + noise.

    The arithmetic is `sitl.kernels.imu_model` (compiled). `reading` samples a plant straight from
    its arrays (the specific force and the touchdown's rates computed in the same call: the
    simulation's IMU, every tick); `sample` takes the state and the specific force given."""

    def __init__(self, config: ImuConfig, rng: np.random.Generator, walk_rng: np.random.Generator,
                 world: World = SEED_WORLD) -> None:
        config.validate()
        self.config = config
        self._noise = NormalStream(rng, 9)
        self._walk = NormalStream(walk_rng, 6)  # its own stream: a bias walk leaves the noise as it was
        self._bias = np.array(tuple(config.gyro_bias_rad_s) + tuple(config.accel_bias_m_s2), dtype=float)
        dt = 1.0 / config.rate_hz
        walk_g = config.gyro_bias_walk_rad_s_rts * math.sqrt(dt)
        walk_a = config.accel_bias_walk_m_s2_rts * math.sqrt(dt)
        self._walking = bool(walk_g or walk_a)
        self._sigmas = np.array([config.gyro_noise_rad_s, config.accel_noise_m_s2, config.mag_noise_t, walk_g, walk_a])
        self._mag_ned = np.array(world.mag_ned_t, dtype=float)
        self._no_walk = np.empty(0)
        self._gust = np.zeros(3)
        self._force = np.zeros(3)
        self._out = np.zeros(9)

    @property
    def gyro_bias_rad_s(self) -> list:
        """The gyro's bias now (rad/s, body FRD), with its random walk so far."""
        return self._bias[:3].tolist()

    @property
    def accel_bias_m_s2(self) -> list:
        """The accelerometer's bias now (m/s^2, body FRD), with its random walk so far."""
        return self._bias[3:].tolist()

    def sample(self, time_us: int, x, specific_force_body) -> ImuSample:
        """The reading of state x (12, [phi theta psi p q r ...]) and specific force (body FRD)."""
        fx, fy, fz = specific_force_body
        imu_model(x[0], x[1], x[2], x[3], x[4], x[5], fx, fy, fz, self._noise.next_array(),
                  self._walk.next_array() if self._walking else self._no_walk, self._bias, self._sigmas,
                  self._mag_ned, self._out)
        return self._sample(time_us)

    def reading(self, time_us: int, plant_arrays, gust_body) -> ImuSample:
        """The reading of a plant now: plant_arrays is its `Plant.arrays`, gust_body the gust force
        it flies this tick (N, body FRD)."""
        x, omega, mix, c, contact = plant_arrays
        g = self._gust
        g[0], g[1], g[2] = gust_body
        imu_reading(x, omega, g, mix, c, contact, self._noise.next_array(),
                    self._walk.next_array() if self._walking else self._no_walk, self._bias, self._sigmas,
                    self._mag_ned, self._force, self._out)
        return self._sample(time_us)

    def reading_inputs(self, gust_body) -> tuple:
        """What `reading` hands `sitl.kernels.imu_reading` after the plant's arrays, this sample's
        noise drawn: (gust, noise, walk, bias, sigmas, mag_ned, force, out), for a compiled caller
        that makes the call itself (the simulator node's quiet tick, `runtime.kernels.imu_frame`).
        The caller must make it: the draws are taken. The reading is then in out (gyro rad/s,
        accel m/s^2, mag T)."""
        g = self._gust
        g[0], g[1], g[2] = gust_body
        return (g, self._noise.next_array(), self._walk.next_array() if self._walking else self._no_walk, self._bias,
                self._sigmas, self._mag_ned, self._force, self._out)

    def _sample(self, time_us: int) -> ImuSample:
        gx, gy, gz, ax, ay, az, mx, my, mz = self._out.tolist()
        return ImuSample(time_us, (gx, gy, gz), (ax, ay, az), (mx, my, mz), self.config.temperature_k)


# --- barometer ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaroConfig:
    rate_hz: float = 10.0
    pressure_noise_pa: float = 6.0  # DPS310: 0.06 hPa
    temperature_noise_k: float = 0.5  # DPS310: +-0.5 K
    pressure_offset_pa: float = 0.0  # constant error (weather, calibration)

    def validate(self) -> None:
        _check_nonneg("baro.pressure_noise_pa", self.pressure_noise_pa)
        _check_nonneg("baro.temperature_noise_k", self.temperature_noise_k)
        if not math.isfinite(self.pressure_offset_pa):
            raise ValueError(f"baro.pressure_offset_pa must be finite, got {self.pressure_offset_pa}")


class Baro:
    """Pressure of the report's barometric formula at the true height, plus noise."""

    def __init__(self, config: BaroConfig, rng: np.random.Generator, world: World = SEED_WORLD) -> None:
        config.validate()
        self.config = config
        self.world = world
        self._noise = NormalStream(rng, 2)

    def sample(self, time_us: int, z_ned_m: float) -> BaroSample:
        n = self._noise.next()
        c = self.config
        p = atmosphere.pressure_pa(z_ned_m, self.world) + c.pressure_offset_pa + c.pressure_noise_pa * n[0]
        t = atmosphere.temperature_k(z_ned_m, self.world) + c.temperature_noise_k * n[1]
        return BaroSample(time_us, p, t)


# --- GNSS --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GnssConfig:
    rate_hz: float = 10.0
    horizontal_noise_m: float = 2.0  # MAX-M10S as the seed models it: 1 sigma per axis (variance 4 m^2)
    vertical_noise_m: float = 3.0  # not in the seed: 1.5 x horizontal, typical of GNSS geometry
    velocity_noise_m_s: float = 0.1  # per NED axis
    satellites: int = 12
    hdop: float = 1.0
    vdop: float = 1.5

    def validate(self) -> None:
        for name in ("horizontal_noise_m", "vertical_noise_m", "velocity_noise_m_s", "hdop", "vdop"):
            _check_nonneg(f"gnss.{name}", getattr(self, name))
        if not 0 <= self.satellites <= 255:
            raise ValueError(f"gnss.satellites must be in 0..255, got {self.satellites}")


class Gnss:
    """Geodetic position of the true NED position (WGS84 about the origin) plus white noise."""

    def __init__(self, config: GnssConfig, rng: np.random.Generator, frame: LocalFrame) -> None:
        config.validate()
        self.config = config
        self.frame = frame
        self._noise = NormalStream(rng, 6)

    def sample(self, time_us: int, p_ned, v_ned) -> GnssSample:
        n = self._noise.next()
        c = self.config
        sh, sv, svel = c.horizontal_noise_m, c.vertical_noise_m, c.velocity_noise_m_s
        lat, lon, alt = self.frame.to_geodetic(p_ned[0] + sh * n[0], p_ned[1] + sh * n[1], p_ned[2] + sv * n[2])
        v = (v_ned[0] + svel * n[3], v_ned[1] + svel * n[4], v_ned[2] + svel * n[5])
        return GnssSample(time_us, lat, lon, alt, v, 3, c.satellites, sh, sv, svel, c.hdop, c.vdop)
