"""The autopilot's logic in closed loop with the real simulator, no sockets: the simulator's truth
stands in for the estimator (so these tests are about modes, missions and failsafes, not the
filter), its raw IMU and barometer feed the fallback attitude, and the outcome is the
simulator's own (a touchdown faster than 3 m/s is a crash)."""
import collections
import math

import numpy as np
import pytest

from flight import TrackingSettings
from autopilot import Autopilot, Estimate, EstimatorHealth, MissionStep, Mode, Settings
from autopilot.flight_modes import REGISTRY
from autopilot.modes import DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH, NAV_WAYPOINT, LandedState, MissionState
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_WORLD
from sitl.simulation import SimConfig, Simulation

HEALTHY = EstimatorHealth(attitude=True, vertical=True, position_rel=True, position_abs=True)


def _fallback():
    try:
        from autopilot.fallback import FallbackEstimator
    except ImportError:  # pragma: no cover - the module is part of the package
        pytest.skip("no fallback estimator")
    return FallbackEstimator()


class Loop:
    """Simulator + autopilot, same-tick: sensing at t_k, command for [t_k, t_k+1)."""

    def __init__(self, seed: int = 1, settings: Settings = Settings(), fallback=None, modes=REGISTRY,
                 delay_ticks: int = 0, sim: Simulation | None = None) -> None:
        """delay_ticks 1: the command decided from tick k's sensors flies tick k+1, as the vehicle
        node's (and the autopilot is told so); 0: the same tick."""
        self.sim = sim or Simulation(SimConfig(), seed=seed)
        self.ap = Autopilot(settings, fallback=fallback, modes=modes, loop_delay_ticks=delay_ticks)
        self.delay_ticks = delay_ticks
        self._held = (0.0, 0.0, 0.0, 0.0)  # with the delay: the command deciding this tick
        self.ap.set_origin(SEED_WORLD.origin_lat_deg, SEED_WORLD.origin_lon_deg, SEED_WORLD.origin_alt_m)
        self.frame = LocalFrame.seed()
        self.estimating = True
        self.health = HEALTHY
        self.outcome = None
        self.events = []
        self.max_touchdown_m_s = 0.0
        self.gcs_alive = False  # a ground station heard every tick

    @property
    def t_s(self) -> float:
        return self.sim.time_us / 1e6

    def tick(self) -> None:
        sim, ap = self.sim, self.ap
        frame = sim.sample()
        t = sim.time_us
        if frame.imu is not None:
            ap.on_imu(frame.imu)
        if frame.baro is not None:
            ap.on_baro(frame.baro)
        if frame.gnss is not None:
            ap.on_gps(True)
        truth = sim.truth()
        if self.estimating:
            x = truth.x
            ap.on_estimate(Estimate(t, tuple(x[9:12]), tuple(truth.v_ned_m_s), tuple(x[0:3]), tuple(x[3:6])))
            if t % 100_000 == 0:
                ap.on_estimator_health(t, self.health)
        if self.gcs_alive:
            ap.on_gcs(t, t / 1e6)
        cmds = ap.step(t, t / 1e6)
        self.events += ap.pop_events()
        was_landed = truth.landed
        if self.delay_ticks:
            cmds, self._held = self._held, cmds
        self.outcome = sim.step(cmds)
        if not was_landed and sim.truth().landed:
            self.max_touchdown_m_s = max(self.max_touchdown_m_s, truth.v_ned_m_s[2])
        assert self.outcome is None, f"simulator ended the run: {self.outcome} at t = {self.t_s:.2f} s"

    def run_until(self, predicate, seconds: float, what: str) -> None:
        end = self.t_s + seconds
        while self.t_s < end:
            self.tick()
            if predicate():
                return
        raise AssertionError(f"not {what} within {seconds} s (mode {self.ap.mode_name}, events "
                             f"{[e.name for e in self.events[-6:]]})")

    def names(self):
        return [e.name for e in self.events]

    def take_off(self, alt: float = 10.0) -> None:
        ap = self.ap
        self.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
        assert ap.set_mode(Mode.GUIDED).ok
        assert ap.arm().ok
        assert ap.takeoff(alt).ok
        self.run_until(lambda: ap.landed_state == LandedState.IN_AIR, 30.0, "in the air")
        assert -self.sim.truth().x[11] == pytest.approx(alt, abs=0.3)


