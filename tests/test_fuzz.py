"""Hostile input on every port of a flying lockstep stack: random bytes, frames with a bad CRC,
truncated frames, valid frames with NaN, infinite and huge fields, unknown message ids, a flood,
absurd commands, a mission of 10,000 items and one with absurd coordinates. Nothing may crash or
hang a process, commands get refusals, and the flight goes on: still armed, in GUIDED, at its
height, the simulated clock advancing. hypothesis draws the inputs with a fixed seed and budget
(`derandomize=True`), so a run is repeatable."""
from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle_client import Gcs, RunStack

M = mavlink
FUZZ = settings(max_examples=150, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
ABSURD = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38])
# NaN is MAVLink's "unset" in many commands (DO_CHANGE_SPEED's -1 and NaN: no change), so the
# commands are sent with values no command may take.
IMPOSSIBLE = st.sampled_from([math.inf, -math.inf, 1e30, -1e30, 3.4e38])
# Commands whose parameters matter; each is sent with absurd parameters and must not be obeyed.
COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF,
            M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_CONDITION_YAW,
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_SET_MISSION_CURRENT, 31999)


class Flight:
    """The stack, flying in GUIDED at 10 m, with a ground station and a raw socket for junk."""

    def __init__(self, tmp_path) -> None:
        self.stack = RunStack(tmp_path, seed=3)
        self.gcs = Gcs(self.stack.gcs_port)
        self.raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ports = {"simulator": self.stack.ports[0], "estimator": self.stack.ports[1],
                      "vehicle (internal)": self.stack.ports[2], "vehicle (ground stations)": self.stack.vehicle_port}
        self.mav = M.MAVLink(None, 255, 190)
        self._heartbeat_wall_s = 0.0

    def keep_link(self) -> None:
        """What a ground station does between its messages: read what the vehicle sends (so that
        the socket's buffer never fills and loses an ACK) and send a HEARTBEAT each wall-clock
        second, so that the GCS failsafe (FS_GCS_TIMEOUT, 5 s of both clocks) stays quiet however
        long the examples take."""
        self.gcs.catch_up()
        now = time.monotonic()
        if now - self._heartbeat_wall_s >= 1.0:
            self.gcs.send_heartbeat()
            self._heartbeat_wall_s = now

    def take_off(self) -> None:
        g = self.gcs
        g.heartbeat()
        g.send_heartbeat()
        g.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        g.command_until_accepted(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == M.MAV_RESULT_ACCEPTED
        g.wait_altitude(above_m=9.5, timeout=60)

    def send(self, port_name: str, data: bytes) -> None:
        self.keep_link()
        self.raw.sendto(data, ("127.0.0.1", self.ports[port_name]))

    def frame(self, msg) -> bytes:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def still_flying(self) -> None:
        """Every process alive, the vehicle armed in GUIDED at 10 m, its clock advancing."""
        g = self.gcs
        assert self.stack.proc.poll() is None, self.stack.log()[-2000:]
        g.catch_up()  # the state now, not what queued while the test was sending
        g.send_heartbeat()
        t0 = g.wait(lambda m: m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1, 10, "ATTITUDE").time_boot_ms
        hb = g.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 10, "HEARTBEAT")
        assert hb.custom_mode == 4 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        pos = g.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 10, "GLOBAL_POSITION_INT")
        assert abs(pos.relative_alt / 1000.0 - 10.0) < 1.5, pos.relative_alt
        t1 = g.wait(lambda m: m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1, 10, "ATTITUDE").time_boot_ms
        assert t1 > t0

    def close(self) -> None:
        self.raw.close()
        self.gcs.close()
        self.stack.stop()


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    f = Flight(tmp_path_factory.mktemp("fuzz"))
    try:
        f.take_off()
        yield f
    finally:
        f.close()
        assert f.stack.ports_free()


def _frames_of_every_kind():
    """Valid frames of random message types, every field drawn from absurd or random values."""
    classes = sorted(M.mavlink_map.values(), key=lambda c: c.id)

    @st.composite
    def frames(draw):
        cls = draw(st.sampled_from(classes))
        args = []
        for i, name in enumerate(cls.fieldnames):
            ftype = cls.fieldtypes[i]  # in fieldnames order; array lengths are in wire order
            length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
            if ftype == "char":
                args.append(draw(st.binary(max_size=max(length, 1))))
                continue
            if ftype in ("float", "double"):
                values = st.one_of(ABSURD, st.floats(-1e6, 1e6))
            else:
                bits = int("".join(c for c in ftype if c.isdigit()) or 8)
                signed = not ftype.startswith("uint")
                values = st.integers(-2 ** (bits - 1), 2 ** (bits - 1) - 1) if signed else st.integers(0, 2 ** bits - 1)
            args.append([draw(values) for _ in range(length)] if length else draw(values))
        return cls(*args)
    return frames()


