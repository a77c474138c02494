"""MAVLink 2 message signing on the ground-station link (`quadsitl vehicle --signing-key`).

Socket-free first: `GcsSigning` and `VehicleFace.handle_gcs` with real pymavlink frames, packed
and parsed as they travel (signed, unsigned, wrongly signed, replayed, MAVLink 1, mangled
signature blocks). Then over real UDP: the simulator, the estimator and `quadsitl vehicle
--signing-key-file` as three processes, a signed pymavlink client that flies, and an unsigned
and a wrongly signed client whose ARM is ignored. `quadsitl run --signing-key` last.

Without a key nothing changes: every other vehicle test flies unsigned clients against an
unsigned vehicle (e.g. tests/test_vehicle_process.py::test_commands_over_the_wire).
"""
from __future__ import annotations

import argparse
import hashlib
import os
import random
import signal
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import REPO, free_udp_port
from mavlink_bridge.signing import GcsSigning, signing_key, signing_timestamp
from mavlink_bridge.vehicle import VehicleFace
from vehicle_client import Gcs, RunStack

M = mavlink
PASSPHRASE = "quadsitl test passphrase"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
WRONG_KEY = hashlib.sha256(b"not the passphrase").digest()
GUIDED, LAND = 4, 9
NOW = 1_750_000_000.0  # a fixed unix time for the socket-free tests


