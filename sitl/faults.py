"""Faults of the simulated world: named settings, timed injections, the SIM_* parameter table.

Socket-free. `sitl.simulation.Simulation` owns one `Faults` and applies it at tick boundaries:
a fault set at sim time T (or by a live change between ticks) holds from the first tick at or
after T, for that tick's sensors and its plant step alike.

| fault       | value (SI)                      | off          | what it does                                           |
|-------------|---------------------------------|--------------|--------------------------------------------------------|
| gps_loss    | 0 or 1                          | 0            | no GNSS fix published (the receiver's noise still advances) |
| gps_glitch  | N,E,D m                         | 0,0,0        | added to the fix's position (not to its velocity)      |
| baro_offset | Pa                              | 0            | added to the pressure (a spike when short, an offset)  |
| baro_drift  | Pa/s                            | 0            | pressure error growing at this rate from when it was set; gone when set to 0 |
| accel_bias  | X,Y,Z m/s^2, body FRD           | 0,0,0        | added to the accelerometer (a bias step)               |
| gyro_bias   | X,Y,Z rad/s, body FRD           | 0,0,0        | added to the gyro (a bias step)                        |
| mag         | X,Y,Z T, body FRD               | 0,0,0        | added to the magnetometer (a hard-iron disturbance)    |
| rotor       | I,F: rotor 1-4 (0 none), 0..1   | 0,1          | rotor I gives F times its thrust and drag torque (0: motor failure) |
| gust        | scale, 1 = the seed's           | configured   | gust strength from now on                              |

An injection `NAME=VALUE@T+D` sets the fault at sim time T (s) and sets it back to off at T+D;
D = 0 (or no `+D`) leaves it on until changed. Injections are resolved to ticks, so a run with
the same seed and the same schedule is the same run, byte for byte.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class FaultSpec:
    name: str
    n: int  # number of values
    lo: tuple  # per value
    hi: tuple
    off: tuple
    unit: str
    text: str
    integer: tuple = ()  # indices of integer values


_BIG = 1e6
FAULTS: dict[str, FaultSpec] = {f.name: f for f in (
    FaultSpec("gps_loss", 1, (0,), (1,), (0,), "0/1", "GNSS fix lost (1) or back (0)", (0,)),
    FaultSpec("gps_glitch", 3, (-1e5,) * 3, (1e5,) * 3, (0.0,) * 3, "m NED", "N,E,D offset added to the fix"),
    FaultSpec("baro_offset", 1, (-1e5,), (1e5,), (0.0,), "Pa", "pressure offset (spike when short)"),
    FaultSpec("baro_drift", 1, (-1e3,), (1e3,), (0.0,), "Pa/s", "pressure drift rate"),
    FaultSpec("accel_bias", 3, (-50.0,) * 3, (50.0,) * 3, (0.0,) * 3, "m/s^2 body", "accelerometer bias step X,Y,Z"),
    FaultSpec("gyro_bias", 3, (-5.0,) * 3, (5.0,) * 3, (0.0,) * 3, "rad/s body", "gyro bias step X,Y,Z"),
    FaultSpec("mag", 3, (-1e-3,) * 3, (1e-3,) * 3, (0.0,) * 3, "T body", "magnetometer disturbance X,Y,Z"),
    FaultSpec("rotor", 2, (0, 0.0), (4, 1.0), (0, 1.0), "index,factor",
              "rotor 1-4 (0 none) gives factor 0..1 of its thrust", (0,)),
    FaultSpec("gust", 1, (0.0,), (100.0,), (1.0,), "x seed", "gust strength (1 = the seed's)"),
)}


def _fmt(v) -> str:
    return f"{v:g}"


def check_values(name: str, values) -> tuple:
    """The values of fault `name` validated (ValueError naming the fault and what it expects)."""
    spec = FAULTS.get(name)
    if spec is None:
        raise ValueError(f"unknown fault {name!r}; faults: {', '.join(FAULTS)}")
    expect = (f"{spec.n} number{'s' if spec.n > 1 else ''} ({spec.unit}) in "
              + ", ".join(f"[{_fmt(lo)}, {_fmt(hi)}]" for lo, hi in zip(spec.lo, spec.hi)))
    values = tuple(values)
    if len(values) != spec.n:
        raise ValueError(f"fault {name}: want {expect}, got {len(values)} value(s)")
    out = []
    for i, v in enumerate(values):
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"fault {name}: want {expect}, got {v!r}") from None
        if not math.isfinite(v) or not spec.lo[i] <= v <= spec.hi[i]:
            raise ValueError(f"fault {name}: {_fmt(v)} is not in [{_fmt(spec.lo[i])}, {_fmt(spec.hi[i])}]; want {expect}")
        if i in spec.integer:
            if v != int(v):
                raise ValueError(f"fault {name}: value {i + 1} must be an integer, got {_fmt(v)}")
            v = int(v)
        out.append(v)
    return tuple(out)


class Injection(NamedTuple):
    name: str
    values: tuple
    start_s: float = 0.0
    duration_s: float = 0.0  # 0: until changed


def parse_injection(text: str) -> Injection:
    """'NAME=VALUE[,VALUE...][@T[+D]]' -> Injection (ValueError naming what is wrong)."""
    form = "NAME=VALUE[,VALUE...][@T[+D]] (T, D in s of sim time)"
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ValueError(f"--fault expects {form}, got {text!r}; faults: {', '.join(FAULTS)}")
    if name not in FAULTS:
        raise ValueError(f"--fault {text!r}: unknown fault {name!r}; faults: {', '.join(FAULTS)}")
    value_text, at, timing = rest.partition("@")
    start = duration = 0.0
    if at:
        t_text, plus, d_text = timing.partition("+")
        try:
            start = float(t_text)
            duration = float(d_text) if plus else 0.0
        except ValueError:
            raise ValueError(f"--fault {text!r}: bad time {timing!r}; want @T or @T+D, seconds >= 0") from None
        if not (math.isfinite(start) and start >= 0 and math.isfinite(duration) and duration >= 0):
            raise ValueError(f"--fault {text!r}: bad time {timing!r}; want @T or @T+D, finite seconds >= 0")
    try:
        values = check_values(name, value_text.split(",") if value_text.strip() else [])
    except ValueError as err:
        raise ValueError(f"--fault {text!r}: {err}") from None
    return Injection(name, values, start, duration)


def fault_text(name: str, values: tuple, off: bool) -> str:
    """The STATUSTEXT of a change: 'SIM: FAULT gps_loss on', '... rotor on 2,0.7', '... off' (<= 50 chars)."""
    if off:
        text = f"SIM: FAULT {name} off"
    else:
        spec = FAULTS[name]
        text = f"SIM: FAULT {name} on" + ("" if spec.n == 1 and name == "gps_loss"
                                           else " " + ",".join(_fmt(v) for v in values))
    return text[:50]


class Faults:
    """Current fault values, the schedule of timed injections and the changes asked for live.

    `due(tick)` tells whether anything changes at that tick; `apply(tick, time_us)` applies it
    and returns the changes [(name, values, off)]. `Simulation` calls them at tick boundaries.
    """

    def __init__(self, tick_us: int, gust_default: float = 1.0, schedule=()) -> None:
        self.tick_us = tick_us
        self.off = {n: s.off for n, s in FAULTS.items()}
        self.off["gust"] = (float(gust_default),)
        self.values = dict(self.off)
        self.values_before: dict[str, tuple] = {}  # of the faults the last `apply` changed
        self._events: list[tuple[int, int, str, tuple]] = []  # (tick, order, name, values)
        self._order = 0
        self._pending: dict[str, tuple] = {}  # live changes for the next tick boundary
        self.next_tick = -1 if not schedule else 0  # smallest tick with something to do (-1: none)
        for inj in schedule:
            self.schedule(inj)

    def _tick_of(self, t_s: float) -> int:
        us = int(round(t_s * 1e6))
        return -(-us // self.tick_us)  # the first tick at or after t

    def schedule(self, inj: Injection, now_tick: int = 0) -> None:
        values = check_values(inj.name, inj.values)
        start = max(self._tick_of(inj.start_s), now_tick)
        self._add(start, inj.name, values)
        if inj.duration_s > 0:
            end = max(self._tick_of(inj.start_s + inj.duration_s), start + 1)
            self._add(end, inj.name, self.off[inj.name])

    def _add(self, tick: int, name: str, values: tuple) -> None:
        self._events.append((tick, self._order, name, values))
        self._order += 1
        self._events.sort(key=lambda e: (e[0], e[1]))
        self._update_next()

    def request(self, name: str, values) -> tuple:
        """A live change, applied at the next tick boundary (ValueError when invalid)."""
        values = check_values(name, values)
        self._pending[name] = values
        self.next_tick = 0  # due at once
        return values

    def requested(self, name: str) -> tuple:
        """The value a fault will have at the next tick: a pending live change, else the current one."""
        return self._pending.get(name, self.values[name])

    def _update_next(self) -> None:
        self.next_tick = 0 if self._pending else (self._events[0][0] if self._events else -1)

    def apply(self, tick: int) -> list:
        changes = []
        events = self._events
        while events and events[0][0] <= tick:
            _, _, name, values = events.pop(0)
            changes.append((name, values))
        for name, values in self._pending.items():
            changes.append((name, values))
        self._pending = {}
        out = []
        self.values_before = {}
        for name, values in changes:
            if values == self.values[name]:
                continue
            self.values_before.setdefault(name, self.values[name])
            self.values[name] = values
            out.append((name, values, values == self.off[name]))
        self._update_next()
        return out

    @property
    def active(self) -> list:
        return [n for n in FAULTS if self.values[n] != self.off[n]]


# --- SIM_* parameters (ArduPilot SITL's names where one exists; SI units, see the table) ----------
class SimParam(NamedTuple):
    name: str
    fault: str
    index: int  # which value of the fault
    lo: float
    hi: float
    unit: str
    text: str
    integer: bool = False


def _axes(prefix: str, fault: str, lo: float, hi: float, unit: str, text: str, axes="XYZ") -> list:
    return [SimParam(f"{prefix}{a}", fault, i, lo, hi, unit, f"{text} {a}") for i, a in enumerate(axes)]


SIM_PARAMS: tuple[SimParam, ...] = tuple(
    [SimParam("SIM_GPS_DISABLE", "gps_loss", 0, 0, 1, "", "1: no GNSS fix published", True)]
    + _axes("SIM_GPS_GLITCH_", "gps_glitch", -1e5, 1e5, "m", "GNSS position offset, NED (X north, Y east, Z down)")
    + [SimParam("SIM_BARO_GLITCH", "baro_offset", 0, -1e5, 1e5, "Pa", "pressure offset"),
       SimParam("SIM_BARO_DRIFT", "baro_drift", 0, -1e3, 1e3, "Pa/s", "pressure drift rate")]
    + _axes("SIM_ACC1_BIAS_", "accel_bias", -50.0, 50.0, "m/s/s", "accelerometer bias, body FRD")
    + _axes("SIM_GYR1_BIAS_", "gyro_bias", -5.0, 5.0, "rad/s", "gyro bias, body FRD")
    + _axes("SIM_MAG1_OFS_", "mag", -1e-3, 1e-3, "T", "magnetometer offset, body FRD")
    + [SimParam("SIM_ENGINE_FAIL", "rotor", 0, 0, 4, "", "rotor 1-4 that SIM_ENGINE_MUL applies to (0: none)", True),
       SimParam("SIM_ENGINE_MUL", "rotor", 1, 0.0, 1.0, "", "thrust factor of rotor SIM_ENGINE_FAIL (0: failed)"),
       SimParam("SIM_WIND_TURB", "gust", 0, 0.0, 100.0, "x seed", "gust strength (1 = the seed's gusts)")])
SIM_PARAM_BY_NAME = {p.name: p for p in SIM_PARAMS}
