"""The vehicle node's compiled reads of its quiet datagrams (`VehicleNode.receive_sim` and
`receive_estimator` with `runtime.kernels.vehicle_sim_datagram` and `vehicle_estimate_datagram`)
against the parse they stand for: two vehicles fed the same datagrams, one reading them compiled
and one parsing all, send the same bytes and hold the same state after every datagram, whatever
the datagram holds; and whole flights are the same frame for frame."""
from __future__ import annotations

import argparse
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec, split_frames
from mavlink_bridge.vehicle_main import make_face
from quadsitl.fly import SYNC_TICKS, FlySpec, fly_in_process
from runtime import kernels
from runtime.vehicle_node import CHAIN_SKIP_IDS, VehicleNode

M = mavlink
HAC, IMU, LPN, ATT = (M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, M.MAVLINK_MSG_ID_HIGHRES_IMU,
                      M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE)


def record_a_flight(monkeypatch, duration_s: float = 25.0) -> list:
    """What the vehicle node of a Box in process is given, in order: ("sim" | "est" | "gcs", data,
    now) and ("advance", None, now)."""
    events = []
    for name, kind in (("receive_sim", "sim"), ("receive_estimator", "est"), ("receive_gcs", "gcs")):
        original = getattr(VehicleNode, name)

        def wrapped(self, data, now, original=original, kind=kind):
            events.append((kind, bytes(data), now))
            return original(self, data, now)
        monkeypatch.setattr(VehicleNode, name, wrapped)
    advance = VehicleNode.advance

    def advanced(self, now):
        events.append(("advance", None, now))
        return advance(self, now)
    monkeypatch.setattr(VehicleNode, "advance", advanced)
    fly_in_process(FlySpec("box", "ins", seed=1, duration_s=duration_s))
    monkeypatch.undo()
    return events


def vehicle(chain: bool, realtime: bool = False) -> VehicleNode:
    node = VehicleNode(make_face(argparse.Namespace(params=None)), gcs_sync_ticks=SYNC_TICKS, realtime=realtime)
    node.chain = chain
    return node


def state(node: VehicleNode, reply) -> str:
    """What the node sent and everything of it a later tick depends on, comparable as text (NaN included)."""
    face, ap = node.face, node.face.autopilot
    fb = ap.fallback
    imu = face.sim_message("HIGHRES_IMU")  # a record or a pymavlink message: compared by its frame
    return repr((node.take_commands(), node.take_telemetry(), reply, ap.estimate, ap.accel_body_m_s2, ap.accel_time_us,
                 ap.command_arrival, ap.commands, ap.mode, ap.armed, ap.landed_state, sorted(ap.failsafes),
                 fb.state(), fb.counts(), fb.q, fb.gyro_bias_body_rad_s, fb.covariance_z_vz, fb.time_us,
                 dict(face.sensor_seen_us), face.estimate_parts_pending,
                 None if imu is None else (imu.get_type(), bytes(imu.get_msgbuf())),
                 node.ticks, node.ticks_without_estimate, node.late_estimates, node.waiting_for_sync,
                 node.bad_frames, dict(node.internal.stats.bad_frame_kinds)))


# --- odd datagrams, made from quiet ones ---------------------------------------------------------
def fields(frame: bytes) -> dict:
    msg = Codec().parse(frame)[0]
    cls = M.mavlink_map[msg.get_msgId()]
    return {name: getattr(msg, name) for name in cls.fieldnames}


def framed(msgid: int, seq: int, sysid: int, compid: int, **values) -> bytes:
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.seq = seq
    return M.mavlink_map[msgid](**values).pack(mav)


def changed(data: bytes, msgid: int, **changes) -> bytes:
    """data with the fields of its frame of msgid changed (framed again, the CRC right)."""
    frames = split_frames(data)
    i = next(i for i, f in enumerate(frames) if f[7] == msgid)
    f = frames[i]
    frames[i] = framed(msgid, f[4], f[5], f[6], **{**fields(f), **changes})
    return b"".join(frames)


def only(data: bytes, *msgids) -> bytes:
    return b"".join(f for f in split_frames(data) if f[7] in msgids)


