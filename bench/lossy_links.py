"""Fly the Hover (or Box) in real time with packet loss on chosen links, to find what breaks.

  python bench/lossy_links.py [--mission hover|box] [--loss 0.2] [--links 0,1,2,3] [--speed 5]

Links, as tests/test_lossy_links.py numbers its proxies: 0 estimator <-> simulator, 1 vehicle
<-> simulator, 2 vehicle <-> estimator, 3 ground station <-> vehicle. The others get no loss
(their proxies still delay up to 2 ms and duplicate 2 %). Prints the outcome, the simulator's
summary line and the vehicle's count of ticks decided without an estimate; the processes' logs
stay in a temporary folder it names.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import lossy_proxy  # noqa: E402
import test_lossy_links as lossy  # noqa: E402
from conftest import Processes  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="hover")
    ap.add_argument("--loss", type=float, default=0.2)
    ap.add_argument("--links", default="0,1,2,3", help="which links lose (comma-separated, 0-3)")
    ap.add_argument("--speed", type=float, default=5.0, help="the simulator's real-time factor")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    lossy_links = {int(k) for k in args.links.split(",") if k.strip()}
    made = {"n": 0}
    real_init = lossy_proxy.LossyProxy.__init__

    def init(self, server, loss=0.2, duplicate=0.02, max_delay_s=0.002, seed=0):
        k = made["n"]
        made["n"] += 1
        real_init(self, server, args.loss if k in lossy_links else 0.0, duplicate, max_delay_s, seed)

    lossy.LossyProxy.__init__ = init
    lossy.SPEED = args.speed
    folder = Path(tempfile.mkdtemp(prefix="lossy-links-"))
    procs = Processes()
    stack = lossy.LossyStack(procs, folder, args.mission, args.seed)
    outcome: dict = {}
    try:
        t = threading.Thread(target=lossy._fly, args=(stack, args.mission, outcome), daemon=True)
        t.start()
        t.join(timeout=400.0 / args.speed + 120)
    finally:
        stack.close()
        procs.stop_all()
    print(f"{args.mission}, loss {args.loss:g} on links {sorted(lossy_links)}, {args.speed:g}x: "
          f"{outcome.get(args.mission, 'no outcome (still flying at the timeout)')}")
    for name in ("sim", "veh"):
        lines = (folder / f"{args.mission}-{name}.log").read_text().splitlines()
        print("  " + (lines[-1] if lines else f"({name}: no output)"))
    print(f"  logs: {folder}")
    return 0 if outcome.get(args.mission) == "COMPLETED" else 1


if __name__ == "__main__":
    sys.exit(main())
