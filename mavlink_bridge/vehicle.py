"""The vehicle's MAVLink face: an ArduCopter as QGroundControl, MAVProxy and MAVSDK expect it
(../shared/MAVLINK.md), over the socket-free `autopilot.Autopilot`. No socket here either:
`VehicleFace` takes received messages and returns what to send; `runtime.vehicle_node` sequences
the ticks, `runtime.vehicle_process` owns the UDP links.

- From the simulator: HIGHRES_IMU, SCALED_PRESSURE, GPS_RAW_INT (forwarded to the ground
  station at their stream rates; IMU and barometer also feed the fallback attitude).
- From the estimator: LOCAL_POSITION_NED + ATTITUDE (the estimate of one tick), ESTIMATOR_STATUS
  (health flags), GPS_GLOBAL_ORIGIN (the NED origin).
- From a ground station: commands (COMMAND_LONG / COMMAND_INT -> COMMAND_ACK), SET_MODE,
  parameters (`params.ParamProtocol`), missions (`mission.MissionProtocol`),
  SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, MANUAL_CONTROL, RC_CHANNELS_OVERRIDE,
  REQUEST_DATA_STREAM, HEARTBEAT (the GCS failsafe), TIMESYNC.
- Telemetry (`telemetry(t_us)`): the streams of `DEFAULT_INTERVALS_US`, in sim time.

Units are converted here and nowhere else: MAVLink's cm, mm, cdeg, 1e-7 deg, mV, cA on the wire;
SI in the autopilot.
"""
from __future__ import annotations

import hashlib
import hmac
import logging
import math
import struct
import time

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.core import Autopilot, Estimate, EstimatorHealth, MissionStep, Verdict
from autopilot.modes import MISSION_COMMANDS, Mode
from autopilot.settings import CONTROLLERS, Settings
from flight import make_controller
from flight.lqr import LqrSettings
from flight.tracking import TrackingSettings

from . import wire
from .mission import ABSOLUTE_FRAMES, GLOBAL_FRAMES, MissionProtocol, items_to_fly
from .params import ESTIMATOR_PARAMS, ParameterStore, ParamProtocol

log = logging.getLogger("vehicle")

SYSTEM_ID = 1
COMPONENT_ID = 1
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
FORCE_DISARM_MAGIC = 21196

SEVERITY = {"INFO": M.MAV_SEVERITY_INFO, "NOTICE": M.MAV_SEVERITY_NOTICE, "WARNING": M.MAV_SEVERITY_WARNING,
            "CRITICAL": M.MAV_SEVERITY_CRITICAL}

# SET_POSITION_TARGET_* type_mask bits
_POS_BITS, _VEL_BITS, _ACC_BITS = 0x7, 0x38, 0x1C0
_FORCE, _YAW_IGNORE, _YAW_RATE_IGNORE = 0x200, 0x400, 0x800
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                M.MAV_FRAME_BODY_OFFSET_NED)

# Sensor bits of SYS_STATUS.
_SENSORS = {
    "gyro": M.MAV_SYS_STATUS_SENSOR_3D_GYRO, "accel": M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "mag": M.MAV_SYS_STATUS_SENSOR_3D_MAG, "baro": M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": M.MAV_SYS_STATUS_SENSOR_GPS, "motors": M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    "ahrs": M.MAV_SYS_STATUS_AHRS, "battery": M.MAV_SYS_STATUS_SENSOR_BATTERY,
    "prearm": M.MAV_SYS_STATUS_PREARM_CHECK,
}


def settings_from(store: ParameterStore) -> tuple[Settings, LqrSettings, TrackingSettings]:
    """The autopilot's SI settings from the parameter table (the one place units are converted)."""
    si = store.si
    settings = Settings(
        speed_h_m_s=si("WPNAV_SPEED"), speed_up_m_s=si("WPNAV_SPEED_UP"), speed_dn_m_s=si("WPNAV_SPEED_DN"),
        accel_m_s2=si("WPNAV_ACCEL"), wp_radius_m=si("WPNAV_RADIUS"), land_speed_m_s=si("LAND_SPEED"),
        land_alt_low_m=si("LAND_ALT_LOW"), rtl_alt_m=si("RTL_ALT"), takeoff_alt_m=si("TKOFF_ALT"),
        angle_max_rad=si("ANGLE_MAX"), pilot_speed_up_m_s=si("PILOT_SPEED_UP"), pilot_speed_h_m_s=si("LOIT_SPEED"),
        arming_check=bool(store.get("ARMING_CHECK")), disarm_delay_s=si("DISARM_DELAY"), guided_timeout_s=si("GUID_TIMEOUT"), ekf_timeout_s=si("FS_EKF_TIMEOUT"),
        gcs_failsafe=bool(store.get("FS_GCS_ENABLE")), gcs_timeout_s=si("FS_GCS_TIMEOUT"),
        rc_timeout_s=si("RC_FS_TIMEOUT"), controller=CONTROLLERS[store.get("CTRL_TYPE")])
    q = tuple(si(f"LQR_Q_{k}") for k in ("PHI", "THETA", "PSI", "P", "Q", "R", "U", "V", "W", "X", "Y", "Z"))
    r = tuple(si(f"LQR_R_{k}") for k in ("FT", "TX", "TY", "TZ"))
    lqr = LqrSettings(state_weight=q, input_weight=r)
    tracking = TrackingSettings(pos_gain_xy=si("TRK_KP_XY"), vel_gain_xy=si("TRK_KD_XY"), int_gain_xy=si("TRK_KI_XY"),
                                pos_gain_z=si("TRK_KP_Z"), vel_gain_z=si("TRK_KD_Z"), int_gain_z=si("TRK_KI_Z"))
    return settings, lqr, tracking


def _ack(cmd: int, result: int, src, progress: int = 0) -> mavlink.MAVLink_command_ack_message:
    return M.MAVLink_command_ack_message(cmd, result, progress, 0, src[0], src[1])


