"""The whole stack in lockstep over UDP: how fast the seed's Box flies as a mission.

  python bench/bench_stack.py [--estimator ins|seed] [--delay 0|1] [--seed N]

Starts `quadsitl run --lockstep` (simulator, estimator, vehicle: three processes, UDP between
them), and flies the seed's Box from a pymavlink ground station as a user's script would:
GUIDED, arm, take off to 10 m, upload the Box (the seed's seven waypoints, relative altitude)
with the vehicle's speeds set so that each of the six cubic segments lasts 200/6 s, AUTO, and
wait for the last waypoint. Prints the realtime factor over the mission (sim seconds per wall
second, from the vehicle's own time stamps) and each process's CPU time per tick
(/proc/PID/stat), which is where the time goes. The client is a fourth process; it reads every
telemetry message.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flight.trajectory import box_waypoints_ned  # noqa: E402
from quadmodel.geodesy import LocalFrame  # noqa: E402
from vehicle_client import Gcs  # noqa: E402

M = mavlink
SEGMENT_S = 200.0 / 6.0


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_of(pid: int) -> dict:
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
            with open(f"/proc/{entry}/cmdline") as f:
                cmd = f.read().replace("\0", " ")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            name = "simulator" if "-m sitl" in cmd else "estimator" if "-m estimator" in cmd else "vehicle"
            out[name] = int(entry)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", choices=("ins", "seed"), default="ins")
    ap.add_argument("--delay", type=int, choices=(0, 1), default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--base-port", type=int, default=34560)
    args = ap.parse_args()
    b = args.base_port
    run = subprocess.Popen([sys.executable, "-m", "quadsitl", "run", "--lockstep", "--quiet", "--seed", str(args.seed),
                            "--estimator", args.estimator, "--delay", str(args.delay), "--sim-port", str(b),
                            "--estimator-port", str(b + 1), "--vehicle-port", str(b + 2), "--gcs-port", str(b + 3),
                            "--out", f"127.0.0.1:{b + 4}"], cwd=ROOT)
    gcs = Gcs(b + 4)
    try:
        gcs.heartbeat()
        for name, value in (("WPNAV_SPEED", 100 * 1.5 * 100 / SEGMENT_S), ("WPNAV_SPEED_UP", 100 * 1.5 * 90 / SEGMENT_S),
                            ("WPNAV_SPEED_DN", 100 * 1.5 * 90 / SEGMENT_S)):
            gcs.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 5, f"{name} echo")
        gcs.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        gcs.command_until_accepted(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
        gcs.wait_altitude(above_m=9.8, timeout=60)
        home = gcs.wait(lambda m: m.get_type() == "HOME_POSITION", 10, "HOME_POSITION")
        frame = LocalFrame(home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
        items = []
        for seq, (n, e, d) in enumerate(box_waypoints_ned()):
            lat, lon, _ = frame.to_geodetic(n, e, 0.0)
            items.append(M.MAVLink_mission_item_int_message(
                1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, float("nan"),
                int(round(lat * 1e7)), int(round(lon * 1e7)), -d, M.MAV_MISSION_TYPE_MISSION))
        gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
        while True:
            m = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 10, "mission request")
            if m.get_type() == "MISSION_ACK":
                break
            gcs.mav.send(items[m.seq])
        pids = children_of(run.pid)
        cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
        start = gcs.wait(lambda m: m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1, 5, "ATTITUDE")
        wall0, sim0 = time.monotonic(), start.time_boot_ms / 1000
        assert gcs.command(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_ACCEPTED
        gcs.wait(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == len(items) - 1, 600, "last waypoint")
        end = gcs.wait(lambda m: m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1, 5, "ATTITUDE")
        wall, sim = time.monotonic() - wall0, end.time_boot_ms / 1000 - sim0
        cpu = {k: cpu_seconds(p) - cpu0[k] for k, p in pids.items()}
    finally:
        gcs.close()
        run.terminate()
        run.wait(timeout=20)
    ticks = sim * 100
    print(f"Box mission ({args.estimator}, delay {args.delay} tick): {sim:.1f} s of sim time in {wall:.2f} s wall: "
          f"{sim / wall:.1f}x real time ({wall / ticks * 1e6:.0f} us per tick)")
    for name in ("simulator", "estimator", "vehicle"):
        if name in cpu:
            print(f"  {name:9} CPU {cpu[name]:6.2f} s = {cpu[name] / ticks * 1e6:5.0f} us per tick")


if __name__ == "__main__":
    main()
