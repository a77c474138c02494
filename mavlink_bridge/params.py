"""The vehicle's parameters: one declared table, a validating store, and the MAVLink parameter protocol.

`PARAMETERS` is the only declaration. It feeds validation (`ParameterStore.set`), the config file
(`ParameterStore.save` / `load`) and the wire (`ParamProtocol`). No sockets, no threads: the
vehicle process hands received messages to `ParamProtocol.handle` and sends what comes back.

Units. Where ArduPilot already defines a parameter (WPNAV_SPEED, RTL_ALT, LAND_SPEED,
BATT_CAPACITY, FS_GCS_TIMEOUT, SYSID_THISMAV) we use ArduPilot's name *and its unit*, because the
vehicle presents as an ArduCopter and QGroundControl, MAVProxy and Mission Planner interpret those
names with ArduPilot's metadata (WPNAV_SPEED in cm/s: a client reading 5 would show 0.05 m/s).
Our own parameters are SI. `Param.to_si` is the factor from the wire value to SI, and
`ParameterStore.si(name)` converts a parameter; message fields are converted in `wire.py`.

Wire encoding: every value travels as the float `param_value`; INT32 parameters are a plain cast
to float (ArduPilot's PARAM_ENCODE_C_CAST; the vehicle advertises that capability).
"""
from __future__ import annotations

import enum
import inspect
import math
import os
import re
import struct
import tempfile
from dataclasses import dataclass, field, fields
from typing import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.battery import PARAMETERS as BATTERY_OPTIONS
from autopilot.settings import CONTROLLERS, Settings
from estimator.ins_ekf import InsEkf
from estimator.seed_ekf import SEED_MEAS_NOISE
from flight.lqr import SEED_INPUT_WEIGHT, SEED_INTEGRAL_WEIGHT, SEED_STATE_WEIGHT, LqrSettings
from flight.tracking import TrackingSettings

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9
INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
_TYPE_NAMES = {REAL32: "REAL32", INT32: "INT32"}
NAME_MAX = 16  # PARAM_VALUE.param_id is char[16], no terminator needed at full length
_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


@dataclass(frozen=True)
class Param:
    """One declared parameter. `default`, `min`, `max` are in `unit` (the wire unit)."""

    name: str
    type: int  # REAL32 or INT32 (MAV_PARAM_TYPE)
    default: float
    min: float
    max: float
    unit: str
    description: str
    read_only: bool = False
    to_si: float = 1.0  # SI value = wire value * to_si (0.01 for cm, cm/s)


def _f(name, default, lo, hi, unit, description, **kw) -> Param:
    return Param(name, REAL32, float(default), float(lo), float(hi), unit, description, **kw)


def _i(name, default, lo, hi, unit, description, **kw) -> Param:
    return Param(name, INT32, int(default), int(lo), int(hi), unit, description, **kw)


# Defaults have one home, the code that uses them: each row below reads its default from the
# owner's declaration (the ins filter's keyword defaults, the seed's LQR weights, the tracking
# controller's fields and their ranges, the autopilot's Settings, the battery model's options),
# converted to the row's wire unit. The table adds the MAVLink name, the wire unit and range.
_INS_DEFAULTS = {k: v.default for k, v in inspect.signature(InsEkf.__init__).parameters.items()}
_SETTINGS = Settings()
_TRACKING_FIELDS = {f.name: f for f in fields(TrackingSettings)}
_BATTERY = {o.name: o for o in BATTERY_OPTIONS}


def _wire(si_value: float, to_si: float) -> float:
    """An SI default in a row's wire unit, without the float dust of the division (500 cm/s,
    not 500.00000000000006)."""
    return round(si_value / to_si, 9)


def _setting(name, attr, lo, hi, unit, description, to_si=1.0, integer=False) -> Param:
    """A row whose default is autopilot.settings.Settings' field attr (SI)."""
    value = _wire(float(getattr(_SETTINGS, attr)), to_si)
    if integer:
        return _i(name, value, lo, hi, unit, description, to_si=to_si)
    return _f(name, value, lo, hi, unit, description, to_si=to_si)


