"""Fly the Hover (or Box) in real time with packet loss on chosen links, to find what breaks.

  python bench/lossy_links.py [--mission hover|box] [--loss 0.2] [--links 0,1,2,3] [--speed 2]
                              [--max-delay 0.006] [--stacks N] [--seed 1]
                              [--emulated [--set NAME=V ...]]

Links, as tests/test_lossy_links.py numbers them: 0 estimator <-> simulator, 1 vehicle <->
simulator, 2 vehicle <-> estimator, 3 ground station <-> vehicle. The others get no loss (they
still delay up to --max-delay and duplicate 2 %); the proxies run in a process of their own.
--stacks N flies N stacks at once (seeds SEED, SEED+1, ...), to load the machine as a test run
does. Prints each outcome with the simulator's and the vehicle's summary lines (commands that
came, stale ones, clock slips; ticks decided without their estimate, late estimates); the
processes' logs and the vehicle's tlogs stay in a temporary folder it names. Defaults are the
test's.

--emulated: the same links emulated in one process (`runtime.lossy`, a simulated wall clock: no
stalls of a loaded machine), deterministic for its seed and as fast as an in-process flight;
each stack one after the other, with the flight's scores (tracking and estimate errors,
saturated ticks) and the links' counts. --set NAME=V: a vehicle or filter parameter (repeatable),
e.g. CTRL_TYPE=1 for the tracking controller.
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
    ap.add_argument("--emulated", action="store_true", help="emulate the links in one process (runtime.lossy)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=V", help="with --emulated: a parameter")
    args = ap.parse_args()
    lossy_links = {int(k) for k in args.links.split(",") if k.strip()}
    if args.emulated:
        return emulated(args, lossy_links)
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


def emulated(args, lossy_links) -> int:
    from quadsitl.fly import FlySpec, fly_in_process, parse_settings
    from runtime.lossy import LinkModel
    try:
        settings = parse_settings(args.set)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    links = [LinkModel(loss=args.loss if k in lossy_links else 0.0, max_delay_s=args.max_delay) for k in range(4)]
    ok = True
    for s in range(args.seed, args.seed + args.stacks):
        r = fly_in_process(FlySpec(args.mission, seed=s, settings=settings), links=(links, args.speed, s))
        ok = ok and r["outcome"] == "COMPLETED"
        print(f"{args.mission} seed {s}, loss {args.loss:g} on links {sorted(lossy_links)}, {args.speed:g}x, emulated: "
              f"{r['outcome']} at {r['sim_duration_s']:.1f} s; tracking {r.get('tracking_rmse_m', float('nan')):.3f} m, "
              f"estimate {r.get('position_rmse_m', float('nan')):.3f} m, {r.get('saturated_ticks', 0)} saturated "
              f"ticks ({r['wall_s']:.1f} s of wall time)\n  {r['links']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
