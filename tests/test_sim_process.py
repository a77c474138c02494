"""The simulator as a process on a real UDP socket: lockstep, determinism, rates, bad input, shutdown."""
import math
import signal
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import free_udp_port, port_is_free
from mavlink_bridge import wire


def client_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(10.0)
    return s


def command(mav, time_us, value):
    return wire.hil_actuator_controls(time_us, [value] * 4).pack(mav)


def knock(sock, address, payload, timeout_s=10.0) -> bytes:
    """Send payload until the process (which may still be starting) answers; return its first datagram."""
    deadline = time.monotonic() + timeout_s
    old = sock.gettimeout()
    sock.settimeout(0.2)
    try:
        while True:
            sock.sendto(payload, address)
            try:
                return sock.recvfrom(65535)[0]
            except socket.timeout:
                assert time.monotonic() < deadline, f"nothing answered on {address}"
    finally:
        sock.settimeout(old)


def fly_lockstep(processes, seed, seconds=3.0, extra=()):
    """Drive a lockstep simulator with a fixed command sequence; return every datagram received."""
    port = free_udp_port()
    proc = processes.start("-m", "sitl", "--port", str(port), "--seed", str(seed), "--duration", str(seconds),
                           "--quiet", *extra)
    sock = client_socket()
    mav = mavlink.MAVLink(None, 1, 1)
    parser = mavlink.MAVLink(None, 0, 0)
    sim = ("127.0.0.1", port)
    datagrams = []
    data = knock(sock, sim, command(mav, 0, 0.0))
    sock.settimeout(10.0)  # only a dead simulator is this slow: the run ends at its last tick
    while True:
        datagrams.append(data)
        imu = [m for m in parser.parse_buffer(data) or [] if m.get_type() == "HIGHRES_IMU"]
        if imu:
            k = imu[0].time_usec // 10_000
            sock.sendto(command(mav, imu[0].time_usec, 0.75 + 0.05 * math.sin(0.1 * k)), sim)
            if k == round(seconds * 100) - 1:
                break  # that was the last tick of the run
        try:
            data, _ = sock.recvfrom(65535)
        except socket.timeout:
            break
    proc.wait(timeout=10)
    sock.close()
    return datagrams, proc


def messages(datagrams):
    parser = mavlink.MAVLink(None, 0, 0)
    out = []
    for d in datagrams:
        out.extend(parser.parse_buffer(d) or [])
    return out


def test_two_lockstep_runs_with_one_seed_give_identical_bytes(processes):
    a, pa = fly_lockstep(processes, seed=11)
    b, pb = fly_lockstep(processes, seed=11)
    c, _ = fly_lockstep(processes, seed=12)
    assert pa.returncode == 0 and pb.returncode == 0
    assert len(a) >= 300
    assert a == b
    assert a != c


def test_rates_units_and_times_on_the_wire(processes):
    datagrams, proc = fly_lockstep(processes, seed=3, seconds=3.0)
    msgs = messages(datagrams)
    by_type = {}
    for m in msgs:
        by_type.setdefault(m.get_type(), []).append(m)
    # 3 s of flight: ticks 0..299 are published, each before its command
    assert [m.time_usec for m in by_type["HIGHRES_IMU"]] == [k * 10_000 for k in range(300)]
    assert [m.time_boot_ms for m in by_type["SCALED_PRESSURE"]] == [k * 100 for k in range(30)]
    assert [m.time_usec for m in by_type["GPS_RAW_INT"]] == [k * 100_000 for k in range(30)]
    assert [m.time_usec for m in by_type["HIL_STATE_QUATERNION"]] == [k * 100_000 for k in range(30)]
    assert len(by_type["HEARTBEAT"]) == 3  # t = 0, 1, 2 s of sim time
    imu0 = by_type["HIGHRES_IMU"][0]
    assert imu0.fields_updated == wire.IMU_FIELDS
    assert imu0.zacc == pytest.approx(-9.82, abs=0.1)  # m/s^2, at rest on the ground
    assert 0.4 < imu0.zmag < 0.6  # gauss: 49.7 uT down
    gps0 = by_type["GPS_RAW_INT"][0]
    assert abs(gps0.lat - 592816353) < 1000 and gps0.fix_type == 3  # degE7 (1.1 cm): within 11 m
    assert gps0.alt == pytest.approx(48_000, abs=15_000)  # mm
    assert by_type["SCALED_PRESSURE"][0].press_abs == pytest.approx(1010.0, abs=0.5)  # hPa
    for m in msgs:
        if m.get_type() != "HIL_ACTUATOR_CONTROLS":
            assert m.get_srcSystem() == 1 and m.get_srcComponent() == mavlink.MAV_COMP_ID_USER1
    # each datagram but the first starts with the command frame that drove the tick before it
    parser = mavlink.MAVLink(None, 0, 0)
    for k, d in enumerate(datagrams[1:], start=1):
        first = parser.parse_buffer(d)[0]
        assert first.get_type() == "HIL_ACTUATOR_CONTROLS" and first.time_usec == (k - 1) * 10_000
        # tick 0 was driven by the knock (0.0); later ticks by the replies to each HIGHRES_IMU
        want = 0.0 if k == 1 else 0.75 + 0.05 * math.sin(0.1 * (k - 1))
        assert first.controls[0] == pytest.approx(want, abs=1e-6)
    hb = by_type["HEARTBEAT"][0]
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    # the commands made it climb: truth altitude rises
    truth = by_type["HIL_STATE_QUATERNION"]
    assert truth[-1].alt > truth[0].alt + 1000


