"""AUTO (3): fly the uploaded mission (`autopilot.mission_run.MissionRun`). Arming in AUTO starts
it with a take-off (ArduCopter's AUTO_OPTIONS bit 0); leaving AUTO pauses it, coming back resumes
at the current item. The mission itself (steps, current item, state, the run) is the autopilot's
public state, which the vehicle's MAVLink face reports."""
from __future__ import annotations

from ..interface import ACCEPTED, Verdict
from ..mission_run import MissionPhase, MissionRun
from ..modes import DO_CHANGE_SPEED, MissionState, Mode
from .base import NavigatedMode


class Auto(NavigatedMode):
    number = Mode.AUTO
    name = "AUTO"
    requires_position = True
    armable = True

    def refusal(self) -> str | None:
        return None if self.has_nav_items() else "no mission"

    def enter(self) -> None:
        super().enter()
        if self.ap.armed:
            self.start_run(self.ap.mission_current)

    def exit(self) -> None:
        ap = self.ap
        if ap.mission_run is not None and ap.mission_state == MissionState.ACTIVE:
            ap.mission_state = MissionState.PAUSED

    def on_arm(self) -> None:
        ap = self.ap
        self.start_run(0 if ap.mission_state == MissionState.COMPLETE else ap.mission_current)

    def on_ground(self, t_s: float) -> tuple | None:
        run = self.ap.mission_run
        if run is not None and run.phase == MissionPhase.START:
            run.fly(self.ap)  # the take-off (or the climb to the first item)
            if self.ap.flying:
                return self.run(t_s)
        return None

    def run(self, t_s: float) -> tuple:
        ap = self.ap
        if ap.mission_run is not None:
            ap.mission_run.fly(ap)
        return ap.pilot.fly_reference(t_s)  # the mission ends the take-off itself

    # ---- the mission ---------------------------------------------------------------------------
    def has_nav_items(self) -> bool:
        return any(s.command != DO_CHANGE_SPEED for s in self.ap.mission_steps)

    def start_run(self, index: int) -> None:
        ap = self.ap
        ap.mission_run = MissionRun(ap.mission_steps, index)
        ap.mission_current = index
        ap.mission_state = MissionState.ACTIVE

    def load(self, steps) -> None:
        """A new mission (after an upload or a clear). A running mission stops: LOITER (LAND without
        a position) if it was being flown."""
        ap = self.ap
        ap.mission_steps = tuple(steps)
        ap.mission_current = 0
        ap.mission_state = MissionState.NOT_STARTED if ap.mission_steps else MissionState.NO_MISSION
        if ap.mission_run is not None:
            ap.mission_run = None
            if ap.mode == self.number and ap.flying:
                ap.switch_mode(Mode.LOITER if ap.position_ok() else Mode.LAND, "mission changed")

    def set_current(self, index: int) -> bool:
        ap = self.ap
        if not 0 <= index < len(ap.mission_steps):
            return False
        ap.mission_current = index
        if ap.mission_run is not None and ap.mode == self.number:
            self.start_run(index)
        return True

    def start(self, first: int = 0) -> Verdict:
        """MISSION_START: switch to AUTO and fly from item `first` (index into the steps)."""
        ap = self.ap
        if not self.has_nav_items():
            return Verdict("FAILED", "Mission: no mission to start")
        if not ap.armed:
            return Verdict("FAILED", "Mission: not armed")
        ap.mission_current = min(max(first, 0), len(ap.mission_steps) - 1)
        if ap.mode != self.number:
            return ap.set_mode(self.number)
        self.start_run(ap.mission_current)
        return ACCEPTED