def crc_broken(data: bytes, msgid: int) -> bytes:
    frames = split_frames(data)
    i = next(i for i, f in enumerate(frames) if f[7] == msgid)
    frames[i] = frames[i][:-1] + bytes((frames[i][-1] ^ 0x40,))
    return b"".join(frames)


def swapped(data: bytes) -> bytes:
    frames = split_frames(data)
    return b"".join(frames[::-1])


def signed(data: bytes, msgid: int) -> bytes:
    frames = split_frames(data)
    i = next(i for i, f in enumerate(frames) if f[7] == msgid)
    f = frames[i]
    frames[i] = f[:2] + bytes((f[2] | 1,)) + f[3:] + bytes(13)
    return b"".join(frames)


def longer(data: bytes, msgid: int) -> bytes:
    """The frame of msgid with a payload a byte longer than its type's (its CRC right)."""
    from pymavlink.generator.mavcrc import x25crc
    frames = split_frames(data)
    i = next(i for i, f in enumerate(frames) if f[7] == msgid)
    f = frames[i]
    size = M.mavlink_map[msgid].unpacker.size
    payload = f[10:-2] + bytes(size - (len(f) - 12)) + b"\x01"
    head = bytes((0xFD, len(payload))) + f[2:10]
    crc = x25crc(head[1:] + payload)
    crc.accumulate(bytes((M.mavlink_map[msgid].crc_extra,)))
    frames[i] = head + payload + crc.crc.to_bytes(2, "little")
    return b"".join(frames)


def with_frame(data: bytes, msgid: int, **values) -> bytes:
    first = split_frames(data)[0]
    return data + framed(msgid, first[4], first[5], first[6], **values)


HEARTBEAT = dict(type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
                 system_status=M.MAV_STATE_ACTIVE, mavlink_version=3)
STATUSTEXT = dict(severity=M.MAV_SEVERITY_INFO, text=b"odd", id=0, chunk_seq=0)
TRUTH = dict(time_usec=1, attitude_quaternion=[1.0, 0.0, 0.0, 0.0], rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0,
             lat=0, lon=0, alt=0, vx=0, vy=0, vz=0, ind_airspeed=0, true_airspeed=0, xacc=0, yacc=0, zacc=0)
NAN = float("nan")

# (which stream, change, whether the compiled read takes it): each at its own quiet tick
ODD_SIM = [
    (lambda d: crc_broken(d, IMU), False),
    (lambda d: crc_broken(d, HAC), False),
    (lambda d: signed(d, HAC), False),
    (lambda d: d + split_frames(d)[-1], False),  # two IMU frames
    (lambda d: split_frames(d)[0] + d, False),  # two commands
    (lambda d: d[:-3], False),  # cut
    (lambda d: b"", False),
    (lambda d: longer(d, IMU), False),
    (lambda d: with_frame(d, M.MAVLINK_MSG_ID_STATUSTEXT, **STATUSTEXT), False),
    (lambda d: with_frame(d, M.MAVLINK_MSG_ID_HEARTBEAT, **HEARTBEAT), False),
    (lambda d: changed(d, IMU, fields_updated=0b111111000000), False),  # no accelerometer or gyro
    (lambda d: changed(d, IMU, fields_updated=0b111111), False),  # no magnetometer
    (lambda d: changed(d, IMU, xgyro=NAN), True),  # the fallback refuses it, on both paths
    (lambda d: changed(d, IMU, zacc=-1e4), True),  # beyond 16 g: the same
    (lambda d: changed(d, IMU, fields_updated=0b111111111), True),  # no temperature: NaN
    (lambda d: changed(d, HAC, controls=[0.0] * 16, mode=0, flags=0), True),  # a trimmed command
    (lambda d: only(d, IMU), True),  # no command: none flown said
    (lambda d: swapped(d), True),  # the command after the IMU
    (lambda d: with_frame(d, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, **TRUTH), True),  # truth: skipped
    (lambda d: crc_broken(with_frame(d, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, **TRUTH),
                          M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), True),  # skipped unread on both paths
]
ODD_EST = [
    (lambda d: crc_broken(d, ATT), False),
    (lambda d: crc_broken(d, LPN), False),
    (lambda d: swapped(d), False),  # ATTITUDE first
    (lambda d: changed(d, ATT, time_boot_ms=fields(split_frames(d)[1])["time_boot_ms"] + 10), False),
    (lambda d: only(d, LPN), False),  # half an estimate: its other half never comes
    (lambda d: d, True),  # the next tick, with that half pending: the long way on both paths
    (lambda d: only(d, ATT), False),
    (lambda d: d + split_frames(d)[0], False),  # two positions
    (lambda d: longer(d, LPN), False),
    (lambda d: with_frame(d, M.MAVLINK_MSG_ID_HEARTBEAT, **HEARTBEAT), False),
    (lambda d: changed(d, LPN, x=NAN), True),  # the autopilot refuses it, on both paths
    (lambda d: changed(d, ATT, yawspeed=0.0, pitchspeed=0.0, rollspeed=0.0), True),  # trimmed
    (lambda d: with_frame(d, M.MAVLINK_MSG_ID_ODOMETRY, time_usec=0, frame_id=0, child_frame_id=0, x=0, y=0, z=0,
                          q=[1, 0, 0, 0], vx=0, vy=0, vz=0, rollspeed=0, pitchspeed=0, yawspeed=0,
                          pose_covariance=[0] * 21, velocity_covariance=[0] * 21), True),  # skipped
]


