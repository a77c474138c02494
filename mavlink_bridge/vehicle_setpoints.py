"""Where a ground station points the vehicle: GUIDED setpoints (SET_POSITION_TARGET_LOCAL_NED,
_GLOBAL_INT and their type_mask), MAVProxy's guided mission items, and the sticks
(MANUAL_CONTROL, RC_CHANNELS_OVERRIDE)."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.interface import Verdict
from autopilot.modes import Mode

from . import wire
from .mission import ABSOLUTE_FRAMES, GLOBAL_FRAMES
from .vehicle_messages import COMPONENT_ID, SYSTEM_ID, ack, finite, log, statustext

M = mavlink

# SET_POSITION_TARGET_* type_mask bits
_POS_BITS, _VEL_BITS, _ACC_BITS = 0x7, 0x38, 0x1C0
_FORCE, _YAW_IGNORE, _YAW_RATE_IGNORE = 0x200, 0x400, 0x800
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                M.MAV_FRAME_BODY_OFFSET_NED)


def mask_parts(mask: int):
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

class Setpoints:
    """GUIDED targets from a ground station; a refusal is said at most once a second per kind."""

    def __init__(self, face) -> None:
        self.face = face
        self._refusals: dict[tuple, float] = {}  # (message id, reason) -> wall time last said

    autopilot = property(lambda self: self.face.autopilot)
    counts = property(lambda self: self.face.counts)
    wall_s = property(lambda self: self.face.wall_s)

    def guided_item(self, msg, src) -> list:
        """MISSION_ITEM(_INT) with current = 2 (fly to) or 3 (change altitude): ArduPilot's guided
        commands, as MAVProxy's `guided` sends them."""
        ap = self.autopilot
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT
        lat, lon = (wire.from_deg_e7(msg.x), wire.from_deg_e7(msg.y)) if is_int else (msg.x, msg.y)
        if msg.frame not in GLOBAL_FRAMES or not finite(lat, lon, msg.z) or abs(lat) > 90 or abs(lon) > 180:
            return [M.MAVLink_mission_ack_message(src[0], src[1], M.MAV_MISSION_INVALID, msg.mission_type),
                    statustext("Guided item: bad frame or position", M.MAV_SEVERITY_WARNING)]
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
            out.append(statustext(verdict.reason, M.MAV_SEVERITY_WARNING))
        return out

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
        return [ack(mid, M.MAV_RESULT_DENIED, src), statustext(text, M.MAV_SEVERITY_WARNING)]

    def local_target(self, msg, src) -> list:
        """SET_POSITION_TARGET_LOCAL_NED: a GUIDED target (nothing to send when it is taken)."""
        mid = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        ap = self.autopilot
        self.counts["setpoints"] += 1
        if msg.target_component not in (0, COMPONENT_ID):
            return []
        if msg.coordinate_frame not in LOCAL_FRAMES:
            return self._refuse_setpoint(mid, src, f"setpoint frame {msg.coordinate_frame}: want 1, 7, 8 or 9")
        parts = mask_parts(msg.type_mask)
        if isinstance(parts, str):
            return self._refuse_setpoint(mid, src, parts)
        use_pos, use_vel, use_acc, use_yaw, use_yaw_rate = parts
        p, v, yaw, yaw_rate = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate
        a = (msg.afx, msg.afy, msg.afz) if use_acc else (0.0, 0.0, 0.0)
        if ((use_pos and not finite(*p)) or (use_vel and not finite(*v)) or (use_acc and not finite(*a))
                or (use_yaw and not finite(yaw)) or (use_yaw_rate and not finite(yaw_rate))):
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

    def global_target(self, msg, src) -> list:
        """SET_POSITION_TARGET_GLOBAL_INT: a GUIDED target (nothing to send when it is taken)."""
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
        parts = mask_parts(msg.type_mask)
        if isinstance(parts, str):
            return self._refuse_setpoint(mid, src, parts)
        use_pos, use_vel, _, use_yaw, use_yaw_rate = parts
        if use_vel and not use_pos:
            v = (msg.vx, msg.vy, msg.vz)
            if not finite(*v):
                return self._refuse_setpoint(mid, src, "setpoint with NaN or inf in a field it uses")
            rate = msg.yaw_rate if use_yaw_rate and not use_yaw and finite(msg.yaw_rate) else None
            verdict = ap.guided_velocity(v, msg.yaw if use_yaw and finite(msg.yaw) else None, rate)
            return [] if verdict.ok else self._refuse_setpoint(mid, src, verdict.reason)
        lat, lon, alt = wire.from_deg_e7(msg.lat_int), wire.from_deg_e7(msg.lon_int), msg.alt
        if not finite(alt) or abs(lat) > 90 or abs(lon) > 180 or ap.frame is None or ap.home_ned is None:
            return self._refuse_setpoint(mid, src, f"global setpoint {lat}, {lon}, {alt}: bad or no origin yet")
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            n, e, d = ap.frame.to_ned(lat, lon, alt)
        else:
            n, e, _ = ap.frame.to_ned(lat, lon, ap.frame.alt0_m)
            d = ap.home_ned[2] - alt
        if ap.mode != Mode.GUIDED:
            return self._refuse_setpoint(mid, src, f"setpoint needs GUIDED, not {ap.mode_name}")
        verdict = ap.guided_position((n, e, d), msg.yaw if use_yaw and finite(msg.yaw) else None)
        return [] if verdict.ok else self._refuse_setpoint(mid, src, verdict.reason)


class Sticks:
    """Stick input: MANUAL_CONTROL and RC_CHANNELS_OVERRIDE, for the manual modes."""

    def __init__(self, face) -> None:
        self.face = face
        self._rc_pwm = [1500, 1500, 1000, 1500]  # RC1-4 as last overridden (roll, pitch, throttle, yaw)

    autopilot = property(lambda self: self.face.autopilot)
    counts = property(lambda self: self.face.counts)

    def manual_control(self, msg, now_us: int, wall_s: float) -> list:
        """MANUAL_CONTROL: the four sticks, as ArduPilot reads them."""
        if msg.target not in (0, SYSTEM_ID):
            return []
        x, y, z, r = msg.x, msg.y, msg.z, msg.r
        if not (-1000 <= x <= 1000 and -1000 <= y <= 1000 and -1000 <= z <= 1000 and -1000 <= r <= 1000):
            self.counts["bad_setpoints"] += 1
            return [statustext(f"MANUAL_CONTROL axes out of range: {x} {y} {z} {r}", M.MAV_SEVERITY_WARNING)]
        # x pitch (forward +), y roll (right +), z throttle 0..1000 (ArduPilot), r yaw (clockwise +).
        self.autopilot.on_manual(now_us, wall_s, *wire.manual_control_sticks(x, y, z, r))
        return []

    def rc_override(self, msg, now_us: int, wall_s: float) -> list:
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
        self.autopilot.on_manual(now_us, wall_s, *wire.rc_sticks(pwm))
        return []
