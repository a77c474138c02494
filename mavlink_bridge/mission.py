"""The MAVLink mission protocol of the vehicle (https://mavlink.io/en/services/mission.html).

`MissionProtocol.handle(msg, now_us)` takes one received pymavlink message and returns the replies
(pymavlink ardupilotmega message objects, addressed to the sender); `poll(now_us)` returns the
re-requests and time-outs due. Time is simulated time in microseconds, passed in. No sockets, no
threads.

Choices, with whom they follow:
- Upload asks with MISSION_REQUEST_INT only. A MISSION_ITEM (float) is accepted and converted to
  the MISSION_ITEM_INT form it is stored in (lat/lon degrees * 1e7, rounded).
- The stored mission changes only when an upload completes (an aborted upload keeps the old one).
- Out-of-sequence item: MISSION_ACK MAV_MISSION_INVALID_SEQUENCE, as ArduPilot, *without* ending
  the transfer, plus a re-request of the expected item. A repeat of the item just stored (the
  client did not see our request) only gets the re-request: that is a lost frame, not an error.
- Re-request the expected item every `request_interval_us` (1 s); give up after
  `transfer_timeout_us` (8 s, ArduPilot's) of silence with MAV_MISSION_OPERATION_CANCELLED. A
  jump of the clock (a simulator already running when the vehicle sees its first tick) is not
  silence.
- A new MISSION_COUNT from the uploading client restarts; from another client while a transfer is
  alive it is refused with MAV_MISSION_DENIED.
- Only MAV_MISSION_TYPE_MISSION is stored. FENCE and RALLY: downloads report count 0, uploads are
  refused with MAV_MISSION_UNSUPPORTED, clears are acknowledged.
- Frames: 0, 3, 5, 6, 10 (global) and 2 (MAV_FRAME_MISSION: the frame QGC and MAVSDK give items
  without a position, such as DO_CHANGE_SPEED). Anything else: MAV_MISSION_UNSUPPORTED_FRAME.
- MISSION_REQUEST (old) is answered with MISSION_ITEM, as its definition says; MISSION_REQUEST_INT
  with MISSION_ITEM_INT.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MISSION = mavlink.MAV_MISSION_TYPE_MISSION  # 0
FENCE = mavlink.MAV_MISSION_TYPE_FENCE  # 1
RALLY = mavlink.MAV_MISSION_TYPE_RALLY  # 2
ALL = mavlink.MAV_MISSION_TYPE_ALL  # 255

GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT})  # 0 3 5 6 10
ACCEPTED_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}  # + 2
ABSOLUTE_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})  # 0 5: altitude above MSL

MAX_ITEMS = 1000
REQUEST_INTERVAL_US = 1_000_000
TRANSFER_TIMEOUT_US = 8_000_000
_DEG_E7 = 1e7
_UINT16_MAX = 0xFFFF


@dataclass(frozen=True)
class MissionItem:
    """One stored item: exactly the fields of MISSION_ITEM_INT but the addressing.
    Global frames: x = latitude deg * 1e7, y = longitude deg * 1e7 (int), z = altitude m in the
    item's frame (MSL for 0/5, above home for 3/6, above terrain for 10)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, msg) -> "MissionItem":
        """From MISSION_ITEM_INT (verbatim) or MISSION_ITEM (x, y degrees -> 1e7 ints for global
        frames, plain rounding otherwise; a non-finite x or y of a non-global item becomes 0)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = _DEG_E7 if msg.frame in GLOBAL_FRAMES else 1.0
            x, y = (_to_int(v * scale) for v in (x, y))
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, int(x), int(y), msg.z, msg.mission_type)

    def to_int_msg(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def to_float_msg(self, target_system: int, target_component: int) -> mavlink.MAVLink_mission_item_message:
        scale = 1.0 / _DEG_E7 if self.frame in GLOBAL_FRAMES else 1.0
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * scale, self.y * scale, self.z,
            self.mission_type)

    @property
    def lat_deg(self) -> float:
        return self.x / _DEG_E7

    @property
    def lon_deg(self) -> float:
        return self.y / _DEG_E7


ITEM_FIELDS = tuple(f.name for f in fields(MissionItem))


def _to_int(v: float) -> int:
    if not math.isfinite(v):
        return 0 if abs(v) != math.inf else (2**31 - 1 if v > 0 else -2**31)
    return int(round(v))


def check_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item: ACCEPTED, or the reason it is refused. NaN params 1-4 are
    allowed (NaN yaw = keep heading)."""
    if item.frame not in ACCEPTED_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.frame in GLOBAL_FRAMES:
        if abs(item.x) > 90 * _DEG_E7:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if abs(item.y) > 180 * _DEG_E7:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z):
            return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


@dataclass(frozen=True)
class FlightPlan:
    """The items to fly and, when the mission carries one, the home item (not flown)."""

    home: MissionItem | None
    items: tuple[MissionItem, ...]  # original seq numbers kept, for MISSION_CURRENT / ITEM_REACHED