# ---- without sockets ----------------------------------------------------------------------------
class Client:
    """A ground station's MAVLink (255/190), optionally signing, and a key-less parser as the
    vehicle's link has (the vehicle checks signatures itself, on msg.get_msgbuf())."""

    def __init__(self, key: bytes | None = None, unix_s: float = NOW, link_id: int = 1, sysid: int = 255):
        self.mav = M.MAVLink(None, sysid, 190)
        if key is not None:
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, signing_timestamp(unix_s)
        self.parser = M.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True

    def pack(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return data

    def parse(self, data: bytes):
        msgs = [m for m in (self.parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return msgs[0] if msgs else None

    def frame(self, msg):
        return self.parse(self.pack(msg))


def _arm():
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def _speed():
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 3.0, -1, 0, 0, 0, 0)


@pytest.fixture
def clock():
    t = [NOW]
    return t


@pytest.fixture
def signed_face(clock):
    return VehicleFace(signing=GcsSigning(KEY, clock=lambda: clock[0]))


def _texts(replies):
    return [m.text for m in replies if m.get_type() == "STATUSTEXT"]


def _acks(replies):
    return [m for m in replies if m.get_type() == "COMMAND_ACK"]


def test_the_key_is_a_passphrase_hashed_as_mavproxy_does_or_64_hex_digits():
    assert signing_key(PASSPHRASE) == KEY == hashlib.sha256(PASSPHRASE.encode("ascii")).digest()
    assert signing_key(KEY.hex()) == KEY and signing_key(KEY.hex().upper() + "\n") == KEY
    assert signing_key("z" * 64) == hashlib.sha256(b"z" * 64).digest()  # not hex: a passphrase
    with pytest.raises(ValueError):
        signing_key("  ")
    with pytest.raises(ValueError):
        GcsSigning(b"short")


def test_the_cli_reads_the_key_or_its_file(tmp_path):
    from mavlink_bridge.vehicle_main import build_parser, signing_from
    p = build_parser()
    assert signing_from(p.parse_args([])) is None
    assert signing_from(argparse.Namespace(params=None)) is None  # make_face's callers without the options
    assert signing_from(p.parse_args(["--signing-key", PASSPHRASE])).key == KEY
    f = tmp_path / "key"
    f.write_text(KEY.hex() + "\nignored\n")
    assert signing_from(p.parse_args(["--signing-key-file", str(f)])).key == KEY
    f.write_text("\n")
    with pytest.raises(ValueError, match="no key"):
        signing_from(p.parse_args(["--signing-key-file", str(f)]))
    with pytest.raises(SystemExit):
        p.parse_args(["--signing-key", "a", "--signing-key-file", str(f)])


def test_signed_commands_are_obeyed_unsigned_and_wrongly_signed_ones_ignored_and_said(signed_face):
    face = signed_face
    ok = face.handle_gcs(Client(KEY).frame(_speed()), 0, 10.0)
    assert [(a.command, a.result) for a in _acks(ok)] == [(M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_RESULT_ACCEPTED)]

    unsigned = face.handle_gcs(Client().frame(_arm()), 0, 10.0)
    assert _acks(unsigned) == [] and _texts(unsigned) == ["unsigned COMMAND_LONG ignored: signing is on"]
    wrong = face.handle_gcs(Client(WRONG_KEY).frame(_arm()), 0, 10.0)
    assert _acks(wrong) == [] and _texts(wrong) == []  # said less than 0.1 s after the last one
    wrong = face.handle_gcs(Client(WRONG_KEY).frame(_arm()), 0, 10.2)
    assert _acks(wrong) == [] and _texts(wrong) == ["badly signed COMMAND_LONG ignored: signing is on"]
    assert not face.autopilot.armed and face.counts["commands"] == 1

    # Once a second per message and reason: a flood is said once.
    c = Client()
    assert face.handle_gcs(c.frame(_arm()), 0, 10.5) == []
    again = face.handle_gcs(c.frame(_arm()), 0, 11.1)
    assert _texts(again) == ["unsigned COMMAND_LONG ignored: signing is on"]
    assert face.signing.rejected == {"unsigned": 3, "badly signed": 2} and face.signing.accepted == 1


@pytest.mark.parametrize("msg", [
    M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED),
    M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1, 0, 0, 0, 0, 0, 0),
    M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DF8, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0),
    M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 0x0DF8, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0, 0),
    M.MAVLink_mission_count_message(1, 1, 3, 0),
    M.MAVLink_mission_clear_all_message(1, 1, 0),
    M.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 300.0, M.MAV_PARAM_TYPE_REAL32),
    M.MAVLink_param_request_list_message(1, 1),
    M.MAVLink_manual_control_message(1, 0, 0, 800, 0, 0),
    M.MAVLink_rc_channels_override_message(1, 1, 1500, 1500, 1800, 1500, 0, 0, 0, 0),
    M.MAVLink_timesync_message(5, 1_000_000),  # an answer to the vehicle's sync request
    M.MAVLink_request_data_stream_message(1, 1, 0, 0, 0),
], ids=lambda m: m.get_type())
def test_every_kind_of_order_needs_a_signature(signed_face, msg):
    face = signed_face
    before = (face.store.get("WPNAV_SPEED"), face.mission.items, face.mission.upload_in_progress,
              face.autopilot.mode, dict(face.intervals_us))
    replies = face.handle_gcs(Client().frame(msg), 0, 10.0)
    text = f"unsigned {msg.get_type()} ignored"
    assert [m.get_type() for m in replies] == ["STATUSTEXT"]
    assert _texts(replies) == [text + ": signing is on" if len(text) <= 35 else text]
    assert len(replies[0].text) <= 50
    after = (face.store.get("WPNAV_SPEED"), face.mission.items, face.mission.upload_in_progress,
             face.autopilot.mode, dict(face.intervals_us))
    assert after == before and face.sync_replies == set() and not face.autopilot.armed
    assert face.autopilot.gcs_heard is None  # nor does it count as a ground station being there
    # The same message signed is taken (whatever the vehicle then makes of it).
    signed = face.handle_gcs(Client(KEY).frame(msg), 0, 10.0)
    assert not any("ignored" in t for t in _texts(signed)) and face.signing.accepted == 1