def _corrupt(frame: bytes, how: int, where: int) -> bytes:
    if how == 0:  # a flipped byte (the CRC fails, or the header lies)
        i = where % len(frame)
        return frame[:i] + bytes([frame[i] ^ 0x5A]) + frame[i + 1:]
    if how == 1:  # truncated
        return frame[:where % len(frame)]
    if how == 2:  # an unknown message id, CRC made up
        return frame[:7] + struct.pack("<I", 0xFFFFF0 + where % 15)[:3] + frame[10:]
    return frame + frame[: where % len(frame)]  # a frame and part of another


PORTS = st.sampled_from(["simulator", "estimator", "vehicle (internal)", "vehicle (ground stations)"])


@FUZZ
@given(port=PORTS, junk=st.binary(max_size=300))
def test_random_bytes_on_every_port(flight, port, junk):
    flight.send(port, junk)
    assert flight.stack.proc.poll() is None  # `run` exits as soon as any of its processes does


@FUZZ
@given(port=PORTS, msg=_frames_of_every_kind(), how=st.integers(0, 4), where=st.integers(0, 10_000))
def test_broken_and_absurd_frames_on_every_port(flight, port, msg, how, where):
    try:
        frame = flight.frame(msg)
    except (struct.error, OverflowError, TypeError, ValueError):  # pymavlink cannot pack it: send its junk
        frame = bytes(where % 251 for _ in range(40))
    flight.send(port, frame if how == 4 else _corrupt(frame, how, where))
    assert flight.stack.proc.poll() is None


@FUZZ
@given(command=st.sampled_from(COMMANDS), params=st.lists(IMPOSSIBLE, min_size=7, max_size=7))
def test_absurd_commands_are_refused(flight, command, params):
    flight.keep_link()
    ack = flight.gcs.command(command, *params, timeout=10)
    assert ack.result != M.MAV_RESULT_ACCEPTED, (command, params, flight.gcs.texts[-3:])


def test_the_flight_went_on_through_all_of_it(flight):
    """After the examples above (when run with them) and junk on every port (always, so that the
    test stands alone): every process up, armed in GUIDED at 10 m."""
    for port in flight.ports:
        flight.send(port, bytes(range(64)))
    flight.still_flying()


def test_a_flood_of_ten_thousand_messages_in_a_second(flight):
    hb = flight.frame(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    junk = bytes(range(256))
    give_up = time.monotonic() + 10.0  # a guard: a second here, longer on a loaded machine
    n = 0
    while n < 10_000 and time.monotonic() < give_up:
        flight.send("vehicle (ground stations)", hb if n % 2 else junk)
        n += 1
    assert n == 10_000
    flight.still_flying()
    assert flight.gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result \
        == M.MAV_RESULT_ACCEPTED


def test_missions_of_ten_thousand_items_and_absurd_coordinates_are_refused_or_stored_safely(flight):
    g = flight.gcs
    flight.keep_link()
    g.mav.mission_count_send(1, 1, 10_000, M.MAV_MISSION_TYPE_MISSION)
    first = g.wait(lambda m: m.get_type() in ("MISSION_ACK", "MISSION_REQUEST_INT"), 10, "an answer to 10,000")
    if first.get_type() == "MISSION_ACK":
        assert first.type != M.MAV_MISSION_ACCEPTED
    else:  # the vehicle takes it: a mission this long must upload and be stored, item by item
        pytest.fail("a 10,000-item mission was accepted for upload; the vehicle should say NO_SPACE")
    g.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    req = g.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 0, 10, "item 0 request")
    assert req.seq == 0
    g.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                int(59.28 * 1e7), int(18.1 * 1e7), 48.0, M.MAV_MISSION_TYPE_MISSION)
    g.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1, 10, "item 1 request")
    g.mav.mission_item_int_send(1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                                0, 2_000_000_000, -2_000_000_000, 1e30, M.MAV_MISSION_TYPE_MISSION)
    ack = g.wait(lambda m: m.get_type() == "MISSION_ACK", 10, "MISSION_ACK")
    assert ack.type != M.MAV_MISSION_ACCEPTED
    flight.still_flying()
