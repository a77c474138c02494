"""The vehicle's commands (COMMAND_LONG, COMMAND_INT): one table from command id to handler."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.interface import Verdict
from autopilot.modes import Mode

from . import wire
from .mission import ABSOLUTE_FRAMES, GLOBAL_FRAMES
from .vehicle_messages import ack, finite, log, statustext
from .vehicle_telemetry import DEFAULT_INTERVALS_US

M = mavlink
FORCE_DISARM_MAGIC = 21196  # ARM_DISARM param2: force (ArduPilot's)


class Commands:
    """COMMAND_LONG and COMMAND_INT, by a table keyed by command id: each handler checks its
    parameters (a refusal names the value and what was wanted), acts on the autopilot and gives
    the ACK. A command not in the table gets UNSUPPORTED."""

    def __init__(self, face) -> None:
        self.face = face
        self._last_command: tuple | None = None  # (key, wall_s, replies) of the last accepted command
        self.table = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            M.MAV_CMD_DO_SET_MODE: self._set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            M.MAV_CMD_NAV_LAND: self._land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._rtl,
            M.MAV_CMD_MISSION_START: self._mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            M.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            M.MAV_CMD_DO_REPOSITION: self._reposition,
            M.MAV_CMD_CONDITION_YAW: self._condition_yaw,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._home_position,
        }

    autopilot = property(lambda self: self.face.autopilot)
    mission = property(lambda self: self.face.mission)
    telemetry = property(lambda self: self.face.streams)
    counts = property(lambda self: self.face.counts)
    wall_s = property(lambda self: self.face.wall_s)

    def forget(self) -> None:
        """Another order came: a repeat of the last command is a new command, not a duplicate."""
        self._last_command = None

    def handle(self, msg, src) -> list:
        """COMMAND_LONG or COMMAND_INT: its ACK and what goes with it. A retransmission of the last
        accepted command within 1 s is answered again, not acted on twice."""
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        cmd = msg.command
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z) if is_int else (
            msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        key = (src, cmd, is_int, getattr(msg, "frame", None), tuple(p if p == p else "nan" for p in params))
        last = self._last_command
        if last is not None and last[0] == key and self.wall_s - last[1] < 1.0:
            return list(last[2])  # a retransmission (its ACK was lost): answer again, do not act twice
        self.counts["commands"] += 1
        try:
            handler = self.table.get(cmd)
            if handler is None:
                replies = self._unsupported(cmd, src)
            else:
                replies = handler(cmd, params, msg, src, is_int)
        except Exception as err:  # a bug must not take the vehicle down: FAILED, and the log says why
            log.exception("command %d failed", cmd)
            replies = [ack(cmd, M.MAV_RESULT_FAILED, src), statustext(f"cmd {cmd} failed: {err}",
                                                                         M.MAV_SEVERITY_ERROR)]
        # Only an accepted command is remembered as done; a refusal may be retried at once.
        accepted = bool(replies) and getattr(replies[0], "result", None) == M.MAV_RESULT_ACCEPTED
        self._last_command = (key, self.wall_s, tuple(replies)) if accepted else None
        return replies

    def verdict(self, command: int, verdict, src) -> list:
        result = getattr(M, "MAV_RESULT_" + verdict.result)
        out = [ack(command, result, src)]
        if not verdict.ok:
            self.counts["refused"] += 1
            if verdict.reason:
                out.append(statustext(verdict.reason, M.MAV_SEVERITY_WARNING))
                log.warning("command %d refused (%s): %s", command, verdict.result, verdict.reason)
        return out

    def _bad_param(self, cmd: int, src, text: str) -> list:
        self.counts["refused"] += 1
        log.warning(text)
        return [ack(cmd, M.MAV_RESULT_DENIED, src), statustext(text, M.MAV_SEVERITY_WARNING)]

    def step_index(self, seq: int) -> int:
        """Index into the autopilot's steps of mission item `seq` (the first one at or after it)."""
        for i, s in enumerate(self.autopilot.mission_steps):
            if s.seq >= seq:
                return i
        return max(0, len(self.autopilot.mission_steps) - 1)

    # ---- the handlers: (cmd, params p[0..6], msg, src, is_int) -> replies ----------------------
    def _arm_disarm(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        if p[0] == 1:
            return self.verdict(cmd, ap.arm(force=p[1] == FORCE_DISARM_MAGIC), src)
        if p[0] == 0:
            return self.verdict(cmd, ap.disarm(force=p[1] == FORCE_DISARM_MAGIC), src)
        return self._bad_param(cmd, src, f"ARM_DISARM param1 {p[0]:g}: want 1 (arm) or 0 (disarm)")

    def _set_mode(self, cmd: int, p, msg, src, is_int: bool) -> list:
        if not finite(p[0], p[1]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._bad_param(cmd, src, f"DO_SET_MODE param1 {p[0]:g}: want custom-mode flag 1")
        return self.verdict(cmd, self.autopilot.set_mode(int(p[1])), src)

    def _takeoff(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        alt = p[6]
        if is_int and msg.frame in ABSOLUTE_FRAMES and finite(alt) and ap.home_geodetic() is not None:
            alt -= ap.home_geodetic()[2]
        return self.verdict(cmd, ap.takeoff(alt if finite(alt) and alt != 0 else None), src)

    def _land(self, cmd: int, p, msg, src, is_int: bool) -> list:
        return self.verdict(cmd, self.autopilot.land(), src)

    def _rtl(self, cmd: int, p, msg, src, is_int: bool) -> list:
        return self.verdict(cmd, self.autopilot.rtl(), src)

    def _mission_start(self, cmd: int, p, msg, src, is_int: bool) -> list:
        first = int(p[0]) if finite(p[0]) and p[0] > 0 else 0
        return self.verdict(cmd, self.autopilot.start_mission(self.step_index(first)), src)

    def _set_mission_current(self, cmd: int, p, msg, src, is_int: bool) -> list:
        replies = self.mission.command_set_current(msg)
        if replies and replies[0].result == M.MAV_RESULT_ACCEPTED:
            self.autopilot.set_mission_current(self.step_index(int(p[0])))
        return replies

    def _change_speed(self, cmd: int, p, msg, src, is_int: bool) -> list:
        return self.verdict(cmd, self.autopilot.change_speed(int(p[0]) if finite(p[0]) else 1, p[1]), src)

    def _get_interval(self, cmd: int, p, msg, src, is_int: bool) -> list:
        mid = int(p[0]) if finite(p[0]) else -1
        interval = self.telemetry.interval_us(mid)
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src), M.MAVLink_message_interval_message(
            mid & 0xFFFF, interval if interval > 0 else -1)]

    def _request_message(self, cmd: int, p, msg, src, is_int: bool) -> list:
        mid = int(p[0]) if finite(p[0]) else -1
        m = self.telemetry.message(mid) if 0 <= mid < 2**24 else None
        if m is None:
            known = mid in self.telemetry.intervals_us or mid in (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                                  M.MAVLINK_MSG_ID_HEARTBEAT)
            result = M.MAV_RESULT_FAILED if known else M.MAV_RESULT_UNSUPPORTED
            return [ack(cmd, result, src)]
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src), m]

    def _capabilities(self, cmd: int, p, msg, src, is_int: bool) -> list:
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src), self.telemetry.autopilot_version()]

    def _home_position(self, cmd: int, p, msg, src, is_int: bool) -> list:
        home = self.telemetry.home_position()
        if home is None:
            return [ack(cmd, M.MAV_RESULT_FAILED, src), statustext("Home not set yet", M.MAV_SEVERITY_WARNING)]
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src), home]

    def _unsupported(self, cmd: int, src) -> list:
        self.counts["unknown_commands"] += 1
        log.info("command %d from %s/%s: not supported", cmd, *src)
        return [ack(cmd, M.MAV_RESULT_UNSUPPORTED, src)]

    def _reposition(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        if is_int:
            lat, lon = wire.from_deg_e7(p[4]), wire.from_deg_e7(p[5])
            frame = msg.frame
        else:
            lat, lon, frame = p[4], p[5], M.MAV_FRAME_GLOBAL
        alt = p[6]
        if not finite(lat, lon) or abs(lat) > 90 or abs(lon) > 180:
            return self._bad_param(cmd, src, f"REPOSITION {lat:g}, {lon:g}: want lat/lon in 90/180 deg")
        if frame not in GLOBAL_FRAMES:
            return self._bad_param(cmd, src, f"REPOSITION frame {frame}: want 0, 3, 5, 6 or 10")
        alt_amsl = None
        if finite(alt):
            if frame in ABSOLUTE_FRAMES:
                alt_amsl = alt
            elif ap.home_geodetic() is not None:
                alt_amsl = ap.home_geodetic()[2] + alt
        verdict = ap.reposition(lat, lon, alt_amsl)
        if verdict.ok and finite(p[3]):
            ap.navigator.set_yaw(math.radians(p[3]))
        return self.verdict(cmd, verdict, src)

    def _condition_yaw(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        angle, direction, relative = p[0], p[2], p[3]  # param2, the turn rate, is not used
        if not finite(angle) or not -360.0 <= angle <= 360.0:
            return self._bad_param(cmd, src, f"CONDITION_YAW {angle:g} deg: want [-360, 360]")
        if ap.mode != Mode.GUIDED or not ap.flying:
            return self.verdict(cmd, Verdict("TEMPORARILY_REJECTED", "CONDITION_YAW: GUIDED, flying"), src)
        yaw = math.radians(angle)
        if relative:
            yaw = ap.navigator.yaw_rad + (yaw if direction >= 0 else -yaw)
        ap.navigator.set_yaw(yaw)
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src)]

    def _set_interval(self, cmd: int, p, msg, src, is_int: bool) -> list:
        mid, interval = p[0], p[1]
        if not finite(mid, interval) or mid != int(mid) or not 0 <= mid < 2**24:
            return self._bad_param(cmd, src, f"MSG_INTERVAL id {mid:g}: want a message id")
        mid = int(mid)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._bad_param(cmd, src, "SET_MESSAGE_INTERVAL: HEARTBEAT always goes at 1 Hz")
        if mid not in DEFAULT_INTERVALS_US:
            return [ack(cmd, M.MAV_RESULT_UNSUPPORTED, src),
                    statustext(f"Message {mid} is not a stream here", M.MAV_SEVERITY_INFO)]
        if interval == -1:
            self.telemetry.set_interval(mid, 0)
        elif interval == 0:
            self.telemetry.set_interval(mid, DEFAULT_INTERVALS_US[mid] or 100_000)
        elif 1000 <= interval <= 100_000_000:
            self.telemetry.set_interval(mid, int(max(10_000, interval)))  # no faster than the 100 Hz tick
        else:
            return self._bad_param(cmd, src, f"MSG_INTERVAL {interval:g} us: want -1, 0, 1e3-1e8")
        return [ack(cmd, M.MAV_RESULT_ACCEPTED, src)]