def both(compiled: VehicleNode, parsed: VehicleNode, kind: str, data, now: float, i: int) -> None:
    """One recorded event into both nodes; their bytes and states compared after it."""
    replies = []
    for node in (compiled, parsed):
        if kind == "sim":
            node.receive_sim(data, now)
        elif kind == "est":
            node.receive_estimator(data, now)
        elif kind == "gcs":
            replies.append(node.receive_gcs(data, now)[1])
            continue
        else:
            node.advance(now)
        replies.append(None)
    assert state(compiled, replies[0]) == state(parsed, replies[1]), (i, kind, data.hex() if data else None)


def quiet_sim(data: bytes) -> bool:
    return sorted(f[7] for f in split_frames(data)) == [HAC, IMU]


def quiet_est(data: bytes) -> bool:
    return [f[7] for f in split_frames(data)] == [LPN, ATT]


def test_every_datagram_gives_the_same_bytes_and_state_on_both_paths(monkeypatch):
    events = record_a_flight(monkeypatch)
    # the odd datagrams, each at a quiet tick of its stream, from the 300th datagram on (in flight)
    plan = {}
    for kind, odd, quiet in (("sim", ODD_SIM, quiet_sim), ("est", ODD_EST, quiet_est)):
        at = [i for i, (k, data, _) in enumerate(events) if k == kind and quiet(data)][300::37]
        assert len(at) >= len(odd)
        for i, (change, taken) in zip(at, odd):
            plan[i] = (change, taken)
    compiled, parsed = vehicle(True), vehicle(False)
    taken_seen = []
    for i, (kind, data, now) in enumerate(events):
        if i in plan:
            data = plan[i][0](data)
        before = compiled.chained
        both(compiled, parsed, kind, data, now, i)
        if i in plan:
            taken_seen.append((i, compiled.chained - before, plan[i][1]))
        elif kind in ("sim", "est") and (quiet_sim(data) if kind == "sim" else quiet_est(data)):
            assert compiled.chained == before + 1, (i, kind)
    assert all(n == int(taken) for _, n, taken in taken_seen), taken_seen
    assert parsed.chained == 0 and compiled.chained > 0.8 * sum(k in ("sim", "est") for k, _, _ in events)
    assert compiled.face.autopilot.flying  # the comparison covered a flight, not only the ground


def replay(events, compiled: VehicleNode, parsed: VehicleNode) -> None:
    """events into both nodes, their states compared after each."""
    for i, (kind, data, now) in enumerate(events):
        both(compiled, parsed, kind, data, now, i)


def test_late_and_lost_estimates_in_real_time_are_the_same_on_both_paths(monkeypatch):
    """A real-time vehicle whose estimates come two of the simulator's datagrams late, one in seven
    lost: the ticks decided without them and the late ones applied after (`_apply_estimator`)
    hold both paths to the same bytes and state."""
    events = record_a_flight(monkeypatch, duration_s=8.0)
    late, waiting, sims, n = [], [], 0, 0
    for event in events:
        if event[0] == "est":
            n += 1
            if n % 7:
                waiting.append((sims + 2, event))
            continue
        if event[0] == "sim":
            sims += 1
        late.append(event)
        while waiting and waiting[0][0] <= sims:
            late.append(waiting.pop(0)[1][:2] + (event[2],))
    compiled, parsed = vehicle(True, realtime=True), vehicle(False, realtime=True)
    replay(late, compiled, parsed)
    assert compiled.late_estimates > 100 and compiled.lost_estimates > 100
    assert compiled.chained > 0.8 * sum(k in ("sim", "est") for k, _, _ in late)


