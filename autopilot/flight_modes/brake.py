"""BRAKE (17): stop as fast as the navigator allows and hold there."""
from __future__ import annotations

from ..modes import Mode
from .base import NavigatedMode


class Brake(NavigatedMode):
    number = Mode.BRAKE
    name = "BRAKE"
    requires_position = True