def test_refusals_follow_the_rules():
    loop = Loop()
    ap = loop.ap
    loop.estimating = False
    loop.tick()
    assert ap.arm().result == "FAILED" and "estimator" in ap.arm().reason
    assert ap.set_mode(Mode.GUIDED).result == "FAILED"
    loop.estimating = True
    loop.run_until(lambda: ap.home_ned is not None, 2.0, "home set")
    assert ap.set_mode(Mode.AUTO).reason == "Mode AUTO: no mission"
    assert ap.set_mode(Mode.LAND).ok and ap.arm().result == "FAILED"  # LAND is not armable
    assert ap.set_mode(Mode.GUIDED).ok
    assert ap.takeoff(10.0).reason == "Takeoff: not armed"
    assert ap.arm().ok
    assert ap.takeoff(10.0).ok and ap.takeoff(10.0).result == "FAILED"  # already flying
    loop.run_until(lambda: -loop.sim.truth().x[11] > 3.0, 10.0, "climbing")
    assert ap.disarm().result == "DENIED"
    assert ap.guided_velocity((float("nan"), 0.0, 0.0)).result == "DENIED"
    assert ap.set_mode(99).result == "UNSUPPORTED"
    assert ap.disarm(force=True).ok and not ap.armed


def test_guided_targets_mission_rtl_and_disarm():
    loop = Loop(seed=2)
    ap = loop.ap
    loop.take_off(10.0)
    assert ap.guided_position((20.0, 10.0, -15.0)).ok
    loop.run_until(lambda: math.dist(loop.sim.truth().x[9:12], (20.0, 10.0, -15.0)) < 0.3, 40.0, "at the target")
    assert ap.guided_velocity((0.0, -3.0, 0.0)).ok
    loop.run_until(lambda: "GUIDED_TIMEOUT" in loop.names(), 5.0, "velocity target timed out")
    loop.run_until(lambda: abs(loop.sim.truth().v_ned_m_s[1]) < 0.1, 10.0, "stopped")

    lat, lon, _ = loop.frame.to_geodetic(30.0, 0.0, 0.0)
    lat2, lon2, _ = loop.frame.to_geodetic(30.0, 30.0, 0.0)
    steps = [MissionStep(1, DO_CHANGE_SPEED, 1, 8.0, -1, 0, 0, 0, 0, "none"),
             MissionStep(2, NAV_WAYPOINT, 2.0, 0, 0, 0, lat, lon, 12.0, "home"),
             MissionStep(3, NAV_WAYPOINT, 0, 0, 0, 0, lat2, lon2, 12.0, "home"),
             MissionStep(4, NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, "none")]
    ap.set_mission(steps)
    assert ap.start_mission().ok and ap.mode == Mode.AUTO
    loop.run_until(lambda: not ap.armed, 200.0, "landed and disarmed after RTL")
    assert [e.text for e in loop.events if e.name == "REACHED"] == ["Reached command #2", "Reached command #3",
                                                                    "Reached command #4"]
    assert ap.mission_state == MissionState.COMPLETE
    assert ap.navigator.limits.speed_h_m_s == 8.0  # DO_CHANGE_SPEED applied
    x = loop.sim.truth().x
    assert math.hypot(x[9] - ap.home_ned[0], x[10] - ap.home_ned[1]) < 0.5
    assert loop.max_touchdown_m_s < 0.8  # LAND_SPEED 0.5 m/s


