"""The vehicle over real UDP with pymavlink, as a ground station script drives it.

The lone-vehicle tests run `quadsitl vehicle` with no simulator or estimator (nothing to fly on:
every refusal is deterministic). The flight tests run `quadsitl run --lockstep`.
"""
from __future__ import annotations

import math
import os
import signal
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import free_udp_port, port_is_free
from mavlink_bridge.params import PARAMETERS
from vehicle_client import Gcs, RunStack

M = mavlink
GUIDED, AUTO, LOITER, RTL, LAND, ALT_HOLD, STABILIZE = 4, 3, 5, 6, 9, 2, 0
POS_MASK, VEL_MASK = 0x0DF8, 0x0DC7


@pytest.fixture
def lone_vehicle(processes, tmp_path):
    gcs_port, vehicle_port = free_udp_port(), free_udp_port()
    params = tmp_path / "vehicle.parm"
    proc = processes.start("-m", "quadsitl", "vehicle", "--port", str(free_udp_port()),
                           "--sim", f"127.0.0.1:{free_udp_port()}", "--estimator", f"127.0.0.1:{free_udp_port()}",
                           "--gcs-port", str(vehicle_port), "--out", f"127.0.0.1:{gcs_port}",
                           "--params", str(params), "--quiet")
    gcs = Gcs(gcs_port)
    yield gcs, proc, params, vehicle_port
    gcs.close()


def test_lone_vehicle_identity_and_refusals(lone_vehicle):
    gcs, proc, params, vehicle_port = lone_vehicle
    hb = gcs.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, STABILIZE)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY and hb.get_srcSystem() == 1

    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    ver = gcs.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION", 5, "AUTOPILOT_VERSION")
    for cap in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST, M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert ver.capabilities & cap
    assert ver.flight_sw_version and ver.uid

    ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED
    assert "PreArm: waiting for the estimator" in gcs.wait_text("PreArm")
    for mode in (GUIDED, AUTO, LOITER, RTL):
        assert gcs.set_mode(mode).result == M.MAV_RESULT_FAILED, mode
    assert gcs.set_mode(77).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(31999).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == M.MAV_RESULT_FAILED
    assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, -1).result == M.MAV_RESULT_DENIED
    assert gcs.command(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_FAILED

    # A setpoint with a partial position mask is refused and says why.
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DFA, 1, 2, 3, 0, 0, 0, 0, 0, 0,
                                               0, 0)
    ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 84, 5, "setpoint refusal")
    assert ack.result == M.MAV_RESULT_DENIED
    assert "type_mask 0x0DFA" in gcs.wait_text("type_mask")

    # A mission item out of order: MISSION_ACK INVALID_SEQUENCE, then the expected item is asked again.
    gcs.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    req = gcs.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT", 5, "MISSION_REQUEST_INT")
    assert req.seq == 0
    gcs.mav.mission_item_int_send(1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                  0, 0, 0, 0, 0, 0, 10, M.MAV_MISSION_TYPE_MISSION)
    nack = gcs.wait(lambda m: m.get_type() == "MISSION_ACK", 5, "MISSION_ACK")
    assert nack.type == M.MAV_MISSION_INVALID_SEQUENCE

    # Parameters: the whole table, and a refused set echoes the old value.
    gcs.mav.param_request_list_send(1, 1)
    values = {}
    while len(values) < len(PARAMETERS):
        pv = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE", 10, "PARAM_VALUE")
        values[pv.param_index] = pv
    assert {pv.param_count for pv in values.values()} == {len(PARAMETERS)}
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 99999.0, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED", 5, "echo")
    assert echo.param_value == 500.0
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 800.0, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED"
                    and m.param_value == 800.0, 5, "accepted echo")
    assert "WPNAV_SPEED=800" in params.read_text()

    # Garbage on the vehicle's own port changes nothing: it still answers.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for junk in (b"\xfd\x09\x00\x00\x00\xff\xbe\x4c\x00\x00garbage", os.urandom(300), b"\xfe"):
            s.sendto(junk, ("127.0.0.1", vehicle_port))
    assert gcs.command(M.MAV_CMD_GET_HOME_POSITION).result == M.MAV_RESULT_FAILED  # no home yet
    assert proc.poll() is None


def _upload(gcs: Gcs, items) -> int:
    gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        m = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 10, "mission request")
        if m.get_type() == "MISSION_ACK":
            return m.type
        gcs.mav.send(items[m.seq])


