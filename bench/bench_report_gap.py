"""Why the seed filter's Box scores are 3-8 times the report's Table 4: the same study in other worlds.

  python bench/bench_report_gap.py [--seeds 3] [--workers 2] [--values 10,30,100,1000,10000]

The report's tuning study of the Box (`quadsitl sweep box --estimator seed --fly-on ins --set
SEED_QT_GPS=...`: the vehicle flies on `ins`, the seed filter runs beside it and is scored),
flown three ways, in process:
  seed's world   the simulator as always: the report's drag -C |v| v (C = 0.1) and gusts, the
                 mission's 4.5 m/s legs;
  no drag        the same without the drag (`SimConfig(drag=False)`), which the seed filter's
                 model leaves out;
  half speed     with the drag, the mission's DO_CHANGE_SPEED items halved (2.25 m/s legs: a
                 quarter of the drag), as a vehicle lagging its reference would fly it.
Prints the mean seed score over the seeds beside the report's.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench_accuracy import REPORT  # noqa: E402
from mavlink_bridge.mission_files import read_mission, write_waypoints  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402
from sitl.simulation import SimConfig  # noqa: E402

REPORT_TABLE_4 = REPORT["box"]
MISSIONS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions")
WORLDS = ("seed's world", "no drag", "half speed")


def half_speed_mission(path: str) -> None:
    """missions/box.waypoints with every DO_CHANGE_SPEED's speed (param 2) halved, written to path."""
    items = [replace(it, param2=it.param2 / 2) if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED else it
             for it in read_mission(os.path.join(MISSIONS, "box.waypoints"))]
    write_waypoints(path, items)


def run(job) -> tuple:
    world, q, seed, slow_mission = job
    mission = slow_mission if world == "half speed" else "box"
    spec = FlySpec(mission, "seed", seed, duration_s=700.0 if world == "half speed" else 400.0,
                   settings=(("SEED_QT_GPS", q),), fly_on="ins")
    res = fly_in_process(spec, sim_config=SimConfig(drag=world != "no drag"))
    return world, q, seed, res["outcome"], res["seed_score_m"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--values", default=",".join(f"{v:g}" for v in REPORT_TABLE_4),
                    help="SEED_QT_GPS values (m^2)")
    a = ap.parse_args()
    values = [float(v) for v in a.values.split(",")]
    with tempfile.TemporaryDirectory(prefix="quadsitl-gap-") as tmp:
        slow = os.path.join(tmp, "box-half-speed.waypoints")
        half_speed_mission(slow)
        jobs = [(w, q, s, slow) for w in WORLDS for q in values for s in range(a.seeds)]
        with ProcessPoolExecutor(a.workers) as pool:
            results = list(pool.map(run, jobs))
    print(f"Box, seed filter beside ins, seed score (m), mean of {a.seeds} seeds")
    print(f"{'Q_t(7:8,7:8)':14}" + "".join(f"{v:>9g}" for v in values))
    for world in WORLDS:
        cells = []
        for q in values:
            rows = [r for r in results if r[0] == world and r[1] == q]
            done = [r[4] for r in rows if r[3] == "COMPLETED" and r[4] is not None]
            cells.append(f"{sum(done) / len(done):9.2f}" if len(done) == len(rows) else f"{'-':>9}")
        print(f"{world:14}" + "".join(cells))
    print(f"{'report Table 4':14}" + "".join(f"{REPORT_TABLE_4.get(v, float('nan')):9.2f}" for v in values))


if __name__ == "__main__":
    main()