def test_ekf_failsafe_lands_on_the_fallback_attitude():
    loop = Loop(seed=3, fallback=_fallback())
    ap = loop.ap
    loop.take_off(20.0)
    assert ap.guided_velocity((4.0, 0.0, 0.0)).ok
    loop.run_until(lambda: loop.sim.truth().v_ned_m_s[0] > 3.5, 10.0, "moving")
    loop.estimating = False
    silent_from = loop.t_s
    loop.run_until(lambda: "FAILSAFE_EKF" in loop.names(), 1.0, "EKF failsafe")
    assert loop.t_s - silent_from == pytest.approx(Settings().ekf_timeout_s, abs=0.02)
    assert ap.mode == Mode.LAND and ap.on_fallback
    loop.run_until(lambda: not ap.armed, 120.0, "landed and disarmed on the fallback")
    assert loop.max_touchdown_m_s < 1.5
    x = loop.sim.truth().x
    assert abs(math.degrees(x[0])) < 5 and abs(math.degrees(x[1])) < 5


def test_estimator_back_during_the_failsafe_landing_is_picked_up():
    loop = Loop(seed=4, fallback=_fallback())
    ap = loop.ap
    loop.take_off(20.0)
    loop.estimating = False
    loop.run_until(lambda: "FAILSAFE_EKF" in loop.names(), 1.0, "EKF failsafe")
    for _ in range(300):  # 3 s on the fallback
        loop.tick()
    loop.estimating = True
    back = loop.t_s
    loop.run_until(lambda: "EKF_RECOVERED" in loop.names(), 2.0, "estimator picked up")
    assert loop.t_s - back >= 1.0  # it must answer for a second before it is flown on again
    assert not ap.on_fallback and ap.mode == Mode.LAND
    x0 = loop.sim.truth().x
    loop.run_until(lambda: not ap.armed, 120.0, "landed")
    x1 = loop.sim.truth().x
    assert math.hypot(x1[9] - x0[9], x1[10] - x0[10]) < 1.0  # position held again while landing


def test_position_loss_and_gcs_loss_failsafes():
    loop = Loop(seed=5, settings=Settings(gcs_failsafe=True, gcs_timeout_s=2.0))
    ap = loop.ap
    loop.gcs_alive = True
    loop.take_off(10.0)
    loop.gcs_alive = False
    heard = loop.t_s
    loop.run_until(lambda: "FAILSAFE_GCS" in loop.names(), 5.0, "GCS failsafe")
    assert loop.t_s - heard == pytest.approx(2.0, abs=0.02) and ap.mode == Mode.RTL

    loop2 = Loop(seed=6)
    loop2.take_off(10.0)
    loop2.health = HEALTHY._replace(position_rel=False, position_abs=False)
    loop2.run_until(lambda: "FAILSAFE_POSITION" in loop2.names(), 1.0, "position failsafe")
    assert loop2.ap.mode == Mode.LAND
    assert loop2.ap.set_mode(Mode.GUIDED).result == "FAILED"
    loop2.run_until(lambda: not loop2.ap.armed, 60.0, "landed without a position")
    assert loop2.max_touchdown_m_s < 1.0


def test_stabilize_sticks_are_lean_angles_and_loiter_sticks_move_the_vehicle():
    loop = Loop(seed=7)
    ap = loop.ap
    loop.take_off(15.0)
    # STABILIZE: half right roll stick -> half of ANGLE_MAX; throttle a little above hover.
    ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.55, 0.0)
    assert ap.set_mode(Mode.STABILIZE).ok
    for _ in range(100):
        ap.on_manual(loop.sim.time_us, loop.t_s, 0.5, 0.0, 0.55, 0.0)
        loop.tick()
    roll = loop.sim.truth().x[0]
    assert roll == pytest.approx(0.5 * Settings().angle_max_rad, abs=math.radians(2.0))
    # LOITER: sticks centred hold, full forward stick flies north (yaw 0) at LOIT_SPEED.
    for _ in range(50):
        ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.5, 0.0)
        loop.tick()
    assert ap.set_mode(Mode.LOITER).ok
    for _ in range(800):
        ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 1.0, 0.5, 0.0)
        loop.tick()
    vn = loop.sim.truth().v_ned_m_s[0]
    assert vn == pytest.approx(Settings().pilot_speed_h_m_s, abs=0.5)
    assert ap.set_mode(Mode.BRAKE).ok
    loop.run_until(lambda: math.hypot(*loop.sim.truth().v_ned_m_s[:2]) < 0.1, 15.0, "braked to a stop")
    assert "FAILSAFE_RADIO" not in loop.names()