def _item(seq, frame, cmd, lat, lon, alt, p1=0.0):
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, p1, 0, 0, 0, int(lat * 1e7), int(lon * 1e7),
                                              alt, M.MAV_MISSION_TYPE_MISSION)


def _take_off(gcs: Gcs, alt: float = 10.0) -> None:
    gcs.heartbeat()
    gcs.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
    gcs.command_until_accepted(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt).result == M.MAV_RESULT_ACCEPTED
    gcs.wait_altitude(above_m=alt - 0.5, timeout=60)


def _near_local(gcs, x, y, z, tol=1.0, timeout=60):
    return gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1
                    and abs(m.x - x) < tol and abs(m.y - y) < tol and abs(m.z - z) < tol, timeout,
                    f"LOCAL_POSITION_NED near ({x}, {y}, {z})")


def test_guided_setpoints_mission_and_rtl(vehicle_stack):
    gcs = Gcs(vehicle_stack.gcs_port)
    try:
        _take_off(gcs, 10.0)
        gcs.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == M.MAV_LANDED_STATE_IN_AIR,
                 10, "landed state IN_AIR once the take-off is over")
        home = gcs.wait(lambda m: m.get_type() == "HOME_POSITION", 10, "HOME_POSITION")
        lpn = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 5, "LOCAL_POSITION_NED")
        x0, y0 = lpn.x, lpn.y

        # Position target (LOCAL_NED), then a velocity target that times out and stops the vehicle.
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_MASK, x0 + 20, y0, -10,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
        _near_local(gcs, x0 + 20, y0, -10)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_MASK, 0, 0, 0, 0, 2.0, 0,
                                                   0, 0, 0, 0, 0)
        moving = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1
                          and m.vy > 1.5, 30, "moving east")
        gcs.wait_text("Guided target timed out")
        stopped = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1
                           and abs(m.vy) < 0.2, 30, "stopped")
        assert stopped.y - moving.y > 2.0

        # AUTO without a mission is refused; then a mission: home, two waypoints, RTL.
        assert gcs.set_mode(AUTO).result == M.MAV_RESULT_FAILED
        lat0, lon0 = home.latitude * 1e-7, home.longitude * 1e-7
        dlat = 30.0 / 111_320.0
        items = [_item(0, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, lat0, lon0, home.altitude * 1e-3),
                 _item(1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, lat0 + dlat, lon0, 12, p1=1.0),
                 _item(2, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, lat0, lon0, 12),
                 _item(3, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0)]
        assert _upload(gcs, items) == M.MAV_MISSION_ACCEPTED
        gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        count = gcs.wait(lambda m: m.get_type() == "MISSION_COUNT", 5, "MISSION_COUNT")
        assert count.count == 4
        assert gcs.command(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_mode(AUTO, 10)
        gcs.wait(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 2, 90, "item 2 reached")
        assert gcs.reached[:2] == [1, 2]
        cur = gcs.wait(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == 3, 10, "MISSION_CURRENT 3")
        assert cur.total == 3
        gcs.wait_armed(False, timeout=120)  # RTL lands and disarms
        assert any("Disarming motors: landed" in t for t in gcs.texts)
        last = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 5, "position")
        assert abs(last.lat - home.latitude) < 30 and abs(last.lon - home.longitude) < 40  # within ~0.3 m of home
    finally:
        gcs.close()
    assert "Traceback" not in vehicle_stack.log()


def test_a_script_that_sends_no_heartbeat_flies_guided_with_long_pauses(vehicle_stack):
    """As with ArduCopter (FS_GCS_ENABLE 0 by default), a plain pymavlink script that sends no
    HEARTBEAT of its own and pauses between commands keeps its vehicle: no GCS failsafe, and the
    setpoint after the pause is flown."""
    gcs = Gcs(vehicle_stack.gcs_port)
    try:
        _take_off(gcs, 10.0)  # commands only: this ground station never heartbeats
        clock = vehicle_stack.clock
        t0_sim, t0_wall = clock.now_s(), time.monotonic()
        while clock.now_s() - t0_sim < 8.0 or time.monotonic() - t0_wall < 6.0:  # past FS_GCS_TIMEOUT (5 s) on both clocks
            gcs.catch_up()
            time.sleep(0.1)
        lpn = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcComponent() == 1, 5,
                       "LOCAL_POSITION_NED")
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, lpn.x + 5.0, lpn.y,
                                                   lpn.z, 0, 0, 0, 0, 0, 0, 0, 0)
        _near_local(gcs, lpn.x + 5.0, lpn.y, lpn.z, tol=0.5, timeout=30)
        assert not any("GCS failsafe" in t for t in gcs.texts), gcs.texts[-5:]
        gcs.wait_mode(GUIDED, 5)
    finally:
        gcs.close()


