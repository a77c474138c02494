"""LAND (9): descend where the vehicle is (WPNAV_SPEED_DN, then LAND_SPEED below LAND_ALT_LOW)
and disarm at touchdown; without a horizontal position, level on the attitude alone."""
from __future__ import annotations

from ..modes import Mode
from .base import NavigatedMode


class Land(NavigatedMode):
    number = Mode.LAND
    name = "LAND"

    def enter(self) -> None:
        super().enter()
        if self.ap.flying:
            self.ap.landing.start()

    def run(self, t_s: float) -> tuple:
        if not self.ap.position_ok():
            return self.ap.landing.on_attitude(t_s)
        return self.ap.pilot.fly_reference(t_s)
