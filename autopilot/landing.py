"""Landing, which several modes and failsafes share: LAND, RTL's last leg, a mission's LAND or
RTL item, the EKF failsafe. Two ways down: the navigator's descent at the vertical speed of the
height (`start`, then the position controller flies it), or, without a horizontal position, level
on the attitude alone with a sinking height reference (`on_attitude`). The land detector's
touchdown ends both (`touched_down`)."""
from __future__ import annotations

from .mission_run import MissionPhase
from .modes import LandedState, MissionState

SINK_LEAD_MAX_M = 3.0  # the attitude-only landing's height reference leads by at most this


class Landing:
    def __init__(self, ap) -> None:
        self.ap = ap
        self.descending = False  # a navigator descent is being flown: its rate follows the height
        self.sink_z_ref: float | None = None  # the attitude-only landing's height reference (m NED)

    def reset(self) -> None:
        """A new mode, or a disarm: no landing under way."""
        self.descending = False
        self.sink_z_ref = None

    def start(self) -> None:
        """Start the descent here."""
        ap = self.ap
        self.descending = True
        ap.landed_state = LandedState.LANDING
        if ap.position_ok():
            est = ap.estimate
            ap.navigator.descend(ap.time_s, ap.settings.speed_dn_m_s, est.p_ned[:2])

    def descent_rate(self) -> float:
        """WPNAV_SPEED_DN high up, LAND_SPEED below LAND_ALT_LOW (ArduCopter)."""
        ap = self.ap
        s = ap.settings
        if ap.estimate is None or ap.home_ned is None:
            return s.land_speed_m_s
        return s.speed_dn_m_s if ap.height_above_home_m() > s.land_alt_low_m else s.land_speed_m_s

    def on_attitude(self, t_s: float) -> tuple:
        """Level attitude and a controlled sink, on whatever attitude is left (the fallback's or
        the estimate's): the motor commands of this tick."""
        ap = self.ap
        fb = ap.fallback
        if ap.on_fallback and fb is not None:
            x = list(fb.state())
            vz = fb.vz_ned
        else:
            x = ap.state_vector()
            if x is None:
                return ap.pilot.level_hold(0.9 * ap.hover_thrust_n)
            vz = ap.estimate.v_ned[2]
        ap.landed_state = LandedState.LANDING
        rate = ap.settings.land_speed_m_s if ap.on_fallback else self.descent_rate()
        # A height reference sinking at `rate`, tracked with the vertical gains: on the ground the
        # reference goes on sinking, the thrust falls away and the land detector sees it.
        z = x[11]
        z_ref = z if self.sink_z_ref is None else self.sink_z_ref + rate * ap.tick_s
        z_ref = min(z_ref, z + SINK_LEAD_MAX_M)
        self.sink_z_ref = z_ref
        tr = ap.tracking_settings
        f_t = ap.pilot.thrust_for(tr.pos_gain_z * (z_ref - z) + tr.vel_gain_z * (rate - vz), x)
        return ap.pilot.fly_attitude(t_s, x, 0.0, 0.0, f_t)

    def touched_down(self, t_s: float) -> None:
        """The land detector saw a touchdown: a mission's landing is complete; in a manual mode the
        vehicle stays armed on the ground, in any other it disarms."""
        ap = self.ap
        run = ap.mission_run
        if run is not None and run.phase in (MissionPhase.LAND, MissionPhase.RTL):
            seq = run.steps[run.index].seq
            ap.reached.append(seq)
            ap.event("REACHED", "INFO", f"Reached command #{seq}")
            run.phase = MissionPhase.DONE
            ap.mission_state = MissionState.COMPLETE
            ap.event("MISSION_COMPLETE", "INFO", "Mission complete")
        ap.event("LANDED", "INFO", "Landed")
        if ap.flight_mode.manual:
            ap.landed_state = LandedState.ON_GROUND
            ap.idle_since(t_s)
        else:
            ap.disarm_landed()
