"""The user-facing scripts missions/fly_mission.py and missions/fly_guided.py, each run as a user
runs it (a subprocess, from outside the repository) against `quadsitl run --lockstep` on free ports.

Given the stack, when a script flies the seed's Box, then it exits 0 having printed what the
vehicle did: every navigation item of box.waypoints reached (fly_mission), or a tracking error
RMS within its bound (fly_guided); a missing mission file exits 1 naming the file.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys

from pymavlink import mavwp

from conftest import REPO
from vehicle_client import RunStack

SCRIPTS = os.path.join(REPO, "missions")
BOX = os.path.join(SCRIPTS, "box.waypoints")
WALL_S = 120.0  # the Box flies ~230 s of sim time in ~10 s of wall time in lockstep
# fly_guided box measured 0.11 m RMS (position, velocity and acceleration setpoints, seed 1); the
# bound leaves room for a loaded machine (setpoints reach the vehicle a few ticks later).
GUIDED_RMS_BOUND_M = 0.5


def run_script(tmp_path, name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, os.path.join(SCRIPTS, name), *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=WALL_S)


def fly(tmp_path, name: str, *args: str) -> subprocess.CompletedProcess:
    """Run the script against a fresh stack; the stack is always stopped and its ports freed."""
    stack = RunStack(tmp_path)
    try:
        result = run_script(tmp_path, name, *args, "--connect", f"udpin:127.0.0.1:{stack.gcs_port}")
    finally:
        rc = stack.stop()
    assert stack.ports_free(), "the stack left a port bound"
    print(result.stdout[-3000:], result.stderr[-2000:], sep="\n")
    assert result.returncode == 0, f"{name} exited {result.returncode}: {result.stderr.strip()}\n" \
                                   f"stack (exit {rc}) log tail:\n{stack.log()[-2000:]}"
    return result


def nav_items(path: str) -> list[int]:
    """seq of the file's navigation items (MAV_CMD_NAV_*, below 95), the ones MISSION_ITEM_REACHED reports;
    item 0 is home. DO_CHANGE_SPEED (178) is done at once and never "reached"."""
    loader = mavwp.MAVWPLoader()
    loader.load(path)
    return [w.seq for w in (loader.wp(i) for i in range(1, loader.count())) if w.command < 95]


def test_fly_mission_box_reaches_every_item(tmp_path):
    want = nav_items(BOX)
    assert want == [1, 5, 6, 7, 8, 9, 10, 11], want  # take-off, the seven waypoints, the landing
    out = fly(tmp_path, "fly_mission.py", "box").stdout
    reached = [int(s) for s in re.findall(r"reached item (\d+)", out)]
    assert reached == want, f"want items {want} reached in order, got {reached}"
    assert "mission complete" in out and "landed and disarmed" in out
    assert out.rstrip().endswith("fly_mission: COMPLETED"), out[-500:]


def test_fly_guided_box_tracks_the_trajectory(tmp_path):
    out = fly(tmp_path, "fly_guided.py", "box").stdout
    m = re.search(r"tracking error .*?(\d+) samples\): RMS ([\d.]+) m", out)
    assert m, f"no tracking error line in the output:\n{out[-1000:]}"
    samples, rms = int(m.group(1)), float(m.group(2))
    assert samples >= 10 * 200, f"want >= 2000 setpoints (10 Hz over 200 s of sim time), got {samples}"
    assert rms < GUIDED_RMS_BOUND_M, f"want tracking RMS < {GUIDED_RMS_BOUND_M} m, got {rms} m"
    assert "landed and disarmed" in out


def test_fly_mission_missing_file_fails_with_its_path(tmp_path):
    missing = str(tmp_path / "no_such_mission.waypoints")
    result = run_script(tmp_path, "fly_mission.py", missing)  # the file is read before connecting: no stack
    assert result.returncode == 1, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and missing in lines[0] and "FAILED" in lines[0], result.stderr
