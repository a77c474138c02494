"""LOITER (5): hold the position; sticks move it (a body-frame velocity), the throttle the height."""
from __future__ import annotations

import math

from ..modes import Mode
from .base import NavigatedMode, stick_climb


class Loiter(NavigatedMode):
    number = Mode.LOITER
    name = "LOITER"
    requires_position = True
    armable = True

    def update(self, t_s: float) -> None:
        ap = self.ap
        s, m, nav = ap.settings, ap.manual, ap.navigator
        if m.lost(ap.time_us, ap.wall_s, s.rc_timeout_s):
            if nav.kind == "velocity" and nav.v_target_ned != (0.0, 0.0, 0.0):
                nav.velocity(t_s, (0.0, 0.0, 0.0))
            return
        yaw = ap.estimate.euler[2]
        fwd, right = m.pitch * s.pilot_speed_h_m_s, m.roll * s.pilot_speed_h_m_s
        vn = math.cos(yaw) * fwd - math.sin(yaw) * right
        ve = math.sin(yaw) * fwd + math.cos(yaw) * right
        ap.yaw_hold_rad += m.yaw * s.pilot_yaw_rate_rad_s * ap.tick_s
        nav.velocity(t_s, (vn, ve, -stick_climb(m.throttle, s.pilot_speed_up_m_s)), ap.yaw_hold_rad)