def test_bad_input_is_counted_and_the_run_goes_on(processes):
    port = free_udp_port()
    proc = processes.start("-m", "sitl", "--port", str(port), "--seed", "1", "--duration", "1.0")
    sock = client_socket()
    sim = ("127.0.0.1", port)
    mav = mavlink.MAVLink(None, 1, 1)
    good = command(mav, 0, 0.0)
    bad_crc = bytearray(command(mav, 0, 0.0))
    bad_crc[-1] ^= 0xFF
    nan_cmd = wire.hil_actuator_controls(0, [math.nan, math.inf, 5.0, -1.0]).pack(mav)
    first = knock(sock, sim, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
    for junk in (b"\x00\x01garbage", bytes(bad_crc), good[:10], b"\xfd" + bytes(300), nan_cmd):
        sock.sendto(junk, sim)
    parser = mavlink.MAVLink(None, 0, 0)
    seen = 1 if any(m.get_type() == "HIGHRES_IMU" for m in parser.parse_buffer(first) or []) else 0
    while proc.poll() is None:
        try:
            data, _ = sock.recvfrom(65535)
        except socket.timeout:
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HIGHRES_IMU":
                seen += 1
                # every tick also gets junk and a NaN command; the run must go on regardless
                sock.sendto(b"\xfe\x05junk", sim)
                sock.sendto(wire.hil_actuator_controls(m.time_usec, [math.nan, 0.5, 2.0, 0.5]).pack(mav), sim)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert seen == 100
    summary = err.strip().splitlines()[-1]
    assert "DURATION_REACHED after 1.00 s" in summary
    assert "malformed frames" in summary and " 0 malformed" not in summary
    assert "NaN/inf" in summary and " 0 NaN/inf" not in summary
    assert " 0 out-of-range" not in summary


@pytest.mark.realtime
@pytest.mark.parametrize("sig, clock", [(signal.SIGINT, "--speed=1"), (signal.SIGTERM, "--speed=1"),
                                        (signal.SIGINT, "--lockstep"), (signal.SIGTERM, "--lockstep")])
def test_signal_stops_cleanly_and_frees_the_port(processes, sig, clock):
    port = free_udp_port()
    proc = processes.start("-m", "sitl", "--port", str(port), clock)
    sock = client_socket()
    knock(sock, ("127.0.0.1", port), command(mavlink.MAVLink(None, 1, 1), 0, 0.0))
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=5)
    assert proc.returncode == 0, err
    assert "STOPPED" in err and "Traceback" not in err
    assert port_is_free(port)
    sock.close()


@pytest.mark.parametrize("args, words", [
    (("--set", "gnss.horizontal_noise_m=-2"), "gnss.horizontal_noise_m must be finite and >= 0, got -2.0"),
    (("--port", "70000"), "port must be in 0..65535, got 70000"),
    (("--imu-rate", "0"), "imu rate must be a positive number of Hz, got 0.0"),
    (("--seed", "-1"), "seed must be >= 0, got -1"),
    (("--wind", "1,2"), "--wind must be 3 comma-separated numbers"),
])
def test_bad_arguments_get_one_clear_line(processes, args, words):
    proc = processes.start("-m", "sitl", *args)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 2
    assert words in err
    assert "Traceback" not in err


def test_future_commands_and_chatter_cannot_stall_lockstep(processes):
    port = free_udp_port()
    proc = processes.start("-m", "sitl", "--port", str(port), "--duration", "0.5", "--lockstep-timeout", "0.2")
    sock = client_socket()
    sim = ("127.0.0.1", port)
    mav = mavlink.MAVLink(None, 1, 1)
    knock(sock, sim, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
    for k in range(2000):  # far-future commands: must not fill a queue that real ones then miss
        sock.sendto(command(mav, 10**9 + k * 10_000, 0.5), sim)
    parser = mavlink.MAVLink(None, 0, 0)
    sock.settimeout(0.05)
    answered = set()
    deadline = time.monotonic() + 20
    while proc.poll() is None and time.monotonic() < deadline:
        sock.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav), sim)  # chatter
        try:
            data, _ = sock.recvfrom(65535)
        except socket.timeout:
            continue
        for m in parser.parse_buffer(data) or []:
            # answer each tick once, and drop every 7th tick's first copy: only a resend recovers it
            if m.get_type() == "HIGHRES_IMU" and m.time_usec not in answered:
                k = m.time_usec // 10_000
                if k % 7 == 3 and ("lost", k) not in answered:
                    answered.add(("lost", k))
                    continue
                answered.add(m.time_usec)
                sock.sendto(command(mav, m.time_usec, 0.5), sim)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "DURATION_REACHED after 0.50 s" in err
    assert "2000 dropped" in err
