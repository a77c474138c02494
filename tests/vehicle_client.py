"""A small ground station for the tests: pymavlink listening where the vehicle sends telemetry,
as QGroundControl or MAVProxy would (udpin on the --out port)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import REPO, free_udp_port, port_is_free

M = mavlink


class Gcs:
    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        self.texts: list[str] = []
        self.last: dict[str, object] = {}
        self.reached: list[int] = []

    @property
    def mav(self):
        """The connection's MAVLink object (pymavlink replaces it on switching to MAVLink 2)."""
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def _note(self, m) -> None:
        t = m.get_type()
        if m.get_srcComponent() != 1 and t != "STATUSTEXT":
            return
        self.last[t] = m
        if t == "STATUSTEXT":
            self.texts.append(m.text)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)

    def recv(self, types=None, timeout: float = 10.0):
        m = self.conn.recv_match(type=types, blocking=True, timeout=timeout)
        if m is not None:
            self._note(m)
        return m

    def wait(self, predicate, timeout: float = 30.0, what: str = "condition"):
        """Read until predicate(msg) is true for a message; return it (AssertionError on timeout)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.recv(timeout=max(0.05, end - time.monotonic()))
            if m is not None and m.get_type() != "BAD_DATA" and predicate(m):
                return m
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last STATUSTEXTs {self.texts[-5:]}")

    def heartbeat(self, timeout: float = 20.0):
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, timeout, "HEARTBEAT")

    def send_heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def catch_up(self) -> None:
        """Read (and note) what has queued on the socket, as a ground station reading all along
        would have: a lockstep stack at tens of times real time fills the socket's buffer within
        a second, and a reply that comes while it is full is dropped by the kernel."""
        end = time.monotonic() + 1.0  # bounded, should the stack send faster than this reads
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            self._note(m)

    def command(self, cmd: int, *params: float, timeout: float = 10.0):
        """COMMAND_LONG, waiting for its COMMAND_ACK; returns the ACK. What queued before it is
        read first, so that the buffer has room for the ACK."""
        self.catch_up()
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout, f"ACK of {cmd}")

    def command_until_accepted(self, cmd: int, *params: float, timeout: float = 60.0):
        end = time.monotonic() + timeout
        while True:
            ack = self.command(cmd, *params)
            if ack.result == M.MAV_RESULT_ACCEPTED:
                return ack
            if time.monotonic() > end:
                raise AssertionError(f"command {cmd} not accepted in {timeout} s: {ack.result}, {self.texts[-3:]}")
            self.recv(timeout=0.3)
            time.sleep(0.2)  # a retry with the same params inside 1 s would be taken as a duplicate

    def set_mode(self, mode: int):
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def wait_mode(self, mode: int, timeout: float = 30.0):
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                         and m.custom_mode == mode, timeout, f"mode {mode}")

    def wait_armed(self, armed: bool, timeout: float = 60.0):
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                         and bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed, timeout,
                         "armed" if armed else "disarmed")

    def wait_altitude(self, above_m: float | None = None, below_m: float | None = None, timeout: float = 60.0):
        def ok(m):
            if m.get_type() != "GLOBAL_POSITION_INT":
                return False
            h = m.relative_alt / 1000.0
            return (above_m is None or h > above_m) and (below_m is None or h < below_m)
        return self.wait(ok, timeout, f"relative altitude above {above_m} / below {below_m} m")

    def wait_text(self, fragment: str, timeout: float = 30.0):
        for t in self.texts:
            if fragment in t:
                return t
        return self.wait(lambda m: m.get_type() == "STATUSTEXT" and fragment in m.text, timeout,
                         f"STATUSTEXT containing {fragment!r}").text


class SimClock:
    """The vehicle's simulated time, read from its telemetry on a port of its own (a second
    `--out`), so that a test with a real ground-station client on the first can wait on simulated
    seconds rather than on the wall clock, whose worth in simulated time depends on the machine."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
        self.t_s: float | None = None

    def now_s(self, timeout: float = 10.0) -> float:
        """The newest ATTITUDE's time_boot_ms of the vehicle, in s (waits for a first one)."""
        end = time.monotonic() + timeout
        while True:
            m = self.conn.recv_match(type="ATTITUDE", blocking=self.t_s is None, timeout=0.1)
            if m is None:
                if self.t_s is not None:
                    return self.t_s
                if time.monotonic() > end:
                    raise AssertionError(f"no ATTITUDE from the vehicle in {timeout} s")
            elif m.get_srcComponent() == 1:
                self.t_s = m.time_boot_ms / 1000.0

    def close(self) -> None:
        self.conn.close()