def test_the_compiled_read_makes_wire_s_sample_and_estimate(monkeypatch):
    """The sample and estimate the compiled reads give are `wire.imu_sample`'s and the face's,
    value for value (the temperature too, which nothing of the vehicle reads yet)."""
    import numpy as np

    from mavlink_bridge import wire
    from mavlink_bridge.vehicle import _estimate
    events = record_a_flight(monkeypatch, duration_s=3.0)
    codec = Codec(fast_types=(M.MAVLink_highres_imu_message, M.MAVLink_hil_actuator_controls_message,
                              M.MAVLink_local_position_ned_message, M.MAVLink_attitude_message))
    f32 = np.zeros(1, np.float32)
    sims = [d for k, d, _ in events if k == "sim" and quiet_sim(d)]
    sims += [changed(sims[-1], IMU, fields_updated=0b111111111), only(sims[-1], IMU)]
    ests = [d for k, d, _ in events if k == "est" and quiet_est(d)]
    assert len(sims) > 200 and len(ests) > 200
    for data in sims:
        code, t, stamp, at, end, gyro, accel, mag, temperature = kernels.vehicle_sim_datagram(
            np.frombuffer(data, np.uint8), *CHAIN_SKIP_IDS, f32, f32.view(np.uint32))
        msgs = {m.get_msgId(): m for m in codec.parse(data)}
        assert code == kernels.QUIET
        assert repr((t, gyro, accel, mag, temperature)) == repr(tuple(wire.imu_sample(msgs[IMU])))
        assert stamp == (msgs[HAC].time_usec if HAC in msgs else -1)
        assert data[at:end] == msgs[IMU].frame
    for data in ests:
        code, ms, *values = kernels.vehicle_estimate_datagram(np.frombuffer(data, np.uint8), *CHAIN_SKIP_IDS, f32,
                                                              f32.view(np.uint32))
        lpn, att = codec.parse(data)
        assert code == kernels.QUIET and (ms * 1000, *values) == _estimate(lpn, att)


def test_the_kernels_read_the_dialects_messages():
    from mavlink_bridge import wire
    hac, lpn, att = (M.MAVLink_hil_actuator_controls_message, M.MAVLink_local_position_ned_message,
                     M.MAVLink_attitude_message)
    assert kernels.vehicle_layouts_ok(hac, lpn, att)
    assert not kernels.vehicle_layouts_ok(hac, att, lpn)  # a position read as an attitude
    assert not kernels.vehicle_layouts_ok(M.MAVLink_hil_controls_message, lpn, att)
    # wire's constants, which the kernels write out rather than import
    assert (wire.IMU_UPDATED_TEMPERATURE, wire.KELVIN_OFFSET) == (kernels.UPDATED_TEMPERATURE, kernels.KELVIN_OFFSET)


@pytest.mark.parametrize("spec", [FlySpec("box", "ins", seed=0, duration_s=30.0),
                                  FlySpec("box", "ins", seed=2, duration_s=30.0,
                                          faults=("gps_loss=1@12+6", "gyro_bias=0.05,0,0@15+5", "rotor=2,0.7@20"))],
                         ids=["box", "box with a GPS loss, a gyro bias and a weak rotor"])
def test_a_flight_is_the_same_frame_for_frame_with_and_without_the_compiled_reads(spec, tmp_path):
    from pymavlink import mavutil
    results, frames, chained = [], [], []
    for use_chain in (True, False):
        path = tmp_path / f"{use_chain}.tlog"
        nodes = []

        def first_tick(stack):
            if not nodes:
                nodes.append(stack)
                stack.vehicle.chain = use_chain

        res = fly_in_process(spec, str(path), on_tick=first_tick)
        results.append({k: v for k, v in res.items() if k not in ("wall_s", "realtime_factor", "tlog")})
        log = mavutil.mavlink_connection(str(path), robust_parsing=True)
        out = []
        while (m := log.recv_msg()) is not None:
            out.append(bytes(m.get_msgbuf()))
        frames.append(out)
        chained.append(nodes[0].vehicle.chained)
    assert results[0] == results[1]
    assert len(frames[0]) == len(frames[1]) and frames[0] == frames[1]
    assert chained[1] == 0 and chained[0] > 1.5 * 2700, chained