def test_unsigned_heartbeat_and_radio_status_are_dropped_quietly_and_do_not_feed_the_gcs_failsafe(signed_face):
    face = signed_face
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    assert face.autopilot.gcs_heard is None
    assert face.handle_gcs(Client().frame(hb), 5, 10.0) == []
    assert face.handle_gcs(Client().frame(M.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7)), 5, 10.0) == []
    assert face.autopilot.gcs_heard is None
    assert face.handle_gcs(Client(KEY).frame(hb), 5, 10.0) == []
    assert face.autopilot.gcs_heard == (5, 10.0)  # a signed one does


def test_replays_and_stale_streams_are_refused_a_client_started_later_is_not(signed_face, clock):
    face = signed_face
    c = Client(KEY)
    data = c.pack(_speed())
    assert _acks(face.handle_gcs(c.parse(data), 0, 10.0))
    replay = face.handle_gcs(c.parse(data), 0, 12.0)  # the same bytes again: an old timestamp
    assert _acks(replay) == [] and _texts(replay) == ["replayed COMMAND_LONG ignored: signing is on"]
    assert _acks(face.handle_gcs(c.frame(_arm()), 0, 12.0))  # its next frame is fine

    # A new stream (another link id) from two minutes ago is an old recording; one from a client
    # started long after the vehicle (its clock ahead of the vehicle's start) is a new client.
    old = Client(KEY, unix_s=NOW - 120, link_id=7)
    assert _texts(face.handle_gcs(old.frame(_speed()), 0, 14.0)) == ["replayed COMMAND_LONG ignored: signing is on"]
    clock[0] = NOW + 3600
    late = Client(KEY, unix_s=NOW + 3600, link_id=8)
    assert _acks(face.handle_gcs(late.frame(_speed()), 0, 16.0))
    # Forged frames with a timestamp far in the future do not move the stream's clock.
    forged = Client(WRONG_KEY, unix_s=NOW + 10 ** 7, link_id=8)
    assert _acks(face.handle_gcs(forged.frame(_speed()), 0, 18.0)) == []
    assert _acks(face.handle_gcs(late.frame(_arm()), 0, 18.0))


def test_mavlink1_messages_without_frames_and_mangled_signatures_are_refused_never_raised(signed_face):
    face = signed_face
    c1 = Client()
    c1.mav.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = c1.parse(_arm().pack(c1.mav, force_mavlink1=True))
    assert v1 is not None and v1.get_msgbuf()[0] == 0xFE
    assert _texts(face.handle_gcs(v1, 0, 10.0)) == ["MAVLink 1 COMMAND_LONG ignored: signing is on"]
    assert _texts(face.handle_gcs(_arm(), 0, 12.0)) == ["unsigned COMMAND_LONG ignored: signing is on"]  # no frame

    rng = random.Random(6)
    good = Client(KEY)
    parsed = 0
    for i in range(300):
        data = bytearray(good.pack(_arm()))
        for _ in range(rng.randint(1, 4)):  # the CRC does not cover the signature block: these all parse
            data[len(data) - 1 - rng.randrange(13)] = rng.randrange(256)
        if rng.random() < 0.2:
            data[2] |= rng.choice((0x02, 0x80))  # unknown incompat flags: pymavlink drops the frame
        msg = good.parse(bytes(data))
        if msg is None:
            continue
        parsed += 1
        replies = face.handle_gcs(msg, 0, 20.0 + i)
        assert _acks(replies) == [], data.hex()
    assert parsed > 200 and not face.autopilot.armed


