"""The vehicle's telemetry: the streams a ground station gets (`DEFAULT_INTERVALS_US`, changed by
SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM), scheduled in sim time, and each message made from
the autopilot's state as it stands. Units are converted with `wire`'s helpers."""
from __future__ import annotations

import hashlib

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.modes import Mode

from . import wire
from .vehicle_messages import log

M = mavlink

# Telemetry intervals (µs of sim time) unless a client asks otherwise. 0 = not streamed.
DEFAULT_INTERVALS_US = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 500_000,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 200_000,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 100_000,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 100_000,
    M.MAVLINK_MSG_ID_ATTITUDE: 100_000,
    M.MAVLINK_MSG_ID_VFR_HUD: 200_000,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1_000_000,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1_000_000,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1_000_000,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1_000_000,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1_000_000,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 100_000,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: 200_000,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 500_000,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0,
}
# REQUEST_DATA_STREAM groups, as ArduPilot's SRn_ parameters group them.
DATA_STREAMS = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                        M.MAVLINK_MSG_ID_MISSION_CURRENT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                               M.MAVLINK_MSG_ID_ESTIMATOR_STATUS, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                               M.MAVLINK_MSG_ID_HOME_POSITION),
}
DATA_STREAMS[M.MAV_DATA_STREAM_ALL] = tuple(i for ids in DATA_STREAMS.values() for i in ids)
HEARTBEAT_US = 1_000_000

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
# ArduCopter 4.5.0 (FIRMWARE_VERSION_TYPE_OFFICIAL): the protocol level this vehicle follows.
# Clients use it to choose ArduPilot behaviours; our own version is in flight_custom_version.
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL

# The streams made from what the vehicle believes (`Autopilot.nav_state`).
_OF_THE_STATE = frozenset((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
                           M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_VFR_HUD))

# Sensor bits of SYS_STATUS.
_SENSORS = {
    "gyro": M.MAV_SYS_STATUS_SENSOR_3D_GYRO, "accel": M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": M.MAV_SYS_STATUS_SENSOR_3D_MAG, "baro": M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": M.MAV_SYS_STATUS_SENSOR_GPS, "motors": M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    "ahrs": M.MAV_SYS_STATUS_AHRS, "battery": M.MAV_SYS_STATUS_SENSOR_BATTERY,
    "prearm": M.MAV_SYS_STATUS_PREARM_CHECK,
}


class _Belief:
    """What the vehicle believes now (`Autopilot.nav_state`) and where that is on the earth, each
    worked out on first use and then kept: for the streams made together at one tick (`due`;
    four of them say the state, two its geodetic position), where nothing changes between them."""

    __slots__ = ("ap", "_nav", "_geodetic")

    def __init__(self, ap) -> None:
        self.ap = ap
        self._nav = self._geodetic = _UNKNOWN

    def nav(self):
        if self._nav is _UNKNOWN:
            self._nav = self.ap.nav_state()
        return self._nav

    def geodetic(self) -> tuple:
        """(lat deg, lon deg, alt m) of nav()'s position: nav() and the autopilot's frame must be set."""
        if self._geodetic is _UNKNOWN:
            self._geodetic = self.ap.frame.to_geodetic(*self.nav().p_ned)
        return self._geodetic


_UNKNOWN = object()