def test_a_ground_stations_heartbeat_and_sync_read_by_struct_are_read_as_pymavlink_reads_them():
    """The vehicle reads a ground station's HEARTBEAT and TIMESYNC by struct (`GCS_FAST_MESSAGES`):
    a vehicle whose ground-station link parses everything by pymavlink gives the same replies and
    state for every datagram: heartbeats of a GCS and of another type, a sync request and a sync
    answer, a trimmed answer, a broken CRC, MAVLink 1, a cut frame, and the two with a command
    behind them."""
    from runtime.vehicle_node import COMPONENT_ID, SYSTEM_ID
    fast, slow = vehicle(True), vehicle(True)
    slow.gcs = Codec(SYSTEM_ID, COMPONENT_ID)  # pymavlink for every message
    assert fast.gcs._decoder is not None
    hb = framed(M.MAVLINK_MSG_ID_HEARTBEAT, 1, 255, 190, type=M.MAV_TYPE_GCS, autopilot=M.MAV_AUTOPILOT_INVALID,
                base_mode=0, custom_mode=0, system_status=0, mavlink_version=3)
    other = framed(M.MAVLINK_MSG_ID_HEARTBEAT, 2, 255, 190, type=M.MAV_TYPE_ONBOARD_CONTROLLER,
                   autopilot=M.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0, system_status=0, mavlink_version=3)
    request = framed(M.MAVLINK_MSG_ID_TIMESYNC, 3, 255, 190, tc1=0, ts1=123_456_789)
    answer = framed(M.MAVLINK_MSG_ID_TIMESYNC, 4, 255, 190, tc1=5, ts1=10_000_000)
    trimmed = framed(M.MAVLINK_MSG_ID_TIMESYNC, 5, 255, 190, tc1=7, ts1=0)  # the zero ts1 trimmed away
    assert len(trimmed) < len(answer)
    broken = request[:-1] + bytes([request[-1] ^ 0xFF])
    payload = struct.pack("<IBBBBB", 0, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 3)
    crc = mavlink.x25crc(bytes((len(payload), 7, 255, 190, M.MAVLINK_MSG_ID_HEARTBEAT)) + payload)
    crc.accumulate(bytes((M.MAVLink_heartbeat_message.crc_extra,)))
    v1 = bytes((0xFE, len(payload), 7, 255, 190, M.MAVLINK_MSG_ID_HEARTBEAT)) + payload + struct.pack("<H", crc.crc)
    arm = framed(M.MAVLINK_MSG_ID_COMMAND_LONG, 6, 255, 190, target_system=1, target_component=1,
                 command=M.MAV_CMD_COMPONENT_ARM_DISARM, confirmation=0, param1=1.0, param2=0.0, param3=0.0,
                 param4=0.0, param5=0.0, param6=0.0, param7=0.0)
    datagrams = [hb, other, request, answer, trimmed, broken, request[:-3], hb + request + arm, answer + hb, v1]
    for k, data in enumerate(datagrams):
        now = 100.0 + k
        got = []
        for node in (fast, slow):
            msgs, reply = node.receive_gcs(data, now)
            face = node.face
            got.append(repr(([(m.get_type(), bytes(m.get_msgbuf())) for m in msgs], reply, sorted(face.sync_replies),
                             face.autopilot.gcs_heard, node.bad_frames, dict(node.gcs.stats.bad_frame_kinds))))
        assert got[0] == got[1], (k, got)
    assert fast.face.sync_replies == {10_000_000, 0} and fast.face.autopilot.gcs_heard == (fast.face.now_us, 109.0)
    assert fast.bad_frames >= 2
    assert Codec().parse(v1)[0].get_type() == "HEARTBEAT" and v1[0] == 0xFE  # a whole MAVLink 1 frame, read
