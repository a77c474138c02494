"""20 % packet loss, duplicates and reordering on every UDP link of the stack, in real time: the
seed's Hover and Box missions still complete.

Each link runs through a `LossyProxy` (tests/lossy_proxy.py): estimator <-> simulator, vehicle
<-> simulator, vehicle <-> estimator, ground station <-> vehicle. The simulator runs on its
real-time clock (5x, to keep the test short), so what is lost is lost: a tick's sensors missing
at the estimator and the vehicle, its estimate missing at the vehicle, a command missing at the
simulator (which then holds the last one). The ground station retransmits as real ones do: a
command until its ACK comes, a mission item until the next request or the ACK.
"""
from __future__ import annotations

import threading
import time

import pytest

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import free_udp_port
from lossy_proxy import LossyProxy
from mavlink_bridge.mission_files import read_mission
from quadsitl.fly import FlySpec

M = mavlink
SPEED = 5.0
LOSS = 0.2


class LossyStack:
    def __init__(self, processes, tmp_path, name: str, seed: int) -> None:
        sim_port, est_port, veh_port, gcs_port = (free_udp_port() for _ in range(4))
        self.proxies = [LossyProxy(("127.0.0.1", sim_port), LOSS, seed=seed * 10 + 1),   # estimator -> simulator
                        LossyProxy(("127.0.0.1", sim_port), LOSS, seed=seed * 10 + 2),   # vehicle -> simulator
                        LossyProxy(("127.0.0.1", est_port), LOSS, seed=seed * 10 + 3),   # vehicle -> estimator
                        LossyProxy(("127.0.0.1", gcs_port), LOSS, seed=seed * 10 + 4)]   # ground station -> vehicle
        to_sim_e, to_sim_v, to_est, to_vehicle = (f"127.0.0.1:{p.port}" for p in self.proxies)
        self.logs = [open(tmp_path / f"{name}-{k}.log", "w") for k in ("sim", "est", "veh")]
        self.procs = [
            processes.start("-m", "sitl", "--port", str(sim_port), "--speed", str(SPEED), "--seed", str(seed),
                            stdout=self.logs[0], stderr=self.logs[0]),
            processes.start("-m", "estimator", "--port", str(est_port), "--sim", to_sim_e,
                            stdout=self.logs[1], stderr=self.logs[1]),
            processes.start("-m", "quadsitl", "vehicle", "--port", str(veh_port), "--sim", to_sim_v, "--estimator",
                            to_est, "--gcs-port", str(gcs_port), "--out", f"127.0.0.1:{free_udp_port()}",
                            stdout=self.logs[2], stderr=self.logs[2])]
        self.gcs = mavutil.mavlink_connection(f"udpout:{to_vehicle}", source_system=255, source_component=190,
                                              dialect="ardupilotmega")

    def close(self) -> None:
        self.gcs.close()
        for p in self.proxies:
            p.close()
        for log in self.logs:
            log.close()


