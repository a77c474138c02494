"""Fly the Hover (or Box) in real time with packet loss on chosen links, to find what breaks.

  python bench/lossy_links.py [--mission hover|box] [--loss 0.2] [--links 0,1,2,3] [--speed 2]
                              [--max-delay 0.006] [--stacks N] [--seed 1]

Links, as tests/test_lossy_links.py numbers them: 0 estimator <-> simulator, 1 vehicle <->
simulator, 2 vehicle <-> estimator, 3 ground station <-> vehicle. The others get no loss (they
still delay up to --max-delay and duplicate 2 %); the proxies run in a process of their own.
--stacks N flies N stacks at once (seeds SEED, SEED+1, ...), to load the machine as a test run
does. Prints each outcome with the simulator's and the vehicle's summary lines (commands that
came, stale ones, clock slips; ticks decided without their estimate, late estimates); the
processes' logs and the vehicle's tlogs stay in a temporary folder it names. Defaults are the
test's.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import test_lossy_links as lossy  # noqa: E402
from conftest import Processes  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="hover")
    ap.add_argument("--loss", type=float, default=lossy.LOSS)
    ap.add_argument("--links", default="0,1,2,3", help="which links lose (comma-separated, 0-3)")
    ap.add_argument("--speed", type=float, default=lossy.SPEED, help="the simulator's real-time factor")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-delay", type=float, default=lossy.MAX_DELAY_S, metavar="S",
                    help="each datagram is held a uniform [0, S] of wall time (reorders)")
    ap.add_argument("--stacks", type=int, default=1, help="fly this many stacks at once (seeds SEED, SEED+1, ...)")
    args = ap.parse_args()
    lossy_links = {int(k) for k in args.links.split(",") if k.strip()}
    folder = Path(tempfile.mkdtemp(prefix="lossy-links-"))
    procs = Processes()
    losses = [args.loss if k in lossy_links else 0.0 for k in range(4)]
    seeds = [args.seed + i for i in range(args.stacks)]
    stacks = {s: lossy.LossyStack(procs, folder, f"{args.mission}-{s}", s, losses, args.speed,
                                   args.max_delay) for s in seeds}
    outcome: dict = {}
    try:
        outcome = lossy.fly_all({s: (stack, args.mission) for s, stack in stacks.items()}, 400.0 / args.speed + 120)
    finally:
        for stack in stacks.values():
            stack.close()
        procs.stop_all()
    for s in seeds:
        print(f"{args.mission} seed {s}, loss {args.loss:g} on links {sorted(lossy_links)}, {args.speed:g}x: "
              f"{outcome.get(s, 'no outcome (still flying at the timeout)')}")
        for name in ("sim", "veh"):
            lines = (folder / f"{args.mission}-{s}-{name}.log").read_text().splitlines()
            print("  " + (lines[-1] if lines else f"({name}: no output)"))
    print(f"  logs: {folder}")
    return 0 if all(outcome.get(s) == "COMPLETED" for s in seeds) else 1


if __name__ == "__main__":
    sys.exit(main())