def test_sticks_gone_in_a_manual_mode_is_a_radio_failsafe():
    loop = Loop(seed=8)
    ap = loop.ap
    loop.take_off(10.0)
    ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.5, 0.0)
    assert ap.set_mode(Mode.ALT_HOLD).ok
    last = loop.t_s
    loop.run_until(lambda: "FAILSAFE_RADIO" in loop.names(), 3.0, "radio failsafe")
    assert loop.t_s - last == pytest.approx(Settings().rc_timeout_s, abs=0.03) and ap.mode == Mode.LAND


def test_a_mission_started_on_the_ground_climbs_then_flies_its_first_item():
    """MAVSDK's arm() then start_mission() with no take-off item: a climb to the first item's
    height, then the item itself (it used to be 'reached' straight above home)."""
    loop = Loop(seed=9)
    ap = loop.ap
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    lat, lon, _ = loop.frame.to_geodetic(40.0, 0.0, 0.0)
    nan = float("nan")
    ap.set_mission([MissionStep(0, DO_CHANGE_SPEED, nan, 6.0, nan, nan, 0, 0, 0, "none"),  # NaN speed type
                    MissionStep(1, NAV_WAYPOINT, 0, 0, 0, nan, lat, lon, 10.0, "home")])
    assert ap.set_mode(Mode.GUIDED).ok and ap.arm().ok and ap.start_mission().ok
    loop.run_until(lambda: "REACHED" in loop.names(), 60.0, "first item reached")
    x = loop.sim.truth().x
    assert x[9] == pytest.approx(40.0, abs=2.0) and -x[11] == pytest.approx(10.0, abs=1.0)
    assert ap.navigator.limits.speed_h_m_s == 6.0


def test_on_the_ground_in_alt_hold_a_throttle_below_a_climb_keeps_the_vehicle_landed():
    loop = Loop(seed=10)
    ap = loop.ap
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.0, 0.0)
    assert ap.set_mode(Mode.ALT_HOLD).ok and ap.arm().ok
    for _ in range(500):
        ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.3, 0.0)
        loop.tick()
        assert ap.landed_state == LandedState.ON_GROUND
    assert ap.disarm().ok


def test_failsafes_are_cleared_on_disarm_and_a_gps_loss_is_named():
    loop = Loop(seed=11)
    ap = loop.ap
    loop.take_off(10.0)
    ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.5, 0.0)
    assert ap.set_mode(Mode.ALT_HOLD).ok
    loop.run_until(lambda: "FAILSAFE_RADIO" in loop.names(), 3.0, "radio failsafe")
    loop.run_until(lambda: not ap.armed, 60.0, "landed")
    assert ap.failsafes == set()
    # GNSS off: within a second GPS_LOST, and no position mode may be entered
    loop.sim.gnss_enabled = False
    loop.run_until(lambda: not ap.gps_fix, 1.5, "GPS fix expired")
    assert ap.set_mode(Mode.LOITER).result == "FAILED" and "GPS" in ap.set_mode(Mode.GUIDED).reason