def _tracking(name, attr) -> Param:
    """A row that is flight.tracking.TrackingSettings' field attr: default, range, unit, doc."""
    f = _TRACKING_FIELDS[attr]
    m = f.metadata
    return _f(name, f.default, m["min"], m["max"], m["unit"], f"tracking: {m['doc']}")


# LQR weights: repository `System Parameters/CostState.mat` / `CostInput.mat` (SEED.md), in
# flight.lqr.SEED_STATE_WEIGHT / SEED_INPUT_WEIGHT order; here their names, units and words.
_LQR_Q = (("PHI", "1/rad^2", "roll"), ("THETA", "1/rad^2", "pitch"), ("PSI", "1/rad^2", "yaw"),
          ("P", "s^2/rad^2", "roll rate p"), ("Q", "s^2/rad^2", "pitch rate q"),
          ("R", "s^2/rad^2", "yaw rate r"), ("U", "s^2/m^2", "body velocity u"),
          ("V", "s^2/m^2", "body velocity v"), ("W", "s^2/m^2", "body velocity w"),
          ("X", "1/m^2", "NED position X"), ("Y", "1/m^2", "NED position Y"),
          ("Z", "1/m^2", "NED position Z"))
_LQR_R = (("FT", "1/N^2", "total thrust f_t"), ("TX", "1/(N m)^2", "roll torque tau_x"),
          ("TY", "1/(N m)^2", "pitch torque tau_y"), ("TZ", "1/(N m)^2", "yaw torque tau_z"))