class RunStack:
    """`quadsitl run` as a child process, on free ports, telemetry to a test ground station."""

    def __init__(self, tmp_path, *args: str, estimator: str = "ins", seed: int = 1) -> None:
        self.gcs_port = free_udp_port()
        self.vehicle_port = free_udp_port()  # where ground stations may send (the vehicle's GCS port)
        self.ports = [free_udp_port() for _ in range(3)]
        self.log_path = tmp_path / "run.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "quadsitl", "run", "--lockstep", "--seed", str(seed), "--estimator", estimator,
             "--sim-port", str(self.ports[0]), "--estimator-port", str(self.ports[1]),
             "--vehicle-port", str(self.ports[2]), "--gcs-port", str(self.vehicle_port),
             "--out", f"127.0.0.1:{self.gcs_port}", *args],
            cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self._log.close()
        return rc

    def child(self, module: str) -> int:
        """pid of the child of `quadsitl run` running `python -m module`."""
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline") as f:
                    cmd = f.read().split("\0")
            except OSError:
                continue
            if ppid == self.proc.pid and module in cmd:
                return int(entry)
        raise LookupError(f"no child running {module}")

    def ports_free(self) -> bool:
        return all(port_is_free(p) for p in (*self.ports, self.vehicle_port))


class ProcessStack:
    """The three processes started one by one (so that a test can kill and restart one)."""

    def __init__(self, processes, tmp_path, estimator: str = "ins", seed: int = 1) -> None:
        self.processes = processes
        self.gcs_port = free_udp_port()
        self.vehicle_port = free_udp_port()
        sim_port, self.est_port, veh_port = free_udp_port(), free_udp_port(), free_udp_port()
        self.sim_addr = f"127.0.0.1:{sim_port}"
        self.logs = []
        self.sim = self._start(tmp_path / "sim.log", "-m", "sitl", "--port", str(sim_port), "--seed", str(seed),
                               "--lockstep", "--wait-for", "2")
        self.est_args = ("-m", "estimator", "--estimator", estimator, "--port", str(self.est_port),
                         "--sim", self.sim_addr, "--vehicle", f"127.0.0.1:{veh_port}")  # as quadsitl run does
        self.tmp_path = tmp_path
        self.est = self._start(tmp_path / "estimator.log", *self.est_args)
        self.vehicle = self._start(tmp_path / "vehicle.log", "-m", "quadsitl", "vehicle", "--lockstep",
                                   "--port", str(veh_port),
                                   "--sim", self.sim_addr, "--estimator", f"127.0.0.1:{self.est_port}",
                                   "--gcs-port", str(self.vehicle_port), "--out", f"127.0.0.1:{self.gcs_port}")

    def _start(self, log_path, *args):
        log = open(log_path, "w")
        self.logs.append(log)
        return self.processes.start(*args, stdout=log, stderr=subprocess.STDOUT)

    def kill_estimator(self) -> None:
        self.est.kill()
        self.est.wait(timeout=10)

    def restart_estimator(self) -> None:
        self.est = self._start(self.tmp_path / "estimator2.log", *self.est_args)

    def close(self) -> None:
        for log in self.logs:
            log.close()


def fly_synchronised(gcs: Gcs, on_sync, until_s: float, record=("GLOBAL_POSITION_INT",)):
    """A script in the vehicle's ground-station sync (`--gcs-sync`): at each of its TIMESYNC
    requests, on_sync(t_s) acts on what has been read so far, then the request is answered and
    the simulated clock goes on. Returns the recorded messages' fields, in order, up to until_s."""
    log = []
    while True:
        m = gcs.recv(timeout=30)
        assert m is not None, "the vehicle went silent"
        if m.get_srcComponent() != 1:
            continue
        t = m.get_type()
        if t in record:
            log.append((t, tuple(m.to_dict().items())))
        if t == "TIMESYNC" and m.tc1 == 0:
            t_s = m.ts1 / 1e9
            if t_s >= until_s:
                return log
            on_sync(t_s)
            gcs.mav.timesync_send(1, m.ts1)
