"""RTL (6): climb to RTL_ALT (never descend first), fly home at that height, land there."""
from __future__ import annotations

import enum

from ..modes import Mode
from .base import NavigatedMode


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    LAND = "land"


class Rtl(NavigatedMode):
    number = Mode.RTL
    name = "RTL"
    requires_position = True

    def __init__(self, ap) -> None:
        super().__init__(ap)
        self.phase = RtlPhase.CLIMB

    def enter(self) -> None:
        super().enter()
        self.phase = RtlPhase.CLIMB
        if self.ap.flying and self.ap.position_ok():
            self.start()

    def start(self) -> None:
        """The climb, from here (a mission's RETURN_TO_LAUNCH item starts it too)."""
        ap = self.ap
        est, home = ap.estimate, ap.home_ned
        z_rtl = min(est.p_ned[2], home[2] - ap.settings.rtl_alt_m)  # climb, never descend, first
        self.phase = RtlPhase.CLIMB
        ap.navigator.go_to(ap.time_s, (est.p_ned[0], est.p_ned[1], z_rtl))

    def update(self, t_s: float) -> None:
        ap = self.ap
        nav = ap.navigator
        if self.phase == RtlPhase.CLIMB and nav.arrived(t_s):
            self.phase = RtlPhase.RETURN
            nav.go_to(t_s, (ap.home_ned[0], ap.home_ned[1], nav.target_ned[2]))
        elif self.phase == RtlPhase.RETURN and nav.arrived(t_s) and ap.near(nav.target_ned):
            self.phase = RtlPhase.LAND
            ap.landing.start()