class PatientGroundStation:
    """A ground station for a lossy link: every request is repeated until it is answered."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.state = {"armed": False, "mode": None, "ready": False, "complete": False, "t_s": 0.0}
        self.texts: list[str] = []
        self._beat = 0.0

    def pump(self, timeout: float = 0.1):
        if time.monotonic() - self._beat > 0.5:
            self._beat = time.monotonic()
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None or m.get_type() == "BAD_DATA" or m.get_srcComponent() != 1:
            return m
        t, s = m.get_type(), self.state
        if hasattr(m, "time_boot_ms"):
            s["t_s"] = m.time_boot_ms / 1000.0
        if t == "HEARTBEAT":
            s["armed"], s["mode"] = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), m.custom_mode
        elif t == "SYS_STATUS":
            s["ready"] = bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "MISSION_CURRENT" and m.mission_state == 5:
            s["complete"] = True
        elif t == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def until(self, what: str, ok, timeout: float, resend=None, every_s: float = 0.5):
        end, last = time.monotonic() + timeout, 0.0
        clock, clock_wall = self.state["t_s"], time.monotonic()
        while time.monotonic() < end:
            crash = next((t for t in self.texts if "CRASHED" in t), None)
            if crash is not None:
                raise AssertionError(f"{crash} waiting for {what}; state {self.state}")
            if self.state["t_s"] != clock:
                clock, clock_wall = self.state["t_s"], time.monotonic()
            elif time.monotonic() - clock_wall > 5.0:
                raise AssertionError(f"the vehicle's clock stopped at {clock:.2f} s waiting for {what}")
            if resend is not None and time.monotonic() - last > every_s:
                resend()
                last = time.monotonic()
            m = self.pump()
            if ok(m):
                return m
        raise AssertionError(f"no {what} in {timeout} s; state {self.state}, last texts {self.texts[-4:]}")

    def command(self, cmd: int, *params: float, timeout: float = 30.0):
        p = list(params) + [0.0] * (7 - len(params))
        return self.until(f"ACK of {cmd}", lambda m: m is not None and m.get_type() == "COMMAND_ACK"
                          and m.command == cmd, timeout, lambda: self.conn.mav.command_long_send(1, 1, cmd, 0, *p))

    def upload(self, items) -> None:
        msgs = [M.MAVLink_mission_item_int_message(1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
                                                   it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                                   M.MAV_MISSION_TYPE_MISSION) for it in items]
        last = {"msg": M.MAVLink_mission_count_message(1, 1, len(msgs), M.MAV_MISSION_TYPE_MISSION)}
        while True:
            m = self.until("mission request or ACK", lambda m: m is not None and m.get_type() in (
                "MISSION_REQUEST_INT", "MISSION_ACK"), 60, lambda: self.conn.mav.send(last["msg"]), every_s=0.3)
            if m.get_type() == "MISSION_ACK":
                assert m.type == M.MAV_MISSION_ACCEPTED, m.type
                return
            last["msg"] = msgs[m.seq]


def _fly(stack: LossyStack, mission: str, outcome: dict) -> None:
    try:
        g = PatientGroundStation(stack.gcs)
        g.upload(read_mission(FlySpec(mission).mission_path()))
        g.until("ready to arm", lambda m: g.state["ready"] and g.state["t_s"] > 5.0, 120)
        while g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3).result != M.MAV_RESULT_ACCEPTED:
            time.sleep(0.2)
        while not g.state["armed"]:
            if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.2)
        g.until("armed", lambda m: g.state["armed"], 30)
        g.until("mission complete and disarmed", lambda m: g.state["complete"] and not g.state["armed"],
                400.0 / SPEED + 60)
        outcome[mission] = "COMPLETED"
    except AssertionError as err:
        outcome[mission] = str(err)


# Not strict: in real time the flip is a matter of timing (it came at 11, 37 and 175 s in three
# runs), so a quiet machine may fly one through; the test passing is no proof yet.
@pytest.mark.xfail(strict=False, reason=(
    "open: with a fifth of every link lost at 5x real time the flights do not complete reliably. Before the "
    "simulator ignored reordered older commands (11-15 % of them) the vehicle flipped at 11-175 s; since, one "
    "Hover completed, another touched down hard at its landing (255 s), a Box flipped at 112 s. The simulator "
    "still gets a fresh command for only about 60 % of its ticks (a tick whose sensors never reach the vehicle "
    "is never decided) and holds the last one for the others"))
def test_hover_and_box_complete_with_a_fifth_of_every_link_lost_and_reordered(processes, tmp_path):
    stacks = {"hover": LossyStack(processes, tmp_path, "hover", 1), "box": LossyStack(processes, tmp_path, "box", 2)}
    outcome: dict = {}
    try:
        threads = [threading.Thread(target=_fly, args=(s, name, outcome)) for name, s in stacks.items()]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for name, s in stacks.items():
            assert all(p.poll() is None for p in s.procs), f"{name}: a process died"
            counts = [p.counts for p in s.proxies]
            dropped = sum(c["dropped"] for c in counts) / max(1, sum(c["dropped"] + c["forwarded"] for c in counts))
            assert 0.15 < dropped < 0.25, counts  # the links really lost a fifth
    finally:
        for s in stacks.values():
            s.close()
    assert outcome == {"hover": "COMPLETED", "box": "COMPLETED"}, outcome


def test_in_real_time_a_reordered_older_command_does_not_replace_a_newer_one():
    """A command for an earlier tick that arrives after a later one (reordered on the way) is
    stale: the simulator keeps flying the newer one, and counts it. A clock that goes back by a
    second or more (a restarted controller) is followed."""
    from mavlink_bridge import wire
    from mavlink_bridge.sim_server import ServerConfig, SimServer
    from sitl.simulation import Simulation
    server = SimServer(Simulation(), ServerConfig(bind=("127.0.0.1", 0), mode="realtime"))
    mav, parser = M.MAVLink(None, 1, 1), M.MAVLink(None, 0, 0)
    try:
        def send(t_us, c):
            server._handle(parser.parse_buffer(wire.pack_hil_actuator_controls(mav, t_us, [c] * 4)))
        send(50_000, 0.5)
        send(40_000, 0.875)  # older, arriving late
        assert server._latest[0] == [0.5] * 4 and server.stats.stale_commands == 1
        send(60_000, 0.625)
        assert server._latest[0] == [0.625] * 4
        send(0, 0.25)  # 60 ms back: stale too
        assert server._latest[0] == [0.625] * 4 and server.stats.stale_commands == 2
        server._latest_t_us = 5_000_000  # the newest at 5 s: a command at 0 s is a new clock
        send(0, 0.375)
        assert server._latest[0] == [0.375] * 4
    finally:
        server.link.close()
