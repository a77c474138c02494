"""The flight modes, one class each (`base.FlightMode`: what it requires, enter, run, exit).

`REGISTRY` is the list the autopilot builds its modes from: adding a mode is a new file here and
one line below (autopilot/README.md, "Adding a flight mode", works one through)."""
from __future__ import annotations

from .alt_hold import AltHold
from .auto import Auto
from .base import FlightMode, ManualMode, NavigatedMode, stick_climb
from .brake import Brake
from .guided import Guided
from .land import Land
from .loiter import Loiter
from .rtl import Rtl
from .stabilize import Stabilize

REGISTRY = (
    Stabilize,  # 0
    AltHold,  # 2
    Auto,  # 3
    Guided,  # 4
    Loiter,  # 5
    Rtl,  # 6
    Land,  # 9
    Brake,  # 17
)

__all__ = ["REGISTRY", "FlightMode", "ManualMode", "NavigatedMode", "stick_climb", "AltHold", "Auto", "Brake",
           "Guided", "Land", "Loiter", "Rtl", "Stabilize"]
