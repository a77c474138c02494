"""Writes the seed's Hover and Box as mission files (run from the repository root):

    python missions/make_missions.py [--out missions]

- box.waypoints / box.plan: home at the seed's origin; take-off to 10 m; the speeds that make each
  of the Box's six cubic segments last 200/6 s as the seed's do (the vehicle times a rest-to-rest
  segment as T = 1.5 d / v: 4.5 m/s for the 100 m sides, 4.05 m/s up and down for the 90 m
  climbs and descents); the seven waypoints of flight.trajectory.BOX_WAYPOINTS_XYUP_M (the first
  is the take-off point, reached by the climb); land where it started.
- hover.waypoints / hover.plan: take-off to 10 m, hold 200 s (NAV_LOITER_TIME), land.

Altitudes are relative to home (frame 3, MAV_FRAME_GLOBAL_RELATIVE_ALT); positions are the NED
waypoints converted to WGS84 about the seed's origin. tests/test_mission_files.py checks that the
files in the repository are what this script writes.
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flight.trajectory import HOVER_ALTITUDE_M, SEED_DURATION_S, box_waypoints_ned  # noqa: E402
from mavlink_bridge.mission import MissionItem  # noqa: E402
from mavlink_bridge.mission_files import write_plan, write_waypoints  # noqa: E402
from quadmodel.geodesy import LocalFrame  # noqa: E402

M = mavlink
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT


def _at(frame: LocalFrame, n: float, e: float):
    lat, lon, _ = frame.to_geodetic(n, e, 0.0)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def _home(frame: LocalFrame) -> MissionItem:
    lat, lon = _at(frame, 0.0, 0.0)
    return MissionItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, lat, lon, frame.alt0_m)


def _cmd(seq, command, p1=0.0, p2=0.0, p3=0.0, p4=0.0, frame=M.MAV_FRAME_MISSION, x=0, y=0, z=0.0) -> MissionItem:
    return MissionItem(seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z)


def box_items(frame: LocalFrame) -> list:
    wp = box_waypoints_ned()
    segment_s = SEED_DURATION_S / (len(wp) - 1)
    horizontal = 1.5 * 100.0 / segment_s  # every side of the Box is 100 m
    vertical = 1.5 * abs(wp[3][2] - wp[2][2]) / segment_s  # the climb (and the descent) is 90 m
    items = [_home(frame),
             _cmd(1, M.MAV_CMD_NAV_TAKEOFF, frame=REL, z=-wp[0][2]),
             _cmd(2, M.MAV_CMD_DO_CHANGE_SPEED, 1, horizontal, -1),
             _cmd(3, M.MAV_CMD_DO_CHANGE_SPEED, 2, vertical, -1),
             _cmd(4, M.MAV_CMD_DO_CHANGE_SPEED, 3, vertical, -1)]
    for n, e, d in wp[1:]:
        lat, lon = _at(frame, n, e)
        items.append(_cmd(len(items), M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, REL, lat, lon, -d))  # yaw 0: keep heading
    items.append(_cmd(len(items), M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, REL, *_at(frame, 0.0, 0.0), 0.0))
    return items


def hover_items(frame: LocalFrame) -> list:
    lat, lon = _at(frame, 0.0, 0.0)
    return [_home(frame),
            _cmd(1, M.MAV_CMD_NAV_TAKEOFF, frame=REL, z=HOVER_ALTITUDE_M),
            _cmd(2, M.MAV_CMD_NAV_LOITER_TIME, SEED_DURATION_S, 0, 0, 0, REL, lat, lon, HOVER_ALTITUDE_M),
            _cmd(3, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, REL, lat, lon, 0.0)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = ap.parse_args(argv)
    frame = LocalFrame.seed()
    for name, items in (("box", box_items(frame)), ("hover", hover_items(frame))):
        write_waypoints(os.path.join(args.out, f"{name}.waypoints"), items)
        write_plan(os.path.join(args.out, f"{name}.plan"), items)
    return 0


if __name__ == "__main__":
    sys.exit(main())
