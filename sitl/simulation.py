"""The simulated world composed: plant, gusts, sensors and the simulated clock.

Usage (one controller tick per loop, sensing before actuation):

    sim = Simulation(SimConfig(), seed=1)
    while sim.outcome is None:
        frame = sim.sample()            # sensors due at sim.time_us (IMU every tick)
        sim.step(controller(frame))     # four motor commands in [0, 1], held for one tick

Time is an integer count of microseconds, so sample times are exact multiples of the periods.
The sensors are those registered (`sitl.sensors.MODELS`, in registration order): the IMU,
barometer and GNSS below, and any other a user registers (docs/sensors.md).
A motor command c maps to a commanded rotor speed Omega_cmd = c * Omega_max (linear in rotor
speed, as PX4's simulator plugins map HIL_ACTUATOR_CONTROLS); the motor lag follows it.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World
from quadmodel.rotation import euler_to_dcm_rows
from quadmodel.samples import BaroSample, GnssSample, ImuSample

from .faults import Faults, Injection, fault_text
from .gust import Gust
from .plant import Plant, PlantState, level_on_ground
from .sensors import (DEFAULT_TICK_HZ, MODELS, Baro, BaroConfig, Gnss, GnssConfig, Imu, ImuConfig, register_model,
                      ticks_per_sample)

BUILT_IN_SENSORS = ("imu", "baro", "gnss")  # configured by SimConfig's fields of these names
MAX_SCHEDULE_TICKS = 100_000  # the sensors' sampling pattern must repeat within this many ticks
_new_tuple = tuple.__new__  # a NamedTuple without its Python __new__ (0.15 us)


@dataclass(frozen=True)
class SimConfig:
    tick_hz: float = DEFAULT_TICK_HZ  # controller tick: inputs are held constant over one tick
    substeps: int = 1  # RK4 steps per tick (docs/simulator.md: 1 and 2 differ by 0.27 mm over a 200 s Box)
    drag: bool = True
    gust_strength: float = 1.0  # 1 = the seed's gusts, 0 = none
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # steady wind the air moves with
    imu: ImuConfig = field(default_factory=ImuConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    vehicle: Vehicle = SEED_VEHICLE
    world: World = SEED_WORLD
    # configurations of the other registered sensors, by name; one not given runs with its
    # registration's default
    sensors: dict = field(default_factory=dict)

    def sensor_config(self, name: str, default):
        """The configuration of sensor `name`: the field of that name for the built-in ones, else
        `sensors[name]`, else default."""
        if name in BUILT_IN_SENSORS:
            return getattr(self, name)
        return self.sensors.get(name, default)

    @property
    def tick_us(self) -> int:
        us = 1e6 / self.tick_hz
        if abs(us - round(us)) > 1e-9:
            raise ValueError(f"tick_hz must give a whole number of microseconds, got {self.tick_hz}")
        return int(round(us))


class SensorFrame(NamedTuple):
    """The samples due at one tick: `samples[i]` is sensor `names[i]`'s (the simulation's
    `sensor_names`), None between its samples. `frame.baro` is `frame.get("baro")`."""

    time_us: int
    samples: list
    names: tuple

    def get(self, name: str):
        """The sample of sensor `name` at this tick, or None (ValueError for a sensor not simulated)."""
        try:
            return self.samples[self.names.index(name)]
        except ValueError:
            raise ValueError(f"no sensor {name!r} in this simulation: expected one of {list(self.names)}") from None

    def __getattr__(self, name: str):
        if name.startswith("_") or name not in self.names:
            raise AttributeError(name)
        return self.samples[self.names.index(name)]


class Truth(NamedTuple):
    time_us: int
    x: tuple  # [phi theta psi p q r u v w X Y Z]
    v_ned_m_s: tuple[float, float, float]
    specific_force_body_m_s2: tuple[float, float, float]
    omega_rotor_rad_s: tuple[float, float, float, float]
    landed: bool


class Simulation:
    def __init__(self, config: SimConfig = SimConfig(), seed: int = 0, initial: PlantState | None = None,
                 faults: "list[Injection] | tuple" = ()) -> None:
        self.config = config
        tick_us = config.tick_us
        tick_hz = config.tick_hz
        unknown = set(config.sensors) - set(MODELS)
        if unknown:
            raise ValueError(f"SimConfig.sensors names {sorted(unknown)}, which have no registered model: expected "
                             f"some of {[n for n in MODELS if n not in BUILT_IN_SENSORS]}")
        sensor_configs = {name: config.sensor_config(name, m.config) for name, m in MODELS.items()}
        sensor_every = {name: ticks_per_sample(name, c.rate_hz, tick_hz) for name, c in sensor_configs.items()}
        if len(config.wind_ned_m_s) != 3 or not all(math.isfinite(w) for w in config.wind_ned_m_s):
            raise ValueError(f"wind_ned_m_s must be three finite numbers, got {config.wind_ned_m_s}")
        self.seed = int(seed)
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        # gust, imu noise, baro, gnss, imu bias walk: one stream each, so that switching one on or off
        # leaves the others' sequences as they were (other sensors: `rng`)
        streams = self._streams = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(5)]
        self.plant = Plant(config.vehicle, config.world, tick_s=tick_us * 1e-6, substeps=config.substeps,
                           drag=config.drag, wind_ned_m_s=config.wind_ned_m_s,
                           state=initial if initial is not None else level_on_ground())
        self.gust = Gust(streams[0], tick_s=tick_us * 1e-6, strength=config.gust_strength)
        self.frame = LocalFrame(config.world.origin_lat_deg, config.world.origin_lon_deg, config.world.origin_alt_m)
        self.tick = 0
        self.tick_us = tick_us
        self._omega_max = config.vehicle.rotor_speed_max_rad_s
        self._last_cmd = [0.0, 0.0, 0.0, 0.0]
        self.rejected_command_values = 0  # NaN/inf entries replaced by the previous command
        self.clamped_command_values = 0  # entries outside [0, 1] clamped
        self.gnss_enabled = True  # False: the receiver has no fix (a GNSS outage); nothing is published
        # Faults (sitl/faults.py): timed injections and live changes, applied at tick boundaries.
        self.faults = Faults(tick_us, config.gust_strength, faults)
        self.fault_changes: list[tuple[int, str]] = []  # (time_us, STATUSTEXT) for the MAVLink face to drain
        self.sensor_faults = False  # a sensor fault is active: the built-in sensors take the slow path
        self._baro_drift_t0_us = 0
        self._baro_drift_base_pa = 0.0
        # The sensors, in registration order: name -> model. Which are due at tick k is
        # _schedule[k % len(_schedule)]: (index in the frame, model.sample) pairs, made once here so
        # that a tick only calls the samplers due (0.45 -> 0.2 us a tick against a loop over all).
        self.sensors = {name: MODELS[name].make(c, self) for name, c in sensor_configs.items()}
        self.sensor_names = tuple(self.sensors)
        due = [(sensor_every[name], model.sample) for name, model in self.sensors.items()]
        period = math.lcm(*(every for every, _ in due)) if due else 1
        if period > MAX_SCHEDULE_TICKS:
            raise ValueError(f"the sensors' rates {[c.rate_hz for c in sensor_configs.values()]} Hz repeat only "
                             f"every {period} ticks: expected rates whose periods repeat within "
                             f"{MAX_SCHEDULE_TICKS} ticks (such as divisors of the tick rate)")
        self._schedule = [tuple((i, sample) for i, (every, sample) in enumerate(due) if j % every == 0)
                          for j in range(period)]
        # the ticks whose samples are the built-in IMU's alone (`imu_alone`), those whose samples
        # it is among (`imu_due`), and the others' samplers of each (`sample_others`)
        imu = self.sensors.get("imu")
        imu_sample = imu.sample if type(imu) is ImuFeed else None
        self._imu_alone = [imu_sample is not None and len(slot) == 1 and slot[0][1] == imu_sample
                           for slot in self._schedule]
        self._imu_due = [imu_sample is not None and any(s == imu_sample for _, s in slot) for slot in self._schedule]
        self._others = [tuple((i, s) for i, s in slot if s != imu_sample) for slot in self._schedule]
        if self.faults.next_tick == 0:
            self._apply_faults()
        self.gust_body = self.gust.next()  # the gust force of the current tick, body FRD (N)

    @property
    def time_us(self) -> int:
        return self.tick * self.tick_us

    @property
    def outcome(self) -> str | None:
        return self.plant.outcome

    def sample(self) -> SensorFrame:
        """The sensor samples due now (call once per tick, before `step`)."""
        return self._sample_from(self._schedule)

    def sample_others(self) -> SensorFrame:
        """`sample()` but for the built-in IMU's, whose slot is None: for a caller that made its
        reading itself, where `imu_due` says that it is the plain reading (call instead of
        `sample`, after the IMU's reading). The other sensors draw from streams of their own, so
        their samples are those `sample` would give."""
        return self._sample_from(self._others)

    def _sample_from(self, schedule) -> SensorFrame:
        k, t = self.tick, self.time_us
        x = self.plant.x.tolist()
        samples = [None] * len(self.sensor_names)
        for i, sample in schedule[k % len(schedule)]:
            samples[i] = sample(t, x)
        return _new_tuple(SensorFrame, (t, samples, self.sensor_names))

    def imu_alone(self) -> bool:
        """The samples due now are the built-in IMU's alone, without a sensor fault: `sample`
        would make only `imu.reading(self.time_us, self.plant.arrays, self.gust_body)`, which a
        compiled caller may then make itself (`SimNode.publish`)."""
        return not self.sensor_faults and self._imu_alone[self.tick % len(self._imu_alone)]

    def imu_due(self) -> bool:
        """The built-in IMU's sample is among those due now, without a sensor fault: its sample
        would be `imu.reading(...)` as for `imu_alone`, which a compiled caller may make itself,
        the other samples then from `sample_others`."""
        return not self.sensor_faults and self._imu_due[self.tick % len(self._imu_due)]

    def rng(self, name: str, index: int = 0) -> np.random.Generator:
        """The random stream `index` of sensor `name`, for its model (ask once per stream). The
        built-in sensors get the streams they had before the registry, so a seed flies as it did;
        any other (name, index) one of its own, which registering another sensor does not change."""
        legacy = _BUILT_IN_STREAMS.get(name, ())
        if index < len(legacy):
            return self._streams[legacy[index]]
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(5, zlib.crc32(name.encode()), index)))

    @property
    def imu(self) -> Imu:
        return self.sensors["imu"].model

    @property
    def baro(self) -> Baro:
        return self.sensors["baro"].model

    @property
    def gnss(self) -> Gnss:
        return self.sensors["gnss"].model

    # --- faults ----------------------------------------------------------------------------------
    def set_fault(self, name: str, values) -> tuple:
        """Change a fault live; it applies from the next tick (ValueError naming what is wrong)."""
        return self.faults.request(name, values)

    def schedule_fault(self, injection: Injection) -> None:
        """Add a timed injection (a start before now starts at the next tick)."""
        self.faults.schedule(injection, now_tick=self.tick + 1)

    def _apply_faults(self) -> None:
        t = self.time_us
        for name, values, off in self.faults.apply(self.tick):
            if name == "rotor":
                factors = [1.0, 1.0, 1.0, 1.0]
                if values[0]:
                    factors[values[0] - 1] = values[1]
                self.plant.set_rotor_factors(factors)
            elif name == "gust":
                self.gust.set_strength(values[0])
            elif name == "baro_drift":
                old = self.faults.values_before.get("baro_drift", (0.0,))[0]
                self._baro_drift_base_pa = 0.0 if off else self._baro_drift_pa(t, old)
                self._baro_drift_t0_us = t
            self.fault_changes.append((t, fault_text(name, values, off)))
        v, o = self.faults.values, self.faults.off
        self.sensor_faults = any(v[n] != o[n] for n in ("gps_loss", "gps_glitch", "baro_offset", "baro_drift",
                                                         "accel_bias", "gyro_bias", "mag"))

    def _baro_drift_pa(self, time_us: int, rate_pa_s: float) -> float:
        return self._baro_drift_base_pa + rate_pa_s * (time_us - self._baro_drift_t0_us) * 1e-6

    def imu_with_faults(self, imu: ImuSample) -> ImuSample:
        v = self.faults.values
        (bax, bay, baz), (bgx, bgy, bgz), (mx, my, mz) = v["accel_bias"], v["gyro_bias"], v["mag"]
        g, a, m = imu.gyro_body_rad_s, imu.accel_body_m_s2, imu.mag_body_t
        return ImuSample(imu.time_us, (g[0] + bgx, g[1] + bgy, g[2] + bgz), (a[0] + bax, a[1] + bay, a[2] + baz),
                         (m[0] + mx, m[1] + my, m[2] + mz), imu.temperature_k)

    def baro_with_faults(self, baro: BaroSample) -> BaroSample:
        v = self.faults.values
        err = v["baro_offset"][0] + self._baro_drift_pa(baro.time_us, v["baro_drift"][0])
        return BaroSample(baro.time_us, baro.pressure_pa + err, baro.temperature_k)

    def gnss_with_faults(self, t: int, x) -> GnssSample | None:
        v = self.faults.values
        dn, de, dd = v["gps_glitch"]
        # drawn even while lost, so the receiver's noise after the outage is the unfaulted run's
        gnss = self.gnss.sample(t, (x[9] + dn, x[10] + de, x[11] + dd), self.v_ned())
        return None if v["gps_loss"][0] else gnss

    def step(self, motor_commands) -> str | None:
        """Hold four motor commands in [0, 1] over one tick and advance the clock.

        NaN or inf entries keep that motor's previous command and out-of-range entries are
        clamped; both are counted (`rejected_command_values`, `clamped_command_values`).
        Returns the run's outcome if it ended, else None.
        """
        c1, c2, c3, c4 = motor_commands
        if not (0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0 and 0.0 <= c4 <= 1.0):
            c1, c2, c3, c4 = self._sanitize(motor_commands)  # NaN fails every comparison too
        self._last_cmd = [c1, c2, c3, c4]
        wmax = self._omega_max  # the four products written out: no list comprehension's frame every tick
        outcome = self.plant.step((c1 * wmax, c2 * wmax, c3 * wmax, c4 * wmax), self.gust_body)
        self.tick += 1
        nt = self.faults.next_tick
        if 0 <= nt <= self.tick:
            self._apply_faults()
        self.gust_body = self.gust.next()
        return outcome

    def _sanitize(self, motor_commands) -> list:
        cmd = list(self._last_cmd)
        for i in range(4):
            c = motor_commands[i]
            if not math.isfinite(c):
                self.rejected_command_values += 1
            elif c < 0.0 or c > 1.0:
                self.clamped_command_values += 1
                cmd[i] = 0.0 if c < 0.0 else 1.0
            else:
                cmd[i] = c
        return cmd

    def v_ned(self) -> tuple[float, float, float]:
        return v_ned_of(self.plant.x.tolist())

    def truth(self) -> Truth:
        """The plant's state now, its NED velocity, specific force (with this tick's gust), rotor
        speeds and contact: what `plant.state` gives, its state read once (4.0 -> 3.0 us,
        microbenchmark, against a PlantState made and the state read again for v_ned)."""
        plant = self.plant
        x = plant.x.tolist()
        return _new_tuple(Truth, (self.tick * self.tick_us, tuple(x), v_ned_of(x),
                                  plant.specific_force_body(self.gust_body), tuple(plant.omega.tolist()),
                                  plant.landed))


def v_ned_of(x) -> tuple[float, float, float]:
    """The NED velocity of a plant state x (a list of floats, [phi theta psi p q r u v w X Y Z]):
    its body velocity turned by the attitude's rotation (`Simulation.v_ned`, for a state read)."""
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_to_dcm_rows(x[0], x[1], x[2])
    u, v, w = x[6], x[7], x[8]
    return (r11 * u + r12 * v + r13 * w, r21 * u + r22 * v + r23 * w, r31 * u + r32 * v + r33 * w)


