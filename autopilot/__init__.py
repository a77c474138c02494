"""The vehicle's logic with no socket in it: modes, arming, missions, GUIDED targets, failsafes,
the reference the controller tracks (`navigator`), the fallback attitude and the battery.
`mavlink_bridge.vehicle` puts a MAVLink face on it."""
from .core import Autopilot
from .interface import Estimate, EstimatorHealth, Event, MissionStep, Verdict
from .modes import LandedState, MissionState, Mode
from .settings import Settings

__all__ = ["Autopilot", "Estimate", "EstimatorHealth", "Event", "LandedState", "MissionState", "MissionStep", "Mode",
           "Settings", "Verdict"]
