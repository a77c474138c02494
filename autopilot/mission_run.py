"""The mission executor: the items of a mission flown one after another, each in phases.

`MissionRun.fly(ap)` is called once a tick while AUTO flies; it acts on the current item through
the autopilot's public methods (take-off, navigator, landing, RTL, events) and moves on when the
item is done. The phases of an item (`MissionPhase`):

    START --(DO_CHANGE_SPEED)--------------------------------------> next item's START
    START --(on the ground)--> CLIMB_FIRST --(at height)--> START
    START --(TAKEOFF, WAYPOINT, LOITER_*, LAND at a position)--> TRAVEL
    START --(DELAY)--> HOLD;  START --(LAND here)--> LAND;  START --(RETURN_TO_LAUNCH)--> RTL
    TRAVEL --(arrived, within WPNAV_RADIUS)--> HOLD (LOITER_UNLIM: LOITER_UNLIM; LAND: LAND)
    HOLD --(hold time over)--> next item's START
    LAND, RTL: until the disarm;  LOITER_UNLIM: for ever;  after the last item: DONE
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .modes import (DO_CHANGE_SPEED, NAV_DELAY, NAV_LAND, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH,
                    NAV_TAKEOFF, NAV_WAYPOINT, LandedState, MissionState, Mode)


class MissionPhase(enum.Enum):
    START = "start"  # the item's first tick: act on its command
    CLIMB_FIRST = "climb_first"  # armed in AUTO on the ground: the climb to the first item's height
    TRAVEL = "travel"  # flying to the item's position
    HOLD = "hold"  # at the item: its hold time (NAV_DELAY: its delay)
    LOITER_UNLIM = "loiter_unlim"  # at a LOITER_UNLIM item, for ever
    LAND = "land"  # landing (ends with the disarm)
    RTL = "rtl"  # returning to launch (ends with the disarm)
    DONE = "done"  # past the last item


# the phases `MissionRun.fly` compares with at every tick of a leg, as module constants (an enum's
# member read off its class costs about 90 ns, a global 20 ns)
_START, _CLIMB_FIRST, _TRAVEL, _DONE = (MissionPhase.START, MissionPhase.CLIMB_FIRST, MissionPhase.TRAVEL,
                                       MissionPhase.DONE)


@dataclass
class MissionRun:
    """A mission being flown: its steps, the current one and its phase."""

    steps: tuple
    index: int = 0
    phase: MissionPhase = MissionPhase.START
    hold_until_s: float = 0.0

    def fly(self, ap) -> None:
        """One tick of the mission on the autopilot ap: act on the current item, move on when it
        is done. Called by AUTO each tick."""
        run = self
        if run.phase == _DONE:
            return
        nav, t = ap.navigator, ap.time_s
        while run.index < len(run.steps):
            step = run.steps[run.index]
            cmd = step.command
            if run.phase == _START:
                ap.mission_current = run.index
                if cmd == DO_CHANGE_SPEED:
                    # NaN speed type: horizontal (MAVSDK and QGC send 1); NaN speed: no change
                    kind = int(step.param1) if math.isfinite(step.param1) else 1
                    ap.change_speed(kind, step.param2)
                    run.index += 1
                    continue
                if not ap.flying:
                    if cmd == NAV_TAKEOFF:
                        ap.liftoff(takeoff_height(ap, step))
                        run.phase = MissionPhase.TRAVEL
                    else:  # AUTO on the ground: a climb to the first item's height, then the item
                        p = step_ned(ap, step)
                        ap.liftoff(ap.settings.takeoff_alt_m if p is None else max(1.0, ap.home_ned[2] - p[2]))
                        run.phase = MissionPhase.CLIMB_FIRST
                    return
                if cmd == NAV_TAKEOFF:
                    est = ap.estimate
                    z = ap.home_ned[2] - takeoff_height(ap, step)
                    if est.p_ned[2] > z:  # only climbs
                        nav.go_to(t, (est.p_ned[0], est.p_ned[1], z))
                    run.phase = MissionPhase.TRAVEL
                elif cmd in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM):
                    p = step_ned(ap, step) or tuple(ap.navigator.target_ned)  # no position: here
                    yaw = None if not math.isfinite(step.param4) else math.radians(step.param4)
                    if cmd == NAV_WAYPOINT and step.param4 == 0.0:
                        yaw = None  # 0 = no change of heading (MAVSDK sends 0 or NaN)
                    nav.go_to(t, p, yaw)
                    run.phase = MissionPhase.TRAVEL
                elif cmd == NAV_DELAY:
                    run.hold_until_s = t + max(0.0, step.param1)
                    run.phase = MissionPhase.HOLD
                elif cmd == NAV_LAND:
                    p = step_ned(ap, step)
                    if p is not None and (step.lat_deg != 0.0 or step.lon_deg != 0.0):
                        nav.go_to(t, (p[0], p[1], ap.estimate.p_ned[2]))
                        run.phase = MissionPhase.TRAVEL
                    else:
                        run.phase = MissionPhase.LAND
                        ap.landing.start()
                elif cmd == NAV_RETURN_TO_LAUNCH:
                    run.phase = MissionPhase.RTL
                    ap.modes[Mode.RTL].start()
                else:  # not in MISSION_COMMANDS: the upload refuses these; skip to be safe
                    ap.event("MISSION_SKIP", "WARNING", f"Mission: item {step.seq} cmd {cmd} skipped")
                    run.index += 1
                    continue
                return
            if run.phase == _CLIMB_FIRST:
                if nav.arrived(t):
                    ap.landed_state = LandedState.IN_AIR
                    run.phase = MissionPhase.START
                    continue
                return
            if run.phase == _TRAVEL:
                if not nav.arrived(t) or not ap.near(nav.target_ned):
                    return
                if ap.landed_state == LandedState.TAKEOFF:
                    ap.landed_state = LandedState.IN_AIR
                if cmd == NAV_LAND:
                    run.phase = MissionPhase.LAND
                    ap.landing.start()
                    return
                ap.reached.append(step.seq)
                ap.event("REACHED", "INFO", f"Reached command #{step.seq}")
                if cmd == NAV_LOITER_UNLIM:
                    run.phase = MissionPhase.LOITER_UNLIM
                    return
                hold = step.param1 if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
                run.hold_until_s = t + (hold if math.isfinite(hold) and hold > 0 else 0.0)
                run.phase = MissionPhase.HOLD
            if run.phase == MissionPhase.HOLD:
                if t < run.hold_until_s:
                    return
                if cmd == NAV_DELAY:
                    ap.reached.append(step.seq)
                run.index += 1
                run.phase = MissionPhase.START
                continue
            if run.phase == MissionPhase.RTL:
                ap.modes[Mode.RTL].update(t)
                return  # RTL ends with the disarm
            if run.phase in (MissionPhase.LAND, MissionPhase.LOITER_UNLIM):
                return  # a landing ends with the disarm; loiter_unlim never ends
        if run.phase != MissionPhase.DONE:
            run.phase = MissionPhase.DONE
            ap.mission_state = MissionState.COMPLETE
            ap.event("MISSION_COMPLETE", "INFO", "Mission complete")


def step_ned(ap, step):
    """The item's position NED (m) in ap's frame; 0/0 lat/lon means here (ArduPilot); None without one."""
    if step.alt_frame == "none" or ap.frame is None:
        return None
    frame = ap.frame
    if step.lat_deg == 0.0 and step.lon_deg == 0.0:
        n, e = ap.estimate.p_ned[0], ap.estimate.p_ned[1]
    else:
        n, e, _ = frame.to_ned(step.lat_deg, step.lon_deg, 0.0)
    if step.alt_frame == "amsl":
        _, _, z = frame.to_ned(frame.lat0_deg, frame.lon0_deg, step.alt_m)
    else:
        z = ap.home_ned[2] - step.alt_m
    return (n, e, z)


def takeoff_height(ap, step) -> float:
    """NAV_TAKEOFF's height above home (m): its altitude in its frame; TKOFF_ALT when it has none
    or a nonsensical one."""
    if step.alt_frame == "home":
        h = step.alt_m
    elif step.alt_frame == "amsl" and ap.frame is not None:
        h = ap.home_ned[2] - step_ned(ap, step)[2]
    else:
        h = step.alt_m if math.isfinite(step.alt_m) and step.alt_m > 0 else ap.settings.takeoff_alt_m
    return min(max(h, 1.0), 1000.0) if math.isfinite(h) else ap.settings.takeoff_alt_m