# --- the built-in sensors as the simulation samples them ---------------------------------------------
_BUILT_IN_STREAMS = {"imu": (1, 4), "baro": (2,), "gnss": (3,)}  # indices into Simulation's first five streams


class ImuFeed:
    """The IMU of a simulation: its model fed the ground's contact rate, the gust's specific force
    and the faults."""

    def __init__(self, config: ImuConfig, sim: Simulation) -> None:
        self.model = Imu(config, sim.rng("imu"), sim.rng("imu", 1), sim.config.world)
        self.sim = sim
        self._plant = sim.plant
        self._reading = self.model.reading

    def sample(self, t: int, x) -> ImuSample:
        """The plant's reading now (the state x is the plant's, read from its arrays): its rates
        with the last touchdown's levelling, its specific force with this tick's gust."""
        sim = self.sim
        imu = self._reading(t, self._plant.arrays, sim.gust_body)
        return sim.imu_with_faults(imu) if sim.sensor_faults else imu


class BaroFeed:
    """The barometer of a simulation: its model at the true height, and the faults."""

    def __init__(self, config: BaroConfig, sim: Simulation) -> None:
        self.model = Baro(config, sim.rng("baro"), sim.config.world)
        self.sim = sim

    def sample(self, t: int, x) -> BaroSample:
        baro = self.model.sample(t, x[11])
        sim = self.sim
        return sim.baro_with_faults(baro) if sim.sensor_faults else baro


class GnssFeed:
    """The GNSS receiver of a simulation: nothing while `gnss_enabled` is off, and the faults."""

    def __init__(self, config: GnssConfig, sim: Simulation) -> None:
        self.model = Gnss(config, sim.rng("gnss"), sim.frame)
        self.sim = sim

    def sample(self, t: int, x) -> GnssSample | None:
        sim = self.sim
        if not sim.gnss_enabled:
            return None
        if sim.sensor_faults:
            return sim.gnss_with_faults(t, x)
        return self.model.sample(t, (x[9], x[10], x[11]), v_ned_of(x))  # x: the plant's state, read by sample


register_model("imu", ImuConfig(), ImuFeed)
register_model("baro", BaroConfig(), BaroFeed)
register_model("gnss", GnssConfig(), GnssFeed)