def _statustext(text: str, severity: int) -> mavlink.MAVLink_statustext_message:
    return M.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"), 0, 0)


# Mission commands that fly to their position: a frame without one (MAV_FRAME_MISSION) is refused.
POSITIONED_COMMANDS = frozenset({M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME})


def check_mission_item(item) -> int:
    """The vehicle's rules for an uploaded item, beyond the protocol's (`mission.check_item`)."""
    if item.command in POSITIONED_COMMANDS and item.frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command == M.MAV_CMD_DO_CHANGE_SPEED and math.isfinite(item.param2) and not 0 <= item.param2 <= 50:
        return M.MAV_MISSION_INVALID_PARAM2
    return M.MAV_MISSION_ACCEPTED


def _as_message(m):
    """A pymavlink message of a received message or of a `codec.FrameDecoder` record (a namedtuple
    of the fields, then the frame's bytes), to be framed again as ours; None stays None."""
    if m is None or not isinstance(m, tuple):
        return m
    return M.mavlink_map[m.get_msgId()](*m[:-1])


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


# ---- MAVLink 2 signing on the ground-station link ------------------------------------------------
SIGNING_EPOCH_S = 1420070400  # 2015-01-01 00:00:00 UTC: signing timestamps count 10 us units from here
SIGNING_NEW_STREAM_S = 60.0  # a new stream's first timestamp may be this far behind ours (the spec's minute)
# Accepted unsigned when signing is on, as ArduPilot accepts RADIO_STATUS: they command nothing.
# An unsigned HEARTBEAT is dropped without a word (it would otherwise keep the GCS failsafe quiet
# for a ground station that is gone); the sender still receives telemetry, which is signed, not secret.
SIGNING_QUIET_IDS = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS})
_SIG_LEN = 13  # link id (1), timestamp (6, little-endian), signature (6)
_SIG_TS = struct.Struct("<IH")


