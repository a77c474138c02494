"""The autopilot: what the vehicle decides each tick, with no socket and no MAVLink in it.

Inputs (SI, NED, body FRD; times in integer microseconds of sim time):
- `on_estimate(Estimate)`: the estimator process's LOCAL_POSITION_NED + ATTITUDE of one tick;
  `on_estimator_health(...)`: its ESTIMATOR_STATUS flags, 10 Hz;
- `on_imu` / `on_baro`: the simulator's raw sensors, for the fallback attitude the vehicle keeps
  for itself (`autopilot.fallback`);
- `on_gps(fix_ok)`, `on_manual(...)` (sticks), `on_gcs(...)` (a ground station was heard);
- commands: `arm`, `disarm`, `set_mode`, `takeoff`, `land`, `rtl`, `guided_position`,
  `guided_velocity`, `reposition`, `change_speed`, `set_mission`, `start_mission`,
  `set_mission_current`. Each returns a `Verdict` (MAV_RESULT name and a reason).

Output: `step(t_us, wall_s)` -> four motor commands in [0, 1] for the next tick, plus `events`
(named, for STATUSTEXT and the log) and `reached` (mission items reached).

Rules (ArduCopter's where the issue is silent; docs/vehicle.md lists them):
- Arming needs a fresh, healthy estimate with a position (home is set there), an armable
  mode (not RTL, LAND, BRAKE) and, in the manual modes, throttle low.
- Position modes (GUIDED, AUTO, LOITER, RTL, BRAKE) need the estimator's horizontal position;
  AUTO needs a mission with something to fly.
- Failsafes, each a named event: EKF (estimate silent or without attitude for FS_EKF_TIMEOUT):
  LAND on the fallback attitude and barometric height rate; POSITION (horizontal position lost
  in a position mode): LAND without position hold; GCS (no ground station for FS_GCS_TIMEOUT
  in GUIDED, sim *and* wall time): RTL; RADIO (no stick input in a manual mode while flying):
  LAND.
- Landing ends with the land detector (thrust below 60 % of hover and vertical speed below
  0.3 m/s for 1 s), then a disarm 1 s later.
- A motor at full command (>= 0.98, 0.1 above the others' median) for 1 s while flying level
  (within 15 degrees) and not climbing (< 0.5 m/s) is a THRUST_LOSS warning naming it, as
  ArduCopter's "Potential Thrust Loss": a weak or failed rotor the others are making up for.
  Said once, again only after 10 s with no motor at full command. It changes nothing else.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

from flight import Mixer, TrackingController, make_controller
from flight.lqr import LqrSettings
from flight.tracking import TrackingSettings
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle

from .modes import ARMABLE_MODES, DO_CHANGE_SPEED, MANUAL_MODES, POSITION_MODES, LandedState, MissionState, Mode
from .mission_run import MissionPhase, MissionRun
from .navigator import Limits, Navigator
from .settings import Settings

TICK_US = 10_000
HOME_ACCURACY_M = 2.0  # home is set, and arming allowed, once the position is this good (1 sigma)
GPS_TIMEOUT_US = 1_000_000  # no GPS_RAW_INT for this long: no fix
RECOVERY_S = 1.0  # an estimator must answer this long before the vehicle flies on it again
STALE_ATTITUDE_US = 25_000  # an estimate older than this flies on the fallback's attitude
BATTERY_EVERY = 10  # ticks between battery updates
IDLE_COMMAND = 0.15  # motor command while armed on the ground (ArduCopter's MOT_SPIN_ARM)
LAND_DETECT_S = 1.0
LAND_DISARM_S = 1.0
LIFTOFF_HEIGHT_M = 0.5
SINK_LEAD_MAX_M = 3.0  # the attitude-only landing's height reference leads by at most this
THROTTLE_DEADZONE = 0.1  # half-width around mid-stick that means "hold altitude"
# ArduCopter's "Potential Thrust Loss": a motor at full command this long while flying
THRUST_LOSS_COMMAND = 0.98
THRUST_LOSS_S = 1.0
THRUST_LOSS_CLEAR_S = 10.0  # said again only after this long with no motor at full command
THRUST_LOSS_MARGIN = 0.1  # the motor at full command above the others' median by this much
THRUST_LOSS_TILT_RAD = math.radians(15.0)
THRUST_LOSS_CLIMB_M_S = 0.5


class Estimate(NamedTuple):
    """The estimator's output for one tick (LOCAL_POSITION_NED + ATTITUDE), SI."""

    time_us: int
    p_ned: tuple  # m
    v_ned: tuple  # m/s
    euler: tuple  # rad roll, pitch, yaw
    omega_body: tuple  # rad/s


class EstimatorHealth(NamedTuple):
    attitude: bool
    vertical: bool
    position_rel: bool  # horizontal position, possibly dead reckoning
    position_abs: bool  # horizontal position aided by GNSS now
    glitch: bool = False
    h_accuracy_m: float = 0.0  # 1-sigma horizontal position accuracy the estimator reports


class Verdict(NamedTuple):
    result: str  # MAV_RESULT name without the prefix: ACCEPTED, DENIED, TEMPORARILY_REJECTED, FAILED, UNSUPPORTED
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == "ACCEPTED"


ACCEPTED = Verdict("ACCEPTED")


class Event(NamedTuple):
    time_us: int
    name: str  # e.g. ARMED, MODE, FAILSAFE_EKF: stable, for tests and logs
    severity: str  # INFO, NOTICE, WARNING, CRITICAL
    text: str  # what a pilot reads (STATUSTEXT, <= 50 characters where possible)


class MissionStep(NamedTuple):
    """A mission item as the autopilot flies it. alt_frame: "amsl" (altitude above the origin's
    datum), "home" (above home) or "none" (the item has no position)."""

    seq: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    alt_frame: str


@dataclass
class _Manual:
    roll: float = 0.0  # [-1, 1], right positive
    pitch: float = 0.0  # [-1, 1], forward (nose down) positive
    throttle: float = 0.0  # [0, 1]
    yaw: float = 0.0  # [-1, 1], clockwise positive
    t_us: int | None = None
    wall_s: float = -math.inf


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


