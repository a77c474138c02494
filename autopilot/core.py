"""The autopilot: what the vehicle decides each tick, with no socket and no MAVLink in it.

Inputs (SI, NED, body FRD; times in integer microseconds of sim time): `on_estimate` (the
estimator's LOCAL_POSITION_NED + ATTITUDE of one tick), `on_estimator_health` (its
ESTIMATOR_STATUS flags, 10 Hz), `on_imu` / `on_baro` (the raw sensors, for the fallback attitude
the vehicle keeps for itself), `on_gps(fix_ok)`, `on_manual` (sticks), `on_gcs` (a ground
station's HEARTBEAT). Commands (`arm`, `disarm`, `set_mode`, `takeoff`, `land`, `rtl`,
`guided_position`, `guided_follow`, `guided_velocity`, `reposition`, `change_speed`,
`set_mission`, `start_mission`, `set_mission_current`) each return a `Verdict`.

Output: `step(t_us, wall_s)` -> four motor commands in [0, 1] for the next tick; `pop_events()`
(named, for STATUSTEXT and the log) and `pop_reached()` (mission items reached).

What is where: the flight modes are objects (`autopilot.flight_modes`, one class each), the
failsafes too (`autopilot.failsafes`), the land detector and the thrust-loss check are
`autopilot.detectors`, the mission executor `autopilot.mission_run`, how a tick is flown
`autopilot.pilot`, landing `autopilot.landing`. This class holds what they share: what the
vehicle knows (estimate, health, home, sticks), arming, the switch between modes, the commands
and the tick. The rules, ArduCopter's where
nothing else says, are listed in docs/vehicle.md.
"""
from __future__ import annotations

import math
from dataclasses import replace

from flight.lqr import LqrSettings
from flight.tracking import TrackingSettings
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_VEHICLE, Vehicle

from . import belief
from .arming import HOME_ACCURACY_M, prearm_failure
from .failsafes import FAILSAFES
from .flight_modes import REGISTRY
from .interface import ACCEPTED, Estimate, EstimatorHealth, Event, ManualInput, Verdict, finite
from .landing import Landing
from .mission_run import MissionPhase, MissionRun
from .modes import LandedState, MissionState, Mode
from .navigator import Limits, Navigator
from .pilot import Pilot
from .settings import Settings

NO_SAMPLE = (math.nan, math.nan, math.nan)

TICK_US = 10_000
COMMAND_ARRIVAL_TICKS = 200  # the command arrival rate is smoothed over 2 s of ticks
GPS_TIMEOUT_US = 1_000_000  # no GPS_RAW_INT for this long: no fix
BATTERY_EVERY = 10  # ticks between battery updates
IDLE_COMMAND = 0.15  # motor command while armed on the ground (ArduCopter's MOT_SPIN_ARM)
# `flying`'s landed state as a module constant: an IntEnum's member read off its class costs about
# 90 ns, a global 20 ns, and `flying` is asked half a dozen times a tick
_ON_GROUND = LandedState.ON_GROUND