def test_a_guided_velocity_target_with_a_yaw_rate_turns_the_vehicle():
    """The tracking controller's yaw loop (first order) trails the turning reference; the LQR's
    feed-forward of the reference's yaw rate does not (tests/test_autopilot_lqr.py)."""
    loop = Loop(seed=12, settings=Settings(controller="tracking"))
    ap = loop.ap
    loop.take_off(10.0)
    yaw0 = loop.sim.truth().x[2]
    assert ap.guided_velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=0.5).ok
    for _ in range(200):
        loop.tick()
    assert ap.navigator.yaw_rad - yaw0 == pytest.approx(1.0, abs=0.02)  # the reference turned 0.5 rad/s for 2 s
    lag = 0.5 / TrackingSettings().attitude_gain_yaw  # a first-order yaw loop trails a ramp by rate / gain
    assert loop.sim.truth().x[2] - yaw0 == pytest.approx(1.0 - lag, abs=0.1)
    assert ap.guided_velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=float("inf")).result == "DENIED"


def test_a_streamed_moving_target_is_followed_with_its_velocity_and_acceleration():
    """GUIDED position + velocity + acceleration targets at 10 Hz along the seed's Box (the first
    two segments): the vehicle follows the moving target to within decimetres, where position
    targets alone each start a rest-to-rest segment and lag by metres."""
    from flight.trajectory import make_scenario

    def fly(full: bool) -> float:
        loop = Loop()
        ap = loop.ap
        loop.take_off(10.0)
        trajectory = make_scenario("box", takeoff_s=0.0).trajectory
        t0, worst, k = loop.t_s, 0.0, 0
        while loop.t_s - t0 < 66.0:
            ref = trajectory.sample(loop.t_s - t0)
            if k % 10 == 0:
                verdict = ap.guided_follow(ref.p_ned, ref.v_ned, ref.a_ned) if full else ap.guided_position(ref.p_ned)
                assert verdict.ok, verdict.reason
            loop.tick()
            k += 1
            if loop.t_s - t0 > 5.0:
                worst = max(worst, float(np.linalg.norm(np.subtract(loop.sim.truth().x[9:12], ref.p_ned))))
        return worst

    assert fly(full=True) < 0.3
    assert fly(full=False) > 3.0


@pytest.mark.parametrize("controller", ["lqr", "tracking"])
def test_the_failsafe_landing_keeps_the_weak_rotor_trim_the_rate_loop_learnt(controller):
    """Rotor 2 at 70 %: the tracking controller's rate integrators carry the trim (flight/tracking.py),
    the LQR's integrals make it (flight/lqr_tracking.py). When the estimator goes silent, the
    attitude-only landing starts from that trim and keeps its heading, instead of swinging while
    it learns the trim again."""
    loop = Loop(seed=3, settings=Settings(controller=controller), fallback=_fallback())
    ap = loop.ap
    loop.sim.set_fault("rotor", [2, 0.7])
    loop.take_off(10.0)
    loop.run_until(lambda: False if loop.t_s < 25.0 else True, 30.0, "hovered 15 s")
    trim = ap.pilot.controller.rate_int_rad_s2
    assert abs(trim[2]) > 5.0  # a real trim: the weak rotor's yaw (rad/s^2)
    psi0 = loop.sim.truth().x[2]
    loop.estimating = False
    loop.run_until(lambda: ap.on_fallback, 1.0, "EKF failsafe")
    handed = ap.pilot.attitude_ctl.rate_int_rad_s2
    assert handed[2] == pytest.approx(trim[2], rel=0.02 if controller == "tracking" else 0.25)  # the trim, 0.5 s on
    swing = 0.0
    while ap.armed:
        loop.tick()
        dpsi = (loop.sim.truth().x[2] - psi0 + math.pi) % (2 * math.pi) - math.pi
        swing = max(swing, abs(dpsi))
        assert loop.t_s < 90.0, "not landed"
    assert math.degrees(swing) < 5.0 and loop.max_touchdown_m_s < 1.5


