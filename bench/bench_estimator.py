"""The estimator process's share of a lockstep tick, without the socket wake-up.

  python bench/bench_estimator.py [--scenario box|hover] [--seconds 200] [--estimator ins|seed]

Datagrams of a flight are made once by the simulator's node (SimNode.publish): the Box (from
(0, 0, -10), flown by the tracking controller on the simulator's truth) or a hover on constant
commands. They are then fed to what the estimator node does per datagram (EstimatorNode.receive):
parse, feed the filter ("filter": the wire decoding included), make the outputs from the state
and pack them ("output": EstimatorCore.datagram, which makes a full estimate only for the 10 Hz
and 1 Hz messages). Prints the median per tick of each part.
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
from flight import Mixer, make_controller, make_scenario  # noqa: E402
from mavlink_bridge import wire  # noqa: E402
from mavlink_bridge.codec import Codec  # noqa: E402
from runtime.estimator_node import SENSOR_MESSAGES, EstimatorCore  # noqa: E402
from runtime.sim_node import SimNode  # noqa: E402
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed  # noqa: E402
from sitl.plant import hovering  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402


def datagrams(seconds: float, scenario: str = "box") -> list:
    """The simulator's datagrams of `seconds` of flight (100 per second)."""
    sim = Simulation(SimConfig(), seed=1, initial=hovering(-10.0, hover_rotor_speed()))
    node = SimNode(sim, policy="newest")
    c = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
    commands = [c] * 4
    if scenario == "box":  # starts in the air at (0, 0, -10): no take-off
        sc = make_scenario("box", takeoff_s=0.0)
        ctl, mixer = make_controller("tracking"), Mixer(sim.config.vehicle)
    vehicle = Codec(1, 1)
    out = []
    for k in range(int(seconds * 100)):
        out.append(node.publish())
        if scenario == "box":
            ref = sc.trajectory.sample(k * 0.01)
            commands = mixer.allocate(*ctl.control(list(sim.truth().x), ref)).commands
        node.receive(vehicle.pack(wire.hil_actuator_controls(sim.time_us, commands)))
        if not node.step():
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", choices=("box", "hover"), default="box")
    ap.add_argument("--seconds", type=float, default=200.0)
    ap.add_argument("--estimator", choices=("ins", "seed"), default="ins")
    ap.add_argument("--pymavlink", action="store_true",
                    help="the path before wire's fast framing: parse and pack every frame with pymavlink, "
                         "a full estimate at every tick (the same bytes)")
    a = ap.parse_args()
    data = datagrams(a.seconds, a.scenario)
    link = Codec(1, 26) if a.pymavlink else Codec(1, 26, fast_types=SENSOR_MESSAGES)
    core = EstimatorCore(lambda: estimator.make(a.estimator))
    skip = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION}  # as EstimatorNode does
    if not core.filter.uses_control:
        skip.add(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
    skip = frozenset(skip)
    parse_t, feed_t, out_t = [], [], []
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
        if a.pymavlink:
            b"".join(link.pack(m) for m in core.outputs(core.filter.estimate()))
        else:
            core.datagram(link)
        t3 = clock()
        parse_t.append(t1 - t0)
        feed_t.append(t2 - t1)
        out_t.append(t3 - t2)
    med = {k: statistics.median(v) * 1e6 for k, v in (("parse", parse_t), ("filter", feed_t), ("output", out_t))}
    total = [sum(x) * 1e6 for x in zip(parse_t, feed_t, out_t)]
    print(f"{a.estimator} ({a.scenario}{', pymavlink' if a.pymavlink else ''}): {len(total)} ticks; median per tick: "
          + ", ".join(f"{k} {v:.1f} us" for k, v in med.items()) +
          f"; total {statistics.median(total):.1f} us (mean {statistics.mean(total):.1f} us)")


if __name__ == "__main__":
    main()
