"""Flight modes (ArduCopter's numbers: a ground station reads them from HEARTBEAT.custom_mode),
landed states and the mission command numbers the vehicle flies.

The numbers are MAVLink's and ArduCopter's, written out here so that the autopilot package does
not depend on a MAVLink library: it is the vehicle's logic, and the MAVLink face
(`mavlink_bridge.vehicle`) translates.
"""
from __future__ import annotations

import enum


class Mode(enum.IntEnum):
    """The built-in flight modes' numbers (`autopilot.flight_modes` has a class for each)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values (EXTENDED_SYS_STATE.landed_state)."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MissionState(enum.IntEnum):
    """MISSION_STATE values (MISSION_CURRENT.mission_state)."""

    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


# MAV_CMD numbers of the mission items the vehicle flies.
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
DO_CHANGE_SPEED = 178

MISSION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
                              NAV_TAKEOFF, NAV_DELAY, DO_CHANGE_SPEED})