def test_gcs_failsafe_judges_the_link_by_heartbeats(vehicle_stack):
    """FS_GCS_ENABLE 1: a ground station whose HEARTBEATs stop gets its failsafe (RTL) after
    FS_GCS_TIMEOUT of both clocks, even while it goes on sending commands."""
    gcs = Gcs(vehicle_stack.gcs_port)
    try:
        gcs.heartbeat()
        for name, value in ((b"FS_GCS_ENABLE", 1.0), (b"FS_GCS_TIMEOUT", 2.0)):
            gcs.mav.param_set_send(1, 1, name, value, M.MAV_PARAM_TYPE_REAL32)
            gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name.decode()
                     and m.param_value == value, 5, f"{name.decode()} echo")
        beating = threading.Event()
        beating.set()

        last_beat = [time.monotonic()]

        def beat():  # a ground station's heartbeat (2 Hz of wall time), until the test stops it
            while beating.is_set():
                gcs.send_heartbeat()
                last_beat[0] = time.monotonic()
                time.sleep(0.5)

        heart = threading.Thread(target=beat, daemon=True)
        heart.start()
        _take_off(gcs, 10.0)
        beating.clear()
        heart.join()
        end = time.monotonic() + 30.0
        while not any("GCS failsafe" in t for t in gcs.texts):  # commands go on; they do not count
            assert time.monotonic() < end, f"no GCS failsafe in 30 s; last STATUSTEXTs {gcs.texts[-5:]}"
            gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 5.0, -1, 0, 0, 0, 0)
            gcs.recv(timeout=0.25)
            gcs.catch_up()
        assert time.monotonic() - last_beat[0] >= 1.9  # the timeout runs in wall time too
        gcs.wait_mode(RTL, 5)
    finally:
        gcs.close()


def test_alt_hold_with_sticks(tmp_path):
    """ALT_HOLD on MANUAL_CONTROL: throttle above mid-stick climbs, mid-stick stops the climb and
    holds the height. The sticks move in the ground-station sync (every 100 ms of sim time), as a
    joystick would at 10 Hz in real time; without it their timing in sim time is the wall's."""
    from vehicle_client import fly_synchronised
    stack = RunStack(tmp_path, "--gcs-sync", "10", seed=2)
    gcs = Gcs(stack.gcs_port)
    state = {"z": 0, "phase": "arm", "centred_at": None}
    heights = []

    def on_sync(t_s):
        gpi = gcs.last.get("GLOBAL_POSITION_INT")
        h = gpi.relative_alt / 1000 if gpi is not None else 0.0
        if state["phase"] == "arm" and t_s >= 3.0:
            gcs.mav.manual_control_send(1, 0, 0, 0, 0, 0)
            if gcs.set_mode(ALT_HOLD).result == M.MAV_RESULT_ACCEPTED and \
                    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED:
                state["phase"], state["z"] = "climb", 900
        elif state["phase"] == "climb" and h > 8.0:
            state["phase"], state["z"], state["centred_at"] = "hold", 500, (t_s, h)
        elif state["phase"] == "hold" and t_s > state["centred_at"][0] + 3.0:
            heights.append(h)
        gcs.mav.manual_control_send(1, 0, 0, state["z"], 0, 0)

    try:
        fly_synchronised(gcs, on_sync, 60.0)
    finally:
        gcs.close()
        stack.stop()
    assert state["centred_at"] is not None, "never climbed past 8 m"
    h0 = state["centred_at"][1]
    assert len(heights) > 100
    assert h0 < min(heights) and max(heights) < h0 + 2.5, (h0, min(heights), max(heights))  # the climb stops
    assert max(heights) - min(heights) < 0.5, (min(heights), max(heights))  # and the height holds
    assert not any("failsafe" in t for t in gcs.texts), gcs.texts


def test_run_stops_all_three_on_sigterm(tmp_path):
    stack = RunStack(tmp_path)
    gcs = Gcs(stack.gcs_port)
    try:
        gcs.heartbeat()
        time.sleep(0.5)
    finally:
        gcs.close()
    stack.proc.send_signal(signal.SIGINT)
    assert stack.stop() == 0
    assert stack.ports_free()
    out = stack.log()
    for name in ("sitl:", "estimator:", "vehicle:"):
        assert name in out
    assert "Traceback" not in out
    assert port_is_free(stack.vehicle_port)


