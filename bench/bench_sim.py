"""Simulated seconds per wall second of the simulator (issue: >= 500x alone, >= 200x publishing).

  python bench/bench_sim.py [--seconds 200]

1. plant + sensors in process (Simulation.sample + step), flying a hover with the seed's gusts;
2. the same plus MAVLink encoding of every message the simulator publishes (no socket);
3. python -m sitl --free-run: the whole process publishing over UDP to a listener;
4. python -m sitl in lockstep against a minimal client process that answers each HIGHRES_IMU
   (bounded by the UDP round trip between two processes, see ../shared/PERFORMANCE.md).
"""
from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from runtime.sim_node import SimNode  # noqa: E402
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed  # noqa: E402
from sitl.plant import hovering  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402

HOVER = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s


def in_process(seconds: float) -> float:
    sim = Simulation(SimConfig(), seed=1, initial=hovering(-10.0, hover_rotor_speed()))
    cmd = [HOVER] * 4
    n = int(seconds * 100)
    t0 = time.perf_counter()
    for _ in range(n):
        sim.sample()
        sim.step(cmd)
    return seconds / (time.perf_counter() - t0)


def with_encoding(seconds: float) -> float:
    sim = Simulation(SimConfig(), seed=1, initial=hovering(-10.0, hover_rotor_speed()))
    node = SimNode(sim)  # its datagram of every tick (the command is not parsed here: sim.step flies it)
    cmd = [HOVER] * 4
    n = int(seconds * 100)
    t0 = time.perf_counter()
    for _ in range(n):
        node.publish()
        sim.step(cmd)
    dt = time.perf_counter() - t0
    return seconds / dt


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process(seconds: float, mode: str) -> float:
    port = free_port()
    args = [sys.executable, "-m", "sitl", "--port", str(port), "--duration", str(seconds)]
    if mode == "free":
        args.append("--free-run")
    proc = subprocess.Popen(args, cwd=REPO, stderr=subprocess.PIPE, text=True)
    client = os.path.join(REPO, "bench", "_lockstep_client.py")
    cl = subprocess.Popen([sys.executable, client, str(port), mode], cwd=REPO)
    _, err = proc.communicate(timeout=600)
    cl.wait(timeout=30)
    match = re.search(r"\(([\d.]+)x real time\)", err)
    if not match:
        raise RuntimeError(err)
    return float(match.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=200.0, help="simulated seconds per measurement")
    a = ap.parse_args()
    in_process(1.0)  # warm: the compiled kernels load from numba's cache at their first call
    with_encoding(1.0)
    print(f"simulated {a.seconds:g} s each; realtime factor = sim seconds / wall seconds")
    print(f"  plant + sensors, in process           {in_process(a.seconds):8.0f}x")
    print(f"  + MAVLink encoding of every message   {with_encoding(a.seconds):8.0f}x")
    print(f"  python -m sitl --free-run over UDP    {process(a.seconds, 'free'):8.0f}x  (includes start-up)")
    print(f"  python -m sitl lockstep, 1 client     {process(a.seconds, 'lockstep'):8.0f}x  (includes start-up)")


if __name__ == "__main__":
    main()
