"""Fly a mission file with pymavlink: upload it, arm in AUTO, watch it fly, wait for the landing.

    quadsitl run                          # in another terminal (or `quadsitl run --lockstep`)
    python missions/fly_mission.py box    # box, hover, or a .waypoints file (a .plan needs the repository)

What a ground station does with ArduCopter, step by step:
1. listen where the vehicle sends its telemetry (udpin:127.0.0.1:14550) and wait for a HEARTBEAT;
2. read the file with pymavlink's loader (mavwp, as MAVProxy's `wp load`) and upload it:
   MISSION_COUNT, each MISSION_REQUEST_INT answered with that MISSION_ITEM_INT, then MISSION_ACK;
3. wait for the pre-arm bit of SYS_STATUS, switch to AUTO (ArduCopter mode 3) and arm, which
   starts the mission;
4. print each MISSION_ITEM_REACHED and STATUSTEXT until the mission is complete and the vehicle
   has landed and disarmed (a mission that does not end with a landing gets mode LAND).

Every wait, and --timeout, is measured on the vehicle's clock (time_boot_ms of its messages), so
the script works at any simulation speed; only "the vehicle went silent" is wall time. Exit
status 0 when the mission was flown, 1 with a one-line reason otherwise.
"""
import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # for .plan files, if not installed
os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 from the first frame (mavwp then adds mission_type)
from pymavlink import mavutil, mavwp  # noqa: E402

M = mavutil.mavlink
HERE = os.path.dirname(os.path.abspath(__file__))
COPTER_AUTO, COPTER_LAND = 3, 9  # ArduCopter's custom_mode numbers
GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)  # frames whose x, y are latitude, longitude
SILENT_S = 10.0  # wall seconds without a message: the vehicle (or the link) is gone


class Failure(Exception):
    pass


class Vehicle:
    """A pymavlink link to one vehicle; `t_s` is the vehicle's clock (s), from its own messages."""

    def __init__(self, connect: str, timeout_s: float):
        self.conn = mavutil.mavlink_connection(connect, source_system=255, source_component=190)
        self.t_s, self.timeout_s, self.t_end = 0.0, timeout_s, None
        self.beat_wall, self.beat_t = 0.0, -1.0
        hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        if hb is None:
            raise Failure(f"no HEARTBEAT on {connect} in 30 s: is `quadsitl run` running?")
        self.sysid, self.compid = hb.get_srcSystem(), hb.get_srcComponent()

    def recv(self):
        """The vehicle's next message. Sends our HEARTBEAT every second of either clock on the way."""
        if time.monotonic() - self.beat_wall >= 1.0 or self.t_s - self.beat_t >= 1.0:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            self.beat_wall, self.beat_t = time.monotonic(), self.t_s
        while True:
            m = self.conn.recv_match(blocking=True, timeout=SILENT_S)
            if m is None:
                raise Failure(f"no message from the vehicle for {SILENT_S:.0f} s of wall time")
            if m.get_srcSystem() == self.sysid:
                break
        if hasattr(m, "time_boot_ms"):
            self.t_s = m.time_boot_ms / 1000.0
            if self.t_end is None:
                self.t_end = self.t_s + self.timeout_s
        if m.get_type() == "STATUSTEXT":
            print(f"{self.t_s:7.1f} s  STATUSTEXT {m.text}")
        elif m.get_type() == "MISSION_ITEM_REACHED":
            print(f"{self.t_s:7.1f} s  reached item {m.seq}")
        if self.t_end is not None and self.t_s > self.t_end:
            raise Failure(f"not done after --timeout {self.timeout_s:g} s of the vehicle's time")
        return m

    def wait(self, what: str, within_s: float, ok):
        """Read until ok(message) holds; Failure if within_s seconds of the vehicle's time pass first."""
        end = self.t_s + within_s
        while self.t_s < end:
            m = self.recv()
            if ok(m):
                return m
        raise Failure(f"no {what} within {within_s:g} s")

    def command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG; returns the result of its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.sysid, self.compid, cmd, 0, *p)
        return self.wait(f"COMMAND_ACK for command {cmd}", 5.0,
                         lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd).result

    def command_until_accepted(self, what: str, cmd: int, *params: float) -> None:
        """Refused while the estimate is not good enough yet: ask again each second, for 60 s."""
        end = self.t_s + 60.0
        while (result := self.command(cmd, *params)) != M.MAV_RESULT_ACCEPTED:
            print(f"{self.t_s:7.1f} s  {what}: {M.enums['MAV_RESULT'][result].name}, asking again")
            if self.t_s > end:
                raise Failure(f"{what} refused for 60 s")
            t = self.t_s
            self.wait("a second to pass", 2.0, lambda m: self.t_s >= t + 1.0)
        print(f"{self.t_s:7.1f} s  {what}: accepted")