def signing_key(text: str) -> bytes:
    """The 32-byte secret of a --signing-key: 64 hex digits are the key itself; anything else is a
    passphrase, hashed with SHA-256 as MAVProxy's `signing setup` / `signing key` do."""
    text = text.strip()
    if not text:
        raise ValueError("the signing key is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_s: float | None = None) -> int:
    """Now (or unix_s) in the signing spec's units: 10 us since 2015-01-01."""
    return int((max(time.time() if unix_s is None else unix_s, SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * 100_000)


class GcsSigning:
    """MAVLink 2 signing of one vehicle's ground-station link, without a socket.

    Outgoing: `attach(mav)` makes pymavlink sign every frame that MAVLink object packs (link id
    `link_id`), its timestamp kept at or after wall time by `refresh()`, so that a client that
    starts later (its own timestamps from its clock) still takes our frames as a new stream.
    Incoming: `check(msg)` verifies the signature block of a received frame (msg.get_msgbuf())
    itself; pymavlink's parser is not given the key. Per stream (link id, system, component)
    timestamps must increase (replay protection); a new stream may start at most a minute behind
    our timestamp. A stream's timestamp moves only on a frame whose signature is good, so forged
    frames cannot lock a ground station out by claiming a timestamp far in the future.
    """

    def __init__(self, key: bytes, link_id: int = 0, clock=time.time) -> None:
        if len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.link_id = link_id
        self.clock = clock
        self.timestamp = signing_timestamp(clock())  # ours: the last one sent or accepted
        self.streams: dict[tuple[int, int, int], int] = {}
        self.mav = None
        self.accepted = 0
        self.rejected: dict[str, int] = {}  # reason -> frames

    def attach(self, mav) -> None:
        s = mav.signing
        s.secret_key, s.sign_outgoing, s.link_id = self.key, True, self.link_id
        s.timestamp = max(s.timestamp, self.timestamp)
        self.mav = mav

    def refresh(self) -> None:
        """Our timestamp no earlier than wall time (pymavlink adds only 1 per frame sent)."""
        now = signing_timestamp(self.clock())
        self.timestamp = max(self.timestamp, now)
        if self.mav is not None:
            s = self.mav.signing
            s.timestamp = self.timestamp = max(s.timestamp, self.timestamp)

    def check(self, msg) -> str | None:
        """None if msg is correctly signed and new; else why not: 'unsigned', 'MAVLink 1',
        'badly signed' or 'replayed'. Never raises for what a frame holds."""
        try:
            buf = bytes(msg.get_msgbuf())
        except Exception:  # noqa: BLE001 - a message that was never a frame
            buf = b""
        reason = self._check(buf, msg)
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return reason

    def _check(self, buf: bytes, msg) -> str | None:
        if not buf or buf[0] != 0xFD:
            return "MAVLink 1" if buf[:1] == b"\xfe" else "unsigned"
        if len(buf) < 12 + _SIG_LEN or not buf[2] & 0x01:
            return "unsigned"
        digest = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, buf[-6:]):
            return "badly signed"
        low, high = _SIG_TS.unpack_from(buf, len(buf) - 12)
        stamp = low | high << 32
        stream = (buf[-13], buf[5], buf[6])  # link id, system, component of the frame
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return "replayed"
        else:
            now = max(self.timestamp, signing_timestamp(self.clock()))
            if stamp + int(SIGNING_NEW_STREAM_S * 100_000) < now:
                return "replayed"  # a new stream from the past: an old recording
            if len(self.streams) >= 1024:  # only good signatures get here: many links, never an attacker
                del self.streams[min(self.streams, key=self.streams.get)]
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return None


class VehicleFace:
    """Messages in, messages out, for one vehicle (system 1, component 1)."""

    def __init__(self, autopilot: Autopilot | None = None, store: ParameterStore | None = None,
                 git_version: str = "", signing: GcsSigning | None = None) -> None:
        """signing: with it, ground-station messages count only when correctly signed (see
        `GcsSigning`; the server signs what it sends with the same object)."""
        self.signing = signing
        self._signing_said: dict[tuple, float] = {}  # (message id, reason) -> wall time last said
        self._signing_said_any = -1e9
        self.store = store or ParameterStore()
        settings, lqr, tracking = settings_from(self.store)
        self.autopilot = autopilot or Autopilot(settings, lqr=lqr, tracking=tracking)
        if autopilot is not None:
            self.autopilot.apply_settings(settings, lqr, tracking)
        self.params = ParamProtocol(self.store, SYSTEM_ID, COMPONENT_ID)
        self.mission = MissionProtocol(SYSTEM_ID, COMPONENT_ID,
                                       supported_commands=MISSION_COMMANDS | {M.MAV_CMD_NAV_WAYPOINT},
                                       item_check=check_mission_item)
        self.mission.on_mission_changed(self._mission_changed)
        self.store.on_change(self._param_changed)
        self.intervals_us = dict(DEFAULT_INTERVALS_US)
        self._next_due: dict[int, int] = {}
        self._streams_due_us = 0  # no stream is due before this (sim µs); 0 after any change
        self._next_heartbeat_us = 0
        self.now_us = 0
        self.telemetry_errors = 0  # messages that could not be encoded (logged, not sent)
        self.wall_s = 0.0
        self._uid = int.from_bytes(hashlib.sha256(b"quadsitl vehicle 1").digest()[:8], "little")
        self._custom_version = (git_version.encode("ascii", "replace") + b"\0" * 8)[:8]
        # Latest inputs, as received.
        self.sim_msgs: dict[str, object] = {}  # type -> last HIGHRES_IMU / SCALED_PRESSURE / GPS_RAW_INT
        self.estimator_status = None
        self.origin = None  # (lat, lon, alt) from GPS_GLOBAL_ORIGIN
        self._pending_estimate: dict[int, dict] = {}
        self._last_command: tuple | None = None  # (key, wall_s, ack) for duplicate detection
        self._announce: list = []  # messages for every ground station (events, heartbeat on change)
        self._current_sent: tuple | None = None  # (item index, mission state) of the last MISSION_CURRENT
        self._last_mode_armed = (self.autopilot.mode, self.autopilot.armed)
        self.sensor_seen_us: dict[str, int] = {}
        self.sync_replies: set[int] = set()  # ts1 (ns) of TIMESYNC answers to our requests
        self._refusals: dict[tuple, float] = {}  # (message id, reason) -> wall time last said
        self._rc_pwm = [1500, 1500, 1000, 1500]  # RC1-4 as last overridden (roll, pitch, throttle, yaw)
        self.counts = {"commands": 0, "refused": 0, "setpoints": 0, "bad_setpoints": 0, "unknown_commands": 0}

    # ---- from the simulator and the estimator --------------------------------------------------
    def on_sim(self, msgs) -> None:
        """A simulator datagram (the VehicleNode hands them over in tick order)."""
        ap = self.autopilot
        for m in msgs:
            mid = m.get_msgId()
            if mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
                self.sim_msgs["HIGHRES_IMU"] = m
                self.sensor_seen_us["imu"] = m.time_usec
                if ap.fallback is not None:
                    ap.on_imu(wire.imu_sample(m))
            elif mid == M.MAVLINK_MSG_ID_SCALED_PRESSURE:
                self.sim_msgs["SCALED_PRESSURE"] = m
                self.sensor_seen_us["baro"] = m.time_boot_ms * 1000
                if ap.fallback is not None:
                    ap.on_baro(wire.baro_sample(m))
            elif mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
                self.sim_msgs["GPS_RAW_INT"] = m
                self.sensor_seen_us["gps"] = m.time_usec
                ap.on_gps(m.fix_type >= M.GPS_FIX_TYPE_3D_FIX)
            elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
                self._announce.append(m)  # the simulator's crash reports reach the pilot

    def on_estimator(self, msgs) -> None:
        """An estimator datagram (the VehicleNode hands them over in tick order)."""
        for m in msgs:
            mid = m.get_msgId()
            if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED or mid == M.MAVLINK_MSG_ID_ATTITUDE:
                t = m.time_boot_ms * 1000
                parts = self._pending_estimate.setdefault(t, {})
                parts[mid] = m
                if len(parts) == 2:
                    del self._pending_estimate[t]
                    for old in [k for k in self._pending_estimate if k < t]:
                        del self._pending_estimate[old]
                    lpn, att = parts[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED], parts[M.MAVLINK_MSG_ID_ATTITUDE]
                    self.autopilot.on_estimate(Estimate(t, (lpn.x, lpn.y, lpn.z), (lpn.vx, lpn.vy, lpn.vz),
                                                        (att.roll, att.pitch, att.yaw),
                                                        (att.rollspeed, att.pitchspeed, att.yawspeed)))
            elif mid == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
                self.estimator_status = m
                f = m.flags
                self.autopilot.on_estimator_health(m.time_usec, EstimatorHealth(
                    attitude=bool(f & M.ESTIMATOR_ATTITUDE),
                    vertical=bool(f & M.ESTIMATOR_POS_VERT_ABS),
                    position_rel=bool(f & M.ESTIMATOR_POS_HORIZ_REL),
                    position_abs=bool(f & M.ESTIMATOR_POS_HORIZ_ABS),
                    glitch=bool(f & M.ESTIMATOR_GPS_GLITCH),
                    h_accuracy_m=m.pos_horiz_accuracy if math.isfinite(m.pos_horiz_accuracy) else math.inf))
            elif mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                lat, lon, alt = m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3
                if self.origin is None and _finite(lat, lon, alt) and abs(lat) <= 90:
                    self.origin = (lat, lon, alt)
                    self.autopilot.set_origin(lat, lon, alt)

    # ---- the tick ------------------------------------------------------------------------------
    def step(self, t_us: int, wall_s: float) -> tuple:
        """Autopilot tick at t_us; motor commands for the next tick. Telemetry: `telemetry(t_us)`."""
        self.now_us, self.wall_s = t_us, wall_s
        cmds = self.autopilot.step(t_us, wall_s)
        return cmds

    def telemetry(self, t_us: int) -> list:
        """Messages due at t_us: events, the heartbeat, and every stream whose interval is up."""
        ap = self.autopilot
        out = self._announce
        self._announce = []
        for e in ap.pop_events():
            out.append(_statustext(e.text, SEVERITY.get(e.severity, M.MAV_SEVERITY_INFO)))
            log.info("t=%.2fs %s: %s", e.time_us / 1e6, e.name, e.text)
        for seq in ap.pop_reached():
            out.append(M.MAVLink_mission_item_reached_message(seq))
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
        for mid, interval in self.intervals_us.items():
            if interval <= 0:
                continue
            if t_us >= due.get(mid, 0):
                due[mid] = t_us - t_us % interval + interval
                try:
                    m = self.message(mid)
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

    # ---- messages ------------------------------------------------------------------------------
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
        """One message of the given id as it stands now, or None if there is nothing to say."""
        ap, t_us = self.autopilot, self.now_us
        t_ms = t_us // 1000
        est = ap.nav_state()
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self.sys_status()
        if mid in (M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE):
            return _as_message(self.sim_msgs.get(M.mavlink_map[mid].msgname))  # the simulator's, framed as ours
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return None if est is None else wire.local_position_ned(t_us, est.p_ned, est.v_ned)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return None if est is None else wire.attitude(t_us, est.euler, est.omega_body)
        if mid == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            return _as_message(self.estimator_status)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if est is None or ap.frame is None:
                return None
            lat, lon, alt = ap.frame.to_geodetic(*est.p_ned)
            rel = ap.height_above_home_m() if ap.home_ned is not None else -est.p_ned[2]
            vn, ve, vd = est.v_ned
            hdg = int(round(math.degrees(est.euler[2]) * 100)) % 36000
            return M.MAVLink_global_position_int_message(
                t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), int(round(rel * 1000)),
                wire.clamp_int(vn * 100, -32768, 32767), wire.clamp_int(ve * 100, -32768, 32767),
                wire.clamp_int(vd * 100, -32768, 32767), hdg)
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            if est is None:
                return None
            vn, ve, vd = est.v_ned
            gs = math.hypot(vn, ve)
            alt = ap.frame.to_geodetic(*est.p_ned)[2] if ap.frame is not None else -est.p_ned[2]
            throttle = int(round(100 * sum(ap.commands) / 4))
            return M.MAVLink_vfr_hud_message(gs, gs, int(round(math.degrees(est.euler[2]))) % 360, throttle, alt, -vd)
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
            volt = wire.clamp_int(b.voltage_v * 1000, 0, 65535)
            amps = wire.clamp_int(b.current_a * 100, -1, 32767)
            remaining = wire.clamp_int(b.remaining_fraction * 100, 0, 100)
            if b.remaining_fraction > 0.1:
                health |= S["battery"]
        return M.MAVLink_sys_status_message(present, present, health, 0, volt, amps, remaining, 0, 0, 0, 0, 0, 0)

    def home_position(self):
        ap = self.autopilot
        home = ap.home_geodetic()
        if home is None:
            return None
        lat, lon, alt = home
        x, y, z = ap.home_ned
        return M.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                               x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.now_us)

    def battery_status(self):
        b = self.autopilot.battery
        if b is None:
            return None
        cells = [wire.clamp_int(v * 1000, 0, 65534) for v in b.cell_voltages_v][:10]
        cells += [65535] * (10 - len(cells))
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            wire.clamp_int(b.current_a * 100, -1, 32767), wire.clamp_int(b.consumed_mah, -1, 2**31 - 1), -1,
            wire.clamp_int(b.remaining_fraction * 100, 0, 100), 0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def mission_current(self):
        ap = self.autopilot
        self._current_sent = (ap.mission_current, ap.mission_state)
        steps = ap.mission_steps
        if steps:
            self.mission.set_current(steps[min(ap.mission_current, len(steps) - 1)].seq)
        msg = self.mission.mission_current(int(ap.mission_state))
        msg.mission_mode = 1 if ap.mode == Mode.AUTO else 2  # MISSION_CURRENT: 1 in mission mode, 2 suspended
        return msg

    # ---- from ground stations -------------------------------------------------------------------
    def handle_gcs(self, msg, now_us: int, wall_s: float) -> list:
        """One message from a ground station; returns the replies for its sender. Never raises
        for bad content: refusals are ACKs and STATUSTEXTs."""
        self.wall_s = wall_s
        mid = msg.get_msgId()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.signing is not None:
            reason = self.signing.check(msg)
            if reason is not None:
                return self._unsigned(msg, mid, src, reason, wall_s)
        ap = self.autopilot
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:
                ap.on_gcs(now_us, wall_s)
            return []
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, SYSTEM_ID):
            return []
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if msg.target_component not in (0, COMPONENT_ID):
                return []
            ap.on_gcs(now_us, wall_s)
            return self._command(msg, src)
        if mid in _STATE_CHANGING:
            self._last_command = None  # a repeat after another order is a new command, not a duplicate
        if mid == M.MAVLINK_MSG_ID_SET_MODE:
            ap.on_gcs(now_us, wall_s)
            if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [_ack(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED, src),
                        _statustext("SET_MODE: only custom modes (ArduCopter numbers)", M.MAV_SEVERITY_WARNING)]
            return self._verdict(M.MAVLINK_MSG_ID_SET_MODE, ap.set_mode(msg.custom_mode), src)
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            ap.on_gcs(now_us, wall_s)
            return self._local_target(msg, src)
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            ap.on_gcs(now_us, wall_s)
            return self._global_target(msg, src)
        if mid == M.MAVLINK_MSG_ID_MANUAL_CONTROL:
            return self._manual_control(msg, now_us, wall_s)
        if mid == M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE:
            return self._rc_override(msg, now_us, wall_s)
        if mid == M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            return self._data_stream(msg)
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                return [M.MAVLink_timesync_message(now_us * 1000, msg.ts1)]
            self.sync_replies.add(msg.ts1)  # an answer to our request (the ground-station sync)
            ap.on_gcs(now_us, wall_s)  # a synchronised script is there
            return []
        if mid in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM) and msg.current in (2, 3) \
                and not self.mission.upload_in_progress:
            return self._guided_item(msg, src)
        if mid in (M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                   M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL):
            if mid == M.MAVLINK_MSG_ID_PARAM_SET:
                refusal = self._param_veto(msg)
                if refusal:
                    return refusal
            return self.params.handle(msg)
        if mid in _MISSION_IDS:
            replies = self.mission.handle(msg, now_us)
            if mid == M.MAVLINK_MSG_ID_MISSION_SET_CURRENT and self.mission.current == msg.seq:
                ap.set_mission_current(self._step_index(msg.seq))
            return replies
        return []

    def _unsigned(self, msg, mid: int, src, reason: str, wall_s: float) -> list:
        """A message refused by signing: ignored; a STATUSTEXT to its sender and a log line, at
        most once a second per message and reason and ten a second in all (a flood costs a
        dictionary look-up per frame). HEARTBEAT and RADIO_STATUS are dropped without a word."""
        if mid in SIGNING_QUIET_IDS:
            return []
        key = (mid, reason)
        said = self._signing_said
        last = said.get(key)
        if (last is not None and wall_s - last < 1.0) or wall_s - self._signing_said_any < 0.1:
            return []
        if len(said) >= 256:
            for k in [k for k, t in said.items() if wall_s - t >= 1.0]:
                del said[k]
            if len(said) >= 256:
                return []
        said[key] = self._signing_said_any = wall_s
        name = msg.get_type()
        text = f"{reason} {name} ignored"
        if len(text) <= 35:
            text += ": signing is on"
        log.warning("%s (from system %d component %d; %s)", text, src[0], src[1],
                    ", ".join(f"{n} {r}" for r, n in self.signing.rejected.items()))
        return [_statustext(text, M.MAV_SEVERITY_WARNING)]

    def poll(self, now_us: int) -> list:
        """Re-requests and time-outs of a mission upload (call every tick)."""
        return self.mission.poll(now_us)

    # ---- commands ------------------------------------------------------------------------------
    def _verdict(self, command: int, verdict, src) -> list:
        result = getattr(M, "MAV_RESULT_" + verdict.result)
        out = [_ack(command, result, src)]
        if not verdict.ok:
            self.counts["refused"] += 1
            if verdict.reason:
                out.append(_statustext(verdict.reason, M.MAV_SEVERITY_WARNING))
                log.warning("command %d refused (%s): %s", command, verdict.result, verdict.reason)
        return out

    def _command(self, msg, src) -> list:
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
            replies = self._do_command(cmd, params, msg, src, is_int)
        except Exception as err:  # a bug must not take the vehicle down: FAILED, and the log says why
            log.exception("command %d failed", cmd)
            replies = [_ack(cmd, M.MAV_RESULT_FAILED, src), _statustext(f"cmd {cmd} failed: {err}",
                                                                         M.MAV_SEVERITY_ERROR)]
        # Only an accepted command is remembered as done; a refusal may be retried at once.
        accepted = bool(replies) and getattr(replies[0], "result", None) == M.MAV_RESULT_ACCEPTED
        self._last_command = (key, self.wall_s, tuple(replies)) if accepted else None
        return replies

    def _do_command(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        v = self._verdict
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1:
                return v(cmd, ap.arm(force=p[1] == FORCE_DISARM_MAGIC), src)
            if p[0] == 0:
                return v(cmd, ap.disarm(force=p[1] == FORCE_DISARM_MAGIC), src)
            return self._bad_param(cmd, src, f"ARM_DISARM param1 {p[0]:g}: want 1 (arm) or 0 (disarm)")
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0], p[1]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._bad_param(cmd, src, f"DO_SET_MODE param1 {p[0]:g}: want custom-mode flag 1")
            return v(cmd, ap.set_mode(int(p[1])), src)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if is_int and msg.frame in ABSOLUTE_FRAMES and _finite(alt) and ap.home_geodetic() is not None:
                alt -= ap.home_geodetic()[2]
            return v(cmd, ap.takeoff(alt if _finite(alt) and alt != 0 else None), src)
        if cmd == M.MAV_CMD_NAV_LAND:
            return v(cmd, ap.land(), src)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v(cmd, ap.rtl(), src)
        if cmd == M.MAV_CMD_MISSION_START:
            first = int(p[0]) if _finite(p[0]) and p[0] > 0 else 0
            return v(cmd, ap.start_mission(self._step_index(first)), src)
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            replies = self.mission.command_set_current(msg)
            if replies and replies[0].result == M.MAV_RESULT_ACCEPTED:
                ap.set_mission_current(self._step_index(int(p[0])))
            return replies
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            return v(cmd, ap.change_speed(int(p[0]) if _finite(p[0]) else 1, p[1]), src)
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd, p, msg, src, is_int)
        if cmd == M.MAV_CMD_CONDITION_YAW:
            return self._condition_yaw(cmd, p, src)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(cmd, p, src)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if _finite(p[0]) else -1
            interval = self.intervals_us.get(mid, 0 if mid != M.MAVLINK_MSG_ID_HEARTBEAT else HEARTBEAT_US)
            return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src), M.MAVLink_message_interval_message(
                mid & 0xFFFF, interval if interval > 0 else -1)]
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if _finite(p[0]) else -1
            m = self.message(mid) if 0 <= mid < 2**24 else None
            if m is None:
                known = mid in self.intervals_us or mid in (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                            M.MAVLINK_MSG_ID_HEARTBEAT)
                result = M.MAV_RESULT_FAILED if known else M.MAV_RESULT_UNSUPPORTED
                return [_ack(cmd, result, src)]
            return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src), m]
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src), self.autopilot_version()]
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            home = self.home_position()
            if home is None:
                return [_ack(cmd, M.MAV_RESULT_FAILED, src), _statustext("Home not set yet", M.MAV_SEVERITY_WARNING)]
            return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src), home]
        self.counts["unknown_commands"] += 1
        log.info("command %d from %s/%s: not supported", cmd, *src)
        return [_ack(cmd, M.MAV_RESULT_UNSUPPORTED, src)]

    def _bad_param(self, cmd: int, src, text: str) -> list:
        self.counts["refused"] += 1
        log.warning(text)
        return [_ack(cmd, M.MAV_RESULT_DENIED, src), _statustext(text, M.MAV_SEVERITY_WARNING)]

    def _step_index(self, seq: int) -> int:
        """Index into the autopilot's steps of mission item `seq` (the first one at or after it)."""
        for i, s in enumerate(self.autopilot.mission_steps):
            if s.seq >= seq:
                return i
        return max(0, len(self.autopilot.mission_steps) - 1)

    def _reposition(self, cmd: int, p, msg, src, is_int: bool) -> list:
        ap = self.autopilot
        if is_int:
            lat, lon = p[4] * 1e-7, p[5] * 1e-7
            frame = msg.frame
        else:
            lat, lon, frame = p[4], p[5], M.MAV_FRAME_GLOBAL
        alt = p[6]
        if not _finite(lat, lon) or abs(lat) > 90 or abs(lon) > 180:
            return self._bad_param(cmd, src, f"REPOSITION {lat:g}, {lon:g}: want lat/lon in 90/180 deg")
        if frame not in GLOBAL_FRAMES:
            return self._bad_param(cmd, src, f"REPOSITION frame {frame}: want 0, 3, 5, 6 or 10")
        alt_amsl = None
        if _finite(alt):
            if frame in ABSOLUTE_FRAMES:
                alt_amsl = alt
            elif ap.home_geodetic() is not None:
                alt_amsl = ap.home_geodetic()[2] + alt
        verdict = ap.reposition(lat, lon, alt_amsl)
        if verdict.ok and _finite(p[3]):
            ap.navigator.set_yaw(math.radians(p[3]))
        return self._verdict(cmd, verdict, src)

    def _condition_yaw(self, cmd: int, p, src) -> list:
        ap = self.autopilot
        angle, direction, relative = p[0], p[2], p[3]  # param2, the turn rate, is not used
        if not _finite(angle) or not -360.0 <= angle <= 360.0:
            return self._bad_param(cmd, src, f"CONDITION_YAW {angle:g} deg: want [-360, 360]")
        if ap.mode != Mode.GUIDED or not ap.flying:
            return self._verdict(cmd, Verdict("TEMPORARILY_REJECTED", "CONDITION_YAW: GUIDED, flying"), src)
        yaw = math.radians(angle)
        if relative:
            yaw = ap.navigator.yaw_rad + (yaw if direction >= 0 else -yaw)
        ap.navigator.set_yaw(yaw)
        return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src)]

    def _set_interval(self, cmd: int, p, src) -> list:
        mid, interval = p[0], p[1]
        if not _finite(mid, interval) or mid != int(mid) or not 0 <= mid < 2**24:
            return self._bad_param(cmd, src, f"MSG_INTERVAL id {mid:g}: want a message id")
        mid = int(mid)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._bad_param(cmd, src, "SET_MESSAGE_INTERVAL: HEARTBEAT always goes at 1 Hz")
        if mid not in DEFAULT_INTERVALS_US:
            return [_ack(cmd, M.MAV_RESULT_UNSUPPORTED, src),
                    _statustext(f"Message {mid} is not a stream here", M.MAV_SEVERITY_INFO)]
        if interval == -1:
            self.intervals_us[mid] = 0
        elif interval == 0:
            self.intervals_us[mid] = DEFAULT_INTERVALS_US[mid] or 100_000
        elif 1000 <= interval <= 100_000_000:
            self.intervals_us[mid] = int(max(10_000, interval))  # no faster than the 100 Hz tick
        else:
            return self._bad_param(cmd, src, f"MSG_INTERVAL {interval:g} us: want -1, 0, 1e3-1e8")
        self._next_due.pop(mid, None)
        self._streams_due_us = 0
        return [_ack(cmd, M.MAV_RESULT_ACCEPTED, src)]

    def _data_stream(self, msg) -> list:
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

    def _param_veto(self, msg) -> list:
        """Refuse a PARAM_SET that the autopilot cannot take now (a controller change in flight)."""
        from .params import _param_id
        name = _param_id(msg.param_id)
        if name not in self.store or not (name == "CTRL_TYPE" or name.startswith(("LQR_", "TRK_"))):
            return []
        if self.autopilot.flying:
            text = f"{name}: controller changes only on the ground"
            log.warning(text)
            return [self.params.param_value(name), _statustext(text, M.MAV_SEVERITY_WARNING)]
        # A value in range can still make no controller (an LQR whose Riccati equation has no
        # stabilising solution): try it before the store, and the file, take it.
        check = self.store.check(name, msg.param_value)
        if not check.ok:
            return []  # the store refuses it itself, with its own message
        trial = ParameterStore(self.store.table)
        for n, value in self.store.items():
            trial.set(n, value)
        trial.set(name, check.value)
        settings, lqr, tracking = settings_from(trial)
        try:
            make_controller(settings.controller, lqr if settings.controller == "seed" else tracking)
        except (ValueError, np.linalg.LinAlgError) as err:
            text = f"{name}={check.value:g} gives no controller"
            log.warning("%s: %s", text, err)
            return [self.params.param_value(name), _statustext(text, M.MAV_SEVERITY_WARNING)]
        return []

    def _param_changed(self, name: str, value: float) -> None:
        if name in ESTIMATOR_PARAMS:
            self._announce.append(_statustext(f"{name}: applies when the estimator restarts", M.MAV_SEVERITY_INFO))
            return
        settings, lqr, tracking = settings_from(self.store)
        verdict = self.autopilot.apply_settings(settings, lqr, tracking)
        if not verdict.ok:
            log.warning("parameter %s = %g not applied: %s", name, value, verdict.reason)

    # ---- missions ------------------------------------------------------------------------------
    def _mission_changed(self, items) -> None:
        plan = items_to_fly(items)
        steps = []
        for it in plan.items:
            if it.frame in ABSOLUTE_FRAMES:
                alt_frame = "amsl"
            elif it.frame in GLOBAL_FRAMES:
                alt_frame = "home"  # relative and terrain frames: the world is flat
            else:
                alt_frame = "none"
            steps.append(MissionStep(it.seq, it.command, it.param1, it.param2, it.param3, it.param4,
                                     it.lat_deg, it.lon_deg, it.z, alt_frame))
        self.autopilot.set_mission(steps)

    def _guided_item(self, msg, src) -> list:
        """MISSION_ITEM(_INT) with current = 2 (fly to) or 3 (change altitude): ArduPilot's guided
        commands, as MAVProxy's `guided` sends them."""
        ap = self.autopilot
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT
        lat, lon = (msg.x * 1e-7, msg.y * 1e-7) if is_int else (msg.x, msg.y)
        if msg.frame not in GLOBAL_FRAMES or not _finite(lat, lon, msg.z) or abs(lat) > 90 or abs(lon) > 180:
            return [M.MAVLink_mission_ack_message(src[0], src[1], M.MAV_MISSION_INVALID, msg.mission_type),
                    _statustext("Guided item: bad frame or position", M.MAV_SEVERITY_WARNING)]
        home = ap.home_geodetic()
        alt_amsl = msg.z if msg.frame in ABSOLUTE_FRAMES else (home[2] + msg.z if home else None)
        if msg.current == 3:
            if ap.estimate is None or alt_amsl is None or ap.frame is None:
                verdict = Verdict("FAILED", "altitude change: no position or home yet")
            elif ap.mode != Mode.GUIDED:
                verdict = Verdict("DENIED", "altitude change needs GUIDED")
            else:
                lat, lon, _ = ap.frame.to_geodetic(*ap.navigator.target_ned)  # keep the horizontal target
                verdict = ap.reposition(lat, lon, alt_amsl)
        else:
            verdict = ap.reposition(lat, lon, alt_amsl) if ap.mode == Mode.GUIDED else Verdict(
                "DENIED", "fly-to needs GUIDED")
        result = M.MAV_MISSION_ACCEPTED if verdict.ok else M.MAV_MISSION_ERROR
        out = [M.MAVLink_mission_ack_message(src[0], src[1], result, msg.mission_type)]
        if not verdict.ok:
            out.append(_statustext(verdict.reason, M.MAV_SEVERITY_WARNING))
        return out

    # ---- setpoints -----------------------------------------------------------------------------
    def _refuse_setpoint(self, mid: int, src, text: str) -> list:
        self.counts["bad_setpoints"] += 1
        key = (mid, text.split(":")[0])
        last = self._refusals.get(key)
        if last is not None and self.wall_s - last < 1.0:
            return []  # a stream of refused setpoints (20 Hz from MAVSDK) is said once a second
        self._refusals[key] = self.wall_s
        log.warning(text)
        # No ACK exists for a setpoint; like ArduPilot's ACK of SET_MODE, the message id stands in
        # for the command, so a script can see why its setpoint was dropped.
        return [_ack(mid, M.MAV_RESULT_DENIED, src), _statustext(text, M.MAV_SEVERITY_WARNING)]

    @staticmethod
    def _mask_parts(mask: int):
        """(use_position, use_velocity, use_acceleration, use_yaw, use_yaw_rate) or an error text
        for a type_mask."""
        pos, vel, acc = mask & _POS_BITS, mask & _VEL_BITS, mask & _ACC_BITS
        if pos not in (0, _POS_BITS) or vel not in (0, _VEL_BITS) or acc not in (0, _ACC_BITS):
            return f"type_mask 0x{mask:04X}: position, velocity and acceleration are all-or-nothing (x, y, z)"
        use_pos, use_vel, use_acc = pos == 0, vel == 0, acc == 0
        if use_acc and mask & _FORCE:  # the bit means the acceleration is a force (ignored otherwise: QGC sets it)
            return f"type_mask 0x{mask:04X}: force targets are not supported"
        if use_acc and not (use_pos and use_vel):
            return f"type_mask 0x{mask:04X}: an acceleration needs a position and a velocity with it"
        if not (use_pos or use_vel):
            return f"type_mask 0x{mask:04X}: no position or velocity in the setpoint"
        return use_pos, use_vel, use_acc, not mask & _YAW_IGNORE, not mask & _YAW_RATE_IGNORE

    def _local_target(self, msg, src) -> list:
        mid = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        ap = self.autopilot
        self.counts["setpoints"] += 1
        if msg.target_component not in (0, COMPONENT_ID):
            return []
        if msg.coordinate_frame not in LOCAL_FRAMES:
            return self._refuse_setpoint(mid, src, f"setpoint frame {msg.coordinate_frame}: want 1, 7, 8 or 9")
        parts = self._mask_parts(msg.type_mask)
        if isinstance(parts, str):
            return self._refuse_setpoint(mid, src, parts)
        use_pos, use_vel, use_acc, use_yaw, use_yaw_rate = parts
        p, v, yaw, yaw_rate = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate
        a = (msg.afx, msg.afy, msg.afz) if use_acc else (0.0, 0.0, 0.0)
        if ((use_pos and not _finite(*p)) or (use_vel and not _finite(*v)) or (use_acc and not _finite(*a))
                or (use_yaw and not _finite(yaw)) or (use_yaw_rate and not _finite(yaw_rate))):
            return self._refuse_setpoint(mid, src, "setpoint with NaN or inf in a field it uses")
        est = ap.estimate
        if est is None:
            return self._refuse_setpoint(mid, src, "setpoint: no estimate yet")
        frame = msg.coordinate_frame
        psi = est.euler[2]
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(psi), math.sin(psi)  # body axes rotated by yaw only (ArduPilot)
            p = (c * p[0] - s * p[1], s * p[0] + c * p[1], p[2])
            v = (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
            a = (c * a[0] - s * a[1], s * a[0] + c * a[1], a[2])
            if use_yaw and frame == M.MAV_FRAME_BODY_OFFSET_NED:
                yaw = psi + yaw  # ArduPilot: only BODY_OFFSET_NED's yaw is relative to the heading
        if frame != M.MAV_FRAME_LOCAL_NED:
            base = est.p_ned
            p = (base[0] + p[0], base[1] + p[1], base[2] + p[2])
        yaw_arg = yaw if use_yaw else None
        if use_pos and use_vel:  # a moving target: its velocity (and acceleration) as feed-forward
            verdict = ap.guided_follow(p, v, a, yaw_arg)
        elif use_pos:
            verdict = ap.guided_position(p, yaw_arg)
        else:
            verdict = ap.guided_velocity(v, yaw_arg, yaw_rate if use_yaw_rate and not use_yaw else None)
        return [] if verdict.ok else self._refuse_setpoint(mid, src, verdict.reason)

    def _global_target(self, msg, src) -> list:
        mid = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT
        ap = self.autopilot
        self.counts["setpoints"] += 1
        if msg.target_component not in (0, COMPONENT_ID):
            return []
        frame = msg.coordinate_frame
        if frame not in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                         M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return self._refuse_setpoint(mid, src, f"global setpoint frame {frame}: want 0, 3, 5, 6, 10 or 11")
        parts = self._mask_parts(msg.type_mask)
        if isinstance(parts, str):
            return self._refuse_setpoint(mid, src, parts)
        use_pos, use_vel, _, use_yaw, use_yaw_rate = parts
        if use_vel and not use_pos:
            v = (msg.vx, msg.vy, msg.vz)
            if not _finite(*v):
                return self._refuse_setpoint(mid, src, "setpoint with NaN or inf in a field it uses")
            rate = msg.yaw_rate if use_yaw_rate and not use_yaw and _finite(msg.yaw_rate) else None
            verdict = ap.guided_velocity(v, msg.yaw if use_yaw and _finite(msg.yaw) else None, rate)
            return [] if verdict.ok else self._refuse_setpoint(mid, src, verdict.reason)
        lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt
        if not _finite(alt) or abs(lat) > 90 or abs(lon) > 180 or ap.frame is None or ap.home_ned is None:
            return self._refuse_setpoint(mid, src, f"global setpoint {lat}, {lon}, {alt}: bad or no origin yet")
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            n, e, d = ap.frame.to_ned(lat, lon, alt)
        else:
            n, e, _ = ap.frame.to_ned(lat, lon, ap.frame.alt0_m)
            d = ap.home_ned[2] - alt
        if ap.mode != Mode.GUIDED:
            return self._refuse_setpoint(mid, src, f"setpoint needs GUIDED, not {ap.mode.name}")
        verdict = ap.guided_position((n, e, d), msg.yaw if use_yaw and _finite(msg.yaw) else None)
        return [] if verdict.ok else self._refuse_setpoint(mid, src, verdict.reason)

    # ---- sticks --------------------------------------------------------------------------------
    def _manual_control(self, msg, now_us: int, wall_s: float) -> list:
        if msg.target not in (0, SYSTEM_ID):
            return []
        x, y, z, r = msg.x, msg.y, msg.z, msg.r
        if not (-1000 <= x <= 1000 and -1000 <= y <= 1000 and -1000 <= z <= 1000 and -1000 <= r <= 1000):
            self.counts["bad_setpoints"] += 1
            return [_statustext(f"MANUAL_CONTROL axes out of range: {x} {y} {z} {r}", M.MAV_SEVERITY_WARNING)]
        # x pitch (forward +), y roll (right +), z throttle 0..1000 (ArduPilot), r yaw (clockwise +).
        self.autopilot.on_manual(now_us, wall_s, y / 1000.0, x / 1000.0, max(z, 0) / 1000.0, r / 1000.0)
        return []

    def _rc_override(self, msg, now_us: int, wall_s: float) -> list:
        """RC_CHANNELS_OVERRIDE as ArduPilot keeps it: per channel, 65535 (UINT16_MAX) leaves the
        channel as it is, 0 releases it (stick to neutral: 1500, throttle 1000), anything in
        800..2200 us overrides it; a message with at least one valid stick channel is stick input."""
        raw = (msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw)
        pwm = self._rc_pwm
        fresh = False
        for i, c in enumerate(raw):
            if c == 0:
                pwm[i] = 1000 if i == 2 else 1500
            elif 800 <= c <= 2200:
                pwm[i] = c
                fresh = True
        if not fresh:
            return []
        roll = (pwm[0] - 1500) / 500.0
        pitch = (1500 - pwm[1]) / 500.0  # RC2 low = stick forward (ArduCopter's default, reversed)
        throttle = (pwm[2] - 1000) / 1000.0
        yaw = (pwm[3] - 1500) / 500.0
        self.autopilot.on_manual(now_us, wall_s, roll, pitch, throttle, yaw)
        return []


_STATE_CHANGING = frozenset({
    M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_COUNT,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, M.MAVLINK_MSG_ID_MISSION_SET_CURRENT, M.MAVLINK_MSG_ID_PARAM_SET,
})
_MISSION_IDS = frozenset({
    M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST,
    M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, M.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
})