class Autopilot:
    tick_s = TICK_US * 1e-6
    stale_attitude_us = belief.STALE_ATTITUDE_US

    def __init__(self, settings: Settings = Settings(), vehicle: Vehicle = SEED_VEHICLE,
                 lqr: LqrSettings = LqrSettings(), tracking: TrackingSettings = TrackingSettings(),
                 fallback=None, battery=None, modes=REGISTRY, loop_delay_ticks: int = 1) -> None:
        """modes: the flight mode classes to fly (`autopilot.flight_modes.REGISTRY`, or a list with
        a mode of one's own); the vehicle starts in the first, STABILIZE by default.
        loop_delay_ticks: ticks between the sensors a step reads and its command acting (the
        vehicle node's `delay_ticks`, 1 by default), which the LQRs are designed for."""
        self.loop_delay_ticks = loop_delay_ticks
        self.vehicle = vehicle
        self.lqr_settings = lqr
        self.tracking_settings = tracking
        self.settings = settings
        self.pilot = Pilot(self, settings.controller, lqr, tracking)
        self.hover_thrust_n = self.pilot.hover_thrust_n
        self.navigator = Navigator(self._limits(settings))
        self.fallback = fallback
        self.accel_body_m_s2 = NO_SAMPLE  # the accelerometer's last sample (on_imu)
        self.accel_time_us = -1  # and its time
        self.battery = battery
        self.modes = {}
        for cls in modes:
            if cls.number in self.modes:
                raise ValueError(f"mode {cls.name} ({cls.__name__}): number {cls.number} is "
                                 f"{self.modes[cls.number].name}'s already; each mode needs its own")
            self.modes[cls.number] = cls(self)
        if not self.modes:
            raise ValueError("modes: need at least one flight mode")
        self.flight_mode = next(iter(self.modes.values()))
        self.failsafe_checks = tuple(cls(self) for cls in FAILSAFES)
        self.landing = Landing(self)

        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.frame: LocalFrame | None = None  # the estimator's NED origin
        self.home_ned: tuple | None = None
        self.gps_fix = False
        self.estimate: Estimate | None = None
        self.health: EstimatorHealth | None = None
        self.health_time_us: int | None = None
        self.on_fallback = False  # flying on the vehicle's own attitude (EKF failsafe)
        self.failsafes: set[str] = set()  # the names of the failsafes in force
        self.events: list[Event] = []
        self.reached: list[int] = []
        self.mission_steps: tuple = ()
        self.mission_current = 0  # index into mission_steps
        self.mission_state = MissionState.NO_MISSION
        self.mission_run: MissionRun | None = None
        self.manual = ManualInput()
        self.gcs_heard: tuple[int, float] | None = None  # (sim us, wall s) of the last GCS message
        self.yaw_hold_rad = 0.0  # the heading the manual modes and the attitude-only landing hold
        self.commands = (0.0, 0.0, 0.0, 0.0)
        self._idle_since_s: float | None = None
        self._t_s = 0.0
        self._t_us = 0
        self._wall_s = 0.0
        self._gps_seen_us: int | None = None
        self._gps_lost = True  # announced once a first fix came and went
        self._battery_ticks = BATTERY_EVERY - 1  # the first tick updates the battery
        # The link to the motors: the stamp of the command that acted over the last tick, as the
        # simulator's datagram of this tick says (None when it did not say), and the share of the
        # ticks whose own command acted (smoothed over COMMAND_ARRIVAL_TICKS; 1 in lockstep).
        self._flown_stamp_us: int | None = None
        self.command_arrival = 1.0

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
                ctl = self.pilot.make_controller(settings.controller, lqr, tracking)
            except ValueError as err:
                return Verdict("DENIED", str(err))
            self.lqr_settings, self.tracking_settings = lqr, tracking
            self.pilot.set_controllers(ctl, tracking)
        self.settings = settings
        self.navigator.limits = self._limits(settings)
        return ACCEPTED

    # ---- inputs --------------------------------------------------------------------------------
    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        if self.frame is None and finite((lat_deg, lon_deg, alt_m)):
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
        self.accel_body_m_s2 = sample.accel_body_m_s2  # the LQR's disturbance estimate reads it
        self.accel_time_us = sample.time_us
        if self.fallback is not None:
            self.fallback.on_imu(sample)

    def on_flown(self, stamp_us: int) -> None:
        """The simulator's datagram of this tick says that the command stamped stamp_us acted over
        the last tick (HIL_ACTUATOR_CONTROLS forwarded): in time when it is the last tick's own."""
        self._flown_stamp_us = stamp_us

    def on_baro(self, sample) -> None:
        if self.fallback is not None:
            self.fallback.on_baro(sample)

    def on_gps(self, fix_ok: bool) -> None:
        self.gps_fix = bool(fix_ok)
        self._gps_seen_us = self._t_us

    def on_manual(self, t_us: int, wall_s: float, roll: float, pitch: float, throttle: float, yaw: float) -> None:
        """Sticks, normalised: roll, pitch, yaw in [-1, 1], throttle in [0, 1] (clipped)."""
        m = self.manual
        m.roll, m.pitch = min(max(roll, -1.0), 1.0), min(max(pitch, -1.0), 1.0)
        m.throttle, m.yaw = min(max(throttle, 0.0), 1.0), min(max(yaw, -1.0), 1.0)
        m.t_us, m.wall_s = t_us, wall_s
        self.failsafes.discard("RADIO")

    def on_gcs(self, t_us: int, wall_s: float) -> None:
        self.gcs_heard = (t_us, wall_s)

    # ---- state ---------------------------------------------------------------------------------
    @property
    def mode(self) -> int:
        """The flight mode's number (HEARTBEAT.custom_mode; a `Mode` for the built-in ones)."""
        return self.flight_mode.number

    @property
    def mode_name(self) -> str:
        return self.flight_mode.name

    @property
    def flying(self) -> bool:
        return self.landed_state != _ON_GROUND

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

    @property
    def time_us(self) -> int:
        return self._t_us

    def accel_now(self) -> tuple:
        """The accelerometer's sample of this tick (body FRD, m/s^2), or NaN if none came for it:
        an older sample would tell the LQR's disturbance estimate about a thrust no longer given."""
        return self.accel_body_m_s2 if self.accel_time_us == self._t_us else NO_SAMPLE

    @property
    def wall_s(self) -> float:
        """Wall time of the latest step (s), as the runner gave it."""
        return self._wall_s

    def estimate_fresh(self, max_age_s: float | None = None) -> bool:
        est = self.estimate
        age = self.settings.ekf_timeout_s if max_age_s is None else max_age_s
        return est is not None and self._t_us - est.time_us <= age * 1e6

    def position_ok(self) -> bool:
        """A horizontal position the position modes may fly on."""
        h = self.health
        return self.estimate_fresh() and h is not None and h.position_rel and not self.on_fallback

    def position_abs_ok(self) -> bool:
        """A position aided by GNSS now: what entering a position mode (and arming) needs; flying
        on in one only needs `position_ok` (dead reckoning through a short outage)."""
        h = self.health
        return self.position_ok() and h.position_abs and self.gps_fix

    def home_geodetic(self):
        if self.frame is None or self.home_ned is None:
            return None
        return self.frame.to_geodetic(*self.home_ned)

    def state_vector(self):
        """[phi theta psi p q r u v w X Y Z] now (`belief.state_vector`), None without an estimate."""
        return belief.state_vector(self.estimate, self.fallback, self._t_us)

    def estimate_current(self) -> bool:
        """There is an estimate, and `state_vector` is its state alone (`belief.current`)."""
        return self.estimate is not None and belief.current(self.estimate, self.fallback, self._t_us)

    def height_above_home_m(self, nav=None) -> float:
        """nav: `nav_state()`, when the caller has it already."""
        nav = self.nav_state() if nav is None else nav
        if nav is None or self.home_ned is None:
            return 0.0
        return self.home_ned[2] - nav.p_ned[2]

    def nav_state(self) -> Estimate | None:
        """What the vehicle believes now (`belief.nav_state`): for telemetry and height rules."""
        return belief.nav_state(self.estimate, self.fallback, self._t_us)

    def near(self, p_ned) -> bool:
        """Within WPNAV_RADIUS of p_ned (NED m)."""
        est = self.estimate
        return est is not None and math.dist(est.p_ned, p_ned) <= self.settings.wp_radius_m

    # ---- arming --------------------------------------------------------------------------------
    def prearm_failure(self) -> str | None:
        """Why the vehicle may not arm now (`arming.prearm_failure`), or None."""
        return prearm_failure(self)

    def arm(self, force: bool = False) -> Verdict:
        if self.armed:
            return ACCEPTED
        mode = self.flight_mode
        if not mode.armable:
            return Verdict("FAILED", f"Arm: mode {mode.name} not armable")
        refused = mode.refusal()
        if refused:
            return Verdict("FAILED", f"Arm: {mode.name}: {refused}")
        why = None if force or not self.settings.arming_check else self.prearm_failure()
        if why:
            return Verdict("FAILED", why)
        if self.estimate is not None:
            self.home_ned = tuple(self.estimate.p_ned)
        self.armed = True
        self.landed_state = LandedState.ON_GROUND
        self._idle_since_s = self._t_s
        self.yaw_hold_rad = self.estimate.euler[2] if self.estimate is not None else 0.0
        self.event("ARMED", "INFO", "Arming motors")
        mode.on_arm()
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
        run = self.mission_run
        self.mission_run = None if run is None or run.phase != MissionPhase.DONE else run
        self.landing.reset()
        self.on_fallback = False
        self.failsafes.clear()  # each is about flying; on the ground the cause is checked afresh
        self.event(name, "INFO", text)

    # ---- modes ---------------------------------------------------------------------------------
    def set_mode(self, number: int) -> Verdict:
        """Switch to the mode of that number if its requirements are met."""
        mode = self.modes.get(number)
        if mode is None:
            return Verdict("UNSUPPORTED", f"unknown mode {number}; expected one of "
                                          f"{', '.join(f'{m.name} {int(m.number)}' for m in self.modes.values())}")
        if mode is self.flight_mode:
            return ACCEPTED
        if self.on_fallback and mode.number != Mode.LAND:
            return Verdict("FAILED", f"Mode {mode.name}: EKF failsafe, only LAND until the estimator is back")
        if mode.requires_position and not self.position_abs_ok():
            return Verdict("FAILED", f"Mode {mode.name} needs a GPS position estimate")
        refused = mode.refusal()
        if refused:
            return Verdict("FAILED", f"Mode {mode.name}: {refused}")
        self.switch_mode(number)
        return ACCEPTED

    def switch_mode(self, number: int, reason: str = "") -> None:
        """Switch without the checks (a failsafe's action, a mission's end): the old mode's exit,
        the shared resets, the new mode's enter."""
        self.flight_mode.exit()
        self.flight_mode = mode = self.modes[number]
        self.landing.reset()
        self.event("MODE", "INFO", f"Mode {mode.name}" + (f": {reason}" if reason else ""))
        if self.estimate is not None:
            self.yaw_hold_rad = self.estimate.euler[2]
        mode.enter()

    # ---- commands ------------------------------------------------------------------------------
    def takeoff(self, alt_m: float | None) -> Verdict:
        """GUIDED: NAV_TAKEOFF to alt_m above home (`flight_modes.Guided.takeoff`)."""
        return self.modes[Mode.GUIDED].takeoff(alt_m)

    def liftoff(self, alt_m: float) -> None:
        """A climb from the ground to alt_m above home, on the navigator."""
        est = self.estimate
        self.leave_ground(LandedState.TAKEOFF)
        self.navigator.reset(self._t_s, est.p_ned, (0.0, 0.0, 0.0), est.euler[2])
        target = (est.p_ned[0], est.p_ned[1], self.home_ned[2] - alt_m)
        self.navigator.go_to(self._t_s, target, est.euler[2])
        self.event("TAKEOFF", "INFO", f"Takeoff to {alt_m:g} m")

    def leave_ground(self, state: LandedState) -> None:
        """The vehicle leaves the ground, the controllers without an earlier flight's trim."""
        self.pilot.leave_ground()
        self.landed_state = state
        self._idle_since_s = None

    def land(self) -> Verdict:
        return self.set_mode(Mode.LAND)

    def rtl(self) -> Verdict:
        return self.set_mode(Mode.RTL)

    def guided_position(self, p_ned, yaw_rad: float | None = None) -> Verdict:
        """GUIDED: fly to p_ned (`flight_modes.Guided.position_target`)."""
        return self.modes[Mode.GUIDED].position_target(p_ned, yaw_rad)

    def guided_follow(self, p_ned, v_ned, a_ned=(0.0, 0.0, 0.0), yaw_rad: float | None = None) -> Verdict:
        """GUIDED: follow a moving target (`flight_modes.Guided.follow_target`)."""
        return self.modes[Mode.GUIDED].follow_target(p_ned, v_ned, a_ned, yaw_rad)

    def guided_velocity(self, v_ned, yaw_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> Verdict:
        """GUIDED: fly a velocity (`flight_modes.Guided.velocity_target`)."""
        return self.modes[Mode.GUIDED].velocity_target(v_ned, yaw_rad, yaw_rate_rad_s)

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None) -> Verdict:
        """DO_REPOSITION (`flight_modes.Guided.reposition`)."""
        return self.modes[Mode.GUIDED].reposition(lat_deg, lon_deg, alt_amsl_m)

    def change_speed(self, speed_type: int, speed_m_s: float) -> Verdict:
        """DO_CHANGE_SPEED: 0/1 horizontal, 2 climb, 3 descent (m/s); -1 (the spec's "no change")
        or NaN (unset) keeps the speed."""
        if math.isnan(speed_m_s) or speed_m_s == -1.0:
            return ACCEPTED  # "no change"
        if not 0.2 <= speed_m_s <= 20.0:
            return Verdict("DENIED", f"speed {speed_m_s:g} m/s outside [0.2, 20] m/s")
        field = {0: "speed_h_m_s", 1: "speed_h_m_s", 2: "speed_up_m_s", 3: "speed_dn_m_s"}.get(speed_type)
        if field is None:
            return Verdict("DENIED", f"speed type {speed_type}: expected 0-3")
        self.navigator.limits = replace(self.navigator.limits, **{field: speed_m_s})
        return ACCEPTED

    # ---- missions (AUTO's: `flight_modes.Auto`) --------------------------------------------------
    def set_mission(self, steps) -> None:
        """A new mission (after an upload or a clear). A running mission stops."""
        self.modes[Mode.AUTO].load(steps)

    def set_mission_current(self, index: int) -> bool:
        return self.modes[Mode.AUTO].set_current(index)

    def start_mission(self, first: int = 0) -> Verdict:
        """MISSION_START: switch to AUTO and fly from item `first` (index into the steps)."""
        return self.modes[Mode.AUTO].start(first)

    # ---- flying (`autopilot.pilot`) -------------------------------------------------------------
    def vertical_speed(self) -> float:
        """Down positive (m/s): the fallback's on the fallback, else the estimate's."""
        if self.on_fallback and self.fallback is not None:
            return self.fallback.vz_ned
        return self.estimate.v_ned[2] if self.estimate is not None else 0.0

    def idle_since(self, t: float) -> None:
        """On the ground and idle from t (s): DISARM_DELAY counts from here."""
        self._idle_since_s = t

    def disarm_landed(self) -> None:
        self._disarm("DISARMED", "Disarming motors: landed")

    def _on_ground(self, t: float) -> tuple:
        """Armed on the ground: the mode may take off; otherwise idle, and auto-disarm."""
        cmds = self.flight_mode.on_ground(t)
        if cmds is not None:
            return cmds
        if self._idle_since_s is None:
            self._idle_since_s = t
        delay = self.settings.disarm_delay_s
        if delay > 0 and t - self._idle_since_s >= delay:
            self._disarm("AUTO_DISARM", "Auto disarm: landed and idle")
            return (0.0, 0.0, 0.0, 0.0)
        return (IDLE_COMMAND,) * 4

    def emergency_commands(self, t_us: int) -> tuple:
        """Commands for a tick whose `step` raised (a bug): land level on whatever attitude is
        left, or, failing that too, hold level at 90 % of hover thrust (a slow sink)."""
        if self.mode != Mode.LAND and Mode.LAND in self.modes:
            self.flight_mode = self.modes[Mode.LAND]  # no enter(): it may be what raised
            self.event("CONTROL_ERROR", "CRITICAL", "Internal error: landing")
        try:
            cmds = self.landing.on_attitude(t_us * 1e-6) if self.armed and self.flying else self.commands
        except Exception:  # noqa: BLE001 - the last resort must not raise
            cmds = self.pilot.level_hold(0.9 * self.hover_thrust_n) if self.armed else (0.0, 0.0, 0.0, 0.0)
        self.commands = cmds
        return cmds

    # ---- the tick ------------------------------------------------------------------------------
    def step(self, t_us: int, wall_s: float = 0.0, dt_s: float = TICK_US * 1e-6) -> tuple:
        """Decide the motor commands for the next tick from everything known at t_us."""
        self._t_us = t_us
        self._t_s = t = t_us * 1e-6
        self._wall_s = wall_s
        stamp = self._flown_stamp_us
        if stamp is not None:
            self._flown_stamp_us = None
            on_time = 1.0 if stamp == t_us - TICK_US else 0.0
            self.command_arrival += (on_time - self.command_arrival) / COMMAND_ARRIVAL_TICKS
        if (self.home_ned is None and not self.armed and self.position_abs_ok() and self.frame is not None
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
            for failsafe in self.failsafe_checks:
                failsafe.check(wall_s)
        if not self.armed:
            cmds = (0.0, 0.0, 0.0, 0.0)
        elif not self.flying:
            cmds = self._on_ground(t)
        elif self.on_fallback:
            cmds = self.landing.on_attitude(t)  # the EKF failsafe's landing, whatever the mode
        else:
            cmds = self.flight_mode.run(t)
        if self.battery is not None:
            # 10 Hz is plenty for a battery (each update costs ~5 us): the commands of every tenth
            # tick stand for the tenth of a second they start.
            self._battery_ticks += 1
            if self._battery_ticks >= BATTERY_EVERY:
                self.battery.update(dt_s * self._battery_ticks, cmds)
                self._battery_ticks = 0
        self.commands = cmds
        return cmds