def test_the_vehicles_frames_are_signed_with_timestamps_that_keep_up_with_wall_time(clock):
    signing = GcsSigning(KEY, clock=lambda: clock[0])
    face = VehicleFace(signing=signing)
    link = M.MAVLink(None, 1, 1)
    signing.attach(link)
    client = Client(KEY)
    client.parser.signing.secret_key = KEY  # the ground station verifies what it reads
    hb = client.parse(face.heartbeat().pack(link))
    assert hb is not None and hb.get_signed() and hb.get_msgbuf()[2] & 1
    clock[0] = NOW + 600  # ten minutes with few frames: the next heartbeat is stamped at wall time
    data = face.heartbeat().pack(link)
    stamp = int.from_bytes(data[-12:-6], "little")
    assert stamp >= signing_timestamp(NOW + 600)
    late_client = Client(KEY, unix_s=NOW + 600)
    late_client.parser.signing.secret_key = KEY
    assert late_client.parse(data).get_signed()  # a client started now takes it as a new stream
    assert Client(WRONG_KEY).parse(data) is not None  # a key-less or wrong parser still reads it


def test_without_a_key_nothing_changes():
    face = VehicleFace()
    assert face.signing is None
    replies = face.handle_gcs(Client().frame(_speed()), 0, 10.0)
    assert [a.result for a in _acks(replies)] == [M.MAV_RESULT_ACCEPTED]
    out = face.heartbeat().pack(M.MAVLink(None, 1, 1))
    assert not out[2] & 1


# ---- over UDP -----------------------------------------------------------------------------------
class SignedStack:
    """The simulator, the estimator and `quadsitl vehicle --lockstep VEHICLE_ARGS` as three child
    processes on free ports (tests/vehicle_client.py's ProcessStack with vehicle options)."""

    def __init__(self, tmp_path, *vehicle_args: str, seed: int = 1) -> None:
        self.gcs_port, self.vehicle_port = free_udp_port(), free_udp_port()
        sim_port, est_port, veh_port = free_udp_port(), free_udp_port(), free_udp_port()
        sim = f"127.0.0.1:{sim_port}"
        self.tmp_path = tmp_path
        self.procs: list[tuple[subprocess.Popen, object]] = []
        self._start("sim", "-m", "sitl", "--port", str(sim_port), "--seed", str(seed), "--lockstep", "--wait-for", "2")
        self._start("estimator", "-m", "estimator", "--estimator", "ins", "--port", str(est_port), "--sim", sim,
                    "--vehicle", f"127.0.0.1:{veh_port}")  # as quadsitl run does
        self._start("vehicle", "-m", "quadsitl", "vehicle", "--lockstep", "--port", str(veh_port), "--sim", sim,
                    "--estimator", f"127.0.0.1:{est_port}", "--gcs-port", str(self.vehicle_port),
                    "--out", f"127.0.0.1:{self.gcs_port}", *vehicle_args)

    def _start(self, name, *args):
        log = open(self.tmp_path / f"{name}.log", "w")
        self.procs.append((subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=log, stderr=subprocess.STDOUT),
                           log))

    def log(self, name: str = "vehicle") -> str:
        return (self.tmp_path / f"{name}.log").read_text()

    def stop(self) -> None:
        for proc, _ in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc, log in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()


def _mavlink2() -> None:
    """pymavlink's connections start in MAVLink 1 unless MAVLINK20 is set, and switch on the first
    MAVLink 2 frame they read by replacing their MAVLink object, signing set-up and all (the
    switch sets MAVLINK20 for the whole process too). Signing is MAVLink 2 only: start there."""
    os.environ["MAVLINK20"] = "1"


def _client(port: int, key: bytes | None = None, sysid: int = 254, read_anything: bool = False):
    """A ground station that sends to the vehicle's port and reads its replies (udpout)."""
    _mavlink2()
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=190,
                                      dialect="ardupilotmega")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, link_id=3,
                           allow_unsigned_callback=(lambda mav, mid: True) if read_anything else None)
    return conn


