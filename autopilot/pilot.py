"""How a tick is flown, whatever the mode: the navigator's reference by the position controller
(CTRL_TYPE: `fly_reference`), or an attitude and a thrust by the attitude controller (the manual
modes, the landings without a position: `fly_attitude`), then the mixer, whose commands the land
detector and the thrust-loss check watch (`autopilot.detectors`)."""
from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from flight import Mixer, TrackingController, controller_settings, kernels, make_controller
from flight.lqr import LqrSettings
from flight.tracking import TrackingSettings
from quadmodel.params import SEED_WORLD

from .detectors import LandDetector, ThrustLossCheck
from .modes import LandedState

GROUND_CLEARANCE_M = 0.5  # a take-off is off the ground this high above home
# the landed states every tick compares with, as module constants (an IntEnum's member read off
# its class costs about 90 ns, a global 20 ns)
_TAKEOFF, _LANDING = LandedState.TAKEOFF, LandedState.LANDING
log = logging.getLogger("vehicle")


class Pilot:
    def __init__(self, ap, controller: str, lqr: LqrSettings, tracking: TrackingSettings) -> None:
        """ap: the autopilot it flies for (what the vehicle believes, its state, its events)."""
        self.ap = ap
        self.real_time = False  # `prepare_for_real_time`
        vehicle = ap.vehicle
        self.hover_thrust_n = vehicle.mass_kg * SEED_WORLD.gravity_m_s2
        self.mixer = Mixer(vehicle)
        self.attitude_ctl = TrackingController(tracking)  # manual modes and attitude-only landing
        self.controller = self.make_controller(controller, lqr, tracking)  # CTRL_TYPE's
        self.land_detector = LandDetector(self.hover_thrust_n)
        self.thrust_loss = ThrustLossCheck()
        self.saturated = False  # the mixer cut the last command
        self.last_wrench = None  # what the mixer could give for the last command (N, N m)
        self.last_thrust_n = 0.0  # the last thrust asked for (N)
        self._active = None  # the controller that flew the last tick
        self._estimate_values = np.zeros(kernels.N_ESTIMATE)  # `_fly_segment`'s estimate, as the kernel takes it

    def prepare_for_real_time(self) -> None:
        """A real-time vehicle: an LQR designs its laws for lossy links now, and again for every
        controller made later (a tick must not wait for a design)."""
        self.real_time = True
        self._prepare(self.controller)

    def _prepare(self, ctl) -> None:
        if self.real_time and hasattr(ctl, "prepare_lossy_laws"):
            errors = ctl.prepare_lossy_laws()
            if errors:
                log.warning("these LQR weights have no law for a link delivering %s of the commands in time (%s): "
                            "the controller keeps the law it flies there",
                            ", ".join(f"{level:.0%}" for level in sorted(errors)), next(iter(errors.values())))

    def make_controller(self, name: str, lqr: LqrSettings, tracking: TrackingSettings):
        """The position controller CTRL_TYPE names (ValueError if the settings give none); an LQR
        designed for the autopilot's loop delay (and, in real time, for lossy links)."""
        if name != "tracking":
            lqr = replace(lqr, delay_ticks=self.ap.loop_delay_ticks)
        ctl = make_controller(name, controller_settings(name, lqr, tracking))
        self._prepare(ctl)
        return ctl

    def set_controllers(self, controller, tracking: TrackingSettings) -> None:
        self.controller = controller
        self.attitude_ctl = TrackingController(tracking)
        self._active = None

    def leave_ground(self) -> None:
        """At take-off: no integrator (trim) left over from an earlier flight, in either controller."""
        self.controller.reset()
        self.attitude_ctl.reset()
        self._active = None

    # ---- the two ways of flying ----------------------------------------------------------------
    def fly_reference(self, t: float) -> tuple:
        """The navigator's reference at t, flown by the position controller (CTRL_TYPE)."""
        ap = self.ap
        if not ap.flying:  # the mission or RTL ended with a disarm
            return (0.0, 0.0, 0.0, 0.0)
        nav = ap.navigator
        if ap.landing.descending and nav.kind == "descend":
            nav.set_descent_rate(ap.landing.descent_rate())
        ctl = self.controller
        if (nav.kind == "go_to" and hasattr(ctl, "control_and_mix_segment") and self._in_the_air()
                and ap.estimate_current()):
            cmds = self._fly_segment(ctl, t)
            if cmds is not None:
                return cmds
        ref = nav.sample(t)
        x = ap.state_vector()
        self._fly_with(ctl)
        relaxes = hasattr(ctl, "applied")  # the LQRs: told when they are on the ground, and what acted
        grounded = relaxes and self._on_the_ground(ref)
        if relaxes:
            ctl.landed = grounded
            ctl.specific_force = ap.accel_now()
            ctl.arrival = ap.command_arrival  # a lossy link's law when commands go missing
        if relaxes and not grounded and hasattr(ctl, "control_and_mix"):
            # in the air, the LQR's law, the mixer and `applied` are one compiled call
            return self._allocated(ctl, *ctl.control_and_mix(x, ref, self.mixer), t)
        u = ctl.control(x, ref)
        if grounded:
            # On the ground an LQR flies the thrust only; the attitude controller keeps the vehicle
            # level on its legs (a gust tips a vehicle whose attitude nobody holds), as ArduCopter's
            # attitude controller, relaxed, still does while landed.
            a = self.attitude_ctl.attitude_control(x, 0.0, 0.0, ref.yaw_rad, u[0])
            u = (u[0], a[1], a[2], a[3])
        cmds = self._mix(u, t)
        if relaxes and self.last_wrench is not None:
            ctl.applied(self.last_wrench, self.saturated)
        return cmds

    def fly_attitude(self, t: float, x, roll_rad: float, pitch_rad: float, thrust_n: float) -> tuple:
        """A lean angle, the autopilot's held yaw (`yaw_hold_rad`) and a total thrust, flown by the
        attitude controller."""
        self._fly_with(self.attitude_ctl)
        u = self.attitude_ctl.attitude_control(x, roll_rad, pitch_rad, self.ap.yaw_hold_rad, thrust_n)
        return self._mix(u, t)

    def thrust_for(self, a_down_cmd: float, x) -> float:
        """Total thrust (N) for a downward acceleration a_down_cmd (m/s^2) at x's tilt."""
        tilt = max(math.cos(x[0]) * math.cos(x[1]), 0.5)
        vehicle = self.ap.vehicle
        return min(max(vehicle.mass_kg * (SEED_WORLD.gravity_m_s2 - a_down_cmd) / tilt, 0.1 * self.hover_thrust_n),
                   vehicle.thrust_max_n)

    def level_hold(self, f_t: float) -> tuple:
        """The four equal commands that give thrust f_t (N): level, no torque."""
        vehicle = self.ap.vehicle
        w = f_t / 4.0 / vehicle.lift_coeff
        c = min(math.sqrt(max(w, 0.0)) / vehicle.rotor_speed_max_rad_s, 1.0)
        return (c, c, c, c)

    # ---- inside ----------------------------------------------------------------------------------
    def _fly_segment(self, ctl, t: float) -> tuple | None:
        """`fly_reference`'s tick in the air on a go_to's cubic (most ticks of a mission), with an
        LQR and the estimate current: the reference, the state, the law, the mixer and `applied`
        in one compiled call (`control_and_mix_segment`), the cubic read from the navigator's
        `segment`; the same commands and state as the path of fly_reference below, which the
        tests hold it to (for estimates of floats: the kernel computes in float64 what the
        Python would compute in float32 for numpy float32 values given through the API). None
        when the call declines (a yaw not finite or beyond 1e6 rad), which changes nothing but
        the controller's inputs of the tick, set again to the same below."""
        ap = self.ap
        est = ap.estimate
        values = self._estimate_values
        values[:] = (*est.p_ned, *est.v_ned, *est.euler, *est.omega_body)
        self._fly_with(ctl)
        ctl.landed = False
        ctl.specific_force = ap.accel_now()
        ctl.arrival = ap.command_arrival
        done = ctl.control_and_mix_segment(t, ap.navigator.segment, values, self.mixer)
        return None if done is None else self._allocated(ctl, *done, t)

    def _allocated(self, ctl, u, alloc, t: float) -> tuple:
        """The commands of an LQR's compiled tick (u, and the mixer's allocation of it): the
        allocation's; for a command that is not finite (alloc None) the mixer's refusal
        (CONTROL_NAN, level hold), `applied` told what acts still, as on the path of three calls."""
        if alloc is not None:
            return self._mixed(u, alloc, t)
        cmds = self._mix(u, t)
        if self.last_wrench is not None:
            ctl.applied(self.last_wrench, self.saturated)
        return cmds

    def _in_the_air(self) -> bool:
        """Neither taking off nor touched down (in a landing, the land detector's first sign): where
        `_on_the_ground` is False whatever the reference."""
        ls = self.ap.landed_state
        return ls != _TAKEOFF and not (ls == _LANDING and self.land_detector.since_s is not None)

    def _on_the_ground(self, ref) -> bool:
        """Still on the ground in a take-off (until both the reference and the estimate are
        GROUND_CLEARANCE_M above home: the estimated height alone is a barometer's, tenths of a
        metre of noise on the ground), or touched down in a landing (the land detector's first
        sign): where an LQR flies the thrust only."""
        ap = self.ap
        ls = ap.landed_state
        if ls == _TAKEOFF:
            ref_height = ap.home_ned[2] - ref.p_ned[2] if ap.home_ned is not None else 0.0
            return ref_height < GROUND_CLEARANCE_M or ap.height_above_home_m() < GROUND_CLEARANCE_M
        return not self._in_the_air()

    def _fly_with(self, ctl) -> None:
        """The controller that flies this tick. At a switch between the position controller and
        the attitude-only one (manual modes, the EKF failsafe's landing, LAND without position)
        the one taking over starts from the rate-loop trim the other has learnt (a weak rotor's:
        a 20 degree heading swing at the switch without it), an LQR from what the rotors give."""
        prev = self._active
        if prev is not ctl and prev is not None:
            trim = getattr(prev, "rate_int_rad_s2", None)  # the LQRs have no rate integrators
            if trim is not None and hasattr(ctl, "set_rate_integrators"):
                ctl.set_rate_integrators(trim)
            if hasattr(ctl, "resume") and self.last_wrench is not None:
                ctl.resume(self.last_wrench)  # an LQR's memory of the commands: what acts now
        self._active = ctl

    def _mix(self, u, t: float) -> tuple:
        try:
            alloc = self.mixer.allocate(*u)
        except ValueError:
            return self._not_finite()
        return self._mixed(u, alloc, t)

    def _not_finite(self) -> tuple:
        self.ap.event("CONTROL_NAN", "CRITICAL", "Controller output not finite: holding level")
        return self.level_hold(self.hover_thrust_n)

    def _mixed(self, u, alloc, t: float) -> tuple:
        """The mixer's allocation alloc of the command u, kept and watched (the land detector, the
        thrust-loss check): its motor commands. Commands that are not finite (a request so large
        that the allocation overflows: an estimate 1e308 m away, given through the autopilot's API,
        where 1e160 m still gives finite commands; float32 carries 3.4e38 at most) are refused as a
        request that is not finite is."""
        c = alloc.commands
        if not math.isfinite(c[0] + c[1] + c[2] + c[3]):
            return self._not_finite()
        ap = self.ap
        self.last_thrust_n = u[0]
        self.last_wrench = alloc.achieved
        self.saturated = alloc.saturated
        descending = ap.landed_state == _LANDING or ap.flight_mode.manual
        # the vertical speed is read by the detector only while descending (asked for then only)
        if self.land_detector.update(t, descending, self.last_thrust_n, ap.vertical_speed() if descending else 0.0):
            ap.landing.touched_down(t)
        motor = self.thrust_loss.update(t, c, ap.nav_state, ap.flying)
        if motor is not None:
            ap.event("THRUST_LOSS", "WARNING", f"Potential thrust loss (motor {motor})")
        return c
