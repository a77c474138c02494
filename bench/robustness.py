"""The faults table of docs/faults.md: the seed's Box flown through each fault of the simulator.

  python bench/robustness.py [--workers K] [--seed N]

Each row is `quadsitl fly box --fault ...` flown in process (`fly_in_process`: the numbers of
the UDP flight, tests/test_fly.py), ins flown and scored. It prints a Markdown table: the fault,
the outcome, the scored window's seed score and largest position error, the tracking RMSE, and
how many of the estimator's ESTIMATOR_STATUS messages flagged a GPS glitch or lost the absolute
horizontal position. The hostile-input counts come from tests/test_fuzz.py's own settings.
"""
from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from quadsitl.flightdata import FlightData  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402

FAULTS = (
    ("none", ()),
    ("GPS lost 60-70 s", ("gps_loss=1@60+10",)),
    ("GPS glitch 50 m north, 100-105 s", ("gps_glitch=50,0,0@100+5",)),
    ("barometer +60 Pa (5 m) for 5 s at 80 s", ("baro_offset=60@80+5",)),
    ("barometer drift 1 Pa/s from 60 s", ("baro_drift=1@60",)),
    ("accelerometer bias step 0.2 m/s^2 (x) at 60 s", ("accel_bias=0.2,0,0@60",)),
    ("gyro bias step 0.01 rad/s (z) at 60 s", ("gyro_bias=0,0,0.01@60",)),
    ("magnetometer +20 uT (x, body) at 60 s", ("mag=2e-5,0,0@60",)),
    ("rotor 2 at 70 % thrust from 60 s", ("rotor=2,0.7@60",)),
    ("gusts 3x the seed's from 60 s", ("gust=3@60",)),
)


def run(args) -> dict:
    name, faults, seed = args
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "f.tlog")
        res = fly_in_process(FlySpec("box", "ins", seed, faults=faults), path)
        data = FlightData.from_tlog(path)
    flags = list(data.estimator_status.values())
    res["glitch_flags"] = sum(bool(f & mavlink.ESTIMATOR_GPS_GLITCH) for f in flags)
    res["no_abs_position"] = sum(not f & mavlink.ESTIMATOR_POS_HORIZ_ABS for f in flags)
    res["name"] = name
    return res


def lossy_links_rows() -> None:
    """The lossy-link flights of tests/test_lossy_links.py, once, with what the processes counted."""
    import re
    import tempfile
    from pathlib import Path

    import test_lossy_links as lossy
    from conftest import Processes
    folder, procs, outcome = Path(tempfile.mkdtemp(prefix="robustness-lossy-")), Processes(), {}
    stacks = {"hover": lossy.LossyStack(procs, folder, "hover", 1), "box": lossy.LossyStack(procs, folder, "box", 2)}
    try:
        outcome = lossy.fly_all({name: (s, name) for name, s in stacks.items()})
    finally:
        for s in stacks.values():
            s.close()
        procs.stop_all()
    print(f"\nReal time at {lossy.SPEED:g}x, {lossy.LOSS:.0%} of every link lost, 2 % duplicated, 0-"
          f"{lossy.MAX_DELAY_S * 1e3:g} ms of jitter (`python bench/robustness.py --lossy`; logs in {folder}):\n")
    print("| mission | outcome | ticks | commands received (duplicates included) | of them stale (reordered) | "
          "decided by the vehicle | of those without their estimate | clock slips |")
    print("|---|---|---|---|---|---|---|---|")
    for name in stacks:
        sim = (folder / f"{name}-sim.log").read_text().splitlines()[-1]
        veh = (folder / f"{name}-veh.log").read_text().splitlines()[-1]
        num = lambda pattern, text: int(re.search(pattern, text).group(1)) if re.search(pattern, text) else 0  # noqa: E731
        ticks, fresh = num(r"(\d+) ticks", sim), num(r"(\d+) commands", sim)
        decided, without = num(r"after (\d+) ticks", veh), num(r"\((\d+) without", veh)
        stale, slips = num(r"(\d+) stale", sim), num(r"(\d+) clock slips", sim)
        print(f"| {name} | {outcome.get(name, 'no outcome')} | {ticks} | {fresh} ({fresh / max(ticks, 1):.0%}) | "
              f"{stale} | {decided} | {without} | {slips} |")


def _n(v, fmt=".2f") -> str:
    return "-" if v is None else format(v, fmt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lossy", action="store_true",
                    help="also fly tests/test_lossy_links.py's Hover and Box over lossy links in real time (2 min)")
    args = ap.parse_args()
    jobs = [(name, faults, args.seed) for name, faults in FAULTS]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(run, jobs))
    print(f"Box, ins, seed {args.seed} (`python bench/robustness.py`):\n")
    print("| fault | outcome | seed score (m) | largest error (m) | tracking RMSE (m) | GPS_GLITCH / no abs. position (ESTIMATOR_STATUS, 10 Hz) |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {r['outcome']} | {_n(r['seed_score_m'], '.3f')} | {_n(r['max_position_error_m'])} | "
              f"{_n(r['tracking_rmse_m'], '.3f')} | {r['glitch_flags']} / {r['no_abs_position']} |")
    if args.lossy:
        lossy_links_rows()
    import test_fuzz  # noqa: E402  (tests/ on the path: its budget is the table's)
    n = test_fuzz.FUZZ.max_examples
    print(f"\nHostile input (`python -m pytest tests/test_fuzz.py`): {n} random datagrams and {n} broken or "
          f"absurd frames over the four ports, {n} commands with impossible parameters, 10,000 messages in a "
          f"second, a 10,000-item mission and one with absurd coordinates.")


if __name__ == "__main__":
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    main()
