"""The ground station of `quadsitl fly` and `quadsitl sweep`, free of sockets.

`MissionFlight` is what a person at a ground station does with a mission file: upload it, wait
until the vehicle is ready to arm, switch to AUTO, arm, watch it fly, and say how it ended. It
acts only at the vehicle's ground-station sync points (`quadsitl run --gcs-sync N`, a TIMESYNC
request every N ticks), on what it has read up to then, and through a `link`:

    link.send(msg)                  # no reply expected
    link.request(msg, match)        # the first reply for which match(reply) is true, else None
                                    # (a reply of a type outside READS is not decoded: add it there)

Every reply a link gets (the ACK, and the STATUSTEXT that says why a command was refused) is
handed to `observe` as well, over UDP and in process alike.

`quadsitl.fly` gives it a pymavlink connection over UDP; `quadsitl.sweep` gives it the vehicle
of an in-process pipeline. Acting only on what has been read, at instants of sim time, is what
makes both give the same flight, value for value.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.modes import Mode

M = mavlink
TARGET = (1, 1)  # the vehicle: system 1, component 1
ARM_BY_S = 120.0  # sim time to get armed before the flight is called off
# The client arms once the vehicle says it is ready and the filter has had this long on the ground
# (sim time from the start): the alignment time of `quadsitl score` and bench/bench_accuracy.py.
GROUND_S = 5.0
MISSION_STATE_COMPLETE = 5  # MISSION_CURRENT.mission_state (MAV_MISSION_STATE_COMPLETE)
HEARTBEAT_EVERY_S = 1.0
REFERENCE_INTERVAL_US = 100_000  # POSITION_TARGET_LOCAL_NED at 10 Hz: the reference, for scoring
FAILSAFE_TEXTS = ("failsafe", "position lost")  # the vehicle's STATUSTEXTs of FAILSAFE_* (lower case)
# What MissionFlight reads of the vehicle (`observe`, its requests' replies) and the link reads
# (the sync's TIMESYNC): a link may leave every other message undecoded (`quadsitl.fly`'s skip
# the vehicle's other streams; tests/test_mission_client.py holds `observe` to this list).
READS = frozenset((
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
    M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_COMMAND_ACK,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_ACK))


def crash_name(text: str) -> str | None:
    """The outcome in the simulator's "SIM: CRASHED_FLIPPED t=12.34s", or None."""
    return next((w for w in text.split() if w.startswith("CRASHED")), None)


def mission_item_int(item) -> mavlink.MAVLink_mission_item_int_message:
    return M.MAVLink_mission_item_int_message(*TARGET, item.seq, item.frame, item.command, item.current,
                                              item.autocontinue, item.param1, item.param2, item.param3,
                                              item.param4, item.x, item.y, item.z, M.MAV_MISSION_TYPE_MISSION)


def _command(cmd: int, *params: float) -> mavlink.MAVLink_command_long_message:
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(*TARGET, cmd, 0, *p)


def _ack_of(cmd: int):
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd


