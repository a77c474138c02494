"""Where a tick of an in-process flight goes, node by node, by the tick's place in its tenth of a second.

  python bench/bench_ticks.py [--mission box] [--estimator ins] [--seed 0] [--whole]

Flies one mission in process (`quadsitl.fly.fly_in_process`) with a timer around each node's
entry points and prints the microseconds a tick spends in each, for each of the ten phases of a
tenth of a second (the tick's index mod 10). Phase 0 is the tick of the sensors' 10 Hz samples,
the estimator's slower outputs and the vehicle's telemetry and ground-station sync; the other
nine carry only the per-tick frames. The timers cost a few microseconds of their own (compare
with `bench/bench_fly.py`, which has none). docs/speed.md reads the targets against these.

Last, the 10th percentile and the median of the quiet ticks (phases 2 to 9) whole: the machine's
noise (other tenants) moves them less than a flight's total, so two versions compared
alternately by them show changes of a few percent. `--whole` times the whole ticks only, without
the nodes' timers, whose own cost and noise hide such changes.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402
from runtime import estimator_node, lockstep, sim_node, vehicle_node  # noqa: E402

# (class, method, column): the nodes' entry points, as InProcessStack.tick calls them
ENTRY_POINTS = (
    (sim_node.SimNode, "publish", "simulator"), (sim_node.SimNode, "receive", "simulator"),
    (sim_node.SimNode, "step", "simulator"),
    (estimator_node.EstimatorNode, "receive", "estimator"),
    (lockstep.StackFace, "_record", "recording"),
    (vehicle_node.VehicleNode, "receive_sim", "vehicle in"),
    (vehicle_node.VehicleNode, "receive_estimator", "vehicle in"),
    (vehicle_node.VehicleNode, "advance", "vehicle decides"),
)


def timed_flight(spec: FlySpec, nodes: bool = True) -> tuple[dict, dict, list]:
    """({column: {phase: seconds}}, {phase: ticks}, [seconds of each quiet tick]) of one flight,
    the whole tick under "tick"; the nodes' columns only with `nodes`."""
    spent = collections.defaultdict(lambda: collections.defaultdict(float))
    ticks = collections.Counter()
    quiet = []
    phase = [0]
    originals = []

    def timer(cls, name, column):
        f = getattr(cls, name)
        originals.append((cls, name, f))

        def timed(self, *a, **k):
            t = time.perf_counter()
            try:
                return f(self, *a, **k)
            finally:
                spent[column][phase[0]] += time.perf_counter() - t
        setattr(cls, name, timed)

    tick = lockstep.InProcessStack.tick
    originals.append((lockstep.InProcessStack, "tick", tick))

    def timed_tick(self):
        phase[0] = (self.sim.time_us // 10_000) % 10
        ticks[phase[0]] += 1
        t = time.perf_counter()
        try:
            return tick(self)
        finally:
            took = time.perf_counter() - t
            spent["tick"][phase[0]] += took
            if phase[0] >= 2:
                quiet.append(took)

    lockstep.InProcessStack.tick = timed_tick
    for cls, name, column in ENTRY_POINTS if nodes else ():
        timer(cls, name, column)
    try:
        fly_in_process(spec)
    finally:
        for cls, name, f in reversed(originals):
            setattr(cls, name, f)
    return spent, ticks, quiet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="box")
    ap.add_argument("--estimator", default="ins")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--whole", action="store_true", help="time the whole ticks only, not the nodes")
    a = ap.parse_args()
    spent, ticks, quiet = timed_flight(FlySpec(a.mission, a.estimator, a.seed), nodes=not a.whole)
    columns = ["tick"] if a.whole else ["tick", "simulator", "estimator", "recording", "vehicle in",
                                        "vehicle decides"]
    print(f"{a.mission}, {a.estimator}, seed {a.seed}: us a tick, by the tick's index mod 10 "
          f"({sum(ticks.values())} ticks)")
    print("phase " + "".join(f"{c:>16}" for c in columns))
    for p in range(10):
        n = ticks[p] or 1
        print(f"{p:5d} " + "".join(f"{spent[c][p] / n * 1e6:16.1f}" for c in columns))
    total = sum(ticks.values()) or 1
    print("mean  " + "".join(f"{sum(spent[c].values()) / total * 1e6:16.1f}" for c in columns))
    quiet.sort()
    if quiet:
        print(f"quiet ticks (phases 2-9), whole: 10th percentile {quiet[len(quiet) // 10] * 1e6:.1f} us, "
              f"median {quiet[len(quiet) // 2] * 1e6:.1f} us")


if __name__ == "__main__":
    main()