def load_mission(path: str, sysid: int, compid: int) -> list:
    """The file's items as MISSION_ITEM_INT messages, item 0 (home) first."""
    if path.endswith(".plan"):  # QGroundControl's JSON: mavwp reads only QGC WPL, so use the repository's reader
        from mavlink_bridge.mission_files import read_mission
        return [item.to_int_msg(sysid, compid) for item in read_mission(path)]
    loader = mavwp.MAVWPLoader()
    loader.load(path)  # MISSION_ITEM messages, latitude and longitude in degrees
    items = []
    for w in (loader.wp(i) for i in range(loader.count())):
        scale = 1e7 if w.frame in GLOBAL_FRAMES else 1.0  # MISSION_ITEM_INT: degrees * 1e7
        items.append(M.MAVLink_mission_item_int_message(
            sysid, compid, w.seq, w.frame, w.command, w.current, w.autocontinue, w.param1, w.param2, w.param3,
            w.param4, int(round(w.x * scale)), int(round(w.y * scale)), w.z, M.MAV_MISSION_TYPE_MISSION))
    return items


def upload(v: Vehicle, items: list) -> None:
    v.conn.mav.mission_count_send(v.sysid, v.compid, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:  # the vehicle asks for each item in turn, then acknowledges the whole mission
        m = v.wait("MISSION_REQUEST_INT or MISSION_ACK", 10.0,
                   lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        if m.get_type() != "MISSION_ACK":
            v.conn.mav.send(items[m.seq])
        elif m.type == M.MAV_MISSION_ACCEPTED:
            return
        elif m.type != M.MAV_MISSION_INVALID_SEQUENCE:  # (that one is followed by a new request)
            raise Failure(f"mission upload refused: {M.enums['MAV_MISSION_RESULT'][m.type].name}")


def fly(v: Vehicle, items: list) -> None:
    upload(v, items)
    print(f"{v.t_s:7.1f} s  uploaded {len(items)} items")
    v.wait("pre-arm check passed (SYS_STATUS)", 120.0, lambda m: m.get_type() == "SYS_STATUS"
           and m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    # Arming in AUTO starts the mission (as ArduCopter with AUTO_OPTIONS bits 0 and 1 set).
    v.command_until_accepted("mode AUTO", M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_AUTO)
    v.command_until_accepted("arming", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    lands = items[-1].command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    complete, on_ground, disarmed_s = False, False, None
    while not (complete and on_ground and disarmed_s is not None):
        m = v.recv()
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == v.compid:
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed and not complete and m.custom_mode != COPTER_AUTO:
                raise Failure(f"the vehicle left AUTO for mode {m.custom_mode} (a failsafe?)")
            if not armed and disarmed_s is None:
                disarmed_s = v.t_s
        elif kind == "MISSION_CURRENT" and m.mission_state == M.MISSION_STATE_COMPLETE and not complete:
            complete = True
            print(f"{v.t_s:7.1f} s  mission complete")
            if disarmed_s is None and not lands:  # the vehicle would hold there: bring it down
                v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_LAND)
        elif kind == "EXTENDED_SYS_STATE":
            on_ground = m.landed_state == M.MAV_LANDED_STATE_ON_GROUND
        # The disarm, the last MISSION_CURRENT and the landed state come in the same second, in any order.
        if disarmed_s is not None and v.t_s > disarmed_s + 2.0:
            raise Failure("disarmed before the mission was complete" if not complete else
                          "disarmed, but EXTENDED_SYS_STATE does not say on the ground")
    print(f"{v.t_s:7.1f} s  landed and disarmed")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mission", nargs="?", default="box", help="box, hover, or a .waypoints / .plan file")
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550", help="pymavlink address of the vehicle")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after S s of the vehicle's time")
    args = ap.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each line as it happens, also into a pipe or a file
    path = os.path.join(HERE, args.mission + ".waypoints") if args.mission in ("box", "hover") else args.mission
    try:
        load_mission(path, 1, 1)  # read the file before connecting, so that a bad one fails at once
    except (OSError, ValueError, mavwp.MAVWPError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else err
        print(f"fly_mission: FAILED: cannot read mission {path}: {reason}", file=sys.stderr)
        return 1
    try:
        v = Vehicle(args.connect, args.timeout)
        fly(v, load_mission(path, v.sysid, v.compid))
    except Failure as err:
        print(f"fly_mission: FAILED: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("fly_mission: FAILED: interrupted (the vehicle goes on with its mission)", file=sys.stderr)
        return 1
    print("fly_mission: COMPLETED")
    return 0


if __name__ == "__main__":
    sys.exit(main())
