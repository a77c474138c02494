"""The vehicle's settings in SI units, as the autopilot reads them.

The vehicle process fills these from its parameter table (`mavlink_bridge.params`, where
ArduPilot names keep ArduPilot's units); the autopilot never sees wire units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


from flight import CONTROLLERS  # by CTRL_TYPE, flight's: the parameter table reads them here


@dataclass(frozen=True)
class Settings:
    speed_h_m_s: float = 5.0  # WPNAV_SPEED
    speed_up_m_s: float = 2.5  # WPNAV_SPEED_UP
    speed_dn_m_s: float = 1.5  # WPNAV_SPEED_DN
    accel_m_s2: float = 2.5  # WPNAV_ACCEL
    wp_radius_m: float = 2.0  # WPNAV_RADIUS: a waypoint is reached within this distance
    land_speed_m_s: float = 0.5  # LAND_SPEED: final descent
    land_alt_low_m: float = 10.0  # LAND_ALT_LOW: below this height, descend at LAND_SPEED
    rtl_alt_m: float = 15.0  # RTL_ALT: return at least this high above home
    takeoff_alt_m: float = 10.0  # TKOFF_ALT: take-off height when none is given
    angle_max_rad: float = math.radians(30.0)  # ANGLE_MAX: lean angle at full stick
    pilot_speed_up_m_s: float = 2.5  # PILOT_SPEED_UP: climb rate at full throttle in ALT_HOLD/LOITER
    pilot_speed_h_m_s: float = 5.0  # LOIT_SPEED: horizontal speed at full stick in LOITER
    pilot_yaw_rate_rad_s: float = math.radians(90.0)  # yaw rate at full yaw stick
    arming_check: bool = True  # ARMING_CHECK: run the pre-arm checks
    disarm_delay_s: float = 10.0  # DISARM_DELAY: auto-disarm when landed and idle this long
    guided_timeout_s: float = 3.0  # GUID_TIMEOUT: a velocity target holds this long
    ekf_timeout_s: float = 0.5  # FS_EKF_TIMEOUT
    gcs_failsafe: bool = False  # FS_GCS_ENABLE: ArduCopter's default, off
    gcs_timeout_s: float = 5.0  # FS_GCS_TIMEOUT: no ground-station HEARTBEAT this long
    rc_timeout_s: float = 1.0  # FS_THR timeout of the manual modes (MANUAL_CONTROL / RC override)
    controller: str = "lqr"  # CTRL_TYPE: CONTROLLERS[CTRL_TYPE]


__all__ = ["CONTROLLERS", "Option", "Settings"]


class Option(NamedTuple):
    """One declared option of an autopilot model (the battery's, the fallback's): its range is
    checked at construction, with the value and the range in the error."""

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    integer: bool = False

    def check(self, owner: str, value):
        """value as this option takes it (an int or a float), or ValueError naming the owner, the
        option, the value and the range."""
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and self.min <= value <= self.max
        if ok and self.integer and value != int(value):
            ok = False
        if not ok:
            kind = "an integer" if self.integer else "a number"
            raise ValueError(f"{owner} {self.name} = {value!r} is not {kind} in [{self.min:g}, {self.max:g}] "
                             f"{self.unit} ({self.description})")
        return int(value) if self.integer else float(value)
