"""The pre-arm checks (ArduPilot's AP_Arming, the ones that apply here): why the vehicle may not
arm now, in the words ArduPilot's ground stations show."""
from __future__ import annotations

HOME_ACCURACY_M = 2.0  # home is set, and arming allowed, once the position is this good (1 sigma)
BATTERY_MIN_FRACTION = 0.1
THROTTLE_LOW = 0.05


def prearm_failure(ap) -> str | None:
    """The first check the autopilot ap fails, or None."""
    if not ap.estimate_fresh():
        return "PreArm: waiting for the estimator"
    h = ap.health
    if h is None or not h.attitude or not h.vertical:
        return "PreArm: estimator not healthy"
    if not h.position_abs:
        return "PreArm: need a GPS position estimate"
    if not h.h_accuracy_m <= HOME_ACCURACY_M:
        return f"PreArm: position accuracy {h.h_accuracy_m:.1f} m > {HOME_ACCURACY_M:g} m"
    if not ap.gps_fix:
        return "PreArm: GPS: no 3D fix"
    if ap.home_ned is None:
        return "PreArm: home not set"
    if ap.battery is not None and ap.battery.remaining_fraction < BATTERY_MIN_FRACTION:
        return f"PreArm: battery below {BATTERY_MIN_FRACTION:.0%}"
    if ap.flight_mode.manual and ap.manual.heard and ap.manual.throttle > THROTTLE_LOW:
        return "PreArm: throttle not low"
    if ap.on_fallback:
        return "PreArm: in EKF failsafe"
    return None
