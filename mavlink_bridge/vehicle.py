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
- Telemetry (`telemetry(t_us)`): the streams of `vehicle_telemetry.DEFAULT_INTERVALS_US`, in sim time.

The face is composed of parts, one module each: `vehicle_telemetry` (the streams and every
message made from the autopilot's state), `vehicle_commands` (the command table),
`vehicle_setpoints` (GUIDED setpoints and sticks), `signing` (MAVLink 2 signing), over the
parameter and mission protocols (`params`, `mission`). This module routes what comes in. The
parts read the autopilot through its public methods and properties only.
"""
from __future__ import annotations

import math

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.core import Autopilot
from autopilot.interface import Estimate, EstimatorHealth, MissionStep
from autopilot.modes import MISSION_COMMANDS
from autopilot.settings import CONTROLLERS, Settings
from flight import controller_settings, make_controller
from flight.lqr import LqrSettings
from flight.tracking import TrackingSettings
from quadmodel.samples import ImuSample

from . import wire
from .codec import FrameDecoder
from .mission import ABSOLUTE_FRAMES, GLOBAL_FRAMES, MissionProtocol, items_to_fly
from .params import ESTIMATOR_PARAMS, ParameterStore, ParamProtocol
from .signing import GcsSigning, SigningRefusals
from .vehicle_commands import Commands
from .vehicle_messages import COMPONENT_ID, SEVERITY, SYSTEM_ID, ack, finite, log, statustext
from .vehicle_setpoints import Setpoints, Sticks
from .vehicle_telemetry import Telemetry

M = mavlink


def settings_from(store: ParameterStore) -> tuple[Settings, LqrSettings, TrackingSettings]:
    """The autopilot's SI settings from the parameter table (parameter units to SI through ParameterStore.si)."""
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
    xy = si("LQR_I_XY")
    lqr = LqrSettings(state_weight=q, input_weight=r, integral_weight=(xy, xy, si("LQR_I_Z"), si("LQR_I_YAW")),
                       disturbance_hz=si("LQR_DIST_HZ"))
    tracking = TrackingSettings(pos_gain_xy=si("TRK_KP_XY"), vel_gain_xy=si("TRK_KD_XY"), int_gain_xy=si("TRK_KI_XY"),
                                pos_gain_z=si("TRK_KP_Z"), vel_gain_z=si("TRK_KD_Z"), int_gain_z=si("TRK_KI_Z"))
    return settings, lqr, tracking


# Mission commands that fly to their position: a frame without one (MAV_FRAME_MISSION) is refused.
POSITIONED_COMMANDS = frozenset({M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME})


def _estimate(lpn, att) -> Estimate:
    """The autopilot's Estimate of one estimate's LOCAL_POSITION_NED and ATTITUDE (of one time)."""
    return Estimate(lpn.time_boot_ms * 1000, (lpn.x, lpn.y, lpn.z), (lpn.vx, lpn.vy, lpn.vz), (att.roll, att.pitch, att.yaw),
                    (att.rollspeed, att.pitchspeed, att.yawspeed))


# The decoder of the HIGHRES_IMU frames on_sim_imu keeps (`sim_message`), to the record the
# vehicle node's codec would have made
_FRAMES = FrameDecoder((M.MAVLink_highres_imu_message,))


def _no_fallback(chunk, skip_ids) -> list:
    raise AssertionError("a frame runtime.kernels checked failed FrameDecoder's checks")


def check_mission_item(item) -> int:
    """The vehicle's rules for an uploaded item, beyond the protocol's (`mission.check_item`)."""
    if item.command in POSITIONED_COMMANDS and item.frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command == M.MAV_CMD_DO_CHANGE_SPEED and math.isfinite(item.param2) and not 0 <= item.param2 <= 50:
        return M.MAV_MISSION_INVALID_PARAM2
    return M.MAV_MISSION_ACCEPTED


class VehicleFace:
    """Messages in, messages out, for one vehicle (system 1, component 1)."""

    def __init__(self, autopilot: Autopilot | None = None, store: ParameterStore | None = None,
                 git_version: str = "", signing: GcsSigning | None = None) -> None:
        """signing: with it, ground-station messages count only when correctly signed (see
        `GcsSigning`; the server signs what it sends with the same object)."""
        self.signing = signing
        self.signing_refusals = SigningRefusals(signing) if signing is not None else None
        self.store = store or ParameterStore()
        settings, lqr, tracking = settings_from(self.store)
        self.autopilot = autopilot or Autopilot(settings, lqr=lqr, tracking=tracking)
        if autopilot is not None:
            self.autopilot.apply_settings(settings, lqr, tracking)
        self.params = ParamProtocol(self.store, SYSTEM_ID, COMPONENT_ID)
        self.mission = MissionProtocol(SYSTEM_ID, COMPONENT_ID,
                                       supported_commands=MISSION_COMMANDS | {M.MAV_CMD_NAV_WAYPOINT},
                                       item_check=check_mission_item)
        self.mission.on_mission_changed(self.set_mission_items)
        self.store.on_change(self._param_changed)
        self.now_us = 0
        self.wall_s = 0.0
        # Latest inputs, as received.
        # type -> last HIGHRES_IMU / SCALED_PRESSURE / GPS_RAW_INT (`sim_message`; an IMU frame may wait undecoded)
        self.sim_msgs: dict[str, object] = {}
        self.estimator_status = None
        self.origin = None  # (lat, lon, alt) from GPS_GLOBAL_ORIGIN
        self._pending_estimate: dict[int, dict] = {}
        self._announce: list = []  # messages for every ground station (events, the simulator's texts)
        self.sensor_seen_us: dict[str, int] = {}
        self.sync_replies: set[int] = set()  # ts1 (ns) of TIMESYNC answers to our requests
        self.counts = {"commands": 0, "refused": 0, "setpoints": 0, "bad_setpoints": 0, "unknown_commands": 0}
        # The parts.
        self.streams = Telemetry(self, git_version)
        self.commands = Commands(self)
        self.setpoints = Setpoints(self)
        self.sticks = Sticks(self)

    @property
    def intervals_us(self) -> dict:
        """Message id -> stream interval (sim µs; 0: not streamed)."""
        return self.streams.intervals_us

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        return self.streams.heartbeat()

    # ---- from the simulator and the estimator --------------------------------------------------
    def on_sim(self, msgs) -> None:
        """A simulator datagram (the VehicleNode hands them over in tick order)."""
        ap = self.autopilot
        for m in msgs:
            mid = m.get_msgId()
            if mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
                self.sim_msgs["HIGHRES_IMU"] = m
                self.sensor_seen_us["imu"] = m.time_usec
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
            elif mid == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                ap.on_flown(m.time_usec)  # our command that acted over the last tick, forwarded
            elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
                self._announce.append(m)  # the simulator's crash reports reach the pilot

    def on_sim_imu(self, sample: ImuSample, stamp_us: int, frame: bytes) -> None:
        """What `on_sim` does with a datagram of one HIGHRES_IMU (flagged with accelerometer, gyro
        and magnetometer), the forwarded command (stamp_us its time_usec, -1 without one) and
        nothing else, given the sample `wire.imu_sample` makes of it: `runtime.vehicle_node`'s
        compiled read (`runtime.kernels.vehicle_sim_datagram`). frame: the HIGHRES_IMU's bytes,
        decoded only if a ground station's stream asks for it (`sim_message`)."""
        self.sim_msgs["HIGHRES_IMU"] = frame
        self.sensor_seen_us["imu"] = sample.time_us
        ap = self.autopilot
        if stamp_us >= 0:  # the command comes first in the simulator's datagrams
            ap.on_flown(stamp_us)
        ap.on_imu(sample)

    def sim_message(self, name: str):
        """The simulator's last message of that type (a record or a pymavlink message), or None."""
        m = self.sim_msgs.get(name)
        if type(m) is bytes:  # a frame on_sim_imu kept undecoded
            m = self.sim_msgs[name] = _FRAMES.parse(m, frozenset(), _no_fallback)[0]
        return m

    def on_estimate(self, est: Estimate) -> None:
        """What `on_estimator` does with a datagram of a LOCAL_POSITION_NED and an ATTITUDE of one
        time and nothing else, given the Estimate `_estimate` makes of them, while no part of an
        estimate waits for its other (`estimate_parts_pending`): `runtime.vehicle_node`'s compiled
        read (`runtime.kernels.vehicle_estimate_datagram`)."""
        self.autopilot.on_estimate(est)

    @property
    def estimate_parts_pending(self) -> bool:
        """A LOCAL_POSITION_NED or ATTITUDE came without its other half and waits for it."""
        return bool(self._pending_estimate)

    def on_estimator(self, msgs) -> None:
        """An estimator datagram (the VehicleNode hands them over in tick order)."""
        if len(msgs) == 2 and not self._pending_estimate:  # the estimate alone, as it comes at 90 of 100 ticks
            lpn, att = msgs
            if (lpn.get_msgId() == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED and att.get_msgId() == M.MAVLINK_MSG_ID_ATTITUDE
                    and lpn.time_boot_ms == att.time_boot_ms):
                self.autopilot.on_estimate(_estimate(lpn, att))
                return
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
                    self.autopilot.on_estimate(_estimate(parts[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED],
                                                         parts[M.MAVLINK_MSG_ID_ATTITUDE]))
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
                lat, lon, alt = wire.geodetic(m)
                if self.origin is None and finite(lat, lon, alt) and abs(lat) <= 90:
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
        if ap.events:  # (most ticks have none: nothing to pop)
            for e in ap.pop_events():
                out.append(statustext(e.text, SEVERITY.get(e.severity, M.MAV_SEVERITY_INFO)))
                log.info("t=%.2fs %s: %s", e.time_us / 1e6, e.name, e.text)
        if ap.reached:
            for seq in ap.pop_reached():
                out.append(M.MAVLink_mission_item_reached_message(seq))
        return self.streams.due(t_us, out)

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
                return self.signing_refusals.refuse(msg, mid, src, reason, wall_s)
        ap = self.autopilot
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:  # the GCS failsafe judges the link by these alone (ArduCopter)
                ap.on_gcs(now_us, wall_s)
            return []
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, SYSTEM_ID):
            return []
        if mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            if msg.target_component not in (0, COMPONENT_ID):
                return []
            return self.commands.handle(msg, src)
        if mid in _STATE_CHANGING:
            self.commands.forget()  # a repeat after another order is a new command, not a duplicate
        if mid == M.MAVLINK_MSG_ID_SET_MODE:
            if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [ack(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED, src),
                        statustext("SET_MODE: only custom modes (ArduCopter numbers)", M.MAV_SEVERITY_WARNING)]
            return self.commands.verdict(M.MAVLINK_MSG_ID_SET_MODE, ap.set_mode(msg.custom_mode), src)
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            return self.setpoints.local_target(msg, src)
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            return self.setpoints.global_target(msg, src)
        if mid == M.MAVLINK_MSG_ID_MANUAL_CONTROL:
            return self.sticks.manual_control(msg, now_us, wall_s)
        if mid == M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE:
            return self.sticks.rc_override(msg, now_us, wall_s)
        if mid == M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            return self.streams.data_stream(msg)
        if mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                return [M.MAVLink_timesync_message(now_us * 1000, msg.ts1)]
            self.sync_replies.add(msg.ts1)  # an answer to our request (the ground-station sync)
            return []
        if mid in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM) and msg.current in (2, 3) \
                and not self.mission.upload_in_progress:
            return self.setpoints.guided_item(msg, src)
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
                ap.set_mission_current(self.commands.step_index(msg.seq))
            return replies
        return []

    def poll(self, now_us: int) -> list:
        """Re-requests and time-outs of a mission upload (call every tick)."""
        return self.mission.poll(now_us)

    # ---- parameters and missions ---------------------------------------------------------------
    def _param_veto(self, msg) -> list:
        """Refuse a PARAM_SET that the autopilot cannot take now (a controller change in flight)."""
        from .params import _param_id
        name = _param_id(msg.param_id)
        if name not in self.store or not (name == "CTRL_TYPE" or name.startswith(("LQR_", "TRK_"))):
            return []
        if self.autopilot.flying:
            text = f"{name}: controller changes only on the ground"
            log.warning(text)
            return [self.params.param_value(name), statustext(text, M.MAV_SEVERITY_WARNING)]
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
            make_controller(settings.controller, controller_settings(settings.controller, lqr, tracking))
        except (ValueError, np.linalg.LinAlgError) as err:
            text = f"{name}={check.value:g} gives no controller"
            log.warning("%s: %s", text, err)
            return [self.params.param_value(name), statustext(text, M.MAV_SEVERITY_WARNING)]
        return []

    def _param_changed(self, name: str, value: float) -> None:
        if name in ESTIMATOR_PARAMS:
            self._announce.append(statustext(f"{name}: applies when the estimator restarts", M.MAV_SEVERITY_INFO))
            return
        settings, lqr, tracking = settings_from(self.store)
        verdict = self.autopilot.apply_settings(settings, lqr, tracking)
        if not verdict.ok:
            log.warning("parameter %s = %g not applied: %s", name, value, verdict.reason)

    def set_mission_items(self, items) -> None:
        """Fly the mission protocol's items (called when an upload completes or is cleared)."""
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
