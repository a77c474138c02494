"""STABILIZE (0): sticks are lean angles and a yaw rate, the throttle is thrust."""
from __future__ import annotations

from ..modes import LandedState, Mode
from .base import ManualMode

TAKEOFF_THROTTLE = 0.5  # mid-stick is hover thrust: above it the vehicle leaves the ground


class Stabilize(ManualMode):
    number = Mode.STABILIZE
    name = "STABILIZE"

    def on_ground(self, t_s: float) -> tuple | None:
        # ArduCopter leaves the ground in STABILIZE when the throttle asks for more than hover thrust
        if not (self.ap.manual.heard and self.ap.manual.throttle > TAKEOFF_THROTTLE):
            return None
        self.ap.leave_ground(LandedState.IN_AIR)
        return self.run(t_s)

    def thrust_n(self, x, throttle: float, heard: bool) -> float:
        # Mid-stick is hover thrust (ArduCopter's MOT_THST_HOVER), full stick the most there is.
        hover, f_max = self.ap.hover_thrust_n, self.ap.vehicle.thrust_max_n
        if throttle <= 0.5:
            return throttle / 0.5 * hover
        return hover + (throttle - 0.5) / 0.5 * (f_max - hover)
