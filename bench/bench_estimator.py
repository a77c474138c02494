"""The estimator process's share of a lockstep tick, without the socket wake-up.

  python bench/bench_estimator.py [--seconds 60] [--estimator ins|seed]

Datagrams of a hover are made once by the simulator's own server code (SimServer._datagram),
then fed to what the estimator process does per datagram: parse (pymavlink), feed the filter,
take the estimate, encode and pack the outputs. Prints the median per tick of each part.
The UDP hop itself costs ~28 us of wake-up per direction on these machines (PERFORMANCE.md).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import estimator  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from mavlink_bridge import wire  # noqa: E402
from mavlink_bridge.estimator_server import EstimatorCore  # noqa: E402
from mavlink_bridge.link import MavLink2Udp  # noqa: E402
from mavlink_bridge.sim_server import ServerConfig, SimServer  # noqa: E402
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed  # noqa: E402
from sitl.plant import hovering  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402


def datagrams(seconds: float) -> list:
    sim = Simulation(SimConfig(), seed=1, initial=hovering(-10.0, hover_rotor_speed()))
    server = SimServer(sim, ServerConfig(bind=("127.0.0.1", 0)))
    c = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
    mav = server.link.mav
    out = []
    for k in range(int(seconds * 100)):
        out.append(server._datagram())
        frame = wire.hil_actuator_controls(sim.time_us, [c] * 4).pack(mav)
        server._step(([c] * 4, frame))
    server.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--estimator", choices=("ins", "seed"), default="ins")
    a = ap.parse_args()
    data = datagrams(a.seconds)
    link = MavLink2Udp(("127.0.0.1", 0))
    core = EstimatorCore(lambda: estimator.make(a.estimator))
    skip = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION}  # as EstimatorServer does
    if not core.filter.uses_control:
        skip.add(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    skip = frozenset(skip)
    parse_t, feed_t, est_t, out_t = [], [], [], []
    clock = time.perf_counter
    for d in data:
        t0 = clock()
        msgs = link.parse(d, skip)
        t1 = clock()
        due = False
        for m in msgs:
            due |= core.feed(m)
        t2 = clock()
        if not due:
            continue
        est = core.filter.estimate()
        t3 = clock()
        b"".join(link.pack(m) for m in core.outputs(est))
        t4 = clock()
        parse_t.append(t1 - t0)
        feed_t.append(t2 - t1)
        est_t.append(t3 - t2)
        out_t.append(t4 - t3)
    link.close()
    med = {k: statistics.median(v) * 1e6 for k, v in
           (("parse", parse_t), ("filter", feed_t), ("estimate", est_t), ("encode", out_t))}
    total = [sum(x) * 1e6 for x in zip(parse_t, feed_t, est_t, out_t)]
    print(f"{a.estimator}: {len(total)} ticks; median per tick: " +
          ", ".join(f"{k} {v:.1f} us" for k, v in med.items()) +
          f"; total {statistics.median(total):.1f} us (mean {statistics.mean(total):.1f} us)")


if __name__ == "__main__":
    main()
