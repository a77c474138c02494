"""GUIDED (4): fly the targets a ground station or a companion sends (SET_POSITION_TARGET_*,
DO_REPOSITION, NAV_TAKEOFF): a position, a moving target (position, velocity, acceleration) or a
velocity, each with a yaw or a yaw rate. A velocity or moving target lasts GUID_TIMEOUT; then the
vehicle stops."""
from __future__ import annotations

import math

from ..interface import ACCEPTED, Verdict, finite
from ..modes import LandedState, Mode
from .base import NavigatedMode

MAX_TARGET_SPEED_M_S = 50.0
MAX_TARGET_ACCEL_M_S2 = 20.0
MAX_YAW_RATE_RAD_S = 10.0


class Guided(NavigatedMode):
    number = Mode.GUIDED
    name = "GUIDED"
    requires_position = True
    armable = True

    def __init__(self, ap) -> None:
        super().__init__(ap)
        self.timeout_at_s: float | None = None  # a velocity (or moving) target expires then (sim s)
        self.yaw_rate_rad_s = 0.0  # a velocity target's yaw rate, integrated into the reference yaw

    def enter(self) -> None:
        super().enter()
        self.timeout_at_s = None
        self.yaw_rate_rad_s = 0.0

    def update(self, t_s: float) -> None:
        ap = self.ap
        if self.yaw_rate_rad_s:
            ap.navigator.set_yaw(ap.navigator.yaw_rad + self.yaw_rate_rad_s * ap.tick_s)
        if self.timeout_at_s is not None and t_s > self.timeout_at_s:
            self.timeout_at_s = None
            self.yaw_rate_rad_s = 0.0
            ap.navigator.velocity(t_s, (0.0, 0.0, 0.0))
            ap.event("GUIDED_TIMEOUT", "WARNING", "Guided target timed out: stopping")

    # ---- targets -------------------------------------------------------------------------------
    def _refusal(self, what: str) -> Verdict | None:
        ap = self.ap
        if ap.mode != self.number:
            return Verdict("DENIED", f"{what} needs GUIDED, not {ap.mode_name}")
        if not ap.flying:
            return Verdict("TEMPORARILY_REJECTED", f"{what}: not flying (take off first)")
        if not ap.position_ok():
            return Verdict("FAILED", f"{what}: no position estimate")
        return None

    def _airborne(self) -> None:
        """A target during the take-off's climb ends the take-off (ArduCopter)."""
        if self.ap.landed_state == LandedState.TAKEOFF:
            self.ap.landed_state = LandedState.IN_AIR

    def position_target(self, p_ned, yaw_rad: float | None = None) -> Verdict:
        """Fly to p_ned (NED about the origin, m); yaw_rad None keeps the heading."""
        refused = self._refusal("position target")
        if refused:
            return refused
        if not finite(p_ned) or (yaw_rad is not None and not math.isfinite(yaw_rad)):
            return Verdict("DENIED", f"position target {p_ned} / yaw {yaw_rad}: not finite")
        self._airborne()
        self.timeout_at_s = None
        self.yaw_rate_rad_s = 0.0
        self.ap.navigator.go_to(self.ap.time_s, p_ned, yaw_rad)
        return ACCEPTED

    def follow_target(self, p_ned, v_ned, a_ned=(0.0, 0.0, 0.0), yaw_rad: float | None = None) -> Verdict:
        """A moving target (position, velocity, acceleration at now, NED m, m/s, m/s^2), followed
        with its velocity and acceleration as feed-forward and extrapolated until the next one."""
        refused = self._refusal("position-velocity target")
        if refused:
            return refused
        if not (finite(p_ned) and finite(v_ned) and finite(a_ned)) or (
                yaw_rad is not None and not math.isfinite(yaw_rad)):
            return Verdict("DENIED", f"target {p_ned} / {v_ned} / {a_ned}: not finite")
        if max(abs(v) for v in v_ned) > MAX_TARGET_SPEED_M_S or max(abs(a) for a in a_ned) > MAX_TARGET_ACCEL_M_S2:
            return Verdict("DENIED", f"target velocity {v_ned} m/s / acceleration {a_ned} m/s^2: "
                                     f"want within {MAX_TARGET_SPEED_M_S:g} m/s and {MAX_TARGET_ACCEL_M_S2:g} m/s^2")
        self._airborne()
        ap = self.ap
        self.yaw_rate_rad_s = 0.0
        ap.navigator.follow(ap.time_s, p_ned, v_ned, a_ned, yaw_rad)
        self.timeout_at_s = ap.time_s + ap.settings.guided_timeout_s
        return ACCEPTED

    def velocity_target(self, v_ned, yaw_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> Verdict:
        """A velocity (NED m/s) with a yaw or a yaw rate (rad/s)."""
        refused = self._refusal("velocity target")
        if refused:
            return refused
        if not finite(v_ned) or max(abs(v) for v in v_ned) > MAX_TARGET_SPEED_M_S:
            return Verdict("DENIED", f"velocity target {v_ned} m/s: want finite and within "
                                     f"{MAX_TARGET_SPEED_M_S:g} m/s")
        self._airborne()
        if yaw_rate_rad_s is not None and not (math.isfinite(yaw_rate_rad_s)
                                               and abs(yaw_rate_rad_s) <= MAX_YAW_RATE_RAD_S):
            return Verdict("DENIED", f"yaw rate {yaw_rate_rad_s} rad/s: want finite and within "
                                     f"{MAX_YAW_RATE_RAD_S:g} rad/s")
        ap = self.ap
        ap.navigator.velocity(ap.time_s, v_ned, yaw_rad)
        self.yaw_rate_rad_s = yaw_rate_rad_s or 0.0
        self.timeout_at_s = ap.time_s + ap.settings.guided_timeout_s
        return ACCEPTED

    def takeoff(self, alt_m: float | None) -> Verdict:
        """NAV_TAKEOFF: climb to alt_m above home (TKOFF_ALT when None or NaN)."""
        ap = self.ap
        if ap.mode != self.number:
            return Verdict("FAILED", f"Takeoff: needs GUIDED, not {ap.mode_name}")
        if not ap.armed:
            return Verdict("FAILED", "Takeoff: not armed")
        if ap.flying:
            return Verdict("FAILED", "Takeoff: already flying")
        alt = ap.settings.takeoff_alt_m if alt_m is None or not math.isfinite(alt_m) else float(alt_m)
        if not 0.5 <= alt <= 1000.0:
            return Verdict("DENIED", f"Takeoff: altitude {alt:g} m outside [0.5, 1000] m")
        if not ap.position_ok():
            return Verdict("FAILED", "Takeoff: no position estimate")
        ap.liftoff(alt)
        return ACCEPTED

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float | None) -> Verdict:
        """DO_REPOSITION: fly to a geodetic point (switching to GUIDED when flying); no altitude
        (None or NaN) keeps the height."""
        ap = self.ap
        if ap.frame is None:
            return Verdict("FAILED", "reposition: no origin yet")
        if not ap.flying:
            return Verdict("TEMPORARILY_REJECTED", "reposition: not flying")
        if ap.mode != self.number:
            v = ap.set_mode(self.number)
            if not v.ok:
                return v
        have_alt = alt_amsl_m is not None and math.isfinite(alt_amsl_m)
        n, e, d = ap.frame.to_ned(lat_deg, lon_deg, alt_amsl_m if have_alt else ap.frame.alt0_m)
        return self.position_target((n, e, d if have_alt else ap.estimate.p_ned[2]))