def test_a_motor_held_at_full_command_is_a_named_thrust_loss_warning():
    """Rotor 2 at half thrust: hovering takes its full command (flight/README.md), so after 1 s
    the vehicle warns "Potential thrust loss (motor 2)", once, as ArduCopter does. A healthy
    vehicle's take-off and hover never do."""
    healthy = Loop(seed=3)
    healthy.take_off(10.0)
    healthy.run_until(lambda: healthy.t_s >= 30.0, 30.0, "hovered")
    assert "THRUST_LOSS" not in healthy.names()
    loop = Loop(seed=3)
    loop.take_off(10.0)
    loop.sim.set_fault("rotor", [2, 0.5])
    t_fault = loop.t_s
    loop.run_until(lambda: "THRUST_LOSS" in loop.names(), 10.0, "a thrust-loss warning")
    event = next(e for e in loop.events if e.name == "THRUST_LOSS")
    assert event.text == "Potential thrust loss (motor 2)" and event.severity == "WARNING"
    assert loop.t_s - t_fault >= 1.0
    for _ in range(500):  # 5 s more at full command: not said again
        loop.tick()
    assert loop.names().count("THRUST_LOSS") == 1


@pytest.mark.parametrize("controller", ["lqr", "seed"])
def test_the_ekf_failsafe_with_an_lqr_lands_too(controller):
    """CTRL_TYPE 0 and 2 (the seed's LQRs: no rate integrators): the failsafe's controller switch is
    named and lands as with the tracking controller (it raised once, and the vehicle fell back on
    its emergency commands without saying FAILSAFE_EKF)."""
    loop = Loop(seed=3, settings=Settings(controller=controller), fallback=_fallback(), delay_ticks=1)
    ap = loop.ap
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    assert ap.set_mode(Mode.GUIDED).ok and ap.arm().ok and ap.takeoff(10.0).ok
    loop.run_until(lambda: -loop.sim.truth().x[11] > 5.0, 30.0, "climbed 5 m")  # the LQR climbs slowly
    loop.estimating = False
    loop.run_until(lambda: "FAILSAFE_EKF" in loop.names(), 1.0, "EKF failsafe")
    assert ap.mode == Mode.LAND and "CONTROL_ERROR" not in loop.names()
    loop.run_until(lambda: not ap.armed, 120.0, "landed and disarmed on the fallback")


def test_a_full_power_climb_is_no_thrust_loss():
    """Every motor at full command in a STABILIZE climb at full throttle is not a lost rotor."""
    loop = Loop(seed=3)
    ap = loop.ap
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    assert ap.set_mode(Mode.STABILIZE).ok
    ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 0.0, 0.0)
    assert ap.arm().ok
    for _ in range(300):  # 3 s at full throttle
        ap.on_manual(loop.sim.time_us, loop.t_s, 0.0, 0.0, 1.0, 0.0)
        loop.tick()
    assert min(ap.commands) > 0.97 and "THRUST_LOSS" not in loop.names()


