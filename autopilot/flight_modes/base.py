"""What a flight mode is: one class with what it requires, `enter()`, `run(t_s)` and `exit()`,
as ArduCopter's `Mode` classes. The autopilot holds one instance of each registered mode
(`autopilot.flight_modes.REGISTRY`) and calls

- `refusal()` before switching to it (the requirements declared as class attributes are checked
  by the autopilot first: `requires_position`, `armable` when arming);
- `exit()` on the mode left, then `enter()` on the new one (after the autopilot's own resets:
  the attitude-only landing's reference, the held yaw, the landing flag);
- `on_arm()` when the vehicle arms in it;
- `on_ground(t_s)` each tick armed on the ground: the motor commands if the mode takes off now,
  or None to idle (and auto-disarm after DISARM_DELAY);
- `run(t_s)` each tick in the air: the four motor commands. The EKF failsafe's landing on the
  fallback attitude replaces `run` while it lasts.

A mode acts on the vehicle through the autopilot's public methods and attributes (`self.ap`):
the navigator for position modes (`NavigatedMode`), the sticks and the attitude controller for
manual ones (`ManualMode`).
"""
from __future__ import annotations

import math

from ..modes import LandedState

THROTTLE_DEADZONE = 0.1  # half-width around mid-stick that means "hold altitude"


class FlightMode:
    number: int = -1  # HEARTBEAT.custom_mode, ArduCopter's numbering
    name: str = ""  # upper case, as ArduCopter names it
    requires_position = False  # enter only with a GPS-aided horizontal position; fly on one
    manual = False  # flown with sticks: throttle-low arming check, radio failsafe, no disarm at touchdown
    armable = False  # the vehicle may be armed in it

    def __init__(self, ap) -> None:
        self.ap = ap

    def refusal(self) -> str | None:
        """Why the mode cannot be entered (or armed in) now, beyond its declared requirements; None if it can."""
        return None

    def enter(self) -> None:
        pass

    def exit(self) -> None:
        pass

    def on_arm(self) -> None:
        pass

    def on_ground(self, t_s: float) -> tuple | None:
        return None

    def run(self, t_s: float) -> tuple:
        raise NotImplementedError(f"{type(self).__name__}.run")


class NavigatedMode(FlightMode):
    """A mode that flies the navigator's reference with the position controller: `update(t_s)`
    moves the reference (a mission, sticks, a timeout), then the pilot flies it (`autopilot.pilot`)."""

    def enter(self) -> None:
        ap = self.ap
        if ap.flying and ap.position_ok():
            est = ap.estimate
            ap.navigator.reset(ap.time_s, est.p_ned, est.v_ned, est.euler[2])

    def update(self, t_s: float) -> None:
        pass

    def run(self, t_s: float) -> tuple:
        self.update(t_s)
        ap = self.ap
        if ap.landed_state == LandedState.TAKEOFF and ap.navigator.arrived(t_s):
            ap.landed_state = LandedState.IN_AIR
        return ap.pilot.fly_reference(t_s)


class ManualMode(FlightMode):
    """A mode the pilot flies with sticks: roll and pitch are lean angles (ANGLE_MAX at full
    stick), yaw a rate; `thrust_n(x, throttle)` is the mode's own (throttle as thrust, or as a
    climb rate)."""

    manual = True
    armable = True

    def thrust_n(self, x, throttle: float, heard: bool) -> float:
        raise NotImplementedError(f"{type(self).__name__}.thrust_n")

    def run(self, t_s: float) -> tuple:
        ap = self.ap
        x = ap.state_vector()
        if x is None:
            return ap.landing.on_attitude(t_s)
        s, m = ap.settings, ap.manual
        heard = m.heard
        roll, pitch, yaw, thr = (m.roll, m.pitch, m.yaw, m.throttle) if heard else (0.0, 0.0, 0.0, 0.0)
        ap.yaw_hold_rad += yaw * s.pilot_yaw_rate_rad_s * ap.tick_s
        return ap.pilot.fly_attitude(t_s, x, roll * s.angle_max_rad, -pitch * s.angle_max_rad, self.thrust_n(x, thr, heard))


def stick_climb(throttle: float, climb_max_m_s: float) -> float:
    """Throttle [0, 1] -> climb rate (m/s, up positive) with a dead zone around mid-stick."""
    d = throttle - 0.5
    if abs(d) <= THROTTLE_DEADZONE:
        return 0.0
    span = 0.5 - THROTTLE_DEADZONE
    return math.copysign((abs(d) - THROTTLE_DEADZONE) / span, d) * climb_max_m_s