PARAMETERS: tuple[Param, ...] = (
    # Estimator measurement noises (1 sigma) and IMU noise densities: estimator.ins_ekf.InsEkf's
    # keyword defaults (the sensors of SEED.md: GNSS 2 m, DPS310 0.06 hPa, BNO055 150 ug/rtHz and
    # 0.014 deg/s/rtHz).
    _f("EKF_GPS_H_NOISE", _INS_DEFAULTS["gnss_hpos_noise_m"], 0.1, 100.0, "m",
       "GNSS horizontal position noise, 1 sigma, if the fix has no h_acc"),
    _f("EKF_GPS_V_NOISE", _INS_DEFAULTS["gnss_vpos_noise_m"], 0.1, 100.0, "m",
       "GNSS vertical position noise, 1 sigma, if the fix has no v_acc"),
    _f("EKF_GPS_VEL_NSE", _INS_DEFAULTS["gnss_vel_noise_m_s"], 0.01, 10.0, "m/s",
       "GNSS velocity noise, 1 sigma, if no vel_acc"),
    _f("EKF_BARO_NOISE", _INS_DEFAULTS["baro_noise_pa"], 0.1, 1000.0, "Pa",
       "barometric pressure noise, 1 sigma (0.06 hPa)"),
    _f("EKF_ACC_NOISE", _INS_DEFAULTS["accel_noise_density"], 1e-5, 1.0, "m/s^2/rtHz", "accelerometer noise density"),
    _f("EKF_GYR_NOISE", _INS_DEFAULTS["gyro_noise_density"], 1e-6, 0.1, "rad/s/rtHz", "gyroscope noise density"),
    # The seed filter's tuning knob (report Tables 3-4): its measurement covariance Q_t(7:8,7:8),
    # as tuned in estimator.seed_ekf.SEED_MEAS_NOISE.
    _f("SEED_QT_GPS", SEED_MEAS_NOISE[6], 1e-6, 1e6, "m^2",
       "seed filter: GNSS horizontal position variance Q_t(7:8,7:8)"),
    # Controller choice and weights.
    _i("CTRL_TYPE", CONTROLLERS.index(_SETTINGS.controller), 0, len(CONTROLLERS) - 1, "",
       "controller: 0 seed LQR tracking, 1 tracking controller, 2 seed LQR, stationary points"),
    *(_f(f"LQR_Q_{k}", v, 0.0, 1e8, u, f"LQR state weight diag(Q) on {what}")
      for (k, u, what), v in zip(_LQR_Q, SEED_STATE_WEIGHT, strict=True)),
    *(_f(f"LQR_R_{k}", v, 1e-6, 1e8, u, f"LQR input weight diag(R) on {what}")
      for (k, u, what), v in zip(_LQR_R, SEED_INPUT_WEIGHT, strict=True)),
    # CTRL_TYPE 0's integrals (flight.lqr_tracking): not the seed's, ours
    _f("LQR_I_XY", SEED_INTEGRAL_WEIGHT[0], 0.0, 1e8, "1/(m s)^2", "LQR weight on the X and Y error integrals"),
    _f("LQR_I_Z", SEED_INTEGRAL_WEIGHT[2], 0.0, 1e8, "1/(m s)^2", "LQR weight on the Z error integral"),
    _f("LQR_I_YAW", SEED_INTEGRAL_WEIGHT[3], 0.0, 1e8, "1/(rad s)^2", "LQR weight on the yaw error integral"),
    _f("LQR_DIST_HZ", LqrSettings.disturbance_hz, 0.0, 20.0, "Hz",
       "LQR external force estimate (accelerometer) fed forward: low-pass cut-off, 0 = off"),
    # Tracking controller gains: flight.tracking.TrackingSettings' fields, defaults and ranges.
    _tracking("TRK_KP_XY", "pos_gain_xy"),
    _tracking("TRK_KD_XY", "vel_gain_xy"),
    _tracking("TRK_KI_XY", "int_gain_xy"),
    _tracking("TRK_KP_Z", "pos_gain_z"),
    _tracking("TRK_KD_Z", "vel_gain_z"),
    _tracking("TRK_KI_Z", "int_gain_z"),
    # Speeds, altitudes, arming, failsafes: autopilot.settings.Settings' defaults, in ArduPilot's
    # names and units (see module docstring).
    _setting("WPNAV_SPEED", "speed_h_m_s", 20, 2000, "cm/s", "horizontal speed in AUTO and GUIDED", to_si=0.01),
    _setting("WPNAV_SPEED_UP", "speed_up_m_s", 10, 1000, "cm/s", "climb speed in AUTO and GUIDED", to_si=0.01),
    _setting("WPNAV_SPEED_DN", "speed_dn_m_s", 10, 500, "cm/s", "descent speed in AUTO and GUIDED", to_si=0.01),
    _setting("WPNAV_ACCEL", "accel_m_s2", 50, 500, "cm/s/s", "acceleration limit of the position references",
             to_si=0.01),
    _setting("WPNAV_RADIUS", "wp_radius_m", 5, 1000, "cm", "a waypoint is reached within this distance", to_si=0.01),
    _setting("LAND_SPEED", "land_speed_m_s", 30, 200, "cm/s", "descent speed of the final landing stage", to_si=0.01),
    _setting("LAND_ALT_LOW", "land_alt_low_m", 100, 10000, "cm", "below this height LAND descends at LAND_SPEED",
             to_si=0.01),
    _setting("ANGLE_MAX", "angle_max_rad", 1000, 8000, "cdeg", "lean angle at full stick (STABILIZE, ALT_HOLD)",
             to_si=math.pi / 18000.0),
    _setting("PILOT_SPEED_UP", "pilot_speed_up_m_s", 50, 500, "cm/s", "climb rate at full throttle (ALT_HOLD, LOITER)",
             to_si=0.01),
    _setting("LOIT_SPEED", "pilot_speed_h_m_s", 20, 2000, "cm/s", "horizontal speed at full stick in LOITER",
             to_si=0.01),
    _setting("RTL_ALT", "rtl_alt_m", 200, 300000, "cm", "RTL return altitude above home", to_si=0.01),
    _setting("TKOFF_ALT", "takeoff_alt_m", 1.0, 100.0, "m", "take-off altitude above home when none is given"),
    _setting("ARMING_CHECK", "arming_check", 0, 1, "",
             "pre-arm checks: 1 all (estimate, GPS, home, battery, throttle), 0 none", integer=True),
    _setting("DISARM_DELAY", "disarm_delay_s", 0, 127, "s", "disarm after this long landed and idle (0: never)",
             integer=True),
    _setting("GUID_TIMEOUT", "guided_timeout_s", 0.1, 5.0, "s", "GUIDED velocity targets hold this long"),
    _setting("FS_EKF_TIMEOUT", "ekf_timeout_s", 0.1, 5.0, "s", "estimator silent or unhealthy this long: land"),
    _setting("FS_GCS_ENABLE", "gcs_failsafe", 0, 1, "", "GCS failsafe: 0 off, 1 RTL when the GCS heartbeat is lost in GUIDED",
             integer=True),
    _setting("FS_GCS_TIMEOUT", "gcs_timeout_s", 2.0, 120.0, "s", "no GCS heartbeat this long: GCS failsafe"),
    _setting("RC_FS_TIMEOUT", "rc_timeout_s", 0.1, 10.0, "s",
             "no stick input this long in a manual mode while flying: land"),
    # Battery (autopilot.battery's model option) and identity.
    _i("BATT_CAPACITY", _BATTERY["capacity_mah"].default, 100, 50000, "mAh", "battery capacity"),
    _i("SYSID_THISMAV", 1, 1, 255, "", "MAVLink system id of this vehicle (fixed)", read_only=True),
)


