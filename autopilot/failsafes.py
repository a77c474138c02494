"""The failsafes, one object each: what triggers it, what it does, when it clears. The autopilot
checks each armed tick, in the order of `FAILSAFES`; a triggered failsafe's name is in
`Autopilot.failsafes` (SYS_STATUS and the fault table read it) until it clears or the vehicle
disarms.

| failsafe | trigger | action |
|---|---|---|
| EKF | flying, the estimate silent (or without attitude) for FS_EKF_TIMEOUT | LAND on the fallback attitude and barometric height rate, until the estimator is back |
| POSITION | flying in a mode that `requires_position`, the estimator's horizontal position gone | LAND without position hold |
| GCS | FS_GCS_ENABLE (default 0, off), flying in GUIDED, no ground-station HEARTBEAT for FS_GCS_TIMEOUT of sim *and* wall time, once one was heard | RTL (LAND without a position) |
| RADIO | flying in a manual mode, no stick input for the radio timeout of sim and wall time | LAND |
"""
from __future__ import annotations

from .modes import LandedState, Mode

RECOVERY_S = 1.0  # an estimator must answer this long before the vehicle flies on it again
GCS_BACK_US = 1_000_000  # the GCS failsafe clears once a ground station was heard this recently


class Failsafe:
    name = ""

    def __init__(self, ap) -> None:
        self.ap = ap

    def check(self, wall_s: float) -> None:
        raise NotImplementedError(f"{type(self).__name__}.check")

    def trigger(self, mode: int, reason: str, text: str) -> None:
        ap = self.ap
        ap.failsafes.add(self.name)
        ap.event(f"FAILSAFE_{self.name}", "CRITICAL", text)
        ap.switch_mode(mode, reason)


class EkfFailsafe(Failsafe):
    name = "EKF"

    def __init__(self, ap) -> None:
        super().__init__(ap)
        self.unhealthy_since_us: int | None = None
        self.started_us = 0
        self.back_since_us: int | None = None

    def check(self, wall_s: float) -> None:
        ap = self.ap
        t_us, timeout_us = ap.time_us, ap.settings.ekf_timeout_s * 1e6
        est, h = ap.estimate, ap.health
        silent = est is None or t_us - est.time_us > timeout_us
        unhealthy = h is None or not h.attitude
        if not unhealthy:
            self.unhealthy_since_us = None
        elif self.unhealthy_since_us is None:
            self.unhealthy_since_us = t_us
        # (the estimator's facts first: a healthy tick asks no more)
        if (silent or (unhealthy and t_us - self.unhealthy_since_us > timeout_us)) and ap.flying and not ap.on_fallback:
            ap.on_fallback = True
            self.started_us = t_us
            self.back_since_us = None
            why = "estimator silent" if silent else "estimator unhealthy"
            self.trigger(Mode.LAND, "EKF failsafe", f"EKF failsafe: {why}, landing on attitude")
            ap.landed_state = LandedState.LANDING
        elif ap.on_fallback and self._estimator_back(t_us, silent, unhealthy):
            ap.on_fallback = False
            ap.failsafes.discard(self.name)
            ap.event("EKF_RECOVERED", "WARNING", "EKF back: flying on its estimate again")
            if ap.flying:
                ap.navigator.reset(ap.time_s, est.p_ned, est.v_ned, est.euler[2])
                if ap.mode == Mode.LAND:
                    ap.landing.start()

    def _estimator_back(self, t_us: int, silent: bool, unhealthy: bool) -> bool:
        """An estimator is back after an EKF failsafe once it has answered every tick for
        RECOVERY_S and reported a healthy position since the failsafe began (a restarted
        estimator's first estimates are not to be flown on)."""
        ap = self.ap
        if silent or unhealthy or t_us - ap.estimate.time_us > ap.stale_attitude_us:
            self.back_since_us = None
            return False
        if self.back_since_us is None:
            self.back_since_us = t_us
        return (t_us - self.back_since_us >= RECOVERY_S * 1e6 and ap.health.position_rel
                and ap.health_time_us > self.started_us)


class PositionFailsafe(Failsafe):
    name = "POSITION"

    def check(self, wall_s: float) -> None:
        ap = self.ap
        h = ap.health
        if h is not None and not h.position_rel and ap.flying and not ap.on_fallback \
                and ap.flight_mode.requires_position:  # (the position first: a tick with one asks no more)
            self.trigger(Mode.LAND, "position lost", "Position lost: landing")
            ap.landed_state = LandedState.LANDING
        elif self.name in ap.failsafes and h is not None and h.position_rel:
            ap.failsafes.discard(self.name)


class GcsFailsafe(Failsafe):
    name = "GCS"

    def check(self, wall_s: float) -> None:
        ap = self.ap
        s, heard = ap.settings, ap.gcs_heard
        if s.gcs_failsafe and ap.flying and ap.mode == Mode.GUIDED and heard is not None:
            heard_us, heard_wall = heard
            if ap.time_us - heard_us > s.gcs_timeout_s * 1e6 and wall_s - heard_wall > s.gcs_timeout_s:
                self.trigger(Mode.RTL if ap.position_ok() else Mode.LAND, "GCS failsafe",
                             "GCS failsafe: link lost, RTL")
        elif self.name in ap.failsafes and heard is not None and ap.time_us - heard[0] < GCS_BACK_US:
            ap.failsafes.discard(self.name)


class RadioFailsafe(Failsafe):
    name = "RADIO"

    def check(self, wall_s: float) -> None:
        ap = self.ap
        if (ap.flight_mode.manual and ap.flying and self.name not in ap.failsafes
                and ap.manual.lost(ap.time_us, wall_s, ap.settings.rc_timeout_s)):
            self.trigger(Mode.LAND, "radio failsafe", "Radio failsafe: no stick input, landing")
            ap.landed_state = LandedState.LANDING


FAILSAFES = (EkfFailsafe, PositionFailsafe, GcsFailsafe, RadioFailsafe)