class Autopilot:
    def __init__(self, settings: Settings = Settings(), vehicle: Vehicle = SEED_VEHICLE,
                 lqr: LqrSettings = LqrSettings(), tracking: TrackingSettings = TrackingSettings(),
                 fallback=None, battery=None) -> None:
        self.vehicle = vehicle
        self._m = vehicle.mass_kg
        self._g = SEED_WORLD.gravity_m_s2
        self._hover_n = self._m * self._g
        self._f_max = vehicle.thrust_max_n
        self.lqr_settings = lqr
        self.tracking_settings = tracking
        self.mixer = Mixer(vehicle)
        self.attitude_ctl = TrackingController(tracking)  # manual modes and attitude-only landing
        self.settings = settings
        self._controller = make_controller(settings.controller, lqr if settings.controller == "seed" else tracking)
        self.navigator = Navigator(self._limits(settings))
        self.fallback = fallback
        self.battery = battery

        self.armed = False
        self.mode = Mode.STABILIZE
        self.landed_state = LandedState.ON_GROUND
        self.frame: LocalFrame | None = None  # the estimator's NED origin
        self.home_ned: tuple | None = None
        self.gps_fix = False
        self.estimate: Estimate | None = None
        self.health: EstimatorHealth | None = None
        self.health_time_us: int | None = None
        self.on_fallback = False  # flying on the vehicle's own attitude (EKF failsafe)
        self.failsafes: set[str] = set()
        self.events: list[Event] = []
        self.reached: list[int] = []
        self.mission_steps: tuple = ()
        self.mission_current = 0  # index into mission_steps
        self.mission_state = MissionState.NO_MISSION
        self._run: MissionRun | None = None
        self._manual = _Manual()
        self._gcs_heard: tuple[int, float] | None = None  # (sim us, wall s) of the last GCS message
        self._velocity_until_s: float | None = None  # GUIDED velocity target expires then
        self._land_phase = ""  # LAND / RTL: "", "descend", "landed"
        self._rtl_phase = ""
        self._landed_since_s: float | None = None
        self._idle_since_s: float | None = None
        self._t_s = 0.0
        self._t_us = 0
        self._wall_s = 0.0
        self._last_thrust_n = 0.0
        self._alt_hold_z: float | None = None
        self._last_climb = 0.0  # ALT_HOLD's climb-rate demand of the last tick (m/s, up)
        self._sink_z_ref: float | None = None  # the attitude-only landing's height reference (m NED)
        self._unhealthy_since_us: int | None = None
        self._gps_seen_us: int | None = None
        self._gps_lost = True  # announced once a first fix came and went
        self._yaw_rate_rad_s = 0.0  # GUIDED: a setpoint's yaw rate, integrated into the reference yaw
        self._failsafe_at_us = 0
        self._back_since_us: int | None = None
        self._yaw_hold = 0.0
        self.commands = (0.0, 0.0, 0.0, 0.0)
        self._battery_ticks = BATTERY_EVERY - 1  # the first tick updates the battery
        self.saturated = False
        self._active_ctl = None  # the controller that flew the last tick
        self._full_since_s: float | None = None  # a motor at full command since (sim s)
        self._full_clear_since_s: float | None = None
        self._thrust_loss_said = False

    # ---- settings ------------------------------------------------------------------------------
    @staticmethod
    def _limits(s: Settings) -> Limits:
        return Limits(s.speed_h_m_s, s.speed_up_m_s, s.speed_dn_m_s, s.accel_m_s2)

    def apply_settings(self, settings: Settings, lqr: LqrSettings | None = None,
                       tracking: TrackingSettings | None = None) -> Verdict:
        """New settings, live. The controller (type, LQR weights, tracking gains) changes only
        on the ground: a new controller in flight starts from cold integrators."""
        lqr = lqr or self.lqr_settings
        tracking = tracking or self.tracking_settings
        controller_changed = (settings.controller != self.settings.controller or lqr != self.lqr_settings
                              or tracking != self.tracking_settings)
        if controller_changed and self.flying:
            return Verdict("TEMPORARILY_REJECTED", "controller changes only on the ground")
        if controller_changed:
            try:
                ctl = make_controller(settings.controller, lqr if settings.controller == "seed" else tracking)
            except ValueError as err:
                return Verdict("DENIED", str(err))
            self._controller, self.lqr_settings, self.tracking_settings = ctl, lqr, tracking
            self.attitude_ctl = TrackingController(tracking)
        self.settings = settings
        self.navigator.limits = self._limits(settings)
        return ACCEPTED

    # ---- inputs --------------------------------------------------------------------------------
    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        if self.frame is None and _finite((lat_deg, lon_deg, alt_m)):
            self.frame = LocalFrame(lat_deg, lon_deg, alt_m)

    def on_estimate(self, est: Estimate) -> None:
        # one sum is NaN or infinite if any term is (and costs a fifth of checking each)
        if est.time_us is None or not math.isfinite(sum(est.p_ned) + sum(est.v_ned) + sum(est.euler)
                                                    + sum(est.omega_body)):
            return  # treated as silence: the EKF failsafe counts it
        self.estimate = est
        if self.fallback is not None and est.time_us % 100_000 == 0:
            self.fallback.seed_from(est.time_us, est.euler, est.omega_body, est.p_ned[2], est.v_ned[2],
                                    position_ne_m=est.p_ned[:2])

    def on_estimator_health(self, t_us: int, health: EstimatorHealth) -> None:
        self.health = health
        self.health_time_us = t_us

    def on_imu(self, sample) -> None:
        if self.fallback is not None:
            self.fallback.on_imu(sample)

    def on_baro(self, sample) -> None:
        if self.fallback is not None:
            self.fallback.on_baro(sample)

    def on_gps(self, fix_ok: bool) -> None:
        self.gps_fix = bool(fix_ok)
        self._gps_seen_us = self._t_us

    def on_manual(self, t_us: int, wall_s: float, roll: float, pitch: float, throttle: float, yaw: float) -> None:
        """Sticks, normalised: roll, pitch, yaw in [-1, 1], throttle in [0, 1] (clipped)."""
        m = self._manual
        m.roll, m.pitch = min(max(roll, -1.0), 1.0), min(max(pitch, -1.0), 1.0)
        m.throttle, m.yaw = min(max(throttle, 0.0), 1.0), min(max(yaw, -1.0), 1.0)
        m.t_us, m.wall_s = t_us, wall_s
        self.failsafes.discard("RADIO")

    def on_gcs(self, t_us: int, wall_s: float) -> None:
        self._gcs_heard = (t_us, wall_s)

    # ---- state ---------------------------------------------------------------------------------
    @property
    def flying(self) -> bool:
        return self.landed_state != LandedState.ON_GROUND

    def event(self, name: str, severity: str, text: str) -> None:
        self.events.append(Event(self._t_us, name, severity, text))

    def pop_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    def pop_reached(self) -> list[int]:
        out, self.reached = self.reached, []
        return out

    @property
    def time_s(self) -> float:
        """Sim time of the latest step (s)."""
        return self._t_s

    def estimate_fresh(self, max_age_s: float | None = None) -> bool:
        est = self.estimate
        age = self.settings.ekf_timeout_s if max_age_s is None else max_age_s
        return est is not None and self._t_us - est.time_us <= age * 1e6

    def position_ok(self) -> bool:
        """A horizontal position the position modes may fly on."""
        h = self.health
        return self.estimate_fresh() and h is not None and h.position_rel and not self.on_fallback

    def _position_abs_ok(self) -> bool:
        """A position aided by GNSS now: what entering a position mode (and arming) needs; flying
        on in one only needs `position_ok` (dead reckoning through a short outage)."""
        h = self.health
        return self.position_ok() and h.position_abs and self.gps_fix

    def home_geodetic(self):
        if self.frame is None or self.home_ned is None:
            return None
        return self.frame.to_geodetic(*self.home_ned)

    def state_vector(self):
        """[phi theta psi p q r u v w X Y Z] from the estimate (None without one)."""
        est = self.estimate
        if est is None:
            return None
        phi, th, psi = est.euler
        p, q, r = est.omega_body
        fb = self.fallback
        age_us = self._t_us - est.time_us
        if fb is not None and age_us > 0 and fb.time_us is not None:
            # An estimate older than this tick (lost or late on the way, in real time): the rates
            # are this tick's gyro less the bias, as ArduPilot's rate loop flies on the gyro,
            # not on a delayed estimate. Older than STALE_ATTITUDE_US its attitude is stale too,
            # and 0.5 s of a stale attitude (the EKF failsafe's delay) is enough to flip the
            # vehicle: then the fallback's attitude, with position and velocity from the last
            # estimate meanwhile.
            p, q, r = fb.omega_body_rad_s
            if age_us > STALE_ATTITUDE_US:
                phi, th, psi = fb.euler_rad
        vn, ve, vd = est.v_ned
        sph, cph, sth, cth, sps, cps = (math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi),
                                        math.cos(psi))
        # v_body = R^T v_ned, R = body -> NED (Z-Y-X)
        u = cth * cps * vn + cth * sps * ve - sth * vd
        v = (sph * sth * cps - cph * sps) * vn + (sph * sth * sps + cph * cps) * ve + sph * cth * vd
        w = (cph * sth * cps + sph * sps) * vn + (cph * sth * sps - sph * cps) * ve + cph * cth * vd
        x, y, z = est.p_ned
        return [phi, th, psi, p, q, r, u, v, w, x, y, z]

    def height_above_home_m(self) -> float:
        nav = self.nav_state()
        if nav is None or self.home_ned is None:
            return 0.0
        return self.home_ned[2] - nav.p_ned[2]

    def nav_state(self) -> Estimate | None:
        """What the vehicle believes now, for telemetry and height rules: the estimate while it is
        fresh; on the fallback, its attitude, rates, height and climb rate with the last
        estimated horizontal position (horizontal velocity unknown: reported as 0)."""
        est = self.estimate
        if est is None:
            return None
        fb = self.fallback
        if (fb is None or fb.time_us is None or self._t_us - est.time_us <= STALE_ATTITUDE_US
                or not math.isfinite(fb.z_ned + fb.vz_ned)):  # a fallback without a barometer sample yet
            return est
        return Estimate(fb.time_us, (est.p_ned[0], est.p_ned[1], fb.z_ned), (0.0, 0.0, fb.vz_ned), fb.euler_rad,
                        fb.omega_body_rad_s)

    # ---- commands ------------------------------------------------------------------------------
    def prearm_failure(self) -> str | None:
        """Why the vehicle may not arm now, or None."""
        if not self.estimate_fresh():
            return "PreArm: waiting for the estimator"
        h = self.health
        if h is None or not h.attitude or not h.vertical:
            return "PreArm: estimator not healthy"
        if not h.position_abs:
            return "PreArm: need a GPS position estimate"
        if not h.h_accuracy_m <= HOME_ACCURACY_M:
            return f"PreArm: position accuracy {h.h_accuracy_m:.1f} m > {HOME_ACCURACY_M:g} m"
        if not self.gps_fix:
            return "PreArm: GPS: no 3D fix"
        if self.home_ned is None:
            return "PreArm: home not set"
        if self.battery is not None and self.battery.remaining_fraction < 0.1:
            return "PreArm: battery below 10%"
        if self.mode in MANUAL_MODES and self._manual.t_us is not None and self._manual.throttle > 0.05:
            return "PreArm: throttle not low"
        if self.on_fallback:
            return "PreArm: in EKF failsafe"
        return None

    def arm(self, force: bool = False) -> Verdict:
        if self.armed:
            return ACCEPTED
        if self.mode not in ARMABLE_MODES:
            return Verdict("FAILED", f"Arm: mode {self.mode.name} not armable")
        if self.mode == Mode.AUTO and not self._has_nav_items():
            return Verdict("FAILED", "Arm: AUTO with no mission")
        why = None if force or not self.settings.arming_check else self.prearm_failure()
        if why:
            return Verdict("FAILED", why)
        if self.estimate is not None:
            self.home_ned = tuple(self.estimate.p_ned)
        self.armed = True
        self.landed_state = LandedState.ON_GROUND
        self._idle_since_s = self._t_s
        self._yaw_hold = self.estimate.euler[2] if self.estimate is not None else 0.0
        self.event("ARMED", "INFO", "Arming motors")
        if self.mode == Mode.AUTO:
            self._start_run(0 if self.mission_state == MissionState.COMPLETE else self.mission_current)
        return ACCEPTED

    def disarm(self, force: bool = False) -> Verdict:
        if not self.armed:
            return ACCEPTED
        if self.flying and not force:
            return Verdict("DENIED", "Disarm: vehicle is flying (force with 21196)")
        self._disarm("DISARMED", "Disarming motors")
        return ACCEPTED

    def _disarm(self, name: str, text: str) -> None:
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self._run = None if self._run is None or self._run.phase != MissionPhase.DONE else self._run
        self._land_phase = self._rtl_phase = ""
        self.on_fallback = False
        self.failsafes.clear()  # each is about flying; on the ground the cause is checked afresh
        self.event(name, "INFO", text)

    def set_mode(self, mode: int) -> Verdict:
        try:
            mode = Mode(mode)
        except ValueError:
            return Verdict("UNSUPPORTED", f"unknown mode {mode}; expected one of "
                                          f"{', '.join(f'{m.name} {m.value}' for m in Mode)}")
        if mode == self.mode:
            return ACCEPTED
        if self.on_fallback and mode != Mode.LAND:
            return Verdict("FAILED", f"Mode {mode.name}: EKF failsafe, only LAND until the estimator is back")
        if mode in POSITION_MODES and not self._position_abs_ok():
            return Verdict("FAILED", f"Mode {mode.name} needs a GPS position estimate")
        if mode == Mode.AUTO and not self._has_nav_items():
            return Verdict("FAILED", "Mode AUTO: no mission")
        self._enter(mode)
        return ACCEPTED

    def _enter(self, mode: Mode, reason: str = "") -> None:
        self.mode = mode
        self._sink_z_ref = None
        self._land_phase = self._rtl_phase = ""
        self._velocity_until_s = None
        self._yaw_rate_rad_s = 0.0
        self._alt_hold_z = None
        self.event("MODE", "INFO", f"Mode {mode.name}" + (f": {reason}" if reason else ""))
        est = self.estimate
        if est is not None:
            self._yaw_hold = est.euler[2]
        if self.flying and mode in POSITION_MODES | {Mode.LAND} and self.position_ok():
            self.navigator.reset(self._t_s, est.p_ned, est.v_ned, est.euler[2])
        if mode == Mode.AUTO:
            if self.armed:
                self._start_run(self.mission_current)
        elif self._run is not None and self.mission_state == MissionState.ACTIVE:
            self.mission_state = MissionState.PAUSED
        if mode == Mode.LAND and self.flying:
            self.land_start()
        if mode == Mode.RTL:
            self._rtl_phase = "climb"
            if self.flying and self.position_ok():
                self.rtl_start()

    def takeoff(self, alt_m: float | None) -> Verdict:
        """NAV_TAKEOFF in GUIDED: climb to alt_m above home (TKOFF_ALT when None or NaN)."""
        if self.mode != Mode.GUIDED:
            return Verdict("FAILED", f"Takeoff: needs GUIDED, not {self.mode.name}")
        if not self.armed:
            return Verdict("FAILED", "Takeoff: not armed")
        if self.flying:
            return Verdict("FAILED", "Takeoff: already flying")
        alt = self.settings.takeoff_alt_m if alt_m is None or not math.isfinite(alt_m) else float(alt_m)
        if not 0.5 <= alt <= 1000.0:
            return Verdict("DENIED", f"Takeoff: altitude {alt:g} m outside [0.5, 1000] m")
        if not self.position_ok():
            return Verdict("FAILED", "Takeoff: no position estimate")
        self.liftoff(alt)
        return ACCEPTED

    def liftoff(self, alt_m: float) -> None:
        est = self.estimate
        self._reset_controllers()
        self.navigator.reset(self._t_s, est.p_ned, (0.0, 0.0, 0.0), est.euler[2])
        target = (est.p_ned[0], est.p_ned[1], self.home_ned[2] - alt_m)
        self.navigator.go_to(self._t_s, target, est.euler[2])
        self.landed_state = LandedState.TAKEOFF
        self._idle_since_s = None
        self.event("TAKEOFF", "INFO", f"Takeoff to {alt_m:g} m")

    def land(self) -> Verdict:
        return self.set_mode(Mode.LAND)

    def rtl(self) -> Verdict:
        return self.set_mode(Mode.RTL)

    def guided_position(self, p_ned, yaw_rad: float | None = None) -> Verdict:
        """Fly to p_ned (NED about the origin, m) in GUIDED; yaw_rad None keeps the heading."""
        if self.mode != Mode.GUIDED:
            return Verdict("DENIED", f"position target needs GUIDED, not {self.mode.name}")
        if not self.flying:
            return Verdict("TEMPORARILY_REJECTED", "position target: not flying (take off first)")
        if not self.position_ok():
            return Verdict("FAILED", "position target: no position estimate")
        if not _finite(p_ned) or (yaw_rad is not None and not math.isfinite(yaw_rad)):
            return Verdict("DENIED", f"position target {p_ned} / yaw {yaw_rad}: not finite")
        if self.landed_state == LandedState.TAKEOFF:
            self.landed_state = LandedState.IN_AIR
        self._velocity_until_s = None
        self._yaw_rate_rad_s = 0.0
        self.navigator.go_to(self._t_s, p_ned, yaw_rad)
        return ACCEPTED

    def guided_follow(self, p_ned, v_ned, a_ned=(0.0, 0.0, 0.0), yaw_rad: float | None = None) -> Verdict:
        """A moving target in GUIDED (position, velocity, acceleration at now, NED m, m/s, m/s^2):
        followed with its velocity and acceleration as feed-forward, extrapolated until the next
        one; like a velocity target it lasts GUID_TIMEOUT, then the vehicle stops."""
        if self.mode != Mode.GUIDED:
            return Verdict("DENIED", f"position-velocity target needs GUIDED, not {self.mode.name}")
        if not self.flying:
            return Verdict("TEMPORARILY_REJECTED", "position-velocity target: not flying (take off first)")
        if not self.position_ok():
            return Verdict("FAILED", "position-velocity target: no position estimate")
        if not (_finite(p_ned) and _finite(v_ned) and _finite(a_ned)) or (
                yaw_rad is not None and not math.isfinite(yaw_rad)):
            return Verdict("DENIED", f"target {p_ned} / {v_ned} / {a_ned}: not finite")
        if max(abs(v) for v in v_ned) > 50.0 or max(abs(a) for a in a_ned) > 20.0:
            return Verdict("DENIED", f"target velocity {v_ned} m/s / acceleration {a_ned} m/s^2: "
                                     f"want within 50 m/s and 20 m/s^2")
        if self.landed_state == LandedState.TAKEOFF:
            self.landed_state = LandedState.IN_AIR
        self._yaw_rate_rad_s = 0.0
        self.navigator.follow(self._t_s, p_ned, v_ned, a_ned, yaw_rad)
        self._velocity_until_s = self._t_s + self.settings.guided_timeout_s
        return ACCEPTED

    def guided_velocity(self, v_ned, yaw_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> Verdict:
        if self.mode != Mode.GUIDED:
            return Verdict("DENIED", f"velocity target needs GUIDED, not {self.mode.name}")
        if not self.flying:
            return Verdict("TEMPORARILY_REJECTED", "velocity target: not flying (take off first)")
        if not self.position_ok():
            return Verdict("FAILED", "velocity target: no position estimate")
        if not _finite(v_ned) or max(abs(v) for v in v_ned) > 50.0:
            return Verdict("DENIED", f"velocity target {v_ned} m/s: want finite and within 50 m/s")
        if self.landed_state == LandedState.TAKEOFF:
            self.landed_state = LandedState.IN_AIR
        if yaw_rate_rad_s is not None and not (math.isfinite(yaw_rate_rad_s) and abs(yaw_rate_rad_s) <= 10.0):
            return Verdict("DENIED", f"yaw rate {yaw_rate_rad_s} rad/s: want finite and within 10 rad/s")
        self.navigator.velocity(self._t_s, v_ned, yaw_rad)
        self._yaw_rate_rad_s = yaw_rate_rad_s or 0.0
        self._velocity_until_s = self._t_s + self.settings.guided_timeout_s
        return ACCEPTED

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None) -> Verdict:
        """DO_REPOSITION: fly to a geodetic point in GUIDED (switching to it when flying)."""
        if self.frame is None:
            return Verdict("FAILED", "reposition: no origin yet")
        if not self.flying:
            return Verdict("TEMPORARILY_REJECTED", "reposition: not flying")
        if self.mode != Mode.GUIDED:
            v = self.set_mode(Mode.GUIDED)
            if not v.ok:
                return v
        have_alt = alt_amsl_m is not None and math.isfinite(alt_amsl_m)
        n, e, d = self.frame.to_ned(lat_deg, lon_deg, alt_amsl_m if have_alt else self.frame.alt0_m)
        return self.guided_position((n, e, d if have_alt else self.estimate.p_ned[2]))

    def change_speed(self, speed_type: int, speed_m_s: float) -> Verdict:
        """DO_CHANGE_SPEED: 0/1 horizontal, 2 climb, 3 descent (m/s); -1 (the spec's "no change")
        or NaN (unset) keeps the speed."""
        if math.isnan(speed_m_s) or speed_m_s == -1.0:
            return ACCEPTED  # "no change"
        if not 0.2 <= speed_m_s <= 20.0:
            return Verdict("DENIED", f"speed {speed_m_s:g} m/s outside [0.2, 20] m/s")
        lim = self.navigator.limits
        if speed_type in (0, 1):
            lim = replace(lim, speed_h_m_s=speed_m_s)
        elif speed_type == 2:
            lim = replace(lim, speed_up_m_s=speed_m_s)
        elif speed_type == 3:
            lim = replace(lim, speed_dn_m_s=speed_m_s)
        else:
            return Verdict("DENIED", f"speed type {speed_type}: expected 0-3")
        self.navigator.limits = lim
        return ACCEPTED

    # ---- missions ------------------------------------------------------------------------------
    def set_mission(self, steps) -> None:
        """A new mission (after an upload or a clear). A running mission stops."""
        self.mission_steps = tuple(steps)
        self.mission_current = 0
        self.mission_state = MissionState.NOT_STARTED if self.mission_steps else MissionState.NO_MISSION
        if self._run is not None:
            self._run = None
            if self.mode == Mode.AUTO and self.flying:
                self._enter(Mode.LOITER if self.position_ok() else Mode.LAND, "mission changed")

    def _has_nav_items(self) -> bool:
        return any(s.command != DO_CHANGE_SPEED for s in self.mission_steps)

    def set_mission_current(self, index: int) -> bool:
        if not 0 <= index < len(self.mission_steps):
            return False
        self.mission_current = index
        if self._run is not None and self.mode == Mode.AUTO:
            self._start_run(index)
        return True

    def start_mission(self, first: int = 0) -> Verdict:
        """MISSION_START: switch to AUTO and fly from item `first` (index into the steps)."""
        if not self._has_nav_items():
            return Verdict("FAILED", "Mission: no mission to start")
        if not self.armed:
            return Verdict("FAILED", "Mission: not armed")
        self.mission_current = min(max(first, 0), len(self.mission_steps) - 1)
        if self.mode != Mode.AUTO:
            return self.set_mode(Mode.AUTO)
        self._start_run(self.mission_current)
        return ACCEPTED

    def _start_run(self, index: int) -> None:
        self._run = MissionRun(self.mission_steps, index)
        self.mission_current = index
        self.mission_state = MissionState.ACTIVE

    def step_ned(self, step: MissionStep):
        """The item's position NED (m); 0/0 lat/lon means here (ArduPilot); None without one."""
        if step.alt_frame == "none" or self.frame is None:
            return None
        est = self.estimate
        if step.lat_deg == 0.0 and step.lon_deg == 0.0:
            n, e = est.p_ned[0], est.p_ned[1]
        else:
            n, e, _ = self.frame.to_ned(step.lat_deg, step.lon_deg, 0.0)
        if step.alt_frame == "amsl":
            _, _, z = self.frame.to_ned(self.frame.lat0_deg, self.frame.lon0_deg, step.alt_m)
        else:
            z = self.home_ned[2] - step.alt_m
        return (n, e, z)

    def takeoff_height(self, step: MissionStep) -> float:
        """NAV_TAKEOFF's height above home (m): its altitude in its frame; TKOFF_ALT when it has
        none or a nonsensical one."""
        if step.alt_frame == "home":
            h = step.alt_m
        elif step.alt_frame == "amsl" and self.frame is not None:
            h = self.home_ned[2] - self.step_ned(step)[2]
        else:
            h = step.alt_m if math.isfinite(step.alt_m) and step.alt_m > 0 else self.settings.takeoff_alt_m
        return min(max(h, 1.0), 1000.0) if math.isfinite(h) else self.settings.takeoff_alt_m

    def near(self, p_ned) -> bool:
        est = self.estimate
        if est is None:
            return False
        d = math.dist(est.p_ned, p_ned)
        return d <= self.settings.wp_radius_m

    # ---- landing and RTL -----------------------------------------------------------------------
    def land_start(self) -> None:
        self._land_phase = "descend"
        self.landed_state = LandedState.LANDING
        if self.position_ok():
            est = self.estimate
            self.navigator.descend(self._t_s, self.settings.speed_dn_m_s, est.p_ned[:2])

    def rtl_start(self) -> None:
        est = self.estimate
        home = self.home_ned
        z_rtl = min(est.p_ned[2], home[2] - self.settings.rtl_alt_m)  # climb, never descend, first
        self._rtl_phase = "climb"
        self.navigator.go_to(self._t_s, (est.p_ned[0], est.p_ned[1], z_rtl))

    def fly_rtl(self) -> None:
        nav, t = self.navigator, self._t_s
        if self._rtl_phase == "climb" and nav.arrived(t):
            self._rtl_phase = "return"
            nav.go_to(t, (self.home_ned[0], self.home_ned[1], nav.target_ned[2]))
        elif self._rtl_phase == "return" and nav.arrived(t) and self.near(nav.target_ned):
            self._rtl_phase = "land"
            self.land_start()

    def _descent_rate(self) -> float:
        """LAND: WPNAV_SPEED_DN high up, LAND_SPEED below LAND_ALT_LOW (ArduCopter)."""
        s = self.settings
        if self.estimate is None or self.home_ned is None:
            return s.land_speed_m_s
        return s.speed_dn_m_s if self.height_above_home_m() > s.land_alt_low_m else s.land_speed_m_s

    # ---- failsafes -----------------------------------------------------------------------------
    def _check_failsafes(self, wall_s: float) -> None:
        s, t_us = self.settings, self._t_us
        timeout_us = s.ekf_timeout_s * 1e6
        est, h = self.estimate, self.health
        silent = est is None or t_us - est.time_us > timeout_us
        unhealthy = h is None or not h.attitude
        if not unhealthy:
            self._unhealthy_since_us = None
        elif self._unhealthy_since_us is None:
            self._unhealthy_since_us = t_us
        if self.flying and not self.on_fallback and (
                silent or (unhealthy and t_us - self._unhealthy_since_us > timeout_us)):
            self.on_fallback = True
            self._failsafe_at_us = t_us
            self._back_since_us = None
            self.failsafes.add("EKF")
            why = "estimator silent" if silent else "estimator unhealthy"
            self.event("FAILSAFE_EKF", "CRITICAL", f"EKF failsafe: {why}, landing on attitude")
            self._enter(Mode.LAND, "EKF failsafe")
            self.landed_state = LandedState.LANDING
        elif self.on_fallback and self._estimator_back(t_us, silent, unhealthy):
            self.on_fallback = False
            self.failsafes.discard("EKF")
            self.event("EKF_RECOVERED", "WARNING", "EKF back: flying on its estimate again")
            if self.flying:
                self.navigator.reset(self._t_s, est.p_ned, est.v_ned, est.euler[2])
                if self.mode == Mode.LAND:
                    self.land_start()
        if self.flying and not self.on_fallback and self.mode in POSITION_MODES and h is not None \
                and not h.position_rel:
            self.failsafes.add("POSITION")
            self.event("FAILSAFE_POSITION", "CRITICAL", "Position lost: landing")
            self._enter(Mode.LAND, "position lost")
            self.landed_state = LandedState.LANDING
        elif "POSITION" in self.failsafes and h is not None and h.position_rel:
            self.failsafes.discard("POSITION")
        if s.gcs_failsafe and self.flying and self.mode == Mode.GUIDED and self._gcs_heard is not None:
            heard_us, heard_wall = self._gcs_heard
            if t_us - heard_us > s.gcs_timeout_s * 1e6 and wall_s - heard_wall > s.gcs_timeout_s:
                self.failsafes.add("GCS")
                self.event("FAILSAFE_GCS", "CRITICAL", "GCS failsafe: link lost, RTL")
                if self.position_ok():
                    self._enter(Mode.RTL, "GCS failsafe")
                else:
                    self._enter(Mode.LAND, "GCS failsafe")
        elif "GCS" in self.failsafes and self._gcs_heard is not None and t_us - self._gcs_heard[0] < 1e6:
            self.failsafes.discard("GCS")
        if self.flying and self.mode in MANUAL_MODES:
            m = self._manual
            lost = m.t_us is None or (t_us - m.t_us > s.rc_timeout_s * 1e6 and wall_s - m.wall_s > s.rc_timeout_s)
            if lost and "RADIO" not in self.failsafes:
                self.failsafes.add("RADIO")
                self.event("FAILSAFE_RADIO", "CRITICAL", "Radio failsafe: no stick input, landing")
                self._enter(Mode.LAND, "radio failsafe")
                self.landed_state = LandedState.LANDING

    def _estimator_back(self, t_us: int, silent: bool, unhealthy: bool) -> bool:
        """An estimator is back after an EKF failsafe once it has answered every tick for
        RECOVERY_S and reported a healthy position since the failsafe began (a restarted
        estimator's first estimates are not to be flown on)."""
        h = self.health
        if silent or unhealthy or t_us - self.estimate.time_us > STALE_ATTITUDE_US:
            self._back_since_us = None
            return False
        if self._back_since_us is None:
            self._back_since_us = t_us
        return (t_us - self._back_since_us >= RECOVERY_S * 1e6 and h.position_rel
                and self.health_time_us > self._failsafe_at_us)

    # ---- the tick ------------------------------------------------------------------------------
    def step(self, t_us: int, wall_s: float = 0.0, dt_s: float = TICK_US * 1e-6) -> tuple:
        """Decide the motor commands for the next tick from everything known at t_us."""
        self._t_us = t_us
        self._t_s = t = t_us * 1e-6
        self._wall_s = wall_s
        if (self.home_ned is None and not self.armed and self._position_abs_ok() and self.frame is not None
                and self.health.h_accuracy_m <= HOME_ACCURACY_M):
            self.home_ned = tuple(self.estimate.p_ned)
            self.event("HOME", "INFO", "Home set")
        if self.gps_fix and self._gps_seen_us is not None and t_us - self._gps_seen_us > GPS_TIMEOUT_US:
            self.gps_fix = False  # the receiver went quiet: a fix is as old as its last message
        if self.gps_fix == self._gps_lost:
            self._gps_lost = not self.gps_fix
            if self.armed or self._gps_lost is False:
                if self._gps_lost:
                    self.event("GPS_LOST", "WARNING", "GPS lost: no position modes until it is back")
                else:
                    self.event("GPS_OK", "INFO", "GPS: 3D fix")
        if self.armed:
            self._check_failsafes(wall_s)
        cmds = self._control(t, wall_s) if self.armed else (0.0, 0.0, 0.0, 0.0)
        if self.battery is not None:
            # 10 Hz is plenty for a battery (each update costs ~5 us): the commands of every tenth
            # tick stand for the tenth of a second they start.
            self._battery_ticks += 1
            if self._battery_ticks >= BATTERY_EVERY:
                self.battery.update(dt_s * self._battery_ticks, cmds)
                self._battery_ticks = 0
        self.commands = cmds
        return cmds

    def _control(self, t: float, wall_s: float) -> tuple:
        mode = self.mode
        if not self.flying:
            return self._on_ground(t)
        if self.on_fallback or (mode == Mode.LAND and not self.position_ok()):
            return self._attitude_landing(t)
        if mode in MANUAL_MODES:
            return self._manual_flight(t)
        x = self.state_vector()
        if mode == Mode.AUTO:
            if self._run is not None:
                self._run.fly(self)
        elif mode == Mode.RTL:
            self.fly_rtl()
        elif mode == Mode.GUIDED:
            if self._yaw_rate_rad_s:
                self.navigator.set_yaw(self.navigator.yaw_rad + self._yaw_rate_rad_s * TICK_US * 1e-6)
            if self._velocity_until_s is not None and t > self._velocity_until_s:
                self._velocity_until_s = None
                self._yaw_rate_rad_s = 0.0
                self.navigator.velocity(t, (0.0, 0.0, 0.0))
                self.event("GUIDED_TIMEOUT", "WARNING", "Guided target timed out: stopping")
        elif mode == Mode.LOITER:
            self._loiter_sticks(t)
        if not self.flying:  # the mission or RTL ended with a disarm
            return (0.0, 0.0, 0.0, 0.0)
        if self._land_phase == "descend" and self.navigator.kind == "descend":
            self.navigator.set_descent_rate(self._descent_rate())
        ref = self.navigator.sample(t)
        if self.landed_state == LandedState.TAKEOFF and mode != Mode.AUTO and self.navigator.arrived(t):
            self.landed_state = LandedState.IN_AIR
        self._fly_with(self._controller)
        u = self._controller.control(x, ref)
        return self._mix(u, t)

    def _reset_controllers(self) -> None:
        """At take-off: no integrator (trim) left over from an earlier flight, in either controller."""
        self._controller.reset()
        self.attitude_ctl.reset()
        self._active_ctl = None

    def _fly_with(self, ctl) -> None:
        """The controller that flies this tick. At a switch between the position controller and
        the attitude-only one (manual modes, the EKF failsafe's landing, LAND without position)
        the one taking over starts from the rate-loop trim the other has learnt (a weak rotor's:
        a 20 degree heading swing at the switch without it)."""
        prev = self._active_ctl
        if prev is not ctl and prev is not None:
            trim = getattr(prev, "rate_int_rad_s2", None)  # the seed's LQR has no integrators
            if trim is not None and hasattr(ctl, "set_rate_integrators"):
                ctl.set_rate_integrators(trim)
        self._active_ctl = ctl

    def _mix(self, u, t: float) -> tuple:
        try:
            alloc = self.mixer.allocate(*u)
        except ValueError:
            self.event("CONTROL_NAN", "CRITICAL", "Controller output not finite: holding level")
            return self._level_hold(self._hover_n)
        self._last_thrust_n = u[0]
        self.saturated = alloc.saturated
        self._detect_landing(t)
        self._check_thrust_loss(alloc.commands, t)
        return alloc.commands

    def _check_thrust_loss(self, commands, t: float) -> None:
        """ArduCopter's thrust_loss_check, in its terms: one motor at full command, well above the
        others (so not a full-power climb with all four there), the attitude near level (within
        15 degrees) and the vehicle not climbing faster than 0.5 m/s: the others are making up
        for a rotor that does not give its thrust."""
        top = max(commands)
        if top < THRUST_LOSS_COMMAND and self._full_since_s is None and not self._thrust_loss_said:
            return  # nearly every tick: nothing to look at
        nav = self.nav_state()
        level = nav is not None and abs(nav.euler[0]) < THRUST_LOSS_TILT_RAD and abs(nav.euler[1]) < THRUST_LOSS_TILT_RAD
        climbing = nav is None or nav.v_ned[2] < -THRUST_LOSS_CLIMB_M_S
        if (top < THRUST_LOSS_COMMAND or top - sorted(commands)[1] < THRUST_LOSS_MARGIN or not level or climbing
                or not self.flying):
            self._full_since_s = None
            if self._thrust_loss_said:
                if self._full_clear_since_s is None:
                    self._full_clear_since_s = t
                elif t - self._full_clear_since_s >= THRUST_LOSS_CLEAR_S:
                    self._thrust_loss_said = False
            return
        self._full_clear_since_s = None
        if self._full_since_s is None:
            self._full_since_s = t
        elif t - self._full_since_s >= THRUST_LOSS_S and not self._thrust_loss_said:
            self._thrust_loss_said = True
            motor = commands.index(top) + 1
            self.event("THRUST_LOSS", "WARNING", f"Potential thrust loss (motor {motor})")

    def _on_ground(self, t: float) -> tuple:
        """Armed on the ground: idle, take off when a manual throttle or AUTO asks, auto-disarm."""
        s = self.settings
        thr = self._manual.throttle if self._manual.t_us is not None else 0.0
        # ArduCopter leaves the ground in STABILIZE when the throttle asks for more than hover
        # thrust, in ALT_HOLD when it asks for a climb; anything less keeps the vehicle landed.
        if (self.mode == Mode.STABILIZE and thr > 0.5) or (self.mode == Mode.ALT_HOLD and self._stick_climb(thr) > 0):
            self.landed_state = LandedState.IN_AIR if self.mode == Mode.STABILIZE else LandedState.TAKEOFF
            self._idle_since_s = None
            self._alt_hold_z = None
            self._reset_controllers()
            return self._manual_flight(t)
        if self.mode == Mode.AUTO and self._run is not None and self._run.phase == MissionPhase.START:
            self._run.fly(self)
            if self.flying:
                return self._control(t, 0.0)
        if self._idle_since_s is None:
            self._idle_since_s = t
        if s.disarm_delay_s > 0 and t - self._idle_since_s >= s.disarm_delay_s:
            self._disarm("AUTO_DISARM", "Auto disarm: landed and idle")
            return (0.0, 0.0, 0.0, 0.0)
        return (IDLE_COMMAND,) * 4

    def _detect_landing(self, t: float) -> None:
        """ArduCopter's land detector, simplified: thrust at its lower limit and no vertical motion."""
        descending_mode = self.landed_state == LandedState.LANDING or self.mode in MANUAL_MODES
        vz = self._vertical_speed()
        if descending_mode and self._last_thrust_n < 0.6 * self._hover_n and abs(vz) < 0.3:
            if self._landed_since_s is None:
                self._landed_since_s = t
            elif t - self._landed_since_s >= LAND_DETECT_S + LAND_DISARM_S:
                self._landed_since_s = None
                landed_mode = self.mode
                if self._run is not None and self._run.phase in (MissionPhase.LAND, MissionPhase.RTL):
                    seq = self._run.steps[self._run.index].seq
                    self.reached.append(seq)
                    self.event("REACHED", "INFO", f"Reached command #{seq}")
                    self._run.phase = MissionPhase.DONE
                    self.mission_state = MissionState.COMPLETE
                    self.event("MISSION_COMPLETE", "INFO", "Mission complete")
                self.event("LANDED", "INFO", "Landed")
                if landed_mode in MANUAL_MODES:
                    self.landed_state = LandedState.ON_GROUND
                    self._idle_since_s = t
                else:
                    self._disarm("DISARMED", "Disarming motors: landed")
        else:
            self._landed_since_s = None

    def _vertical_speed(self) -> float:
        if self.on_fallback and self.fallback is not None:
            return self.fallback.vz_ned
        return self.estimate.v_ned[2] if self.estimate is not None else 0.0

    def _thrust_for(self, a_down_cmd: float, x) -> float:
        """Total thrust (N) for a downward acceleration a_down_cmd (m/s^2) at x's tilt."""
        tilt = max(math.cos(x[0]) * math.cos(x[1]), 0.5)
        return min(max(self._m * (self._g - a_down_cmd) / tilt, 0.1 * self._hover_n), self._f_max)

    def _attitude_landing(self, t: float) -> tuple:
        """Level attitude and a controlled sink, on whatever attitude is left (fallback or estimate)."""
        if self.on_fallback and self.fallback is not None:
            x = list(self.fallback.state())
            vz = self.fallback.vz_ned
        else:
            x = self.state_vector()
            if x is None:
                return self._level_hold(0.9 * self._hover_n)
            vz = self.estimate.v_ned[2]
        self.landed_state = LandedState.LANDING
        rate = self.settings.land_speed_m_s if self.on_fallback else self._descent_rate()
        # A height reference sinking at `rate`, tracked with the vertical gains: on the ground the
        # reference goes on sinking, the thrust falls away and the land detector sees it.
        z = x[11]
        z_ref = z if self._sink_z_ref is None else self._sink_z_ref + rate * TICK_US * 1e-6
        z_ref = min(z_ref, z + SINK_LEAD_MAX_M)
        self._sink_z_ref = z_ref
        tr = self.tracking_settings
        f_t = self._thrust_for(tr.pos_gain_z * (z_ref - z) + tr.vel_gain_z * (rate - vz), x)
        self._fly_with(self.attitude_ctl)
        u = self.attitude_ctl.attitude_control(x, 0.0, 0.0, self._yaw_hold, f_t)
        return self._mix(u, t)

    def emergency_commands(self, t_us: int) -> tuple:
        """Commands for a tick whose `step` raised (a bug): land level on whatever attitude is
        left, or, failing that too, hold level at 90 % of hover thrust (a slow sink)."""
        if self.mode != Mode.LAND:
            self.mode = Mode.LAND
            self.event("CONTROL_ERROR", "CRITICAL", "Internal error: landing")
        try:
            cmds = self._attitude_landing(t_us * 1e-6) if self.armed and self.flying else self.commands
        except Exception:  # noqa: BLE001 - the last resort must not raise
            cmds = self._level_hold(0.9 * self._hover_n) if self.armed else (0.0, 0.0, 0.0, 0.0)
        self.commands = cmds
        return cmds

    def _level_hold(self, f_t: float) -> tuple:
        w = f_t / 4.0 / self.vehicle.lift_coeff
        c = min(math.sqrt(max(w, 0.0)) / self.vehicle.rotor_speed_max_rad_s, 1.0)
        return (c, c, c, c)

    def _manual_flight(self, t: float) -> tuple:
        """STABILIZE: sticks are lean angles and throttle; ALT_HOLD: throttle is a climb rate."""
        x = self.state_vector()
        if x is None:
            return self._attitude_landing(t)
        s, m = self.settings, self._manual
        fresh = m.t_us is not None
        roll, pitch, yaw, thr = (m.roll, m.pitch, m.yaw, m.throttle) if fresh else (0.0, 0.0, 0.0, 0.0)
        dt = TICK_US * 1e-6
        self._yaw_hold += yaw * s.pilot_yaw_rate_rad_s * dt
        phi_ref = roll * s.angle_max_rad
        th_ref = -pitch * s.angle_max_rad
        if self.mode == Mode.STABILIZE:
            # Mid-stick is hover thrust (ArduCopter's MOT_THST_HOVER), full stick the most there is.
            f_t = thr / 0.5 * self._hover_n if thr <= 0.5 else self._hover_n + (thr - 0.5) / 0.5 * (
                self._f_max - self._hover_n)
        else:
            vz = self.estimate.v_ned[2]
            climb = self._stick_climb(thr if fresh else 0.5)
            if self._alt_hold_z is None or (climb == 0.0 and self._last_climb != 0.0):
                # hold where the climb (or descent) can stop at WPNAV_ACCEL, not where the stick
                # was centred: no overshoot back to a height already passed
                self._alt_hold_z = x[11] + vz * abs(vz) / (2.0 * self.settings.accel_m_s2)
            self._last_climb = climb
            self._alt_hold_z -= climb * dt
            tr = self.tracking_settings
            a_down = tr.pos_gain_z * (self._alt_hold_z - x[11]) + tr.vel_gain_z * (-climb - vz)
            f_t = self._thrust_for(a_down, x)
            if self.landed_state == LandedState.TAKEOFF and self.height_above_home_m() > LIFTOFF_HEIGHT_M:
                self.landed_state = LandedState.IN_AIR
        self._fly_with(self.attitude_ctl)
        u = self.attitude_ctl.attitude_control(x, phi_ref, th_ref, self._yaw_hold, f_t)
        return self._mix(u, t)

    def _stick_climb(self, thr: float) -> float:
        """Throttle [0, 1] -> climb rate (m/s, up positive) with a dead zone around mid-stick."""
        s = self.settings
        d = thr - 0.5
        if abs(d) <= THROTTLE_DEADZONE:
            return 0.0
        span = 0.5 - THROTTLE_DEADZONE
        return math.copysign((abs(d) - THROTTLE_DEADZONE) / span, d) * s.pilot_speed_up_m_s

    def _loiter_sticks(self, t: float) -> None:
        """LOITER: sticks move the held position (body-frame velocity), throttle the height."""
        m = self._manual
        timeout = self.settings.rc_timeout_s
        if m.t_us is None or (self._t_us - m.t_us > timeout * 1e6 and self._wall_s - m.wall_s > timeout):
            if self.navigator.kind == "velocity" and self.navigator.v_target_ned != (0.0, 0.0, 0.0):
                self.navigator.velocity(t, (0.0, 0.0, 0.0))
            return
        s = self.settings
        yaw = self.estimate.euler[2]
        fwd, right = m.pitch * s.pilot_speed_h_m_s, m.roll * s.pilot_speed_h_m_s
        vn = math.cos(yaw) * fwd - math.sin(yaw) * right
        ve = math.sin(yaw) * fwd + math.cos(yaw) * right
        self._yaw_hold += m.yaw * s.pilot_yaw_rate_rad_s * TICK_US * 1e-6
        self.navigator.velocity(t, (vn, ve, -self._stick_climb(m.throttle)), self._yaw_hold)