# The estimator's share of the table: parameter -> keyword of estimator.make("ins", ...). The
# filter runs in the estimator process, so these are read when it starts (`--params FILE`, which
# `quadsitl run --params` passes to it), not changed under a running filter.
INS_EKF_OPTIONS = {"EKF_GPS_H_NOISE": "gnss_hpos_noise_m", "EKF_GPS_V_NOISE": "gnss_vpos_noise_m",
                   "EKF_GPS_VEL_NSE": "gnss_vel_noise_m_s", "EKF_BARO_NOISE": "baro_noise_pa",
                   "EKF_ACC_NOISE": "accel_noise_density", "EKF_GYR_NOISE": "gyro_noise_density"}


# Every parameter that belongs to the estimator process.
ESTIMATOR_PARAMS = frozenset(INS_EKF_OPTIONS) | {"SEED_QT_GPS"}


def ins_ekf_options(store: "ParameterStore") -> dict:
    """The ins filter's keyword arguments from a parameter store (SI values)."""
    return {arg: store.si(name) for name, arg in INS_EKF_OPTIONS.items()}


# Parameters that filters of the user's declare (`declare_filter`): every ParameterStore made after
# the declaration has them, after PARAMETERS.
_DECLARED: dict[str, Param] = {}


def filter_parameters(name: str) -> dict[str, str]:
    """Parameter -> keyword argument of the filter `name` (estimator.make's names): the ins
    filter's EKF_*, and for a filter of the user's what its factory declares in PARAMETERS,
    {NAME: (keyword, min, max, unit, description)} (the default is the keyword's default)."""
    if name == "ins":
        return dict(INS_EKF_OPTIONS)
    if name in ("seed", "truth", "external"):
        return {}
    import estimator
    declared = getattr(estimator.resolve(name), "PARAMETERS", None) or {}
    return {pname: spec[0] for pname, spec in declared.items()}


def filter_reads(name: str) -> frozenset:
    """The parameters the filter `name` reads (`estimator_options`): ins its EKF_*, seed
    SEED_QT_GPS, a filter of the user's those it declares; none for the truth or an external
    estimator (whose process reads what it likes)."""
    if name == "seed":
        return frozenset({"SEED_QT_GPS"})
    return frozenset(filter_parameters(name))


