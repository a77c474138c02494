"""What goes into the autopilot and what comes out of it, as plain records (SI, NED, body FRD;
times in integer microseconds of simulated time)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple


class Estimate(NamedTuple):
    """The estimator's output for one tick (LOCAL_POSITION_NED + ATTITUDE), SI."""

    time_us: int
    p_ned: tuple  # m
    v_ned: tuple  # m/s
    euler: tuple  # rad roll, pitch, yaw
    omega_body: tuple  # rad/s


class EstimatorHealth(NamedTuple):
    attitude: bool
    vertical: bool
    position_rel: bool  # horizontal position, possibly dead reckoning
    position_abs: bool  # horizontal position aided by GNSS now
    glitch: bool = False
    h_accuracy_m: float = 0.0  # 1-sigma horizontal position accuracy the estimator reports


class Verdict(NamedTuple):
    """A command's answer: MAV_RESULT's name and, when refused, why (what a pilot reads)."""

    result: str  # MAV_RESULT name without the prefix: ACCEPTED, DENIED, TEMPORARILY_REJECTED, FAILED, UNSUPPORTED
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == "ACCEPTED"


ACCEPTED = Verdict("ACCEPTED")


class Event(NamedTuple):
    time_us: int
    name: str  # e.g. ARMED, MODE, FAILSAFE_EKF: stable, for tests and logs
    severity: str  # INFO, NOTICE, WARNING, CRITICAL
    text: str  # what a pilot reads (STATUSTEXT, <= 50 characters where possible)


class MissionStep(NamedTuple):
    """A mission item as the autopilot flies it. alt_frame: "amsl" (altitude above the origin's
    datum), "home" (above home) or "none" (the item has no position)."""

    seq: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    alt_frame: str


@dataclass
class ManualInput:
    """The pilot's sticks as last heard (MANUAL_CONTROL or RC_CHANNELS_OVERRIDE), normalised."""

    roll: float = 0.0  # [-1, 1], right positive
    pitch: float = 0.0  # [-1, 1], forward (nose down) positive
    throttle: float = 0.0  # [0, 1]
    yaw: float = 0.0  # [-1, 1], clockwise positive
    t_us: int | None = None  # sim time it was heard; None: never
    wall_s: float = -math.inf

    @property
    def heard(self) -> bool:
        return self.t_us is not None

    def lost(self, t_us: int, wall_s: float, timeout_s: float) -> bool:
        """Never heard, or silent for timeout_s of sim *and* wall time."""
        return self.t_us is None or (t_us - self.t_us > timeout_s * 1e6 and wall_s - self.wall_s > timeout_s)


def finite(values) -> bool:
    return all(math.isfinite(v) for v in values)
