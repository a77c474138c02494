"""The messaging floor of the three-process lockstep: what `quadsitl fly` over UDP could reach if the
simulator, the estimator and the vehicle did nothing but exchange their messages.

  python bench/floor.py [--seconds 200] [--runs 3]

Three processes on 127.0.0.1 exchange the stack's datagrams with its timing (one-tick delay:
the vehicle's command for tick k+1 follows its decision of tick k; the simulator flies tick k
once the command stamped t_k is in), with no physics, filter or autopilot:

  simulator -> estimator, vehicle   HIGHRES_IMU every tick, SCALED_PRESSURE, GPS_RAW_INT and the
                                    truth at 10 Hz, a heartbeat at 1 Hz, the forwarded command
  estimator -> vehicle              LOCAL_POSITION_NED + ATTITUDE every tick; ODOMETRY and
                                    ESTIMATOR_STATUS at 10 Hz
  vehicle -> simulator              HIL_ACTUATOR_CONTROLS for the next tick

Two floors, each in the same run:
- codecs: every message framed and parsed by the project's codec (mavlink_bridge.codec) as the
  nodes do, from the same wire constructors (mavlink_bridge.wire);
- pre-encoded: the bytes made once, before the clock starts; each process only reads its
  datagrams, picks the tick out of them and sends (the wake-ups and syscalls alone).
The vehicle also sends the ground station nothing here; `bench/bench_fly.py` measures the stack.

  python bench/floor.py --in-process [--seconds 200] [--runs 3]

The in-process floor: the same datagrams made, parsed and recorded (into the `TlogBuffer` that
`quadsitl fly --in-process` records into, split at the end) by the same codecs, tick by tick in
one process, with no sockets: what the in-process path's messaging costs before any node works.
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import struct
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

TICK_US = 10_000
_STAMP = struct.Struct("<Q")  # the tick's time, first in each pre-encoded datagram (and in the command)


def _hello(sock: socket.socket, sim: tuple) -> bytes:
    """Say hello to the simulator until its first datagram comes (it may not be listening yet)."""
    sock.settimeout(0.2)
    while True:
        sock.sendto(b"hello", sim)
        try:
            data, _ = sock.recvfrom(65536)
        except socket.timeout:
            continue
        sock.settimeout(None)
        return data


def _sock(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return s


# ---- the messages, made by the project's own constructors and codec ------------------------------
def sim_datagram(codec, k: int, command: bytes) -> bytes:
    from pymavlink.dialects.v20 import ardupilotmega as M
    from mavlink_bridge import wire
    from quadmodel.samples import BaroSample, GnssSample, ImuSample
    t = k * TICK_US
    parts = [command, codec.pack(wire.highres_imu(ImuSample(t, (0.01, -0.02, 0.03), (0.1, 0.2, -9.8),
                                                            (1.5e-5, 1.6e-6, 4.9e-5), 298.15)))]
    if k % 10 == 0:
        parts.append(codec.pack(wire.scaled_pressure(BaroSample(t, 101000.0 + k % 7, 288.0))))
        parts.append(codec.pack(wire.gps_raw_int(GnssSample(t, 59.35, 18.07, 30.0 + 0.01 * (k % 5), (0.1, 0.2, float("nan")),
                                                            3, 12, 2.0, 3.0, 0.1, 1.0, 1.5))))
        parts.append(codec.pack(wire.hil_state_quaternion(t, [0.01, 0.02, 0.3] + [0.0] * 6 + [1.0, 2.0, -10.0],
                                                          (0.1, 0.2, 0.0), (0.0, 0.0, -9.8), 59.35, 18.07, 40.0)))
    if k % 100 == 0:
        parts.append(codec.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)))
    return b"".join(parts)


def estimator_datagram(codec, k: int) -> bytes:
    from mavlink_bridge import codec as C
    from mavlink_bridge import wire
    t = k * TICK_US
    data = C.pack_position_attitude(codec.mav, t, [1.0, 2.0, -10.0, 0.1, 0.2, 0.0, 0.01, 0.02, 0.3,
                                                   1.0, 0.0, 0.0, 0.0, 0.001, 0.002, 0.003])
    if k % 10 == 0:
        cov = [[0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.09]]
        data += codec.pack(wire.odometry(t, (1, 2, -10), (1, 0, 0, 0), (0.1, 0.2, 0), (0, 0, 0), cov, cov, cov))
        data += codec.pack(wire.estimator_status(t, 0x3FF, 0.1, 0.2, 0.3, 0.4, 0.2, 0.3))
    return data


# ---- the three roles ---------------------------------------------------------------------------------
def run_sim(port: int, peers, ticks: int, mode: str) -> None:
    from mavlink_bridge.codec import Codec
    from pymavlink.dialects.v20 import ardupilotmega as M
    sock = _sock(port)
    codec = Codec(1, 25, fast_types=(M.MAVLink_hil_actuator_controls_message,))
    pre = [sim_datagram(Codec(1, 25), k, b"") for k in range(100)] if mode == "pre" else None
    pending = {}
    heard = set()
    while len(heard) < len(peers):  # both peers say hello first (again and again until answered)
        _, addr = sock.recvfrom(65536)
        heard.add(addr)
    start = time.perf_counter()
    last_command = b""
    for k in range(ticks):
        if pre is not None:
            data = _STAMP.pack(k * TICK_US) + pre[k % 100]
        else:
            data = sim_datagram(codec, k, last_command)
        for p in peers:
            sock.sendto(data, p)
        while k * TICK_US not in pending:  # lockstep: tick k is flown with the command stamped t_k
            got, _ = sock.recvfrom(65536)
            if got == b"hello":  # a late one
                continue
            if pre is not None:
                pending[_STAMP.unpack_from(got)[0]] = got
            else:
                for m in codec.parse(got):
                    pending[m.time_usec] = bytes(m.get_msgbuf())
        last_command = pending.pop(k * TICK_US)
    wall = time.perf_counter() - start
    print(f"{ticks * TICK_US * 1e-6 / wall:.2f}", flush=True)
    for p in peers:
        sock.sendto(b"", p)  # the end


def run_estimator(port: int, sim: tuple, vehicle: tuple, mode: str) -> None:
    from mavlink_bridge.codec import Codec
    from runtime.estimator_node import HSQ_ID, SENSOR_MESSAGES
    sock = _sock(port)
    parser = Codec(1, 26, fast_types=SENSOR_MESSAGES, skip_ids=frozenset({HSQ_ID}))
    out = Codec(1, 26)
    pre = [estimator_datagram(Codec(1, 26), k) for k in range(100)] if mode == "pre" else None
    data = _hello(sock, sim)
    while True:
        if not data:
            return
        if pre is not None:
            t = _STAMP.unpack_from(data)[0]
            sock.sendto(_STAMP.pack(t) + pre[(t // TICK_US) % 100], vehicle)
            data, _ = sock.recvfrom(65536)
            continue
        t = next(m.time_usec for m in parser.parse(data) if m.get_type() == "HIGHRES_IMU")
        sock.sendto(estimator_datagram(out, t // TICK_US), vehicle)
        data, _ = sock.recvfrom(65536)


def run_vehicle(port: int, sim: tuple, mode: str) -> None:
    from mavlink_bridge.codec import Codec, pack_hil_actuator_controls
    from runtime.vehicle_node import INTERNAL_MESSAGES, INTERNAL_SKIP
    sock = _sock(port)
    parser = Codec(1, 1, fast_types=INTERNAL_MESSAGES, skip_ids=INTERNAL_SKIP)
    mav = Codec(1, 1).mav
    seen: dict[int, int] = {}
    decided = -1

    def command(t_us: int) -> bytes:
        if mode == "pre":
            return _STAMP.pack(t_us)
        return pack_hil_actuator_controls(mav, t_us, (0.5, 0.5, 0.5, 0.5), True)

    first = True
    data = _hello(sock, sim)
    while True:
        if not first:
            data, _ = sock.recvfrom(65536)
        if not data:
            return
        if first:  # the command for the first tick it sees, at once (the one-tick delay's start)
            first = False
            sock.sendto(command(0), sim)
        if mode == "pre":
            t = _STAMP.unpack_from(data)[0]
        else:
            msgs = parser.parse(data)
            t = next((m.time_usec for m in msgs if m.get_type() == "HIGHRES_IMU"), None)
            if t is None:
                t = next(m.time_boot_ms * 1000 for m in msgs if m.get_type() == "LOCAL_POSITION_NED")
        seen[t] = seen.get(t, 0) + 1
        if seen[t] == 2 and t > decided:  # the sensors and the estimate of tick k: decide it
            del seen[t]
            decided = t
            sock.sendto(command(t + TICK_US), sim)


def in_process_floor(seconds: float, record: bool = True) -> tuple[float, float]:
    """The in-process messaging floor: (realtime factor, us a tick). The parsers are the nodes'
    (the estimator's sensor types, the vehicle's internal types, the simulator's command)."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    from mavlink_bridge.codec import Codec, pack_hil_actuator_controls
    from mavlink_bridge.tlog import TlogBuffer
    from runtime.estimator_node import HSQ_ID, SENSOR_MESSAGES
    from runtime.vehicle_node import INTERNAL_MESSAGES, INTERNAL_SKIP
    sim_codec = Codec(1, 25, fast_types=(M.MAVLink_hil_actuator_controls_message,))
    est_in = Codec(1, 26, fast_types=SENSOR_MESSAGES, skip_ids=frozenset({HSQ_ID}))
    est_out = Codec(1, 26)
    veh = Codec(1, 1, fast_types=INTERNAL_MESSAGES, skip_ids=INTERNAL_SKIP)
    ticks = int(seconds * 100)
    recorder = TlogBuffer() if record else None
    if recorder is not None:  # its kernels loaded (numba's start, the first time) before the clock starts
        warm = TlogBuffer()
        warm.write_datagram(sim_datagram(Codec(1, 25), 0, b""), 0)
        warm.getvalue()
    command = pack_hil_actuator_controls(veh.mav, 0, (0.5, 0.5, 0.5, 0.5), True)
    start = time.perf_counter()
    for k in range(ticks):
        d_sim = sim_datagram(sim_codec, k, command)
        t = next(m.time_usec for m in est_in.parse(d_sim) if m.get_msgId() == M.MAVLINK_MSG_ID_HIGHRES_IMU)
        d_est = estimator_datagram(est_out, t // TICK_US)
        if recorder is not None:
            recorder.write_datagram(d_sim)
            recorder.write_datagram(d_est)
        veh.parse(d_sim)
        veh.parse(d_est)
        command = pack_hil_actuator_controls(veh.mav, t + TICK_US, (0.5, 0.5, 0.5, 0.5), True)
        sim_codec.parse(command)
    if recorder is not None:
        recorder.getvalue()  # the split at the end, as the flight's
    wall = time.perf_counter() - start
    return ticks * TICK_US * 1e-6 / wall, wall / ticks * 1e6


def _free_ports(n: int) -> list[int]:
    socks = [_sock() for _ in range(n)]
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def floor(seconds: float, mode: str) -> float:
    sim_port, est_port, veh_port = _free_ports(3)
    me = os.path.abspath(__file__)
    ticks = int(seconds * 100)
    est = subprocess.Popen([sys.executable, me, "--role", "estimator", "--ports", f"{sim_port},{est_port},{veh_port}",
                            "--mode", mode], cwd=ROOT)
    veh = subprocess.Popen([sys.executable, me, "--role", "vehicle", "--ports", f"{sim_port},{est_port},{veh_port}",
                            "--mode", mode], cwd=ROOT)
    sim = subprocess.run([sys.executable, me, "--role", "sim", "--ports", f"{sim_port},{est_port},{veh_port}",
                          "--mode", mode, "--ticks", str(ticks)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    for p in (est, veh):
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
    if sim.returncode != 0:
        raise RuntimeError(sim.stderr)
    return float(sim.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=200.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--in-process", action="store_true", help="the in-process floor (no sockets)")
    ap.add_argument("--role", choices=("sim", "estimator", "vehicle"), help=argparse.SUPPRESS)
    ap.add_argument("--ports", help=argparse.SUPPRESS)
    ap.add_argument("--mode", choices=("codec", "pre"), default="codec", help=argparse.SUPPRESS)
    ap.add_argument("--ticks", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role:
        sim_port, est_port, veh_port = (int(p) for p in a.ports.split(","))
        here = "127.0.0.1"
        if a.role == "sim":
            run_sim(sim_port, [(here, est_port), (here, veh_port)], a.ticks, a.mode)
        elif a.role == "estimator":
            run_estimator(est_port, (here, sim_port), (here, veh_port), a.mode)
        else:
            run_vehicle(veh_port, (here, sim_port), a.mode)
        return
    if a.in_process:
        runs = {"recorded": [], "not recorded": []}
        for _ in range(a.runs):
            for label in runs:
                runs[label].append(in_process_floor(a.seconds, record=label == "recorded"))
        print(f"in-process messaging floor, {a.seconds:g} s of sim time, {a.runs} runs each:")
        for label, v in runs.items():
            print(f"  codecs, {label:13} median {statistics.median(r for r, _ in v):6.1f}x, "
                  f"{statistics.median(u for _, u in v):5.1f} us a tick  (runs {', '.join(f'{r:.1f}' for r, _ in v)})")
        return
    results = {"codec": [], "pre": []}
    for _ in range(a.runs):  # alternately, so that both see the same machine
        for mode in results:
            results[mode].append(floor(a.seconds, mode))
    print(f"three-process lockstep floor, {a.seconds:g} s of sim time, {a.runs} runs each (realtime factor):")
    for mode, label in (("codec", "with the project's codecs"), ("pre", "pre-encoded bytes (wake-ups alone)")):
        v = results[mode]
        print(f"  {label:36} median {statistics.median(v):6.1f}x  (runs {', '.join(f'{x:.1f}' for x in v)})")


if __name__ == "__main__":
    main()
