"""The vehicle's share of a lockstep tick, beside the simulator's and the estimator's, without sockets.

  python bench/bench_vehicle.py [--seconds 120] [--estimator ins|seed]

Runs the three nodes in one process (`runtime.lockstep`'s order: the datagrams the processes
would exchange) while a scripted ground station takes off in GUIDED and flies a 50 m square of
position targets, and times each node's work per tick: the simulator (its datagram, then the
vehicle's command parsed and the tick flown), the estimator (parse, filter, output), the vehicle
(parse the two datagrams and queue them; decide: sensors and estimate in, autopilot step, command
and telemetry out). Prints medians and means in microseconds. The UDP hops and wake-ups between
processes come on top (bench/bench_stack.py measures the stack over UDP).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

import estimator  # noqa: E402
from mavlink_bridge.codec import Codec  # noqa: E402
from mavlink_bridge.vehicle_main import make_face  # noqa: E402
from runtime.estimator_node import EstimatorNode  # noqa: E402
from runtime.sim_node import SimNode  # noqa: E402
from runtime.vehicle_node import VehicleNode  # noqa: E402
from sitl.simulation import Simulation  # noqa: E402

M = mavlink
SQUARE = ((50.0, 0.0), (50.0, 50.0), (0.0, 50.0), (0.0, 0.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--estimator", choices=("ins", "seed"), default="ins")
    args = ap.parse_args()
    face = make_face(argparse.Namespace(params=None))
    sim = SimNode(Simulation(seed=1))
    est = EstimatorNode(lambda **kw: estimator.make(args.estimator, **kw))
    vehicle = VehicleNode(face)
    gcs = Codec(255, 190)

    def command(*fields):
        reply = gcs.parse(vehicle.receive_gcs(gcs.pack(M.MAVLink_command_long_message(1, 1, *fields)),
                                              time.monotonic())[1])
        return reply[0]

    names = ("simulator", "estimator", "vehicle parse", "vehicle decide")
    times = {n: [] for n in names}
    pc = time.perf_counter
    state, airborne_at, corner = "wait", 0, 0
    for k in range(int(args.seconds * 100)):
        t0 = pc()
        d_sim = sim.publish()
        t1 = pc()
        d_est = est.receive(d_sim).estimate
        t2 = pc()
        now = time.monotonic()
        vehicle.receive_sim(d_sim, now)
        if d_est is not None:
            vehicle.receive_estimator(d_est, now)
        t3 = pc()
        vehicle.advance(now)
        t4 = pc()
        for frame in vehicle.take_commands():
            sim.receive(frame)
        if not sim.step():
            print(f"run ended: {sim.outcome}")
            break
        t5 = pc()
        for name, dt in zip(names, (t1 - t0 + t5 - t4, t2 - t1, t3 - t2, t4 - t3)):
            times[name].append(dt * 1e6)
        face.autopilot.on_gcs(sim.time_us, now)  # a ground station is there (no GCS failsafe)
        vehicle.take_telemetry()
        if state == "wait" and k % 50 == 0:
            if command(176, 0, 1, 4, 0, 0, 0, 0, 0).result == 0:
                command(400, 0, 1, 0, 0, 0, 0, 0, 0)
                command(22, 0, 0, 0, 0, 0, 0, 0, 10)
                state, airborne_at = "fly", k
        elif state == "fly" and (k - airborne_at) % 1500 == 1499:
            x, y = SQUARE[corner % 4]
            corner += 1
            vehicle.receive_gcs(gcs.pack(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, 0x0DF8, x, y, -10, 0, 0, 0, 0, 0, 0, 0, 0)), now)
    print(f"{len(times['vehicle decide'])} ticks with {args.estimator}; final mode {face.autopilot.mode_name}, "
          f"{'armed' if face.autopilot.armed else 'disarmed'}")
    print(f"{'us per tick':16} {'median':>7} {'mean':>7}")
    for name, v in times.items():
        print(f"{name:16} {statistics.median(v):7.1f} {statistics.mean(v):7.1f}")
    total = sum(statistics.mean(v) for v in times.values())
    print(f"{'all three':16} {'':7} {total:7.1f}  ({1e4 / total:.0f}x real time in one process)")


if __name__ == "__main__":
    main()
