"""Replay over every kind of tlog under test: the real ArduCopter fixture and this project's Box
flights written as a ground station records an ArduPilot vehicle, at several stream rates.

  python bench/bench_replay.py [--seeds 2] [--rates 10,4,1.5]

For each seed, the Box is flown in process (its 100 Hz tlog, replayed in imu mode with ins as a
check that replaying our own logs is unchanged), then written by `quadsitl telemetry-log` at each
rate (3 IMUs, GPS_RAW_INT on UNIX time, radio latency, SIMSTATE or SIM_STATE truth) and replayed
in telemetry mode. Every number is over the flight (armed, 1 m above the arming height) against
the log's reference, which the table names; wall time is the replay's alone.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402
from quadsitl.telemetry_log import write_telemetry_log  # noqa: E402
from runtime.replay import replay  # noqa: E402

FIXTURE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "fixtures",
                       "arducopter-2013-omaha-auto.tlog")


def row(name: str, path: str) -> str:
    wall = time.perf_counter()
    r = replay(path)
    wall = time.perf_counter() - wall
    att = r.attitude_rmse_deg or {}
    ref = r.reference.replace("; it has no altitude: vertical against the autopilot's", ", vertical:")
    return (f"| {name} | {r.mode} | {ref} | {r.horizontal_rmse_m:.2f} | {r.vertical_rmse_m:.2f} | "
            f"{att.get('roll', float('nan')):.2f} / {att.get('pitch', float('nan')):.2f} / {att.get('yaw', float('nan')):.2f} | "
            f"{r.nees_mean:.2f} | {wall:.1f} s |")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--rates", default="10,4,1.5", help="stream rates of the telemetry logs, Hz")
    args = p.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    print("| log | mode | reference | horizontal RMSE (m) | vertical RMSE (m) | roll / pitch / yaw RMSE (deg) | "
          "NEES | wall |")
    print("|---|---|---|---|---|---|---|---|")
    print(row("arducopter-2013-omaha-auto.tlog (real, 1.3 Hz IMU and GNSS, 5.5 Hz ATTITUDE)", FIXTURE), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            box = os.path.join(tmp, f"box{seed}.tlog")
            fly_in_process(FlySpec("box", "ins", seed=seed), tlog_path=box)
            print(row(f"Box seed {seed}, `quadsitl fly` 100 Hz", box), flush=True)
            for i, rate in enumerate(rates):
                truth = "sim_state" if i % 2 else "simstate"
                out = os.path.join(tmp, f"box{seed}_{rate:g}.tlog")
                write_telemetry_log(box, out, rate_hz=rate, imus=3, truth=truth, seed=seed)
                print(row(f"Box seed {seed} at {rate:g} Hz (telemetry-log, {truth.upper()})", out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
