"""A flight as data: the tlog `quadsitl fly` writes, what is in it, and the numbers it scores.

A fly tlog holds every frame of the flight: the simulator's datagrams (sensors, the command
that drove each tick, ground truth), the estimator's (estimate, covariance, status), the
vehicle's telemetry and the ground station's messages, each as a tlog record (8-byte
big-endian microseconds of wall time, then one MAVLink frame, as MAVProxy and QGroundControl
write them). Everything here is read from the messages' own time fields (sim time), never from
the record stamps, so a flight read back from a tlog and the same flight collected in process
(`quadsitl.sweep`) give the same arrays and the same numbers.

Sources are told apart by component: 25 the simulator, 26 the estimator the vehicle flies on (27,
28, ... filters run beside it, `quadsitl fly --fly-on`), 1 the vehicle, and the ground station's
system 255.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec, crc_matches
from mavlink_bridge.tlog import TlogReader
from quadmodel.geodesy import LocalFrame

M = mavlink
SIM_COMPONENT, ESTIMATOR_COMPONENT, VEHICLE_COMPONENT = 25, 26, 1
GCS_SYSTEM = 255
MISSION_STATE_COMPLETE = 5  # MAV_MISSION_STATE_COMPLETE

# Frames a flight's numbers need, decoded by struct (the few others, STATUSTEXT's strings and the
# uploaded mission, by pymavlink); the raw sensors and the telemetry no score reads are skipped by their
# header (a replay reads the sensors).
_FAST = (M.MAVLink_hil_state_quaternion_message, M.MAVLink_local_position_ned_message,
         M.MAVLink_attitude_message, M.MAVLink_odometry_message, M.MAVLink_hil_actuator_controls_message,
         M.MAVLink_position_target_local_ned_message, M.MAVLink_estimator_status_message,
         M.MAVLink_timesync_message, M.MAVLink_heartbeat_message, M.MAVLink_gps_global_origin_message,
         M.MAVLink_mission_current_message, M.MAVLink_mission_item_reached_message)
_SKIP = frozenset({M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                   M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_BATTERY_STATUS,
                   M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                   M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                   M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_COMMAND_LONG,
                   M.MAVLINK_MSG_ID_COMMAND_ACK})


def read_tlog(source, skip=_SKIP) -> list:
    """The messages of a tlog (a path, or its bytes), in record order; those of the message ids
    in `skip` (by default the raw sensors and telemetry no score needs) are left out. The frames a
    flight's numbers need are decoded by struct (`Codec` fast types), the rest by pymavlink."""
    codec = Codec(0, 0, fast_types=_FAST)
    return [m for _, m in TlogReader(source).messages(codec, skip)]


# The 100 Hz frames of a flight (the estimates and the commands, three quarters of the frames a
# score reads) are read straight into the flights' dicts, each estimate into the flight of its own
# component, instead of as records every flight's `add` sees: by compiled code (`_read_compiled`),
# or by struct (`_read_records`, `_direct_values`); the rest as before.
_LPN_ID, _ATT_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE
_HAC_ID = M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_DIRECT = {mid: (M.mavlink_map[mid].unpacker, bytes((M.mavlink_map[mid].crc_extra,)))
           for mid in (_LPN_ID, _ATT_ID, _HAC_ID)}
if (M.MAVLink_local_position_ned_message.unpacker.format.lstrip("<") != "Iffffff"
        or M.MAVLink_attitude_message.unpacker.format.lstrip("<") != "Iffffff"
        or M.MAVLink_hil_actuator_controls_message.unpacker.format.lstrip("<") != "QQ16fB"):
    raise ImportError("LOCAL_POSITION_NED, ATTITUDE or HIL_ACTUATOR_CONTROLS wire layout changed")


def _direct_values(frame: bytes, mid: int):
    """The payload of an unsigned MAVLink 2 frame of one of the _DIRECT types as its wire-order
    values (trailing zeros MAVLink 2 trimmed restored), or None when its CRC is wrong or its
    payload too long (left to the codec, which counts it)."""
    unpacker, crc_extra = _DIRECT[mid]
    if not crc_matches(frame, crc_extra):
        return None
    end = len(frame) - 2
    plen = end - 10
    if plen == unpacker.size:
        return unpacker.unpack_from(frame, 10)
    if plen > unpacker.size:
        return None
    return unpacker.unpack(frame[10:end] + bytes(unpacker.size - plen))