def test_the_lqrs_tick_in_one_call_flies_what_its_three_calls_fly(monkeypatch):
    """Pilot.fly_reference in the air on a go_to's cubic takes the reference, the state, the LQR,
    the mixer and `applied` as one compiled call (`control_and_mix_segment`); elsewhere in the
    air (a LAND's descent) the LQR, the mixer and `applied` as one (`control_and_mix`); on the
    ground the path of three calls. A take-off, a target and the landing, flown with each of the
    three paths as the most the pilot may take: every tick's commands the same, bit for bit, and
    each path taken where it should be."""
    from flight.lqr_tracking import LqrTrackingController

    def fly():
        loop = Loop(seed=4, delay_ticks=1)
        ap = loop.ap
        commands = []
        step = ap.step

        def recorded(t_us, wall_s=0.0):
            cmds = step(t_us, wall_s)
            commands.append(tuple(cmds))
            return cmds
        ap.step = recorded
        loop.take_off(5.0)
        assert ap.guided_position((4.0, -3.0, -6.0)).ok
        loop.run_until(lambda: math.dist(loop.sim.truth().x[9:12], (4.0, -3.0, -6.0)) < 0.3, 30.0, "at the target")
        assert ap.set_mode(Mode.LAND).ok
        loop.run_until(lambda: not ap.armed, 60.0, "landed")
        return commands

    calls = collections.Counter()
    for name in ("control_and_mix_segment", "control_and_mix"):
        def counted(self, *args, _call=getattr(LqrTrackingController, name), _name=name):
            calls[_name] += 1
            return _call(self, *args)
        monkeypatch.setattr(LqrTrackingController, name, counted)
    on_segments = fly()
    segment_calls, mixed_calls = calls["control_and_mix_segment"], calls["control_and_mix"]
    monkeypatch.delattr(LqrTrackingController, "control_and_mix_segment")
    calls.clear()
    one_call = fly()
    one_call_calls = calls["control_and_mix"]
    monkeypatch.delattr(LqrTrackingController, "control_and_mix")
    three_calls = fly()
    assert len(on_segments) == len(one_call) == len(three_calls) > 2000
    assert np.array(on_segments).tobytes() == np.array(one_call).tobytes() == np.array(three_calls).tobytes()
    flying = sum(1 for c in one_call if any(c))
    assert 1000 < one_call_calls < flying  # in the air only: the ground's ticks took the three calls
    assert 200 < segment_calls and 500 < mixed_calls, (segment_calls, mixed_calls)  # the cubic; the descent
    assert segment_calls + mixed_calls == one_call_calls


@pytest.mark.parametrize("path", ["on the segment", "one call", "three calls"])
def test_a_control_request_the_mixer_cannot_make_holds_level_and_says_so(path, monkeypatch):
    """An estimate 1e308 m away (beyond what any MAVLink float carries: given through the API)
    asks the LQR for a command whose allocation overflows: CONTROL_NAN and level hold, on the
    compiled paths and on the path of three calls, never NaN commands."""
    from flight.lqr_tracking import LqrTrackingController
    if path != "on the segment":
        monkeypatch.delattr(LqrTrackingController, "control_and_mix_segment")
    if path == "three calls":
        monkeypatch.delattr(LqrTrackingController, "control_and_mix")
    taken = collections.Counter()
    for name in ("control_and_mix_segment", "control_and_mix", "control"):
        if hasattr(LqrTrackingController, name):
            def counted(self, *args, _call=getattr(LqrTrackingController, name), _name=name):
                taken[_name] += 1
                return _call(self, *args)
            monkeypatch.setattr(LqrTrackingController, name, counted)
    loop = Loop(seed=4, settings=Settings(controller="lqr"), delay_ticks=1)
    ap = loop.ap
    loop.take_off(5.0)
    t = loop.sim.time_us
    ap.on_estimate(Estimate(t, (1e308, 0.0, -5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    taken.clear()
    cmds = ap.step(t, t / 1e6)
    assert list(taken) == [{"on the segment": "control_and_mix_segment", "one call": "control_and_mix",
                            "three calls": "control"}[path]]  # the path this case is about flew the tick
    events = ap.pop_events()
    assert [e.name for e in events] == ["CONTROL_NAN"] and events[0].severity == "CRITICAL"
    assert cmds == ap.pilot.level_hold(ap.pilot.hover_thrust_n)
    assert all(math.isfinite(c) and 0.0 < c < 1.0 for c in cmds)


def test_the_land_detector_reads_the_vertical_speed_only_while_descending():
    """`Pilot._mixed` asks the autopilot for the vertical speed only while descending: not
    descending, the detector's answer and its state are the same whatever the speed."""
    from autopilot.detectors import LandDetector
    for vz in (0.0, 0.1, 5.0, math.nan):
        detector = LandDetector(10.0)
        detector.since_s = 1.0
        assert detector.update(2.5, False, 1.0, vz) is False and detector.since_s is None
    detector = LandDetector(10.0)  # descending, it is read
    assert detector.update(0.0, True, 1.0, 0.1) is False and detector.since_s == 0.0
    assert detector.update(0.01, True, 1.0, 5.0) is False and detector.since_s is None