class MissionFlight:
    """Upload, arm, fly in AUTO, and report the outcome: COMPLETED, or why not."""

    def __init__(self, items, duration_s: float) -> None:
        self.items = tuple(items)
        if not self.items:
            raise ValueError("the mission has no items")
        self.duration_s = float(duration_s)
        self.ends_landed = self.items[-1].command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        self.phase = "upload"
        self.outcome: str | None = None
        self.armed = False
        self.mode: int | None = None
        self.ready_to_arm = False
        self.mission_complete = False
        self.current_seq = 0
        self.failsafe: str | None = None
        self.texts: list[str] = []
        self._next_heartbeat_s = 0.0
        self._next_try_s = 0.0
        self._was_armed = False
        self.refusal: str | None = None  # why the last mode change or arming was refused

    # ---- what the vehicle says --------------------------------------------------------------------
    def observe(self, msg) -> None:
        if msg.get_srcComponent() != TARGET[1] and msg.get_type() != "STATUSTEXT":
            return
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == TARGET[1]:
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = msg.custom_mode
            self._was_armed |= self.armed
        elif t == "SYS_STATUS":
            self.ready_to_arm = bool(msg.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "MISSION_CURRENT":
            self.current_seq = msg.seq
            if msg.mission_state == MISSION_STATE_COMPLETE:
                self.mission_complete = True
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.texts.append(text)
            if msg.get_srcComponent() == 25 and crash_name(text):
                self.outcome = crash_name(text)
            elif "Mission complete" in text:
                self.mission_complete = True
            elif any(w in text.lower() for w in FAILSAFE_TEXTS) and self.failsafe is None and self._was_armed:
                self.failsafe = text

    # ---- what the ground station does -------------------------------------------------------------
    def on_sync(self, t_s: float, link) -> bool:
        """Act at sim time t_s; True once the flight is over (self.outcome says how)."""
        if self.outcome is not None:
            return True
        if t_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = t_s + HEARTBEAT_EVERY_S
            link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))
        if self.phase == "upload":
            self._set_up(link)
        elif self.phase == "wait_ready":
            self._arm(t_s, link)
        elif self.phase == "flying":
            self._watch()
        if self.outcome is None and t_s >= self.duration_s:
            self.outcome = "TIMEOUT"
        return self.outcome is not None

    def _set_up(self, link) -> None:
        ack = link.request(_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                                    REFERENCE_INTERVAL_US), _ack_of(M.MAV_CMD_SET_MESSAGE_INTERVAL))
        if ack is None or ack.result != M.MAV_RESULT_ACCEPTED:
            self.outcome = "SETUP_REFUSED: SET_MESSAGE_INTERVAL"
            return
        result = self._upload(link)
        if result != M.MAV_MISSION_ACCEPTED:
            name = M.enums["MAV_MISSION_RESULT"][result].name if result in M.enums["MAV_MISSION_RESULT"] else result
            self.outcome = f"MISSION_REFUSED: {name}"
            return
        self.phase = "wait_ready"

    def _upload(self, link) -> int:
        """The mission protocol: MISSION_COUNT, then an item for each MISSION_REQUEST_INT, until the ACK."""
        def reply(m):
            return m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        msg = link.request(M.MAVLink_mission_count_message(*TARGET, len(self.items), M.MAV_MISSION_TYPE_MISSION),
                           reply)
        for _ in range(2 * len(self.items) + 2):
            if msg is None:
                return M.MAV_MISSION_ERROR
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            if not 0 <= msg.seq < len(self.items):
                return M.MAV_MISSION_INVALID_SEQUENCE
            msg = link.request(mission_item_int(self.items[msg.seq]), reply)
        return M.MAV_MISSION_ERROR

    def _arm(self, t_s: float, link) -> None:
        if t_s >= ARM_BY_S:
            if self.refusal is None:  # never ready: one attempt, for the vehicle to say why
                self._try_arming(link)
            if self.phase != "flying":
                self.outcome = "NOT_ARMED" + (f": {self.refusal}" if self.refusal else "")
            return
        if not self.ready_to_arm or t_s < max(self._next_try_s, GROUND_S):
            return
        self._next_try_s = t_s + 1.0
        self._try_arming(link)

    def _try_arming(self, link) -> None:
        if self.mode != Mode.AUTO:
            ack = link.request(_command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.AUTO),
                               _ack_of(M.MAV_CMD_DO_SET_MODE))
            if ack is None or ack.result != M.MAV_RESULT_ACCEPTED:
                self.refusal = self._why("mode AUTO", ack)
                return
            self.mode = Mode.AUTO
        n_texts = len(self.texts)
        ack = link.request(_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), _ack_of(M.MAV_CMD_COMPONENT_ARM_DISARM))
        if ack is not None and ack.result == M.MAV_RESULT_ACCEPTED:
            self.phase = "flying"
            self._was_armed = True
        else:
            self.refusal = self._why("arming", ack, n_texts)

    def _why(self, what: str, ack, n_texts: int | None = None) -> str:
        """The vehicle's reason for a refusal: its STATUSTEXT, else the ACK's result."""
        texts = self.texts if n_texts is None else self.texts[n_texts:]
        if texts:
            return texts[-1]
        if ack is None:
            return f"{what}: no answer"
        name = M.enums["MAV_RESULT"][ack.result].name if ack.result in M.enums["MAV_RESULT"] else ack.result
        return f"{what}: {name}"

    def _watch(self) -> None:
        if self.mission_complete and (not self.ends_landed or not self.armed):
            self.outcome = "COMPLETED"
        elif self._was_armed and not self.armed:
            self.outcome = self._why_landed()
        elif self.failsafe is not None and self.mode != Mode.AUTO:
            self.outcome = self._why_landed()

    def _why_landed(self) -> str:
        if self.failsafe is not None:
            return "FAILSAFE: " + self.failsafe
        return f"DISARMED_AT_ITEM_{self.current_seq}"