def test_estimator_killed_in_flight_lands_on_the_fallback_and_a_restart_is_picked_up(processes, tmp_path):
    from vehicle_client import ProcessStack
    stack = ProcessStack(processes, tmp_path)
    gcs = Gcs(stack.gcs_port)
    try:
        _take_off(gcs, 20.0)
        stack.kill_estimator()
        text = gcs.wait_text("EKF failsafe", timeout=30)
        assert "estimator silent" in text
        gcs.wait_mode(LAND, 10)
        gcs.wait_altitude(below_m=17.0, timeout=60)  # descending on the fallback
        stack.restart_estimator()
        gcs.wait_text("EKF back", timeout=60)
        gcs.wait_armed(False, timeout=120)
        assert any("Disarming motors: landed" in t for t in gcs.texts)
    finally:
        gcs.close()
        stack.close()
    sim_log = (tmp_path / "sim.log").read_text()
    assert "CRASHED" not in sim_log and "Traceback" not in (tmp_path / "vehicle.log").read_text()


def _count(gcs, mtype, sim_seconds, settle_s=1.0):
    """Messages of mtype from the vehicle in sim_seconds of sim time (ATTITUDE's stamps), after
    settle_s of sim time for a request to take effect (the socket may hold older telemetry)."""
    first = gcs.wait(lambda m: m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1, 10, "ATTITUDE")
    t0, n = first.time_boot_ms + settle_s * 1000, 0
    while True:
        m = gcs.recv(timeout=10)
        assert m is not None
        if m.get_srcComponent() != 1 or not hasattr(m, "time_boot_ms") or m.time_boot_ms < t0:
            continue
        if m.get_type() == mtype:
            n += 1
        if m.get_type() == "ATTITUDE" and m.time_boot_ms - t0 >= sim_seconds * 1000:
            return n


def test_commands_over_the_wire(vehicle_stack):
    gcs = Gcs(vehicle_stack.gcs_port)
    try:
        _take_off(gcs, 10.0)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_DENIED  # flying
        ack = gcs.command(M.MAV_CMD_GET_HOME_POSITION)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        home = gcs.wait(lambda m: m.get_type() == "HOME_POSITION", 5, "HOME_POSITION")

        # Streams: ATTITUDE at 50 Hz of sim time, GLOBAL_POSITION_INT stopped, then back.
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000).result == 0
        n = _count(gcs, "ATTITUDE", 4.0)
        assert 195 <= n <= 205, n
        gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0)
        assert _count(gcs, "GLOBAL_POSITION_INT", 2.0) == 0
        gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1)
        assert 9 <= _count(gcs, "GLOBAL_POSITION_INT", 2.0) <= 11

        # DO_CHANGE_SPEED then DO_REPOSITION (COMMAND_INT, relative altitude): 30 m north at <= 2 m/s.
        assert gcs.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1).result == M.MAV_RESULT_ACCEPTED
        lat = home.latitude + int(30.0 / 111_320.0 * 1e7)
        gcs.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                 -1, 0, 0, float("nan"), lat, home.longitude, 12.0)
        ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_REPOSITION, 10, "ACK")
        assert ack.result == M.MAV_RESULT_ACCEPTED
        speeds = []
        arrived = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and speeds.append(math.hypot(m.vx, m.vy))
                           is None and abs(m.lat - lat) < 10 and abs(m.relative_alt - 12000) < 300
                           and abs(m.vx) < 10, 60, "at the reposition target")
        assert 1.0 < max(speeds) / 100 <= 2.3, max(speeds)
        assert arrived

        # RTL and LAND by command; the vehicle disarms itself on the ground.
        assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_mode(RTL, 10)
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        gcs.wait_mode(LAND, 10)
        gcs.wait_armed(False, timeout=120)
    finally:
        gcs.close()


