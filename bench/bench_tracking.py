"""How well the vehicle's controllers track the reference while flying on the estimate.

  python bench/bench_tracking.py [--seeds 3] [--scenario box|hover]

Flies the seed's scenario in one process (quadsitl.inprocess.fly: simulator with gusts, drag
and sensors; a filter; a controller on the filter's estimate) and prints, over the scored window,
the tracking RMSE of truth against the reference (m), the ticks the mixer had to saturate and how
often saturation switched on or off (chatter). Combinations: the tracking controller and the
seed's LQR on the ins filter, and the tracking controller on the seed filter.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from quadsitl.inprocess import fly  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scenario", choices=("box", "hover"), default="box")
    args = ap.parse_args()
    print(f"{'filter':6} {'controller':10} {'seed':>4}  {'outcome':10} {'tracking RMSE m':>15} {'saturated':>9} "
          f"{'switches':>8}")
    for filt, ctl in (("ins", "tracking"), ("ins", "seed"), ("seed", "tracking")):
        for seed in range(args.seeds):
            log = fly(args.scenario, filt, controller=ctl, seed=seed, log_every=1)
            a = log.arrays()
            keep = a["t_s"] >= log.scored_from_s
            e = a["truth_p"][keep] - a["ref_p"][keep]
            sat = a["saturated"][keep]
            print(f"{filt:6} {ctl:10} {seed:4d}  {log.outcome:10} {math.sqrt(np.mean(np.sum(e * e, axis=1))):15.3f} "
                  f"{int(sat.sum()):9d} {int(np.sum(sat[1:] != sat[:-1])):8d}", flush=True)


if __name__ == "__main__":
    main()
