"""MAVProxy (PyPI 1.8.x), run by the test, flies the running vehicle.

Parameters download, `mode GUIDED`, `arm throttle`, `takeoff 10`, hover, `mode LAND`, and the
vehicle disarms itself. Checked twice: on MAVProxy's console output as it happens, and afterwards
on the tlog MAVProxy writes (read with pymavlink). Background in tests/CLIENT_NOTES.md.

How MAVProxy is run. MAVProxy 1.8.75 has no sleep or wait command. `--cmd "..."` and `script
FILE` run every line at start-up, before the first HEARTBEAT (so before there is a mode map), and
`--non-interactive` / `--daemon` stop it reading stdin. So the test runs it without a terminal,
with stdin and stdout as pipes, as ArduPilot's autotest does with pexpect: it writes one command,
waits for MAVProxy's answer, then writes the next. Closing stdin makes MAVProxy exit cleanly.
- No GUI: no --console, no --map, no DISPLAY. The `terrain` module is left out of the default
  list: at load it starts a child process that downloads the SRTM file list over HTTP.
- State and logs go to tmp_path: --state-basedir, --logfile, and HOME=tmp_path (MAVProxy reads
  ~/.mavinit.scr and ~/.mavproxy/, and writes ~/.mavproxy/).
- It runs in its own session. The test closes stdin, then sends SIGTERM and SIGKILL to the
  process group if needed, and reaps it.

Uses the `vehicle_stack` fixture (tests/conftest.py): `python -m quadsitl run --lockstep --seed 1
--out 127.0.0.1:{gcs_port}`. MAVProxy listens on that port (udpin:) and answers the vehicle's port.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

import MAVProxy  # noqa: E402,F401  (a test dependency: the test must run, not skip)
from pymavlink import mavutil  # noqa: E402

try:  # pytest-timeout is not a dependency; the test keeps its own deadlines as well
    import pytest_timeout  # noqa: F401
    _timeout = pytest.mark.timeout(240)
except ImportError:
    def _timeout(f):
        return f

STEP_S = 60.0
HOVER_SIM_S = 30.0     # simulated seconds of hover, on the vehicle's clock (not the wall's)
TAKEOFF_ALT_M = 10.0
# MAVProxy 1.8.75's default module list without `terrain` (see above).
MODULES = ("log,signing,wp,rally,fence,ftp,param,relay,tuneopt,arm,mode,calibration,rc,auxopt,misc,cmdlong,"
           "battery,output,adsb,layout")
COPTER_GUIDED, COPTER_LAND = 4, 9
ARMED_RE = r"(?<!DIS)\bARMED\b"


class MavproxyProcess:
    """mavproxy.py as a child with piped stdin/stdout, and an expect() over what it prints."""

    def __init__(self, gcs_port: int, workdir):
        self.workdir = str(workdir)
        self.tlog = os.path.join(self.workdir, "mavproxy.tlog")
        env = dict(os.environ, HOME=self.workdir, PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        self.cmd = [sys.executable, "-m", "MAVProxy.mavproxy",
                    f"--master=udpin:127.0.0.1:{gcs_port}",
                    f"--state-basedir={self.workdir}", f"--logfile={self.tlog}",
                    f"--default-modules={MODULES}",
                    # The tlog is written by a thread from a queue, through an unflushed buffer that
                    # is never flushed at exit: without this the last ~8 kB (the landing) are lost.
                    "--cmd=set flushlogs 1"]
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, cwd=self.workdir, env=env, start_new_session=True)
        self._chunks: list[str] = []
        self._lock = threading.Lock()
        self.pos = 0  # expect() searches from here; every match moves it past the match
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self):
        fd = self.proc.stdout.fileno()
        while True:
            try:
                data = os.read(fd, 65536)
            except OSError:
                return
            if not data:
                return
            with self._lock:
                self._chunks.append(data.decode("utf-8", errors="replace"))

    @property
    def output(self) -> str:
        with self._lock:
            return "".join(self._chunks)

    def tail(self, n=4000) -> str:
        return self.output[-n:]

    def send(self, line: str) -> None:
        assert self.proc.poll() is None, f"MAVProxy exited ({self.proc.returncode})\n{self.tail()}"
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = STEP_S, what: str = "", fail: str | None = None):
        """Wait for `pattern` in the output after self.pos; return the match. `fail` ends the wait early."""
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern, re.MULTILINE)
        fail_re = re.compile(fail, re.MULTILINE) if fail else None
        while True:
            text = self.output
            m = regex.search(text, self.pos)
            if m:
                self.pos = m.end()
                return m
            if fail_re:
                f = fail_re.search(text, self.pos)
                if f:
                    self.pos = f.end()
                    return None
            if self.proc.poll() is not None:
                raise AssertionError(f"MAVProxy exited ({self.proc.returncode}) waiting for {what or pattern}\n"
                                     f"{self.tail()}")
            if time.monotonic() > deadline:
                if fail_re:
                    return None
                raise AssertionError(f"no {what or pattern!r} from MAVProxy within {timeout_s:.0f} s\n{self.tail()}")
            time.sleep(0.02)

    def command_until(self, line: str, pattern: str, what: str, fail: str, retry_s: float = 3.0,
                      timeout_s: float = STEP_S):
        """Send `line` until `pattern` shows (a refusal matching `fail`, or silence, means try again)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.send(line)
            m = self.expect(pattern, timeout_s=min(retry_s, max(0.1, deadline - time.monotonic())),
                            what=what, fail=fail)
            if m:
                return m
            if time.monotonic() > deadline:
                raise AssertionError(f"'{line}' did not give {what} within {timeout_s:.0f} s\n{self.tail()}")
            time.sleep(0.5)

    def altitude(self) -> float:
        """Relative altitude as MAVProxy last saw it (GLOBAL_POSITION_INT.relative_alt), via `alt`."""
        self.send("alt")
        return float(self.expect(r"Altitude:\s+(-?\d+(?:\.\d+)?)", 10.0, "the 'alt' answer").group(1))

    def quit(self) -> None:
        """Close stdin (MAVProxy exits on EOF); then SIGTERM, then SIGKILL the process group."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        for sig, wait_s in ((None, 15.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 10.0)):
            if sig is not None:
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    pass
            try:
                self.proc.wait(timeout=wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        try:  # children that outlived it (none expected without `terrain`)
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._reader.join(timeout=5)
        self.proc.stdout.close()


@pytest.fixture
def mavproxy(vehicle_stack, tmp_path):
    mp = MavproxyProcess(vehicle_stack.gcs_port, tmp_path)
    try:
        yield mp
    finally:
        mp.quit()
        print("---- MAVProxy output (tail) ----\n" + mp.tail(6000))


def fly(mp: MavproxyProcess, clock) -> dict:
    """The console flow (clock: the vehicle's SimClock). Returns what it saw, for the tlog checks."""
    seen = {}
    mp.expect(r"Detected vehicle 1:1 on link 0", what="the vehicle's HEARTBEAT")
    mp.expect(r"online system 1\b", what="the vehicle as target system 1")

    # Parameters: MAVProxy fetches them by itself at connect, first over MAVLink FTP (the vehicle NAKs),
    # then with PARAM_REQUEST_LIST. Its line comes once every index 0..N-1 has arrived.
    t0 = time.monotonic()
    n = int(mp.expect(r"Received (\d+) parameters", what="the parameter download").group(1))
    seen["param_download_s"] = time.monotonic() - t0
    assert n > 0
    seen["param_count"] = n
    mp.send("param status")
    m = mp.expect(r"Have (\d+)/(\d+) params", 10.0, "param status")
    assert int(m.group(1)) == int(m.group(2)) == n, m.group(0)
    mp.send("param show SYSID_THISMAV")
    assert float(mp.expect(r"SYSID_THISMAV\s+(\S+)", 10.0, "SYSID_THISMAV").group(1)) == 1.0

    # The seed's Box as the file a user loads: `wp load` reads it with pymavlink's loader and
    # uploads it; the vehicle asks for every item and accepts the mission.
    box = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "missions", "box.waypoints")
    mp.send(f"wp load {box}")
    mp.expect(r"Loaded 12 waypoints from", 10.0, "the file read")
    mp.expect(r"Loaded 12 waypoints in", what="the upload of all 12 items", fail=r"MISSION_ACK.*(?<!ACCEPTED)$")

    # mode GUIDED: DO_SET_MODE(176) param1 1, param2 4. The prompt becomes "GUIDED> " when a
    # HEARTBEAT shows custom_mode 4. Refused until the vehicle has a position estimate: retry.
    mp.command_until("mode GUIDED", r"GUIDED> |Mode GUIDED", "GUIDED in HEARTBEAT",
                     fail=r"DO_SET_MODE: (?!ACCEPTED)\w+")

    # arm throttle: COMPONENT_ARM_DISARM(400) param1 1. "ARMED" is printed on the first armed HEARTBEAT.
    mp.command_until("arm throttle", ARMED_RE, "an armed HEARTBEAT",
                     fail=r"COMPONENT_ARM_DISARM: (?!ACCEPTED)\w+")

    # takeoff 10: NAV_TAKEOFF(22) param7 10 (metres above home).
    mp.send("takeoff 10")
    mp.expect(r"NAV_TAKEOFF: ACCEPTED", what="NAV_TAKEOFF accepted", fail=r"NAV_TAKEOFF: (?!ACCEPTED)\w+") \
        or pytest.fail(f"NAV_TAKEOFF refused\n{mp.tail()}")
    deadline = time.monotonic() + STEP_S
    alt = mp.altitude()
    while alt < TAKEOFF_ALT_M - 0.5:
        assert time.monotonic() < deadline, f"climbed only to {alt:.1f} m in {STEP_S:.0f} s\n{mp.tail()}"
        time.sleep(0.1)
        alt = mp.altitude()

    # Hover: HOVER_SIM_S of simulated time, altitude sampled all along.
    samples = []
    t_end = clock.now_s() + HOVER_SIM_S
    while clock.now_s() < t_end:
        samples.append(mp.altitude())
        time.sleep(0.05)
    assert all(abs(a - TAKEOFF_ALT_M) < 1.5 for a in samples), f"hover not at {TAKEOFF_ALT_M} m: {samples}"
    seen["hover_samples"] = samples
    assert "DISARMED" not in mp.output[mp.pos:], "disarmed in the hover\n" + mp.tail()

    # mode LAND: DO_SET_MODE param2 9; the vehicle lands and disarms itself.
    mp.command_until("mode LAND", r"LAND> |Mode LAND", "LAND in HEARTBEAT",
                     fail=r"DO_SET_MODE: (?!ACCEPTED)\w+")
    mp.expect(r"\bDISARMED\b", what="the vehicle disarming itself after landing")
    alt = mp.altitude()
    assert abs(alt) < 1.0, f"disarmed at {alt:.2f} m"
    t_end = clock.now_s() + 10.0  # 10 simulated seconds on the ground: it must stay disarmed
    while clock.now_s() < t_end:
        time.sleep(0.05)
    time.sleep(0.2)  # and MAVProxy has printed what it received by then
    assert not re.search(ARMED_RE, mp.output[mp.pos:]), "armed again after landing\n" + mp.tail()
    return seen