def declared_names() -> frozenset:
    """The names `declare_filter` has added in this process."""
    return frozenset(_DECLARED)


def declare_filter(name: str) -> tuple[Param, ...]:
    """Add the parameters the filter `name` declares (see `filter_parameters`) to every
    ParameterStore made from now on, so that `--set`, sweeps and parameter files take them;
    ValueError naming what is wrong with a declaration. The built-in filters' are in PARAMETERS."""
    if name in ("ins", "seed", "truth", "external"):
        return ()
    import estimator
    factory = estimator.resolve(name)
    declared = getattr(factory, "PARAMETERS", None) or {}
    if not isinstance(declared, dict):
        raise ValueError(f"filter {name!r}: PARAMETERS must be a dict NAME -> (keyword, min, max, unit, "
                         f"description), got {type(declared).__name__}")
    try:
        keywords = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        keywords = {}
    out = []
    for pname, spec in declared.items():
        where = f"filter {name!r}: PARAMETERS[{pname!r}]"
        if not (isinstance(spec, tuple) and len(spec) == 5):
            raise ValueError(f"{where}: want (keyword, min, max, unit, description), got {spec!r}")
        keyword, lo, hi, unit, description = spec
        default = keywords[keyword].default if keyword in keywords else inspect.Parameter.empty
        if default is inspect.Parameter.empty or isinstance(default, bool) or not isinstance(default, (int, float)):
            raise ValueError(f"{where}: its keyword {keyword!r} must be an argument of the filter with a number "
                             f"as default")
        param = _f(pname, default, lo, hi, unit, f"{description} (filter {name})")
        if pname in {p.name for p in PARAMETERS}:
            raise ValueError(f"{where}: {pname} is a parameter of the vehicle already")
        _check_table([*PARAMETERS, *(p for n, p in _DECLARED.items() if n != pname), param])
        _DECLARED[pname] = param
        out.append(param)
    return tuple(out)


def estimator_options(store: "ParameterStore", name: str) -> dict:
    """estimator.make(name, ...)'s keyword arguments from the parameter store: the EKF_* noises
    for ins, SEED_QT_GPS in the seed filter's Q_t (its other entries as tuned) for seed, and
    for a filter of the user's the parameters it declares (`declare_filter`)."""
    if name == "ins":
        return ins_ekf_options(store)
    if name != "seed":
        return {keyword: store.si(pname) for pname, keyword in filter_parameters(name).items() if pname in store}
    q_t = list(SEED_MEAS_NOISE)
    q_t[6] = q_t[7] = store.si("SEED_QT_GPS")
    return {"meas_noise": tuple(q_t)}


def _float32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _check_table(table: Iterable[Param]) -> dict[str, Param]:
    by_name: dict[str, Param] = {}
    for p in table:
        if len(p.name) > NAME_MAX or not _NAME_RE.match(p.name):
            raise ValueError(f"parameter name {p.name!r}: want <= {NAME_MAX} chars of A-Z 0-9 _")
        if p.name in by_name:
            raise ValueError(f"parameter {p.name} declared twice")
        if p.type not in _TYPE_NAMES:
            raise ValueError(f"parameter {p.name}: type {p.type}, want REAL32 ({REAL32}) or INT32 ({INT32})")
        if not (p.min <= p.default <= p.max):
            raise ValueError(f"parameter {p.name}: default {p.default} outside [{p.min}, {p.max}]")
        by_name[p.name] = p
    return by_name


_check_table(PARAMETERS)


class SetOutcome(enum.Enum):
    ACCEPTED = "accepted"
    UNKNOWN_NAME = "unknown name"
    NOT_A_NUMBER = "not a finite number"
    NOT_AN_INTEGER = "not an integer"
    OUT_OF_RANGE = "out of range"
    READ_ONLY = "read-only"