def test_lockstep_waits_out_a_stalled_estimator_and_run_survives_a_dead_one(vehicle_stack):
    """In lockstep a stalled estimator (SIGSTOP for 0.4 s of wall time) costs no sim time flown
    without an estimate; one that dies under `quadsitl run` triggers the EKF failsafe, and the
    simulator and the vehicle go on until the landing."""
    gcs = Gcs(vehicle_stack.gcs_port)
    try:
        _take_off(gcs, 15.0)
        est = vehicle_stack.child("estimator")
        os.kill(est, signal.SIGSTOP)
        time.sleep(0.4)
        os.kill(est, signal.SIGCONT)
        hover_to = gcs.wait(lambda m: m.get_type() == "ATTITUDE", 5, "ATTITUDE").time_boot_ms + 5000
        gcs.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > hover_to, 30, "5 s more of hover")
        assert not any("failsafe" in t for t in gcs.texts), gcs.texts
        os.kill(est, signal.SIGKILL)
        gcs.wait_text("EKF failsafe", timeout=30)
        gcs.wait_armed(False, timeout=120)
        assert vehicle_stack.proc.poll() is None  # run goes on without its estimator
    finally:
        gcs.close()
    log = vehicle_stack.log()
    assert "the estimator exited with status 137 (signal SIGKILL)" in log and "CRASHED" not in log


class _Script:
    """GUIDED, arm and take off once the vehicle allows it, then a position target at 30 s: a
    script whose every decision rests on what it has read. `client` has set_mode(mode),
    command(cmd, *params) -> ACK and send(msg)."""

    def __init__(self, client):
        self.client = client
        self.phase = "arm"

    def on_sync(self, t_s: float) -> None:
        c = self.client
        if self.phase == "arm" and t_s >= 5.0:
            if c.set_mode(GUIDED).result == M.MAV_RESULT_ACCEPTED:
                assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
                assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == M.MAV_RESULT_ACCEPTED
                self.phase = "up"
        elif self.phase == "up" and t_s >= 30.0:
            c.send(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_MASK, 20, 10,
                                                                   -15, 0, 0, 0, 0, 0, 0, 0, 0))
            self.phase = "target"


SCRIPT_END_S = 45.0


def _scripted_flight(tmp_path, seed):
    """The script over UDP, through `quadsitl run --lockstep --gcs-sync 10`."""
    from vehicle_client import fly_synchronised
    tmp_path.mkdir()
    stack = RunStack(tmp_path, "--gcs-sync", "10", seed=seed)
    gcs = Gcs(stack.gcs_port)
    gcs.send = gcs.mav.send
    try:
        log = fly_synchronised(gcs, _Script(gcs).on_sync, SCRIPT_END_S)
    finally:
        gcs.close()
        stack.stop()
    return log


class _InProcessClient:
    """The same script's calls, as frames handed to the vehicle node of an in-process stack
    between ticks (runtime.lockstep), its replies parsed as a ground station parses them."""

    def __init__(self, stack):
        from mavlink_bridge.codec import Codec
        self.stack = stack
        self.codec = Codec(255, 190)

    def send(self, msg):
        return self.codec.parse(self.stack.to_vehicle(self.codec.pack(msg)))

    def telemetry(self):
        return [m for d in self.stack.take_telemetry() for m in self.codec.parse(d)]

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        return next(m for m in self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
                    if m.get_type() == "COMMAND_ACK")

    def set_mode(self, mode):
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def _in_process_stack(seed, gcs_sync_ticks=0):
    """The nodes `quadsitl run --lockstep` runs (ins, default parameters), in one process."""
    import argparse
    import estimator
    from mavlink_bridge.vehicle_main import make_face
    from runtime.estimator_node import EstimatorNode
    from runtime.lockstep import InProcessStack
    from runtime.sim_node import SimNode
    from runtime.vehicle_node import VehicleNode
    from sitl.simulation import Simulation
    return InProcessStack(SimNode(Simulation(seed=seed)), EstimatorNode(lambda **kw: estimator.make("ins", **kw)),
                          VehicleNode(make_face(argparse.Namespace(params=None)), gcs_sync_ticks=gcs_sync_ticks))