def read_tlog(path: str) -> list:
    log = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    msgs = []
    while True:
        m = log.recv_match()
        if m is None:
            return msgs
        if m.get_type() != "BAD_DATA":
            msgs.append(m)


def check_tlog(path: str, seen: dict) -> None:
    msgs = read_tlog(path)
    vehicle = [m for m in msgs if m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    assert vehicle, f"no vehicle messages in {path}"
    beats = [m for m in vehicle if m.get_type() == "HEARTBEAT"]
    assert beats and all(b.type == mavutil.mavlink.MAV_TYPE_QUADROTOR and
                         b.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA for b in beats)
    assert all(b.base_mode & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED for b in beats)
    armed = [bool(b.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED) for b in beats]
    modes = [b.custom_mode for b in beats]

    # GUIDED (4) and armed, later LAND (9), and the last heartbeat disarmed.
    i_guided_armed = next((i for i, (mo, a) in enumerate(zip(modes, armed)) if mo == COPTER_GUIDED and a), None)
    assert i_guided_armed is not None, f"no armed GUIDED heartbeat; modes seen {sorted(set(modes))}"
    i_land = next((i for i in range(i_guided_armed, len(modes)) if modes[i] == COPTER_LAND), None)
    assert i_land is not None, "no LAND heartbeat after the armed GUIDED one"
    assert not armed[-1] and modes[-1] == COPTER_LAND, (modes[-1], armed[-1])
    assert armed[i_land], "LAND entered while disarmed: it should be entered in the air"
    assert not armed[0], "armed before `arm throttle`"
    assert all(b.system_status == mavutil.mavlink.MAV_STATE_ACTIVE for b, a in zip(beats, armed) if a)

    # Altitude: GLOBAL_POSITION_INT.relative_alt (mm) reaches ~10 m, never overshoots much, ends on the ground.
    gpi = [m for m in vehicle if m.get_type() == "GLOBAL_POSITION_INT"]
    assert gpi, "no GLOBAL_POSITION_INT"
    rel = [m.relative_alt / 1000.0 for m in gpi]
    assert TAKEOFF_ALT_M - 0.5 <= max(rel) < TAKEOFF_ALT_M + 1.5, f"max relative altitude {max(rel):.2f} m"
    assert abs(rel[0]) < 1.0 and abs(rel[-1]) < 1.0, (rel[0], rel[-1])

    # Commands: each answered ACCEPTED, addressed to MAVProxy (255/230).
    acks = [m for m in vehicle if m.get_type() == "COMMAND_ACK"]
    for cmd in (mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                mavutil.mavlink.MAV_CMD_NAV_TAKEOFF):
        ok = [a for a in acks if a.command == cmd and a.result == mavutil.mavlink.MAV_RESULT_ACCEPTED]
        assert ok, f"no ACCEPTED COMMAND_ACK for command {cmd}"
        assert all(a.target_system in (0, 255) and a.target_component in (0, 230) for a in ok), ok

    # Parameters: every index 0..N-1 of one param_count arrived.
    values = [m for m in vehicle if m.get_type() == "PARAM_VALUE"]
    counts = {m.param_count for m in values}
    assert counts == {seen["param_count"]}, counts
    assert {m.param_index for m in values} >= set(range(seen["param_count"]))


@pytest.mark.realtime
@_timeout
def test_mavproxy_params_guided_arm_takeoff_hover_land(mavproxy, vehicle_stack):
    t0 = time.monotonic()
    seen = fly(mavproxy, vehicle_stack.clock)
    mavproxy.quit()  # flushes and closes the tlog; the fixture's second quit() is a no-op
    assert os.path.getsize(mavproxy.tlog) > 0
    check_tlog(mavproxy.tlog, seen)
    assert seen["param_download_s"] < 10.0, \
        f"parameters took {seen['param_download_s']:.1f} s: is MAVLink FTP NAKed (to 255/230)?"
    print(f"MAVProxy flight took {time.monotonic() - t0:.1f} s of wall time")