@dataclass(frozen=True)
class SetResult:
    """What a set did. `value` is the parameter's value afterwards (the old one if refused)."""

    outcome: SetOutcome
    name: str
    value: float | None
    message: str  # for logs; names the parameter, the value and what was expected
    brief: str = ""  # the same in <= 50 characters where possible, for STATUSTEXT

    @property
    def ok(self) -> bool:
        return self.outcome is SetOutcome.ACCEPTED


@dataclass
class LoadReport:
    """What `ParameterStore.load` did with each line of the file."""

    path: str
    applied: list[str] = field(default_factory=list)  # names set from the file
    unknown: list[str] = field(default_factory=list)  # names not in the table (ignored)
    rejected: list[str] = field(default_factory=list)  # messages for malformed lines and refused values

    def problems(self, ignore=frozenset()) -> list[str]:
        """What went wrong, one sentence each; unknown names in `ignore` left out."""
        return [f"{self.path}: unknown parameter {n} not used here (kept in the file: another process's, or a typo)"
                for n in self.unknown if n not in ignore] + \
               [f"{self.path}: {m}" for m in self.rejected]


def _fmt(x: float) -> str:
    return f"{x:g}"


class ParameterStore:
    """Current values of the declared parameters, validated on every write.

    get(name) -> value in wire units (float for REAL32, int for INT32); si(name) -> SI value.
    set(name, value) -> SetResult (never raises). on_change(callback, *names): callback(name, value)
    after every accepted change of a value (all parameters when no names are given).
    With a `path`, the file is loaded at construction (report in `load_report`) and rewritten
    atomically after each accepted change (`autosave`).
    """

    def __init__(self, table: tuple[Param, ...] | None = None, path: str | os.PathLike | None = None,
                 autosave: bool = True) -> None:
        """table: the declared parameters (default: PARAMETERS and those of `declare_filter`)."""
        if table is None:
            table = PARAMETERS + tuple(_DECLARED.values())
        self._params = _check_table(table)
        self.table = tuple(table)
        self._values: dict[str, float] = {p.name: p.default for p in self.table}
        self._callbacks: list[tuple[frozenset[str] | None, Callable[[str, float], None]]] = []
        self.path = os.fspath(path) if path is not None else None
        self.autosave = autosave
        self._foreign: dict[str, str] = {}  # NAME -> value text of the file's lines not in the table
        self.load_report: LoadReport | None = self.load() if self.path is not None else None

    # -- access ---------------------------------------------------------------------------------
    def __contains__(self, name: str) -> bool:
        return name in self._params

    def __len__(self) -> int:
        return len(self.table)

    def param(self, name: str) -> Param:
        try:
            return self._params[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r}; declared: {', '.join(self._params)}") from None

    def get(self, name: str) -> float:
        self.param(name)
        return self._values[name]

    __getitem__ = get

    def si(self, name: str) -> float:
        """The value in SI units (wire value times `Param.to_si`)."""
        return self.get(name) * self.param(name).to_si

    def index(self, name: str) -> int:
        self.param(name)
        return next(i for i, p in enumerate(self.table) if p.name == name)

    def items(self) -> list[tuple[str, float]]:
        return [(p.name, self._values[p.name]) for p in self.table]

    # -- validation and writes -----------------------------------------------------------------
    def check(self, name: str, value: float, *, allow_read_only: bool = False) -> SetResult:
        """Validate without writing. ACCEPTED carries the value as it would be stored."""
        if name not in self._params:
            return SetResult(SetOutcome.UNKNOWN_NAME, name, None, f"unknown parameter {name!r}")
        p = self._params[name]
        old = self._values[name]
        rng = f"[{_fmt(p.min)}, {_fmt(p.max)}]{' ' + p.unit if p.unit else ''}"
        short_rng = f"[{_fmt(p.min)},{_fmt(p.max)}]{' ' + p.unit if p.unit else ''}"
        if p.read_only and not allow_read_only:
            return SetResult(SetOutcome.READ_ONLY, name, old, f"{name} is read-only (stays {_fmt(old)})")
        try:
            v = float(value)
        except (TypeError, ValueError):
            return SetResult(SetOutcome.NOT_A_NUMBER, name, old, f"{name} = {value!r} refused: not a number")
        if not math.isfinite(v):
            return SetResult(SetOutcome.NOT_A_NUMBER, name, old, f"{name} = {_fmt(v)} refused: want a number in {rng}",
                             f"{name}={_fmt(v)} refused, want {short_rng}")
        if p.type == INT32:
            if v != int(v):
                return SetResult(SetOutcome.NOT_AN_INTEGER, name, old,
                                 f"{name} = {_fmt(v)} refused: integer parameter, want an integer in {rng}",
                                 f"{name}={_fmt(v)} refused, want integer {short_rng}")
            v = int(v)
        # Values arrive as float32: accept a bound that float32 rounded by one ulp.
        if not (min(p.min, _float32(p.min)) <= v <= max(p.max, _float32(p.max))):
            return SetResult(SetOutcome.OUT_OF_RANGE, name, old, f"{name} = {_fmt(v)} refused: outside {rng}",
                             f"{name}={_fmt(v)} not in {short_rng}")
        if p.type == REAL32:
            v = min(max(v, p.min), p.max)
        return SetResult(SetOutcome.ACCEPTED, name, v, f"{name} = {_fmt(v)}")

    def set(self, name: str, value: float) -> SetResult:
        result = self.check(name, value)
        if not result.ok:
            return result
        changed = self._values[name] != result.value
        self._values[name] = result.value
        if changed:
            if self.autosave and self.path is not None:
                self.save()
            for names, callback in self._callbacks:
                if names is None or name in names:
                    callback(name, result.value)
        return result

    def on_change(self, callback: Callable[[str, float], None], *names: str) -> None:
        for n in names:
            self.param(n)  # fail now on a typo, not silently never
        self._callbacks.append((frozenset(names) if names else None, callback))

    # -- persistence ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike | None = None) -> str:
        """Write every parameter as NAME=value, atomically (temp file in the same folder + rename)."""
        path = os.fspath(path) if path is not None else self.path
        if path is None:
            raise ValueError("ParameterStore.save: no path given and the store has none")
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        lines = ["# quadsitl vehicle parameters: NAME=value, wire units (see mavlink_bridge/params.py)"]
        lines += [f"{n}={v!r}" for n, v in self.items()]
        lines += [f"{n}={v}" for n, v in self._foreign.items()]  # not ours: kept as the file had them
        fd, tmp = tempfile.mkstemp(prefix=".params-", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write("\n".join(lines) + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    def load(self, path: str | os.PathLike | None = None) -> LoadReport:
        """Apply NAME=value lines from the file. A missing file is not an error (defaults stay).
        Unknown names, malformed lines and refused values are reported and ignored; read-only
        parameters are loaded (they are read-only on the wire, not in the config file)."""
        path = os.fspath(path) if path is not None else self.path
        report = LoadReport(path=str(path))
        try:
            with open(path, "r", encoding="utf-8", errors="replace") as f:
                text = f.read()
        except FileNotFoundError:
            return report
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            name, sep, value = (s.strip() for s in line.partition("="))
            if not sep or not name:
                report.rejected.append(f"line {lineno}: {raw[:60]!r} is not NAME=value")
                continue
            if name not in self._params:
                report.unknown.append(name)
                self._foreign[name] = value  # another process's (a filter's) or a typo: written back by save
                continue
            try:
                number = float(value)
            except ValueError:
                report.rejected.append(f"line {lineno}: {name} = {value[:30]!r} is not a number; default kept")
                continue
            result = self.check(name, number, allow_read_only=True)
            if not result.ok:
                report.rejected.append(f"line {lineno}: {result.message}; default kept")
                continue
            self._values[name] = result.value
            report.applied.append(name)
        return report


# ------------------------------------------------------------------------------------------------
# Wire side
# ------------------------------------------------------------------------------------------------
STATUSTEXT_MAX = 50


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> mavlink.MAVLink_statustext_message:
    """A single-chunk STATUSTEXT; text longer than 50 characters is cut with '...'."""
    if len(text) > STATUSTEXT_MAX:
        text = text[:STATUSTEXT_MAX - 3] + "..."
    return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace"), 0, 0)


# MAVLink FTP (https://mavlink.io/en/services/ftp.html): payload header bytes
# seq u16 | session u8 | opcode u8 | size u8 | req_opcode u8 | burst_complete u8 | padding u8 |
# offset u32 | data[239]. A NAK echoes the session, answers seq + 1, carries the request's opcode
# in req_opcode and the error code in data[0].
FTP_OPCODE_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = mavlink.MAV_FTP_ERR_UNKNOWNCOMMAND  # 7
FTP_ERR_FILE_NOT_FOUND = mavlink.MAV_FTP_ERR_FILENOTFOUND  # 10
_FTP_PATH_OPCODES = {3, 4, 6, 8, 9, 10, 11, 12, 13, 14}  # ListDirectory, Open*, Create*, Remove*, Truncate, Rename, CRC
_FTP_PAYLOAD_LEN = 251


class ParamProtocol:
    """MAVLink parameter protocol over a ParameterStore, plus a MAVLink FTP refusal.

    handle(msg) -> list of reply messages (pymavlink ardupilotmega message objects; the caller
    packs them as system `sysid`, component `compid`). Messages addressed to another system or
    component, and message types it does not serve, return [].
    """

    SERVED = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "FILE_TRANSFER_PROTOCOL")

    def __init__(self, store: ParameterStore, sysid: int = 1, compid: int = 1) -> None:
        self.store = store
        self.sysid = sysid
        self.compid = compid

    def _for_us(self, msg) -> bool:
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, self.compid)

    def param_value(self, name: str) -> mavlink.MAVLink_param_value_message:
        p = self.store.param(name)
        # C cast for INT32 (PARAM_ENCODE_C_CAST): the float carries the integer's value.
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), float(self.store.get(name)), p.type,
                                                   len(self.store), self.store.index(name))

    def handle(self, msg) -> list:
        kind = msg.get_type()
        if kind not in self.SERVED or not self._for_us(msg):
            return []
        if kind == "PARAM_REQUEST_LIST":
            return [self.param_value(p.name) for p in self.store.table]
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(self.store):
                    return []
                return [self.param_value(self.store.table[msg.param_index].name)]
            name = _param_id(msg.param_id)
            return [self.param_value(name)] if name in self.store else []
        if kind == "PARAM_SET":
            return self._param_set(msg)
        return self._ftp_nak(msg)

    def _param_set(self, msg) -> list:
        name = _param_id(msg.param_id)
        # The declared type wins: ArduPilot also casts whatever type a client sends, and the echo
        # tells the client the real type. A non-integral value for an INT32 is refused by check().
        result = self.store.set(name, msg.param_value)
        if result.outcome is SetOutcome.UNKNOWN_NAME:
            return [statustext(f"PARAM_SET: unknown parameter {name}")]
        replies = [self.param_value(name)]
        if not result.ok:
            replies.append(statustext(result.message if len(result.message) <= STATUSTEXT_MAX
                                      else result.brief or result.message))
        return replies

    def _ftp_nak(self, msg) -> list:
        req = bytes(msg.payload)
        if len(req) < 12:
            return []
        seq, session, opcode = struct.unpack_from("<HBB", req, 0)
        if opcode >= 128:  # an ACK or NAK is a reply, never a request
            return []
        error = FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_PATH_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OPCODE_NAK, 1, opcode, 0, 0, 0)
        payload = header + bytes([error])
        payload += bytes(_FTP_PAYLOAD_LEN - len(payload))
        return [mavlink.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                               list(payload))]


def _param_id(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]
