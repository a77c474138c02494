"""Two watchers of the motor commands, as ArduCopter's: the land detector and the thrust-loss
check. Each is told the tick's facts and answers; what follows (a disarm, a warning) is the
autopilot's."""
from __future__ import annotations

import math

LAND_DETECT_S = 1.0
LAND_DISARM_S = 1.0
LAND_THRUST_FRACTION = 0.6  # of hover thrust: at the lower limit
LAND_STILL_M_S = 0.3
# ArduCopter's "Potential Thrust Loss": a motor at full command this long while flying
THRUST_LOSS_COMMAND = 0.98
THRUST_LOSS_S = 1.0
THRUST_LOSS_CLEAR_S = 10.0  # said again only after this long with no motor at full command
THRUST_LOSS_MARGIN = 0.1  # the motor at full command above the others' median by this much
THRUST_LOSS_TILT_RAD = math.radians(15.0)
THRUST_LOSS_CLIMB_M_S = 0.5


class LandDetector:
    """ArduCopter's land detector, simplified: thrust below 60 % of hover and vertical speed below
    0.3 m/s for LAND_DETECT_S, then LAND_DISARM_S more before the touchdown counts."""

    def __init__(self, hover_thrust_n: float) -> None:
        self.hover_thrust_n = hover_thrust_n
        self.since_s: float | None = None

    def update(self, t_s: float, descending: bool, thrust_n: float, vz_ned_m_s: float) -> bool:
        """True once, at the tick the vehicle counts as landed. vz_ned_m_s is read only while
        descending (`Pilot._mixed` asks the autopilot for it then only)."""
        if not (descending and thrust_n < LAND_THRUST_FRACTION * self.hover_thrust_n
                and abs(vz_ned_m_s) < LAND_STILL_M_S):
            self.since_s = None
            return False
        if self.since_s is None:
            self.since_s = t_s
        elif t_s - self.since_s >= LAND_DETECT_S + LAND_DISARM_S:
            self.since_s = None
            return True
        return False


class ThrustLossCheck:
    """ArduCopter's thrust_loss_check, in its terms: one motor at full command, well above the
    others (so not a full-power climb with all four there), the attitude near level (within
    15 degrees) and the vehicle not climbing faster than 0.5 m/s, for THRUST_LOSS_S: the others
    are making up for a rotor that does not give its thrust. Said once, again only after
    THRUST_LOSS_CLEAR_S with no motor at full command."""

    def __init__(self) -> None:
        self.full_since_s: float | None = None
        self.clear_since_s: float | None = None
        self.said = False

    def update(self, t_s: float, commands, nav_state, flying: bool) -> int | None:
        """The motor (1-4) to warn about at this tick, or None. nav_state() -> what the vehicle
        believes (an `Estimate`, or None), asked only when a motor is at full command."""
        top = max(commands)
        if top < THRUST_LOSS_COMMAND and self.full_since_s is None and not self.said:
            return None  # nearly every tick: nothing to look at
        nav = nav_state()
        level = nav is not None and abs(nav.euler[0]) < THRUST_LOSS_TILT_RAD and abs(nav.euler[1]) < THRUST_LOSS_TILT_RAD
        climbing = nav is None or nav.v_ned[2] < -THRUST_LOSS_CLIMB_M_S
        if (top < THRUST_LOSS_COMMAND or top - sorted(commands)[1] < THRUST_LOSS_MARGIN or not level or climbing
                or not flying):
            self.full_since_s = None
            if self.said:
                if self.clear_since_s is None:
                    self.clear_since_s = t_s
                elif t_s - self.clear_since_s >= THRUST_LOSS_CLEAR_S:
                    self.said = False
            return None
        self.clear_since_s = None
        if self.full_since_s is None:
            self.full_since_s = t_s
        elif t_s - self.full_since_s >= THRUST_LOSS_S and not self.said:
            self.said = True
            return commands.index(top) + 1
        return None