def items_to_fly(items: Iterable[MissionItem]) -> FlightPlan:
    """ArduPilot convention (MAVLINK.md): item 0 is home when it is an absolute-frame (0 or 5)
    NAV_WAYPOINT, as QGC and `.waypoints` files send it; a relative-frame item 0 (MAVSDK) is flown."""
    items = tuple(items)
    if items and items[0].frame in ABSOLUTE_FRAMES and items[0].command == mavlink.MAV_CMD_NAV_WAYPOINT:
        return FlightPlan(items[0], items[1:])
    return FlightPlan(None, items)


@dataclass
class _Upload:
    sysid: int
    compid: int
    count: int
    items: list
    last_request_us: int
    last_activity_us: int

    @property
    def next_seq(self) -> int:
        return len(self.items)


def _text(text: str, severity=mavlink.MAV_SEVERITY_WARNING):
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"), 0, 0)


CLOCK_JUMP_US = 1_000_000


class MissionProtocol:
    """Upload, download, clear and set-current of one stored mission (see module docstring).

    Public state: `items` (tuple of MissionItem, the stored mission), `current` (seq),
    `upload_in_progress`. `on_mission_changed(callback)`: callback(items) after every committed
    upload or clear.
    """

    SERVED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
              "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT")

    def __init__(self, sysid: int = 1, compid: int = 1, max_items: int = MAX_ITEMS,
                 request_interval_us: int = REQUEST_INTERVAL_US, transfer_timeout_us: int = TRANSFER_TIMEOUT_US,
                 supported_commands: Iterable[int] | None = None,
                 item_check: Callable[[MissionItem], int] | None = None) -> None:
        self.sysid, self.compid = sysid, compid
        self.max_items = max_items
        self.request_interval_us = request_interval_us
        self.transfer_timeout_us = transfer_timeout_us
        self.supported_commands = frozenset(supported_commands) if supported_commands is not None else None
        self.item_check = item_check  # a vehicle's own rules: item -> MAV_MISSION_RESULT
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self._upload: _Upload | None = None
        self._clock_us: int | None = None  # the latest time handle() or poll() was given
        self._last_completed: tuple[int, int, int] | None = None  # (sysid, compid, count) of the last upload
        self._callbacks: list[Callable[[tuple], None]] = []
        self.events: list[str] = []  # human-readable log of transfers (the vehicle may forward it)

    # -- public helpers --------------------------------------------------------------------------
    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    def on_mission_changed(self, callback: Callable[[tuple], None]) -> None:
        self._callbacks.append(callback)

    def flight_plan(self) -> FlightPlan:
        return items_to_fly(self.items)

    def set_current(self, seq: int) -> bool:
        """Make `seq` the current item; False (and no change) if there is no such item."""
        if not (0 <= seq < len(self.items)):
            return False
        self.current = int(seq)
        return True

    def mission_current(self, mission_state: int = mavlink.MISSION_STATE_UNKNOWN) -> mavlink.MAVLink_mission_current_message:
        """MISSION_CURRENT for the 1 Hz stream. total = last seq (ArduPilot: home at 0 is not
        counted), UINT16_MAX without a mission."""
        total = len(self.items) - 1 if self.items else _UINT16_MAX
        state = mavlink.MISSION_STATE_NO_MISSION if not self.items else mission_state
        return mavlink.MAVLink_mission_current_message(self.current, total, state, 0)

    def command_set_current(self, cmd) -> list:
        """COMMAND_LONG / COMMAND_INT MAV_CMD_DO_SET_MISSION_CURRENT (224), param1 = seq ->
        [COMMAND_ACK (ACCEPTED or DENIED), MISSION_CURRENT]."""
        seq = cmd.param1
        ok = math.isfinite(seq) and seq == int(seq) and self.set_current(int(seq))
        result = mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED
        ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, result, 0, 0,
                                                  cmd.get_srcSystem(), cmd.get_srcComponent())
        return [ack, self.mission_current()]

    # -- protocol --------------------------------------------------------------------------------
    def handle(self, msg, now_us: int) -> list:
        self._follow_clock(now_us)
        kind = msg.get_type()
        if kind not in self.SERVED:
            return []
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            return self._count(msg, src, now_us)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, src, now_us)
        if kind == "MISSION_REQUEST_LIST":
            if msg.mission_type == MISSION:
                return [mavlink.MAVLink_mission_count_message(*src, len(self.items), MISSION)]
            if msg.mission_type in (FENCE, RALLY):
                return [mavlink.MAVLink_mission_count_message(*src, 0, msg.mission_type)]
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if msg.mission_type != MISSION or not (0 <= msg.seq < len(self.items)):
                return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
            item = self.items[msg.seq]
            return [item.to_int_msg(*src) if kind == "MISSION_REQUEST_INT" else item.to_float_msg(*src)]
        if kind == "MISSION_ACK":
            # The end of a download needs nothing. A client's ACK during its own upload cancels it.
            up = self._upload
            if up is not None and src == (up.sysid, up.compid) and msg.mission_type == MISSION:
                self._abort(f"upload cancelled by {src[0]}/{src[1]} (MISSION_ACK {msg.type})")
            return []
        if kind == "MISSION_CLEAR_ALL":
            if msg.mission_type in (MISSION, ALL):
                self._commit(())
                self.events.append(f"mission cleared by {src[0]}/{src[1]}")
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)]
        # MISSION_SET_CURRENT (deprecated by DO_SET_MISSION_CURRENT, still sent by MAVProxy).
        replies = [] if self.set_current(msg.seq) else [_text(f"Mission: no item {msg.seq} to make current")]
        return [self.mission_current(), *replies]

    def poll(self, now_us: int) -> list:
        """Re-request the expected item when the client is silent; give up after the timeout."""
        up = self._upload
        if up is None:  # (every tick but an upload's: `_follow_clock` without a transfer to move)
            self._clock_us = now_us
            return []
        self._follow_clock(now_us)
        if now_us - up.last_activity_us >= self.transfer_timeout_us:
            self._abort(f"upload timed out waiting for item {up.next_seq} of {up.count}")
            return [self._ack((up.sysid, up.compid), mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION)]
        if now_us - up.last_request_us >= self.request_interval_us:
            up.last_request_us = now_us
            return [self._request(up)]
        return []

    # -- internals -------------------------------------------------------------------------------
    def _follow_clock(self, now_us: int) -> None:
        """A clock that jumps (the vehicle's first tick of a simulator that was already running,
        a restarted simulator) moves a transfer's times with it: the client was not silent for
        the jump. poll() is called every tick, so more than CLOCK_JUMP_US between two calls is
        a jump."""
        last, self._clock_us = self._clock_us, now_us
        up = self._upload
        if up is not None and last is not None and not 0 <= now_us - last <= CLOCK_JUMP_US:
            up.last_activity_us += now_us - last
            up.last_request_us += now_us - last

    def _ack(self, dst, result: int, mission_type: int = MISSION):
        return mavlink.MAVLink_mission_ack_message(dst[0], dst[1], result, mission_type)

    def _request(self, up: _Upload):
        return mavlink.MAVLink_mission_request_int_message(up.sysid, up.compid, up.next_seq, MISSION)

    def _abort(self, why: str) -> None:
        self._upload = None
        self.events.append(why)

    def _commit(self, items: tuple) -> None:
        self.items = tuple(items)
        self.current = 0
        for callback in self._callbacks:
            callback(self.items)

    def _count(self, msg, src, now_us: int) -> list:
        if msg.mission_type != MISSION:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
        up = self._upload
        if up is not None and src != (up.sysid, up.compid) and now_us - up.last_activity_us < self.transfer_timeout_us:
            return [self._ack(src, mavlink.MAV_MISSION_DENIED)]
        if msg.count > self.max_items:
            self._upload = None
            self.events.append(f"upload of {msg.count} items refused: at most {self.max_items}")
            return [self._ack(src, mavlink.MAV_MISSION_NO_SPACE)]
        if msg.count == 0:  # an empty upload is a clear (mission protocol spec)
            self._upload = None
            self._commit(())
            self._last_completed = (*src, 0)
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        self._upload = _Upload(src[0], src[1], msg.count, [], now_us, now_us)
        self._last_completed = None
        self.events.append(f"upload of {msg.count} items from {src[0]}/{src[1]} started")
        return [self._request(self._upload)]

    def _item(self, msg, src, now_us: int) -> list:
        up = self._upload
        if up is None:
            done = self._last_completed
            if done is not None and done[:2] == src and msg.seq == done[2] - 1:
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]  # our final ACK was lost
            if msg.current in (2, 3):  # ArduPilot guided goto / altitude change: the vehicle's business
                return []
            return [self._ack(src, mavlink.MAV_MISSION_ERROR, msg.mission_type)]
        if src != (up.sysid, up.compid):
            return [self._ack(src, mavlink.MAV_MISSION_DENIED, msg.mission_type)]
        if msg.mission_type != MISSION:
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)]
        up.last_activity_us = now_us
        if msg.seq != up.next_seq:
            up.last_request_us = now_us
            if msg.seq == up.next_seq - 1:
                return [self._request(up)]
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE), self._request(up)]
        item = MissionItem.from_msg(msg)
        result = check_item(item)
        if result == mavlink.MAV_MISSION_ACCEPTED and self.supported_commands is not None \
                and item.command not in self.supported_commands:
            result = mavlink.MAV_MISSION_UNSUPPORTED
        if result == mavlink.MAV_MISSION_ACCEPTED and self.item_check is not None:
            result = self.item_check(item)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._abort(f"upload refused at item {item.seq} (frame {item.frame}, command {item.command}): "
                        f"{mavlink.enums['MAV_MISSION_RESULT'][result].name}")
            return [self._ack(src, result)]
        up.items.append(item)
        if up.next_seq < up.count:
            up.last_request_us = now_us
            return [self._request(up)]
        self._upload = None
        self._last_completed = (*src, up.count)
        self._commit(tuple(up.items))
        self.events.append(f"upload of {up.count} items from {src[0]}/{src[1]} accepted")
        return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED)]