def _watch(conn, seconds: float, texts: list, acks: list, frames: list | None = None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is None or m.get_type() == "BAD_DATA":
            continue
        if frames is not None:
            frames.append(m)
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_type() == "COMMAND_ACK":
            acks.append(m)


@pytest.fixture(scope="module")
def signed_stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("signed")
    key_file = tmp / "signing.key"
    key_file.write_text(PASSPHRASE + "\n")
    stack = SignedStack(tmp, "--signing-key-file", str(key_file))
    try:
        yield stack
    finally:
        stack.stop()


def _signed_gcs(stack) -> Gcs:
    _mavlink2()
    gcs = Gcs(stack.gcs_port)
    assert gcs.mav is gcs.conn.mav and gcs.conn.mavlink20()
    gcs.conn.setup_signing(KEY, sign_outgoing=True, link_id=1)  # and rejects unsigned frames it reads
    return gcs


def test_over_udp_unsigned_and_wrongly_signed_arm_get_no_ack_and_the_vehicle_says_why(signed_stack):
    gcs = _signed_gcs(signed_stack)
    clients = []
    try:
        gcs.heartbeat()
        gcs.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        gcs.wait(lambda m: m.get_type() == "SYS_STATUS"
                 and m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 60, "pre-arm checks passed")
        unsigned = _client(signed_stack.vehicle_port)
        wrong = _client(signed_stack.vehicle_port, WRONG_KEY, sysid=253, read_anything=True)
        clients += [unsigned, wrong]
        for conn, reason in ((unsigned, "unsigned"), (wrong, "badly signed")):
            texts, acks, frames = [], [], []
            for _ in range(3):
                conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                _watch(conn, 0.7, texts, acks, frames)
            assert acks == [], (reason, acks)
            assert f"{reason} COMMAND_LONG ignored: signing is on" in texts, (reason, texts)
            assert frames and all(f.get_header().incompat_flags & 1 for f in frames)  # signed telemetry, still read
        # A signature block of random bytes: ignored, nothing crashes, the vehicle goes on.
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            mav = M.MAVLink(None, 252, 190)
            mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
            mav.signing.timestamp = signing_timestamp()
            data = bytearray(_arm().pack(mav))
            data[-13:] = random.Random(1).randbytes(13)
            for _ in range(20):
                raw.sendto(bytes(data), ("127.0.0.1", signed_stack.vehicle_port))
        finally:
            raw.close()
        hb = gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 10, "HEARTBEAT")
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.get_signed()
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # the signed client is obeyed (disarm: accepted)
        assert ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        for c in clients:
            c.close()
        gcs.close()
    log = signed_stack.log()
    assert "unsigned COMMAND_LONG ignored" in log and "badly signed COMMAND_LONG ignored" in log
    assert "Traceback" not in log


def test_over_udp_a_signed_client_arms_takes_off_in_guided_and_lands(signed_stack):
    gcs = _signed_gcs(signed_stack)
    try:
        hb = gcs.heartbeat()
        assert hb.get_signed() and hb.get_link_id() == 0
        gcs.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        gcs.command_until_accepted(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_altitude(above_m=4.5, timeout=60)
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_mode(LAND, 10)
        gcs.wait_armed(False, timeout=120)
        s = gcs.conn.mav.signing
        assert s.goodsig_count > 100 and s.badsig_count == 0 and s.reject_count == 0  # every frame signed
    finally:
        gcs.close()
    assert "Traceback" not in signed_stack.log()


def test_quadsitl_run_passes_the_signing_key_to_the_vehicle(tmp_path):
    stack = RunStack(tmp_path, "--signing-key", PASSPHRASE)
    _mavlink2()
    gcs = Gcs(stack.gcs_port)  # no key: reads anything
    unsigned = None
    try:
        hb = gcs.heartbeat(timeout=30)
        assert hb.get_header().incompat_flags & 1, "the vehicle under quadsitl run does not sign"
        unsigned = _client(stack.vehicle_port)
        texts, acks = [], []
        for _ in range(3):
            unsigned.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            _watch(unsigned, 0.7, texts, acks)
        assert acks == [] and "unsigned COMMAND_LONG ignored: signing is on" in texts
    finally:
        if unsigned is not None:
            unsigned.close()
        gcs.close()
        stack.stop()
    assert stack.ports_free()
