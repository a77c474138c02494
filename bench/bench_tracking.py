"""How well the vehicle's controllers track the reference while flying on the estimate.

  python bench/bench_tracking.py [--seeds 3] [--scenario box|hover] [--fly-on truth]

Flies the seed's mission in one process (`quadsitl fly --in-process`: simulator, estimator and
vehicle nodes in lockstep, the vehicle on the filter's estimate) and prints, over the scored
window, the tracking RMSE of truth against the vehicle's reference (m, `quadsitl fly`'s
tracking_rmse_m), the ticks with a motor command at 0 or 1 (saturated) and how often that
switched on or off (chatter). Combinations: on the ins filter, the seed's LQR tracking the full
reference (CTRL_TYPE 0), the tracking controller (1) and the seed's LQR on its own law (2); the
tracking controller on the seed filter. `--fly-on truth`: every vehicle flies on the simulator's
truth instead (the controllers alone, the in-process study's setting).
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from flight import CONTROLLERS  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scenario", choices=("box", "hover"), default="box")
    ap.add_argument("--fly-on", choices=("truth",), default=None, help="fly on the simulator's truth")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help="which, by name (default all)")
    args = ap.parse_args()
    print(f"{'filter':6} {'controller':10} {'seed':>4}  {'outcome':10} {'tracking RMSE m':>15} {'saturated':>9} "
          f"{'switches':>8}")
    wanted = args.controllers.split(",")
    combos = [("ins", c) for c in CONTROLLERS if c in wanted]
    if not args.fly_on and "tracking" in wanted:
        combos.append(("seed", "tracking"))
    for filt, ctl in combos:
        for seed in range(args.seeds):
            saturated = []

            def watch(stack):
                c = stack.vehicle.face.autopilot.commands
                saturated.append(any(x >= 0.999 or x <= 0.001 for x in c))

            spec = FlySpec(args.scenario, filt, seed, settings=(("CTRL_TYPE", CONTROLLERS.index(ctl)),),
                           fly_on=args.fly_on)
            res = fly_in_process(spec, on_tick=watch)
            # the scored window, in ticks of the flight
            sat = saturated[int(res["scored_from_s"] * 100):int(res["scored_to_s"] * 100)]
            switches = sum(1 for a, b in zip(sat, sat[1:]) if a != b)
            print(f"{filt:6} {ctl:10} {seed:4d}  {res['outcome']:10} {res['tracking_rmse_m']:15.3f} "
                  f"{sum(sat):9d} {switches:8d}", flush=True)


if __name__ == "__main__":
    main()