class Telemetry:
    """The vehicle's streams: what is due each tick, at which interval (sim time), and each
    message as it stands now. It reads the face's inputs (the autopilot, the simulator's and the
    estimator's last messages, the mission) and owns only the schedule."""

    def __init__(self, face, git_version: str = "") -> None:
        self.face = face
        self.intervals_us = dict(DEFAULT_INTERVALS_US)
        self._next_due: dict[int, int] = {}
        self._streams_due_us = 0  # no stream is due before this (sim µs); 0 after any change
        self._next_heartbeat_us = 0
        self.telemetry_errors = 0  # messages that could not be encoded (logged, not sent)
        self._uid = int.from_bytes(hashlib.sha256(b"quadsitl vehicle 1").digest()[:8], "little")
        self._custom_version = (git_version.encode("ascii", "replace") + b"\0" * 8)[:8]
        self._current_sent: tuple | None = None  # (item index, mission state) of the last MISSION_CURRENT
        self._last_mode_armed = (face.autopilot.mode, face.autopilot.armed)

    # the face's inputs, read-only here
    autopilot = property(lambda self: self.face.autopilot)
    now_us = property(lambda self: self.face.now_us)
    estimator_status = property(lambda self: self.face.estimator_status)
    sensor_seen_us = property(lambda self: self.face.sensor_seen_us)
    mission = property(lambda self: self.face.mission)
    signing = property(lambda self: self.face.signing)

    def set_interval(self, mid: int, interval_us: int) -> None:
        """Stream mid every interval_us of sim time (0: not at all), from now on."""
        self.intervals_us[mid] = interval_us
        self._next_due.pop(mid, None)
        self._streams_due_us = 0

    def interval_us(self, mid: int) -> int:
        """The interval of mid (HEARTBEAT's is fixed), 0 when it is not streamed."""
        return self.intervals_us.get(mid, 0 if mid != M.MAVLINK_MSG_ID_HEARTBEAT else HEARTBEAT_US)

    def due(self, t_us: int, out: list) -> list:
        """Append to out what is due at t_us: MISSION_CURRENT when the item changed, the heartbeat
        (each second, and at once on a change of mode or arming), every stream whose interval is
        up; returns out."""
        ap = self.autopilot
        current = (ap.mission_current, ap.mission_state)
        if current != self._current_sent:  # as ArduPilot: MISSION_CURRENT at once when the item changes
            self._current_sent = current
            if ap.mission_steps:
                out.append(self.mission_current())
        state = (ap.mode, ap.armed)
        if state != self._last_mode_armed or t_us >= self._next_heartbeat_us:
            self._last_mode_armed = state
            self._next_heartbeat_us = t_us + HEARTBEAT_US
            out.append(self.heartbeat())
        if t_us < self._streams_due_us:  # most ticks: nothing is due (saves a loop over every stream)
            return out
        due = self._next_due
        soonest = t_us + 10_000_000
        now = _Belief(ap)  # what the vehicle believes now, worked out once for the streams that say it
        for mid, interval in self.intervals_us.items():
            if interval <= 0:
                continue
            if t_us >= due.get(mid, 0):
                due[mid] = t_us - t_us % interval + interval
                try:
                    m = self._message(mid, now)
                except (ValueError, OverflowError, TypeError):  # a NaN that reached an integer field: a bug
                    self.telemetry_errors += 1
                    if self.telemetry_errors <= 5:
                        log.exception("message %d not sent at t = %.2f s", mid, t_us / 1e6)
                    m = None
                if m is not None:
                    out.append(m)
            soonest = min(soonest, due[mid])
        self._streams_due_us = soonest
        return out

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        ap = self.autopilot
        if self.signing is not None:
            self.signing.refresh()  # once a second: our signing timestamps keep up with wall time
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        if ap.failsafes:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(ap.mode),
                                           status, 3)

    def autopilot_version(self) -> mavlink.MAVLink_autopilot_version_message:
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, self._custom_version, b"\0" * 8, b"\0" * 8, 0, 0, self._uid,
            [0] * 18)

    def message(self, mid: int):
        """One message of the given id as it stands now, or None if there is nothing to say: a
        pymavlink message, or the simulator's or the estimator's `codec.FrameDecoder` record
        (relayed: the codec frames it as ours)."""
        return self._message(mid, _Belief(self.autopilot))

    def _message(self, mid: int, now: _Belief):
        ap, t_us = self.autopilot, self.now_us
        t_ms = t_us // 1000
        # what the vehicle believes now, for the four messages that say it (the others need none)
        est = now.nav() if mid in _OF_THE_STATE else None
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self.sys_status()
        if mid in (M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE):
            return self.face.sim_message(M.mavlink_map[mid].msgname)  # the simulator's, framed as ours
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return None if est is None else wire.local_position_ned(t_us, est.p_ned, est.v_ned)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return None if est is None else wire.attitude(t_us, est.euler, est.omega_body)
        if mid == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            return self.estimator_status  # the estimator's, framed as ours
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if est is None or ap.frame is None:
                return None
            lat, lon, alt = now.geodetic()
            rel = ap.height_above_home_m(est) if ap.home_ned is not None else -est.p_ned[2]
            return wire.global_position_int(t_us, lat, lon, alt, rel, est.v_ned, est.euler[2])
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            if est is None:
                return None
            alt = now.geodetic()[2] if ap.frame is not None else -est.p_ned[2]
            return wire.vfr_hud(est.v_ned, est.euler[2], sum(ap.commands) / 4, alt)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self.home_position()
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(ap.landed_state))
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self.battery_status()
        if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission_current()
        if mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message(0, t_ms & 0xFFFFFFFF)  # no GNSS time of day: unix time unknown
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            ref = ap.navigator.sample(ap.time_s)
            return M.MAVLink_position_target_local_ned_message(
                t_ms, M.MAV_FRAME_LOCAL_NED, 0, *ref.p_ned, *ref.v_ned, *ref.a_ned, ref.yaw_rad, 0.0)
        return None

    def sys_status(self) -> mavlink.MAVLink_sys_status_message:
        ap, now = self.autopilot, self.now_us
        seen = self.sensor_seen_us
        S = _SENSORS
        present = S["gyro"] | S["accel"] | S["mag"] | S["baro"] | S["gps"] | S["motors"] | S["ahrs"] | S["prearm"]
        health = S["motors"]
        if now - seen.get("imu", -10**9) <= 500_000:
            health |= S["gyro"] | S["accel"] | S["mag"]
        if now - seen.get("baro", -10**9) <= 1_000_000:
            health |= S["baro"]
        if ap.gps_fix and now - seen.get("gps", -10**9) <= 1_000_000:
            health |= S["gps"]
        h = ap.health
        if h is not None and h.attitude and not ap.on_fallback and ap.estimate_fresh():
            health |= S["ahrs"]
        if ap.prearm_failure() is None:
            health |= S["prearm"]
        volt, amps, remaining = 0, -1, -1
        if ap.battery is not None:
            present |= S["battery"]
            b = ap.battery
            volt, amps, remaining = wire.battery_fields(b.voltage_v, b.current_a, b.remaining_fraction)
            if b.remaining_fraction > 0.1:
                health |= S["battery"]
        return M.MAVLink_sys_status_message(present, present, health, 0, volt, amps, remaining, 0, 0, 0, 0, 0, 0)

    def home_position(self):
        ap = self.autopilot
        home = ap.home_geodetic()
        if home is None:
            return None
        return wire.home_position(self.now_us, *home, ap.home_ned)

    def battery_status(self):
        b = self.autopilot.battery
        if b is None:
            return None
        return wire.battery_status(b.cell_voltages_v, b.current_a, b.consumed_mah, b.remaining_fraction)

    def mission_current(self):
        ap = self.autopilot
        self._current_sent = (ap.mission_current, ap.mission_state)
        steps = ap.mission_steps
        if steps:
            self.mission.set_current(steps[min(ap.mission_current, len(steps) - 1)].seq)
        msg = self.mission.mission_current(int(ap.mission_state))
        msg.mission_mode = 1 if ap.mode == Mode.AUTO else 2  # MISSION_CURRENT: 1 in mission mode, 2 suspended
        return msg

    def data_stream(self, msg) -> list:
        """REQUEST_DATA_STREAM: a group of streams at a rate, or off (ArduPilot's SRn_ groups)."""
        ids = DATA_STREAMS.get(msg.req_stream_id)
        if ids is None:
            return []
        for mid in ids:
            if not msg.start_stop or msg.req_message_rate == 0:
                self.intervals_us[mid] = 0
            else:
                self.intervals_us[mid] = max(10_000, int(1e6 / min(max(msg.req_message_rate, 1), 100)))
            self._next_due.pop(mid, None)
        self._streams_due_us = 0
        return []
