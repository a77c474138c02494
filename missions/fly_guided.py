"""Fly the seed's Box (or Hover) in GUIDED by streaming setpoints from a pymavlink script.

    quadsitl run                          # in another terminal (or `quadsitl run --lockstep`)
    python missions/fly_guided.py box     # or hover

What it does, as any offboard script does with ArduCopter:
1. listen where the vehicle sends its telemetry (udpin:127.0.0.1:14550) and wait for a HEARTBEAT
   and the pre-arm bit of SYS_STATUS;
2. GUIDED (ArduCopter mode 4), arm, and take off to 10 m (MAV_CMD_NAV_TAKEOFF, param7 = 10);
3. for 200 s, at every LOCAL_POSITION_NED (10 Hz of the vehicle's time), sample the seed's cubic
   trajectory (flight.trajectory) at that message's time_boot_ms and send it as a
   SET_POSITION_TARGET_LOCAL_NED, in metres from the take-off point;
4. land (MAV_CMD_NAV_LAND), wait for the disarm, and print the tracking error: the trajectory
   against LOCAL_POSITION_NED, RMS over the 200 s.

The trajectory is sampled on the vehicle's clock, never on the wall clock, so the script flies
the same path whether the simulator runs in real time or 30 times faster. Our HEARTBEAT goes out
every second (of either clock), as a ground station's does: with FS_GCS_ENABLE 1 the vehicle in
GUIDED returns home when they stop for FS_GCS_TIMEOUT (5 s).

Setpoints: by default each one is the trajectory's position, velocity and acceleration (type_mask
0x0C00), which the vehicle follows with the velocity and acceleration as feed-forward, as
ArduCopter does. `--setpoint velocity` sends only the velocity, with a small correction towards
the position; `--setpoint position` only the position: each position alone starts a new
rest-to-rest segment, which lags a moving target by metres.
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # for `flight`, if not installed
os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 from the first frame
from pymavlink import mavutil  # noqa: E402

from flight.trajectory import SEED_DURATION_S, make_scenario  # noqa: E402

M = mavutil.mavlink
COPTER_GUIDED = 4  # ArduCopter's custom_mode number
TAKEOFF_M = 10.0
SILENT_S = 10.0  # wall seconds without a message: the vehicle (or the link) is gone
FULL_STATE = 0x0C00  # type_mask: use position, velocity and acceleration; ignore yaw and yaw rate
VELOCITY_ONLY = 0x0DC7  # type_mask: ignore position, acceleration, yaw and yaw rate
POSITION_ONLY = 0x0DF8  # type_mask: ignore velocity, acceleration, yaw and yaw rate
K_POS = 0.5  # 1/s: velocity added per metre of position error (velocity setpoints only)


class Failure(Exception):
    pass


class Vehicle:
    """A pymavlink link to one vehicle; `t_s` is the vehicle's clock (s), from its own messages."""

    def __init__(self, connect: str):
        self.conn = mavutil.mavlink_connection(connect, source_system=255, source_component=190)
        self.t_s, self.beat_wall, self.beat_t, self.mode = 0.0, 0.0, -1.0, None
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
        if m.get_type() == "STATUSTEXT":
            print(f"{self.t_s:7.1f} s  STATUSTEXT {m.text}")
        elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == self.compid:
            self.mode = m.custom_mode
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

    def position(self):
        """The next LOCAL_POSITION_NED: (time s, (north, east, down) m)."""
        m = self.wait("LOCAL_POSITION_NED", 5.0, lambda m: m.get_type() == "LOCAL_POSITION_NED")
        return self.t_s, (m.x, m.y, m.z)


def fly(v: Vehicle, name: str, mode: str) -> list:
    """The flight; returns the position errors (m) along the trajectory."""
    v.wait("pre-arm check passed (SYS_STATUS)", 120.0, lambda m: m.get_type() == "SYS_STATUS"
           and m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    v.command_until_accepted("mode GUIDED", M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED)
    v.command_until_accepted("arming", M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _, origin = v.position()  # the take-off point: the trajectory is flown from here
    v.command_until_accepted("take-off", M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, TAKEOFF_M)
    # The Box climbs and descends at up to 4.05 m/s: raise the vehicle's limits (2.5 up, 1.5 down).
    for speed_type in (2, 3):  # DO_CHANGE_SPEED speed types: 2 climb, 3 descent
        v.command_until_accepted("vertical speed", M.MAV_CMD_DO_CHANGE_SPEED, speed_type, 5.0, -1)
    v.wait(f"{TAKEOFF_M:g} m", 60.0, lambda m: m.get_type() == "LOCAL_POSITION_NED"
           and origin[2] - m.z > TAKEOFF_M - 0.2 and abs(m.vz) < 0.2)

    # The seed's scenario without its own take-off: it starts at rest 10 m above the origin.
    trajectory = make_scenario(name, takeoff_s=0.0).trajectory
    t0 = v.t_s
    print(f"{t0:7.1f} s  flying the {name} for {SEED_DURATION_S:g} s ({mode} setpoints)")
    errors = []
    t, p = v.position()
    while t - t0 <= SEED_DURATION_S:
        if v.mode != COPTER_GUIDED:
            raise Failure(f"the vehicle left GUIDED for mode {v.mode} (a failsafe?)")
        ref = trajectory.sample(t - t0)
        target = [o + r for o, r in zip(origin, ref.p_ned)]
        errors.append(math.dist(target, p))
        if mode == "full":
            v.conn.mav.set_position_target_local_ned_send(
                int(t * 1000), v.sysid, v.compid, M.MAV_FRAME_LOCAL_NED, FULL_STATE, *target, *ref.v_ned, *ref.a_ned,
                0, 0)
        elif mode == "velocity":
            vel = [rv + K_POS * (tp - pp) for rv, tp, pp in zip(ref.v_ned, target, p)]
            v.conn.mav.set_position_target_local_ned_send(
                int(t * 1000), v.sysid, v.compid, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, *vel, 0, 0, 0, 0, 0)
        else:
            v.conn.mav.set_position_target_local_ned_send(
                int(t * 1000), v.sysid, v.compid, M.MAV_FRAME_LOCAL_NED, POSITION_ONLY, *target, 0, 0, 0, 0, 0, 0, 0, 0)
        t, p = v.position()

    v.command_until_accepted("land", M.MAV_CMD_NAV_LAND)
    v.wait("disarm after the landing", 120.0, lambda m: m.get_type() == "HEARTBEAT"
           and m.get_srcComponent() == v.compid and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    print(f"{v.t_s:7.1f} s  landed and disarmed")
    return errors


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default="box", choices=("box", "hover"))
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550", help="pymavlink address of the vehicle")
    ap.add_argument("--setpoint", default="full", choices=("full", "velocity", "position"),
                    help="what each setpoint holds: position, velocity and acceleration (default), or one of them")
    args = ap.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each line as it happens, also into a pipe or a file
    try:
        errors = fly(Vehicle(args.connect), args.scenario, args.setpoint)
    except Failure as err:
        print(f"fly_guided: FAILED: {err}", file=sys.stderr)
        return 1
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    print(f"tracking error (trajectory vs LOCAL_POSITION_NED, {len(errors)} samples): "
          f"RMS {rms:.2f} m, max {max(errors):.2f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