def _scripted_flight_in_process(seed):
    stack = _in_process_stack(seed)
    client = _InProcessClient(stack)
    script = _Script(client)
    log = []
    while stack.tick():
        t_us = stack.time_us - 10_000  # the tick just decided
        for m in client.telemetry():
            if m.get_type() == "GLOBAL_POSITION_INT":
                log.append((m.get_type(), tuple(m.to_dict().items())))
        if (t_us // 10_000) % 10 == 0:
            if t_us / 1e6 >= SCRIPT_END_S:
                return log
            script.on_sync(t_us / 1e6)
    return log


def test_a_script_in_the_ground_station_sync_flies_the_same_flight_every_time(tmp_path):
    """`--gcs-sync`: the simulated clock waits for the script at every sync point, so two runs of
    one script with one seed give the same telemetry, value for value (and another seed does not)."""
    first = _scripted_flight(tmp_path / "a", 3)
    second = _scripted_flight(tmp_path / "b", 3)
    assert len(first) > 300 and first == second
    heights = [dict(f)["relative_alt"] for _, f in first]
    assert max(heights) > 14_000  # it flew: took off and climbed to the target
    assert _scripted_flight(tmp_path / "c", 4) != first


def test_the_in_process_pipeline_flies_the_udp_flight_exactly(tmp_path):
    """runtime.lockstep (the three processes' nodes in one process) and the processes over UDP,
    with one script in the ground-station sync: the same telemetry, value for value."""
    in_process = _scripted_flight_in_process(3)
    assert len(in_process) > 300 and max(dict(f)["relative_alt"] for _, f in in_process) > 14_000
    assert in_process == _scripted_flight(tmp_path / "udp", 3)


def test_a_ground_station_that_stops_answering_the_sync_costs_one_wait_not_one_per_sync():
    """--gcs-sync: after one unanswered sync the vehicle sends the requests without waiting for
    them (a dead script must not hold the clock 10 s at every sync), until one is answered again."""
    stack = _in_process_stack(1, gcs_sync_ticks=10)
    vehicle = stack.vehicle
    vehicle.gcs_sync_wait_s = 0.0  # every wait times out at once
    client = _InProcessClient(stack)
    for _ in range(35):
        assert stack.tick()
    assert vehicle.sync_abandoned and vehicle.waiting_for_sync is None and vehicle.ticks == 35
    ts1 = [m.ts1 for m in client.telemetry() if m.get_type() == "TIMESYNC"][-1]
    client.send(M.MAVLink_timesync_message(1, ts1))  # an answer: the next sync is waited for again
    vehicle.gcs_sync_wait_s = 10.0
    for _ in range(10):
        stack.tick()
        if vehicle.waiting_for_sync is not None:
            break
    assert not vehicle.sync_abandoned and vehicle.waiting_for_sync is not None and vehicle.ticks == 41


def test_a_command_sink_gets_each_command_as_it_is_decided_and_the_same_frames():
    """`VehicleNode.command_sink` (the vehicle process sends each command to the simulator with
    it): in a scripted take-off, every command frame reaches the sink inside its tick's
    decision, before that tick's telemetry is made, and the frames, in order, are those a node
    without a sink gives its simulator through `take_commands`; a resend for a tick the
    simulator sends again goes to the sink too."""
    queued, sunk = _in_process_stack(2), _in_process_stack(2)
    vehicle = sunk.vehicle
    flown, seen = [], []
    receive = queued.sim.receive

    def into_queued_sim(frame):
        flown.append(frame)
        return receive(frame)

    queued.sim.receive = into_queued_sim

    def sink(frame):
        seen.append((frame, vehicle.ticks, len(vehicle.telemetry)))
        sunk.sim.receive(frame)  # as the process sends it: the simulator has it when the tick ends

    vehicle.command_sink = sink
    scripts = [_Script(_InProcessClient(stack)) for stack in (queued, sunk)]
    for k in range(1200):  # 12 s: armed at 5 s, taking off
        assert queued.tick() and sunk.tick()
        if k % 10 == 0:
            for script in scripts:
                script.on_sync(k / 100)
    assert vehicle.take_commands() == [] and queued.vehicle.face.autopilot.armed
    sent = [f for f, _, _ in seen]
    assert sent == flown and len(set(sent[-500:])) == 500  # flying: every command its own
    ticks_before = [t for _, t, _ in seen]
    assert ticks_before[1:] == list(range(1200))  # inside the decision of tick k: k ticks finished
    # the 10 Hz ticks send telemetry: each one's came after its command (seen[k + 1] is tick k's)
    telemetry_before = [n for _, _, n in seen]
    assert all(telemetry_before[k + 2] > telemetry_before[k + 1] for k in range(10, 1191, 10))
    # the simulator's datagram of a tick decided already, again (our command for it was lost):
    # the command stamped with that tick goes out again, through the sink
    t_last = vehicle.face.now_us
    before = next(f for f in sent if sunk.sim.codec.parse(f)[0].time_usec == t_last)
    vehicle.receive_sim(sunk.sim.codec.pack(M.MAVLink_highres_imu_message(t_last, *[0.0] * 13, 0, 0)), 0.0)
    assert len(seen) == 1202 and seen[-1][0] == before