@dataclass
class FlightData:
    """A flight's time series in SI units and NED, each keyed by its sim time (microseconds)."""

    truth: dict = field(default_factory=dict)      # t_us -> (p_ned, v_ned, q_wxyz)
    estimate: dict = field(default_factory=dict)   # t_us -> (p_ned, v_ned) from LOCAL_POSITION_NED
    attitude: dict = field(default_factory=dict)   # t_us -> (roll, pitch, yaw) rad, the estimator's
    odometry: dict = field(default_factory=dict)   # t_us -> (p_ned, 3x3 position covariance m^2)
    reference: dict = field(default_factory=dict)  # t_us -> p_ned, the vehicle's POSITION_TARGET_LOCAL_NED
    motors: dict = field(default_factory=dict)     # t_us -> (c1..c4 in [0, 1], armed)
    texts: list = field(default_factory=list)      # (t_us, component, severity, text); t_us -1: untimed (simulator)
    reached: list = field(default_factory=list)    # (t_us, seq) MISSION_ITEM_REACHED
    current: list = field(default_factory=list)    # (t_us, seq, mission_state) on every MISSION_CURRENT change
    mission: dict = field(default_factory=dict)    # seq -> MAV_CMD of the items the ground station uploaded
    modes: list = field(default_factory=list)      # (t_us, custom_mode, armed) on every change
    origin: tuple | None = None                    # the estimator's GPS_GLOBAL_ORIGIN (deg, deg, m)
    vehicle_t_us: int = 0                          # the vehicle's clock: its latest time field
    estimator_status: dict = field(default_factory=dict)  # t_us -> flags
    estimator_component: int = ESTIMATOR_COMPONENT  # whose estimate is scored: 26 flown, 27... run beside

    # ---- collecting ------------------------------------------------------------------------------
    def add(self, msg) -> None:
        comp, sysid = msg.get_srcComponent(), msg.get_srcSystem()
        mid = msg.get_msgId()
        if sysid == GCS_SYSTEM:
            if mid == M.MAVLINK_MSG_ID_MISSION_ITEM_INT:
                self.mission[msg.seq] = msg.command
            elif mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
                self.mission = {}
            return
        if mid == M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            # the vehicle's command, as the simulator forwards it at the head of the tick it drove
            # (over UDP only that copy is recorded; the vehicle's own frame goes to the simulator)
            self.motors[msg.time_usec] = (tuple(msg.controls[:4]), bool(msg.mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
        elif comp == SIM_COMPONENT:
            self._add_sim(msg, mid)
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT and ESTIMATOR_COMPONENT <= comp < ESTIMATOR_COMPONENT + 10:
            # any estimator's (the flown one's or one beside it): "estimator failed: ..."
            self.texts.append((-1, comp, msg.severity, _text(msg)))
        elif comp == self.estimator_component:
            self._add_estimator(msg, mid)
        elif comp == VEHICLE_COMPONENT:
            self._add_vehicle(msg, mid)

    def _add_sim(self, msg, mid: int) -> None:
        if mid == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self.truth[msg.time_usec] = ((msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3),
                                         (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01),
                                         tuple(msg.attitude_quaternion))
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
            self.texts.append((-1, SIM_COMPONENT, msg.severity, _text(msg)))

    def _add_estimator(self, msg, mid: int) -> None:
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.estimate[msg.time_boot_ms * 1000] = ((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            self.attitude[msg.time_boot_ms * 1000] = (msg.roll, msg.pitch, msg.yaw)
        elif mid == M.MAVLINK_MSG_ID_ODOMETRY:
            c = msg.pose_covariance  # upper triangle of the 6x6 (x y z roll pitch yaw), row by row
            cov = ((c[0], c[1], c[2]), (c[1], c[6], c[7]), (c[2], c[7], c[11]))
            self.odometry[msg.time_usec] = ((msg.x, msg.y, msg.z), cov)
        elif mid == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            self.estimator_status[msg.time_usec] = msg.flags
        elif mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN and self.origin is None:
            self.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)

    def _add_vehicle(self, msg, mid: int) -> None:
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            self.vehicle_t_us = t_ms * 1000
        if mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            self.reference[t_ms * 1000] = (msg.x, msg.y, msg.z)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC and msg.tc1 == 0:
            self.vehicle_t_us = msg.ts1 // 1000
        elif mid == M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED:
            self.reached.append((self.vehicle_t_us, msg.seq))
        elif mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            if not self.current or self.current[-1][1:] != (msg.seq, msg.mission_state):
                self.current.append((self.vehicle_t_us, msg.seq, msg.mission_state))
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
            self.texts.append((self.vehicle_t_us, VEHICLE_COMPONENT, msg.severity, _text(msg)))
        elif mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            state = (msg.custom_mode, bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
            if not self.modes or self.modes[-1][1:] != state:
                self.modes.append((self.vehicle_t_us, *state))

    @classmethod
    def from_messages(cls, msgs, estimator_component: int = ESTIMATOR_COMPONENT) -> "FlightData":
        data = cls(estimator_component=estimator_component)
        for m in msgs:
            data.add(m)
        return data

    @classmethod
    def from_tlog(cls, source, estimator_component: int = ESTIMATOR_COMPONENT) -> "FlightData":
        return cls.from_tlog_components(source, (estimator_component,))[0]

    @classmethod
    def from_tlog_components(cls, source, components) -> list["FlightData"]:
        """from_tlog for each of several scored components of one flight (the filters of a shared
        flight, `quadsitl.fly.fly_lanes`), reading the tlog once: reading it once per filter
        was 2.4 s each for a Box with five filters beside. The frames no score reads are skipped
        by their header (the raw sensors, telemetry, the estimates of estimators not scored);
        the estimates and the commands are read by compiled code (`_read_compiled`), each
        estimator's other messages go to its own flight only. The same flights as
        `from_messages` of what `read_tlog` gives (tests/test_flightdata.py)."""
        flights = [cls(estimator_component=c) for c in components]
        by_component = {f.estimator_component: f for f in flights}
        if len(by_component) != len(flights):
            raise ValueError(f"each component once, got {tuple(components)}")
        data = TlogReader(source).data
        if not _read_compiled(data, flights):  # a command's time beyond int64: every record by Python
            _read_records(data, flights, by_component)
        return flights

    # ---- what the flight was ---------------------------------------------------------------------
    def scored_window_us(self, until_us: int | None = None) -> tuple[int, int, bool] | None:
        """The scenario proper: from the end of the NAV_TAKEOFF item (the mission's current item
        moves past it) to the start of the NAV_LAND / RTL that ends the mission, or the mission's
        end when it has neither. Times are the vehicle's clock when MISSION_CURRENT said so (its
        latest time field before it: at most 100 ms early). until_us: when the flight was called
        over (what came later is not scored). The flag says whether the window was flown to its
        end (the scenario was flown whole, whatever happened after it)."""
        if not self.mission or not self.current:
            return None
        seqs = sorted(self.mission)
        takeoff = next((s for s in seqs if self.mission[s] == M.MAV_CMD_NAV_TAKEOFF), None)
        ends = [s for s in seqs if self.mission[s] in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
        end_seq = ends[-1] if ends else None
        start = end = None
        if takeoff is None:  # a mission without NAV_TAKEOFF: its scenario starts with the arming
            start = next((t for t, _, armed in self.modes if armed), None)
        for t_us, seq, state in self.current:
            if start is None and takeoff is not None and seq > takeoff:
                start = t_us
            if start is not None and end is None and t_us >= start and (
                    (end_seq is not None and seq >= end_seq) or state == MISSION_STATE_COMPLETE):
                end = t_us
        if start is None:
            return None
        complete = end is not None and (until_us is None or end <= until_us)
        if end is None:  # the flight ended first: score what there is
            end = max(self.truth) if self.truth else start
        if until_us is not None:
            end = min(end, until_us)
        return start, end, complete

    def frame(self) -> LocalFrame:
        return LocalFrame(*self.origin) if self.origin is not None else LocalFrame.seed()

    def series(self, window_us: tuple[int, int] | None = None) -> dict:
        """Arrays at the truth's instants that have an estimate: t_s, truth and estimate
        position, velocity and attitude, the reference, the filter's position covariance."""
        frame = self.frame()
        lo, hi = window_us[:2] if window_us is not None else (-1, 1 << 62)
        ts = [t for t in sorted(self.truth) if lo <= t <= hi and t in self.estimate]
        n = len(ts)
        out = {"t_s": np.array(ts, dtype=float) * 1e-6,
               "truth_p": np.empty((n, 3)), "truth_v": np.empty((n, 3)), "truth_q": np.empty((n, 4)),
               "est_p": np.empty((n, 3)), "est_v": np.empty((n, 3)),
               "est_euler": np.full((n, 3), np.nan), "ref_p": np.full((n, 3), np.nan),
               "cov_p": np.full((n, 3, 3), np.nan), "odo_p": np.full((n, 3), np.nan)}
        for i, t in enumerate(ts):
            geo, v, q = self.truth[t]
            out["truth_p"][i] = frame.to_ned(*geo)
            out["truth_v"][i] = v
            out["truth_q"][i] = q
            out["est_p"][i], out["est_v"][i] = self.estimate[t]
            if t in self.attitude:
                out["est_euler"][i] = self.attitude[t]
            if t in self.reference:
                out["ref_p"][i] = self.reference[t]
            if t in self.odometry:
                out["odo_p"][i], out["cov_p"][i] = self.odometry[t]
        return out

    def motor_series(self, window_us: tuple[int, int] | None = None) -> dict:
        lo, hi = window_us[:2] if window_us is not None else (-1, 1 << 62)
        ts = [t for t in sorted(self.motors) if lo <= t <= hi]
        return {"t_s": np.array(ts, dtype=float) * 1e-6,
                "controls": np.array([self.motors[t][0] for t in ts], dtype=float).reshape(-1, 4),
                "armed": np.array([self.motors[t][1] for t in ts], dtype=bool)}


def _read_records(data: bytes, flights: list, by_component: dict) -> None:
    """`FlightData.from_tlog_components`'s reading, record by record in Python: the reading
    `_read_compiled` stands for (the test holds the two to the same flights), and the one it
    leaves a tlog to when it cannot read one."""
    codec = Codec(0, 0, fast_types=_FAST)
    parse = codec.parse
    first, last = ESTIMATOR_COMPONENT, ESTIMATOR_COMPONENT + 9
    for _, frame in TlogReader(data).records():
        if frame[0] == 0xFD and len(frame) > 11 and frame[2] == 0:  # MAVLink 2, unsigned (no incompat flags)
            mid = frame[7] | frame[8] << 8 | frame[9] << 16
            if mid in _SKIP:
                continue
            comp, sysid = frame[6], frame[5]
            if first <= comp <= last and sysid != GCS_SYSTEM:
                if mid == _LPN_ID or mid == _ATT_ID:
                    flight = by_component.get(comp)
                    if flight is None:
                        continue  # another estimator's estimate: no score reads it
                    values = _direct_values(frame, mid)
                    if values is not None:
                        t_ms, a, b, c, d, e, f = values
                        if mid == _LPN_ID:
                            flight.estimate[t_ms * 1000] = ((a, b, c), (d, e, f))
                        else:
                            flight.attitude[t_ms * 1000] = (a, b, c)
                        continue
                elif mid != M.MAVLINK_MSG_ID_STATUSTEXT and mid != _HAC_ID:
                    flight = by_component.get(comp)
                    if flight is not None:  # its status, covariance, origin: its own flight's
                        for m in parse(frame, _SKIP):
                            flight.add(m)
                    continue  # another estimator's: only its STATUSTEXT is read
            elif mid == _HAC_ID and sysid != GCS_SYSTEM:
                values = _direct_values(frame, mid)
                if values is not None:  # as `add`: the command, in every flight
                    motors = (values[2:6], bool(values[18] & M.MAV_MODE_FLAG_SAFETY_ARMED))
                    for flight in flights:
                        flight.motors[values[0]] = motors
                    continue
        for m in parse(frame, _SKIP):
            for flight in flights:
                flight.add(m)


# The ids the compiled reading drops by their header, as a table
if max(_SKIP) >= 1 << 16:
    raise ImportError("a skipped message id beyond 2^16: _SKIP_TABLE cannot hold it")
_SKIP_TABLE = np.zeros(1 << 16, dtype=np.bool_)
_SKIP_TABLE[list(_SKIP)] = True


def _read_compiled(data: bytes, flights: list) -> bool:
    """`_read_records` with the walk over the records, their headers and the 100 Hz estimates and
    commands in compiled code (`mavlink_bridge.kernels.read_flight_records`), the other records
    (a few in ten: the 10 Hz truth, covariance and status, the vehicle's messages) parsed and
    added here, in order. The direct records go into their dicts in bulk, in their order; before
    a record that may write the same dicts (an estimate or a command the kernel did not read: a
    bad CRC, a longer payload, MAVLink 1, a signed frame), those before it go in first, so every
    dict gets its entries in record order. False, with nothing read, when the kernel cannot take
    the tlog (a command's time beyond int64). A Box's tlog: 0.28-0.37 s against 0.41-0.80 s for
    `_read_records`; with five seed filters beside ins, 0.76-1.18 s against 1.33-1.62 s
    (alternately in one process, docs/speed.md). What is left is the parse of the other records."""
    from mavlink_bridge import kernels
    if (kernels.LPN_ID, kernels.LPN_CRC_EXTRA, kernels.ATT_ID, kernels.ATT_CRC_EXTRA, kernels.HAC_ID,
            kernels.HAC_CRC_EXTRA) != (
            _LPN_ID, _DIRECT[_LPN_ID][1][0], _ATT_ID, _DIRECT[_ATT_ID][1][0], _HAC_ID, _DIRECT[_HAC_ID][1][0]):
        raise RuntimeError("the dialect's LOCAL_POSITION_NED, ATTITUDE or HIL_ACTUATOR_CONTROLS is not the one "
                           "mavlink_bridge.kernels.read_flight_records reads (its ids and CRC extras)")
    arr = np.frombuffer(data, np.uint8)
    lane_of = np.full(256, -1, dtype=np.int64)
    for lane, f in enumerate(flights):
        if 0 <= f.estimator_component < 256:
            lane_of[f.estimator_component] = lane
    f32 = np.zeros(1, dtype=np.float32)
    u32 = f32.view(np.uint32)
    empty_i, empty_b, empty_v = np.zeros(0, np.int64), np.zeros(0, np.bool_), np.zeros((0, 6))
    n_py, n_d = kernels.read_flight_records(arr, False, _SKIP_TABLE, lane_of, empty_i, empty_i, empty_i, empty_b,
                                            empty_i, empty_i, empty_i, empty_i, empty_v, f32, u32)
    if n_py < 0:
        return False
    py_start, py_size, py_lane = np.empty(n_py, np.int64), np.empty(n_py, np.int64), np.empty(n_py, np.int64)
    py_touch = np.empty(n_py, np.bool_)
    d_rec, d_kind, d_lane, d_t = (np.empty(n_d, np.int64) for _ in range(4))
    d_v = np.empty((n_d, 6))
    kernels.read_flight_records(arr, True, _SKIP_TABLE, lane_of, py_start, py_size, py_lane, py_touch, d_rec, d_kind,
                                d_lane, d_t, d_v, f32, u32)
    done = [0]  # the direct records put in so far

    def put_direct(before: int) -> None:
        """The direct records that come before Python's record `before`, into their dicts."""
        start = done[0]
        end = int(np.searchsorted(d_rec, before, side="right"))
        if end <= start:
            return
        done[0] = end
        kind, lane, keys, values = d_kind[start:end], d_lane[start:end], d_t[start:end], d_v[start:end]
        for index, flight in enumerate(flights):
            for which, store in ((kernels.DIRECT_LPN, flight.estimate), (kernels.DIRECT_ATT, flight.attitude)):
                mask = (kind == which) & (lane == index)
                if mask.any():
                    c = values[mask].T.tolist()
                    triples = zip(c[0], c[1], c[2])
                    store.update(zip(keys[mask].tolist(), triples if which == kernels.DIRECT_ATT
                                     else zip(triples, zip(c[3], c[4], c[5]))))
        mask = kind == kernels.DIRECT_HAC
        if mask.any():
            c = values[mask].T.tolist()
            commands = list(zip(keys[mask].tolist(), zip(zip(c[0], c[1], c[2], c[3]), (a != 0.0 for a in c[4]))))
            for flight in flights:  # as `add`: the command, in every flight
                flight.motors.update(commands)

    parse = Codec(0, 0, fast_types=_FAST).parse
    for index, (start, size, lane, touch) in enumerate(zip(py_start.tolist(), py_size.tolist(), py_lane.tolist(),
                                                           py_touch.tolist())):
        if touch:
            put_direct(index)
        frame = data[start:start + size]
        if lane >= 0:  # an estimator's status, covariance, origin: its own flight's
            flight = flights[lane]
            for m in parse(frame, _SKIP):
                flight.add(m)
        else:
            for m in parse(frame, _SKIP):
                for flight in flights:
                    flight.add(m)
    put_direct(n_py)
    return True

def _text(msg) -> str:
    text = msg.text
    return text.decode(errors="replace").rstrip("\0") if isinstance(text, bytes) else text


def attitude_error_rad(q_truth: np.ndarray, euler: np.ndarray) -> np.ndarray:
    """Angle of the rotation between the true attitude (quaternion, body to NED) and the
    estimate (roll, pitch, yaw), rad."""
    r, p, y = euler[:, 0] * 0.5, euler[:, 1] * 0.5, euler[:, 2] * 0.5
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    q_est = np.stack((cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                      cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy), axis=1)
    dot = np.abs(np.sum(q_est * q_truth, axis=1) / np.linalg.norm(q_truth, axis=1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def position_nees(series: dict) -> np.ndarray:
    """Normalised estimation error squared of the position at the ODOMETRY instants (3 dof):
    e^T P^-1 e with the filter's own position and covariance. Samples whose covariance is not
    finite and positive definite (MAVLink's NaN "unknown", a broken filter) are left out."""
    cov = series["cov_p"]
    have = np.isfinite(series["odo_p"]).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    if have.any():
        have[have] = np.linalg.eigvalsh(cov[have]).min(axis=1) > 0.0
    e = series["odo_p"][have] - series["truth_p"][have]
    if len(e) == 0:
        return np.empty(0)
    return np.einsum("ni,ni->n", e, np.linalg.solve(cov[have], e[:, :, None])[:, :, 0])


def score(data: FlightData, until_us: int | None = None) -> dict:
    """The numbers of a flight, over its scored window (see FlightData.scored_window_us)."""
    window = data.scored_window_us(until_us)
    out = {"scored_from_s": None if window is None else window[0] / 1e6,
           "scored_to_s": None if window is None else window[1] / 1e6,
           "scored_complete": window is not None and window[2]}
    s = data.series(window) if window is not None else None  # no scenario flown: no numbers
    out["scored_samples"] = 0 if s is None else int(len(s["t_s"]))
    if out["scored_samples"] == 0:
        return {**out, **{k: None for k in ("position_rmse_m", "horizontal_rmse_m", "vertical_rmse_m",
                                            "seed_score_m", "tracking_rmse_m", "attitude_rmse_deg", "nees_mean",
                                            "nees_samples", "max_position_error_m", "saturated_ticks")}}
    e = s["est_p"] - s["truth_p"]
    track = s["truth_p"] - s["ref_p"]
    track = track[np.isfinite(track[:, 0])]
    have_att = np.isfinite(s["est_euler"][:, 0])
    att = attitude_error_rad(s["truth_q"][have_att], s["est_euler"][have_att])
    nees = position_nees(s)
    motors = data.motor_series(window)
    c = motors["controls"][motors["armed"]]
    saturated = int(np.sum(np.any((c >= 0.999) | (c <= 0.001), axis=1))) if len(c) else 0
    return {**out,
            "position_rmse_m": _f(math.sqrt(np.mean(np.sum(e * e, axis=1)))),
            "horizontal_rmse_m": _f(math.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))),
            "vertical_rmse_m": _f(math.sqrt(np.mean(e[:, 2] ** 2))),
            "seed_score_m": _f(np.sum(np.mean(np.abs(e), axis=0))),
            "tracking_rmse_m": _f(math.sqrt(np.mean(np.sum(track * track, axis=1)))) if len(track) else None,
            "attitude_rmse_deg": _f(math.degrees(math.sqrt(np.mean(att * att)))) if len(att) else None,
            "nees_mean": _f(np.mean(nees)) if len(nees) else None,
            "nees_samples": int(len(nees)),
            **({} if len(nees) else {"nees_note": _no_nees_reason(s)}),
            "max_position_error_m": _f(np.max(np.linalg.norm(e, axis=1))),
            "saturated_ticks": saturated}


def _no_nees_reason(series: dict) -> str:
    """Why a flight with estimates has no NEES: what the estimator did not send."""
    if not np.isfinite(series["odo_p"]).all(axis=1).any():
        return "no NEES: the estimator sent no ODOMETRY (its position covariance) during the scored window"
    return ("no NEES: the estimator's ODOMETRY position covariance was never finite and positive definite "
            "(NaN is MAVLink's 'unknown')")


def _f(x) -> float:
    return round(float(x), 6)
