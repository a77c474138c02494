"""ALT_HOLD (2): sticks are lean angles and a yaw rate, the throttle a climb rate (mid-stick holds
the height)."""
from __future__ import annotations

from ..modes import LandedState, Mode
from .base import ManualMode, stick_climb

LIFTOFF_HEIGHT_M = 0.5  # a take-off is over this high above home


class AltHold(ManualMode):
    number = Mode.ALT_HOLD
    name = "ALT_HOLD"

    def __init__(self, ap) -> None:
        super().__init__(ap)
        self.hold_z_ned_m: float | None = None  # the height held (m NED); None: take the one here
        self.last_climb_m_s = 0.0  # the climb-rate demand of the last tick (m/s, up)

    def enter(self) -> None:
        self.hold_z_ned_m = None

    def on_ground(self, t_s: float) -> tuple | None:
        # ArduCopter leaves the ground in ALT_HOLD when the throttle asks for a climb
        ap = self.ap
        thr = ap.manual.throttle if ap.manual.heard else 0.0
        if stick_climb(thr, ap.settings.pilot_speed_up_m_s) <= 0:
            return None
        ap.leave_ground(LandedState.TAKEOFF)
        self.hold_z_ned_m = None
        return self.run(t_s)

    def thrust_n(self, x, throttle: float, heard: bool) -> float:
        ap = self.ap
        vz = ap.estimate.v_ned[2]
        climb = stick_climb(throttle if heard else 0.5, ap.settings.pilot_speed_up_m_s)
        if self.hold_z_ned_m is None or (climb == 0.0 and self.last_climb_m_s != 0.0):
            # hold where the climb (or descent) can stop at WPNAV_ACCEL, not where the stick was
            # centred: no overshoot back to a height already passed
            self.hold_z_ned_m = x[11] + vz * abs(vz) / (2.0 * ap.settings.accel_m_s2)
        self.last_climb_m_s = climb
        self.hold_z_ned_m -= climb * ap.tick_s
        tr = ap.tracking_settings
        a_down = tr.pos_gain_z * (self.hold_z_ned_m - x[11]) + tr.vel_gain_z * (-climb - vz)
        f_t = ap.pilot.thrust_for(a_down, x)
        if ap.landed_state == LandedState.TAKEOFF and ap.height_above_home_m() > LIFTOFF_HEIGHT_M:
            ap.landed_state = LandedState.IN_AIR
        return f_t
