"""How well the vehicle's controllers track the reference while flying on the estimate.

  python bench/bench_tracking.py [--seeds 3] [--scenario box|hover]

Flies the seed's mission in one process (`quadsitl fly --in-process`: simulator, estimator and
vehicle nodes in lockstep, the vehicle on the filter's estimate) and prints, over the scored
window, the tracking RMSE of truth against the vehicle's reference (m, `quadsitl fly`'s
tracking_rmse_m), the ticks with a motor command at 0 or 1 (saturated) and how often that
switched on or off (chatter). Combinations: the tracking controller (CTRL_TYPE 1) and the seed's
LQR (CTRL_TYPE 0) on the ins filter, and the tracking controller on the seed filter.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scenario", choices=("box", "hover"), default="box")
    args = ap.parse_args()
    print(f"{'filter':6} {'controller':10} {'seed':>4}  {'outcome':10} {'tracking RMSE m':>15} {'saturated':>9} "
          f"{'switches':>8}")
    for filt, ctl in (("ins", "tracking"), ("ins", "seed"), ("seed", "tracking")):
        for seed in range(args.seeds):
            saturated = []

            def watch(stack):
                c = stack.vehicle.face.autopilot.commands
                saturated.append(any(x >= 0.999 or x <= 0.001 for x in c))

            res = fly_in_process(FlySpec(args.scenario, filt, seed, settings=(("CTRL_TYPE", 0 if ctl == "seed" else 1),)),
                                 on_tick=watch)
            # the scored window, in ticks of the flight
            sat = saturated[int(res["scored_from_s"] * 100):int(res["scored_to_s"] * 100)]
            switches = sum(1 for a, b in zip(sat, sat[1:]) if a != b)
            print(f"{filt:6} {ctl:10} {seed:4d}  {res['outcome']:10} {res['tracking_rmse_m']:15.3f} "
                  f"{sum(sat):9d} {switches:8d}", flush=True)


if __name__ == "__main__":
    main()
