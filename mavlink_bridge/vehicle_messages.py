"""What every part of the vehicle's face shares: its identity, the ACK and STATUSTEXT makers,
and the checks of received numbers. (`vehicle.py` composes the parts.)"""
from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
log = logging.getLogger("vehicle")

SYSTEM_ID = 1
COMPONENT_ID = 1
SEVERITY = {"INFO": M.MAV_SEVERITY_INFO, "NOTICE": M.MAV_SEVERITY_NOTICE, "WARNING": M.MAV_SEVERITY_WARNING,
            "CRITICAL": M.MAV_SEVERITY_CRITICAL}


def ack(cmd: int, result: int, src, progress: int = 0) -> mavlink.MAVLink_command_ack_message:
    """COMMAND_ACK of cmd for its sender src (system, component)."""
    return M.MAVLink_command_ack_message(cmd, result, progress, 0, src[0], src[1])


def statustext(text: str, severity: int) -> mavlink.MAVLink_statustext_message:
    """STATUSTEXT, cut to the 50 characters the message holds."""
    return M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"), 0, 0)


def finite(*values) -> bool:
    """Every value a finite int or float (received fields may be NaN, inf or of the wrong type)."""
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)
