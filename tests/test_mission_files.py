"""The seed's Hover and Box as mission files (missions/): what the generator writes, what
pymavlink's own loader (MAVProxy's `wp load`) reads, .plan and .waypoints agreeing, and the Box
file flown by the autopilot with the seed's timing."""
import json
import math
import os
import shutil

import pytest
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot import Mode
from conftest import REPO
from flight.trajectory import box_waypoints_ned
from mavlink_bridge import mission_files
from mavlink_bridge.mission_files import MissionFileError, read_mission, read_plan, read_waypoints
from mavlink_bridge.vehicle import VehicleFace, check_mission_item
from test_autopilot_core import Loop

M = mavlink
MISSIONS = os.path.join(REPO, "missions")
FILES = ("box.waypoints", "box.plan", "hover.waypoints", "hover.plan")


def test_the_files_in_the_repository_are_what_the_generator_writes(tmp_path):
    from missions.make_missions import main
    main(["--out", str(tmp_path)])
    for name in FILES:
        with open(os.path.join(MISSIONS, name)) as a, open(tmp_path / name) as b:
            assert a.read() == b.read(), f"missions/{name} is stale: run python missions/make_missions.py"


@pytest.mark.parametrize("name", ["box", "hover"])
def test_mavproxys_loader_and_ours_read_the_same_mission_from_both_formats(name):
    mission_files.mavwp_ready()
    loader = mavwp.MAVWPLoader()
    loader.load(os.path.join(MISSIONS, f"{name}.waypoints"))
    ours = read_waypoints(os.path.join(MISSIONS, f"{name}.waypoints"))
    plan = read_plan(os.path.join(MISSIONS, f"{name}.plan"))
    assert loader.count() == len(ours) == len(plan)
    for k, (it, pl) in enumerate(zip(ours, plan)):
        w = loader.wp(k)
        assert (w.seq, w.frame, w.command) == (it.seq, it.frame, it.command) == (pl.seq, pl.frame, pl.command)
        assert it.lat_deg == pytest.approx(w.x, abs=1e-8) and it.x == pl.x and it.y == pl.y and it.z == pl.z
        assert check_mission_item(it) == M.MAV_MISSION_ACCEPTED
    assert ours[0].frame == M.MAV_FRAME_GLOBAL and ours[0].command == M.MAV_CMD_NAV_WAYPOINT  # home row
    with open(os.path.join(MISSIONS, f"{name}.plan")) as f:
        json.loads(f.read(), parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))  # QGC's parser is strict


def test_the_box_file_flies_the_seeds_box_in_its_time():
    """Six segments of 200/6 s each between the seed's waypoints, every waypoint reached within
    WPNAV_RADIUS, then the landing at home and the disarm."""
    loop = Loop(seed=13)
    ap = loop.ap
    face = VehicleFace(ap)
    face.set_mission_items(read_mission(os.path.join(MISSIONS, "box.waypoints")))
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    assert ap.set_mode(Mode.GUIDED).ok and ap.arm().ok and ap.start_mission().ok
    reached = {}
    n_wp = len(box_waypoints_ned())

    def record():
        for e in loop.events:
            if e.name == "REACHED":
                seq = int(e.text.split("#")[1])
                if seq not in reached:
                    reached[seq] = (e.time_us / 1e6, tuple(loop.sim.truth().x[9:12]))
        return not ap.armed

    loop.run_until(record, 300.0, "the Box flown and landed")
    waypoints = box_waypoints_ned()
    times = [reached[seq][0] for seq in range(5, 5 + n_wp - 1)]
    segment = 200.0 / 6
    for k in range(1, len(times)):
        assert times[k] - times[k - 1] == pytest.approx(segment, abs=0.5), (k, times)
    for k, seq in enumerate(range(5, 5 + n_wp - 1), start=1):
        assert math.dist(reached[seq][1], waypoints[k]) < 2.0, (seq, reached[seq][1], waypoints[k])
    x = loop.sim.truth().x
    assert math.hypot(x[9], x[10]) < 1.0 and x[11] == 0.0


def test_bad_files_say_what_is_wrong(tmp_path):
    bad = tmp_path / "bad.waypoints"
    shutil.copy(os.path.join(MISSIONS, "box.waypoints"), bad)
    rows = bad.read_text().splitlines()
    cells = rows[6].split("\t")
    cells[8] = "95.0"
    rows[6] = "\t".join(cells)
    bad.write_text("\n".join(rows) + "\n")
    with pytest.raises(MissionFileError, match=r"item 5 .*INVALID_PARAM5_X"):
        read_mission(bad)
    plan = tmp_path / "bad.plan"
    plan.write_text(json.dumps({"fileType": "Survey"}))
    with pytest.raises(MissionFileError, match="fileType 'Survey'"):
        read_mission(plan)
    junk = tmp_path / "junk.txt"
    junk.write_text("hello")
    with pytest.raises(MissionFileError, match="neither"):
        read_mission(junk)

