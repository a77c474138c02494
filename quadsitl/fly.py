"""quadsitl fly hover|box|FILE: one mission, flown end to end, scored, in one command.

It starts `quadsitl run --lockstep --gcs-sync 10` (simulator, estimator, vehicle) on free ports,
flies the mission from a ground-station client over UDP (its frames pymavlink's, parsed by the
codec the in-process path uses: the vehicle's streams by struct, the rest by pymavlink), writes
a tlog of every frame of the flight (the ground station's link, and the simulator's and the
estimator's datagrams through `run --monitor`), scores it from that tlog
(`quadsitl.flightdata`) and prints a table. The client acts only at the vehicle's sync points
(every 10 ticks, 100 ms of sim time) on what it has read, so a seed gives the same flight and the
same numbers every time, whenever the client's messages happen to arrive.

`fly_in_process` flies the same client against the three processes' nodes in one process
(`runtime.lockstep`): the same datagrams, the same tlog records (with other wall stamps), the
same numbers. `quadsitl sweep` runs it.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import random
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec
from mavlink_bridge.mission_files import MissionFileError, read_mission
from mavlink_bridge.tlog import TlogBuffer, TlogWriter
from quadsitl.flightdata import ESTIMATOR_COMPONENT, VEHICLE_COMPONENT, FlightData, score
from quadsitl.mission_client import READS, MissionFlight, crash_name
from quadsitl.run import EXTERNAL, die_with_parent, estimator_argument, filter_argument
from runtime.watchdog import StallWatchdog

M = mavlink
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYNC_TICKS = 10  # the ground station acts every 100 ms of sim time
DEFAULT_DURATION_S = 400.0  # long enough for the Box and the Hover (235 and 236 s with take-off and landing)
STACK_SILENT_S = 15.0  # wall seconds without a sync before the stack is taken for stuck
RESULT_KEYS = ("mission", "estimator", "seed", "outcome", "sim_duration_s", "wall_s", "realtime_factor",
               "position_rmse_m", "horizontal_rmse_m", "vertical_rmse_m", "seed_score_m", "tracking_rmse_m",
               "attitude_rmse_deg", "nees_mean")


@dataclass(frozen=True)
class FlySpec:
    """One flight: which mission, filter and seed, for how long, with which parameters."""

    mission: str  # "hover", "box" or a mission file
    estimator: str = "ins"
    seed: int = 0
    duration_s: float = DEFAULT_DURATION_S
    settings: tuple = field(default_factory=tuple)  # ((NAME, value), ...): vehicle parameters, EKF_* included
    fly_on: str | None = None  # what the vehicle flies on, when not `estimator` (which then runs beside it):
    #                            another filter, or "truth" (in process only)
    items: tuple = ()  # the mission's items, once read (`with_items`): a spec that travels needs no file
    faults: tuple = ()  # the simulator's --fault injections, as text: "gps_loss=1@60+10"
    estimator_command: str = ""  # estimator "external": the command that starts the user's estimator process

    @property
    def flown_filter(self) -> str:
        return self.fly_on or self.estimator

    @property
    def scored_component(self) -> int:
        """The estimator component whose estimate is scored: 26 the flown filter, 27 one beside it."""
        return 26 if self.flown_filter == self.estimator else 27

    def declare(self) -> None:
        """The parameters the spec's filters declare, added to this process's parameter table
        (`params.declare_filter`): before its settings are checked or written."""
        from mavlink_bridge.params import declare_filter
        for name in dict.fromkeys((self.estimator, self.flown_filter)):
            declare_filter(name)

    def check(self, in_process: bool = False) -> None:
        """ValueError when the spec cannot be flown as asked (in process, or over UDP), before
        anything starts."""
        external = self.estimator == EXTERNAL
        if external and self.fly_on is not None:
            raise ValueError("--estimator external flies on its own estimate: no --fly-on, and no filter beside it")
        if external and in_process:
            raise ValueError("--estimator external is a process of its own: it flies over UDP, not --in-process")
        if external and not self.estimator_command:
            raise ValueError("--estimator external needs --estimator-command CMD: the command that starts your "
                             "estimator process (docs/external-estimator.md)")
        if self.estimator_command and not external:
            raise ValueError("--estimator-command needs --estimator external")
        if external:
            import shutil
            from quadsitl.run import external_command
            program = external_command(self.estimator_command)[0]
            if shutil.which(program) is None:
                raise ValueError(f"--estimator-command: {program!r} is not a program here (not on PATH, or no "
                                 f"executable file of that name from {os.getcwd()})")

    def mission_path(self) -> str:
        if self.mission in ("hover", "box"):
            import missions  # the package's data: the seed's scenarios as .waypoints
            return os.path.join(os.path.dirname(os.path.abspath(missions.__file__)), f"{self.mission}.waypoints")
        return self.mission

    def with_items(self) -> "FlySpec":
        """This spec with its mission read (MissionFileError naming what is wrong), so that a
        worker on another machine flies it without the file."""
        if self.items:
            return self
        items = tuple(read_mission(self.mission_path()))
        try:
            MissionFlight(items, self.duration_s)  # a mission the ground station cannot fly is said now
        except ValueError as err:
            raise MissionFileError(f"{self.mission_path()}: {err}") from None
        return replace(self, items=items)


def parse_settings(texts) -> tuple:
    """NAME=VALUE strings, checked against the parameter table; ValueError naming what is wrong."""
    from mavlink_bridge.params import ParameterStore
    store = ParameterStore()
    out = []
    for text in texts:
        name, sep, value = text.partition("=")
        name = name.strip().upper()
        if not sep or not name:
            raise ValueError(f"--set wants NAME=VALUE, got {text!r}")
        if name not in store:
            raise ValueError(f"--set {name}: no such parameter (mavlink_bridge/params.py has the vehicle's and "
                             f"the built-in filters'; a filter of yours declares its own in PARAMETERS)")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: {value!r} is not a number") from None
        check = store.check(name, v)
        if not check.ok:
            raise ValueError(f"--set {name}={value}: {check.message}")
        out.append((name, check.value))
    return tuple(out)


def write_params(folder: str, settings) -> str | None:
    """A parameter file holding the settings (None when there are none: the defaults)."""
    if not settings:
        return None
    from mavlink_bridge.params import ParameterStore
    store = ParameterStore()
    for name, value in settings:
        store.set(name, value)
    return store.save(os.path.join(folder, "params.parm"))


def result(spec: FlySpec, data: FlightData, outcome: str, sim_s: float, wall_s: float, tlog: str | None) -> dict:
    crash = next((crash_name(text) for _, comp, _, text in data.texts if comp == 25 and crash_name(text)), None)
    failed = next((text for _, comp, _, text in data.texts if comp >= ESTIMATOR_COMPONENT
                   and text.startswith("estimator failed")), None)
    silent = next((text for _, comp, _, text in data.texts if comp == VEHICLE_COMPONENT
                   and text.startswith("EKF failsafe: estimator silent")), None)
    if crash is not None:  # the simulator ended the run (its STATUSTEXT "SIM: CRASHED_... t=...")
        outcome = crash
    elif failed is not None:  # the scored filter raised (its estimator said so): the user's bug, named
        outcome = "ESTIMATOR_FAILED"
    elif silent is not None and outcome != "COMPLETED":
        # the estimator stopped answering (stalled, or its process died): the vehicle said so
        outcome, failed = "ESTIMATOR_FAILED", f"the estimator went silent in flight (the vehicle: {silent!r})"
    out = {"mission": spec.mission, "estimator": spec.estimator, "flown_on": spec.flown_filter, "seed": spec.seed,
           "scored_component": spec.scored_component, "outcome": outcome,
           "sim_duration_s": round(sim_s, 3), "wall_s": round(wall_s, 3),
           "realtime_factor": round(sim_s / wall_s, 2) if wall_s > 0 else None}
    out.update(score(data, until_us=int(round(sim_s * 1e6))))
    out["settings"] = dict(spec.settings)
    out["faults"] = list(spec.faults)
    out["tlog"] = tlog
    if failed is not None:
        out["estimator_error"] = failed
    return out


def at_sync(script: MissionFlight, link, ts1_ns: int, progress=None) -> bool:
    """The vehicle's sync request of ts1_ns: the ground station acts at that sim time, then
    answers it (the clock goes on); True when the flight is over. The same on both paths."""
    t_s = ts1_ns / 1e9
    if script.on_sync(t_s, link):
        return True
    link.send(M.MAVLink_timesync_message(1, ts1_ns))
    if progress is not None:
        progress(t_s, script)
    return False


def check_folder(what: str, path: str | None) -> None:
    """An output file's folder must exist before a flight starts (ValueError naming it)."""
    if path:
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise ValueError(f"{what} {path}: no folder {folder}")


# ---- over UDP ------------------------------------------------------------------------------------
# The stack's ports are chosen here and bound by its processes a second or two later. bind(0)
# would draw them from the ephemeral range (32768-60999 on Linux), where any process's next UDP
# socket (a DNS query, another flight's client) may take one in between: they are drawn at random
# below that range instead, each checked free and held until all are chosen.
PORT_RANGE = (15_000, 32_000)


def _free_ports(n: int) -> list[int]:
    socks = []
    draw = random.SystemRandom()  # not the flight's streams: ports change nothing flown
    for _ in range(50 * n):
        if len(socks) == n:
            break
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", draw.randrange(*PORT_RANGE)))
        except OSError:  # taken
            s.close()
            continue
        socks.append(s)
    while len(socks) < n:  # a crowded range: the kernel's choice
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class _UdpLink:
    """MissionFlight's link over UDP, as a ground station listening on a port (pymavlink's udpin):
    what it sends goes to the address the vehicle's telemetry comes from. Datagrams are parsed by
    the codec the in-process link uses (struct for the vehicle's streams, pymavlink for the rest;
    pymavlink's byte-wise parser cost this client 30 us a frame); every frame in and out goes to
    the tlog, every message that comes while a request waits is observed (the refusal's
    STATUSTEXT with it)."""

    def __init__(self, sock: socket.socket, tlog: TlogWriter, observe, timeout_s: float = 10.0) -> None:
        self.sock, self.tlog, self.observe, self.timeout_s = sock, tlog, observe, timeout_s
        self.codec = Codec(255, 190, fast_types=_READ_STREAMS, skip_ids=_UNREAD_STREAMS)
        self.peer = None  # the vehicle's address, from its first datagram

    def send(self, msg) -> None:
        data = self.codec.pack(msg)
        if self.peer is not None:  # before the vehicle is heard there is nobody to send to (udpin's rule)
            try:
                self.sock.sendto(data, self.peer)
            except OSError:  # as pymavlink's udpin: a lost datagram (the vehicle's silence is watched)
                pass
        self.tlog.write_frames([data])

    def receive(self, timeout_s: float | None = 0.0) -> list | None:
        """The messages of the next datagram (recorded), waiting up to timeout_s (None: forever);
        None when nothing came."""
        self.sock.settimeout(timeout_s)
        try:
            data, self.peer = self.sock.recvfrom(65536)
        except (BlockingIOError, socket.timeout, InterruptedError):
            return None
        self.tlog.write_datagram(data)
        return self.codec.parse(data)

    def request(self, msg, match):
        self.send(msg)
        end = time.monotonic() + self.timeout_s
        while time.monotonic() < end:
            msgs = self.receive(0.2)
            found = None
            for m in msgs or ():
                self.observe(m)
                if found is None and match(m):
                    found = m
            if found is not None:
                self._drain()
                return found
        return None

    def _drain(self) -> None:
        """What came with the reply (a STATUSTEXT after a refused command's ACK): the vehicle sends
        its replies to one message together, and holds the clock until our sync answer."""
        end = time.monotonic() + 0.002
        while (left := end - time.monotonic()) > 0:
            for m in self.receive(left) or ():
                self.observe(m)


def fly_udp(spec: FlySpec, tlog_path: str, progress=None, quiet: bool = True, probe=None) -> dict:
    """Fly spec through `quadsitl run --lockstep` over UDP; the result dict (see RESULT_KEYS).
    probe(stage, pid of `quadsitl run`), if given, is called at the first sync ("start") and when
    the flight is over ("end"), with the stack still running (bench/bench_fly.py reads CPU times)."""
    if spec.flown_filter == "truth":
        raise ValueError("--fly-on truth flies in process only (--in-process): the estimator process never "
                         "reads the simulator's truth")
    spec.check()
    spec = spec.with_items()
    script = MissionFlight(spec.items, spec.duration_s)
    from quadmodel.jit import ensure_compiled
    ensure_compiled()  # a first run compiles here, not in the stack (which the client would take for stuck)
    from mavlink_bridge.codec import warm_up_frames
    warm_up_frames()  # and the wire's frame writers
    from runtime import kernels
    kernels.warm_up()  # and the nodes' chains
    sim_port, est_port, veh_port, gcs_in, gcs_port, mon_port = _free_ports(6)
    spec.declare()
    with tempfile.TemporaryDirectory(prefix="quadsitl-fly-") as tmp:
        params = write_params(tmp, spec.settings)
        monitor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        monitor.bind(("127.0.0.1", mon_port))
        monitor.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        monitor.setblocking(False)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", gcs_in))
        gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        tlog = TlogWriter(tlog_path)
        args = [sys.executable, "-m", "quadsitl", "run", "--lockstep", "--gcs-sync", str(SYNC_TICKS),
                "--seed", str(spec.seed), "--estimator", spec.flown_filter, "--sim-port", str(sim_port),
                "--estimator-port", str(est_port), "--vehicle-port", str(veh_port), "--gcs-port", str(gcs_port),
                "--out", f"127.0.0.1:{gcs_in}", "--monitor", f"127.0.0.1:{mon_port}",
                "--duration", str(spec.duration_s + 5.0)]
        if params:
            args += ["--params", params]
        if spec.flown_filter != spec.estimator:
            args += ["--also-estimator", spec.estimator]
        if spec.estimator_command:  # started where fly was started: a relative path in it is the user's
            args += ["--estimator-command", spec.estimator_command, "--estimator-cwd", os.getcwd()]
        args += [f"--sim-arg=--fault={f}" for f in spec.faults]
        if quiet:
            args.append("--quiet")
        # The stack's stderr goes to a file either way (its last words, an external estimator's
        # exit and traceback are read from it); without quiet it is echoed as it comes.
        stack_log = open(os.path.join(tmp, "stack.log"), "w+")
        echo = None if quiet else _Echo(stack_log.name)
        stack = subprocess.Popen(args, cwd=REPO, stdout=subprocess.DEVNULL, stderr=stack_log,
                                 preexec_fn=die_with_parent)  # no stack outlives a killed fly
        link = _UdpLink(gcs, tlog, script.observe)
        t_s, wall0, outcome = 0.0, None, None
        try:
            last_sync = time.monotonic()
            while outcome is None:
                # Woken by the vehicle's datagrams only: the monitor's (the simulator's and the
                # estimator's, two a tick) wait in its buffer and are read at each wake, which
                # comes at least every 10 ticks (the sync). Waking for them cost this process
                # three wake-ups a tick on a machine whose two cores the stack needs.
                select.select((gcs,), (), (), 0.5)
                _drain_monitor(monitor, tlog)
                if echo is not None:
                    echo.poll()
                while outcome is None:
                    msgs = link.receive()
                    if msgs is None:
                        break
                    for m in msgs:
                        if m.get_msgId() == M.MAVLINK_MSG_ID_TIMESYNC and m.tc1 == 0 and m.get_srcComponent() == 1:
                            if wall0 is None:
                                wall0 = time.monotonic()
                                if probe is not None:
                                    probe("start", stack.pid)
                            t_s = m.ts1 / 1e9
                            last_sync = time.monotonic()
                            if at_sync(script, link, m.ts1, progress):
                                outcome = script.outcome
                                break
                        else:
                            script.observe(m)
                if outcome is None and stack.poll() is not None:
                    outcome = script.outcome or "STACK_EXITED"
                elif (outcome is None and wall0 is None and spec.estimator == EXTERNAL
                      and _said(stack_log, "quadsitl run: the estimator exited")):
                    outcome = "ESTIMATOR_FAILED"  # the user's process ended before the flight began
                elif outcome is None and time.monotonic() - last_sync > STACK_SILENT_S:
                    outcome = "STACK_STUCK"
            wall_s = time.monotonic() - wall0 if wall0 is not None else 0.0
            if probe is not None:
                probe("end", stack.pid)
            time.sleep(0.05)
            _drain_monitor(monitor, tlog)
        finally:
            if stack.poll() is None:
                stack.send_signal(signal.SIGTERM)
            try:
                stack.wait(timeout=15)
            except subprocess.TimeoutExpired:
                stack.kill()
                stack.wait()
            _drain_monitor(monitor, tlog)
            tlog.close()
            monitor.close()
            gcs.close()
            if echo is not None:
                echo.poll(force=True)
            stack_log.seek(0)
            stack_text = stack_log.read()
            if echo is None and outcome in ("STACK_EXITED", "STACK_STUCK"):  # say why: the processes' last words
                tail = stack_text.strip().splitlines()[-8:]
                print("quadsitl fly: the stack's last lines:\n  " + "\n  ".join(tail), file=sys.stderr)
            stack_log.close()
    data = FlightData.from_tlog(tlog_path, spec.scored_component)
    res = result(spec, data, outcome, t_s, wall_s, tlog_path)
    exited = next((ln for ln in stack_text.splitlines() if ln.startswith("quadsitl run: the estimator exited")), None)
    if spec.estimator == EXTERNAL and exited and res["outcome"] != "COMPLETED":
        # the user's estimator process ended (its own last words are in the stack's log, before ours)
        res["outcome"] = "ESTIMATOR_FAILED"
        own = [ln for ln in stack_text.splitlines() if not ln.startswith(("quadsitl run:", "vehicle:", "sitl:"))]
        res["estimator_error"] = "\n".join([*own[-12:], exited])
    elif res["outcome"] == "ESTIMATOR_FAILED" and "Traceback" in stack_text:
        # the estimator process logged the filter's traceback once: the user's, in the output
        start = stack_text.index("Traceback")
        lines = stack_text[start:].splitlines()
        end = next((i for i, ln in enumerate(lines) if ln and not ln.startswith(" ") and i > 0
                    and not ln.startswith("Traceback")), len(lines) - 1)
        res["estimator_error"] = "\n".join(lines[:end + 1])
    return res


class _Echo:
    """What the stack wrote to its log since the last look, copied to our stderr (at most every
    0.2 s of wall time: the flight's loop wakes at every datagram)."""

    def __init__(self, path: str) -> None:
        self.path, self.pos, self.next_s = path, 0, 0.0

    def poll(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self.next_s:
            return
        self.next_s = now + 0.2
        with open(self.path, "rb") as f:
            f.seek(self.pos)
            text = f.read()
        if text:
            self.pos += len(text)
            sys.stderr.write(text.decode("utf-8", errors="replace"))
            sys.stderr.flush()


def _said(log_file, text: str) -> bool:
    """Whether the stack's log (a file the children write) holds a line starting with text."""
    with open(log_file.name, encoding="utf-8", errors="replace") as f:
        return any(line.startswith(text) for line in f)


def _drain_monitor(sock, tlog: TlogWriter) -> None:
    while True:
        try:
            datagram = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        tlog.write_datagram(datagram)


# ---- in process ----------------------------------------------------------------------------------
# The vehicle's streams and replies. The ground station's links decode by struct those its script
# reads (`mission_client.READS`; pymavlink's byte-wise parser costs 30 us a frame, the values are
# pymavlink's, tests/test_wire_fast.py), and cut out the others unread (their frames are recorded:
# a Box's 10 Hz telemetry is mostly these); STATUSTEXT and the rest go to pymavlink.
_VEHICLE_STREAMS = tuple(M.mavlink_map[mid] for mid in (
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT, M.MAVLINK_MSG_ID_SYSTEM_TIME,
    M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_COMMAND_ACK,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_ACK, M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED))
_READ_STREAMS = tuple(c for c in _VEHICLE_STREAMS if c.id in READS)
_UNREAD_STREAMS = frozenset(c.id for c in _VEHICLE_STREAMS) - READS


class MemoryLink:
    """MissionFlight's link to the vehicle of an in-process stack: the ground station's frames
    packed (system 255, component 190, as over UDP) and handed to the vehicle between ticks, the
    vehicle's reply and telemetry datagrams parsed as a ground station parses them."""

    def __init__(self, stack, observe) -> None:
        self.stack = stack
        self.observe = observe
        self.codec = Codec(255, 190, fast_types=_READ_STREAMS, skip_ids=_UNREAD_STREAMS)

    def send(self, msg) -> list:
        replies = self.codec.parse(self.stack.to_vehicle(self.codec.pack(msg)))
        for m in replies:
            self.observe(m)
        return replies

    def request(self, msg, match):
        return next((m for m in self.send(msg) if match(m)), None)

    def telemetry(self) -> list:
        """The vehicle's telemetry since the last call, as messages: those the script reads
        (`mission_client.READS`; the rest is recorded, not decoded)."""
        return [m for d in self.stack.take_telemetry() for m in self.codec.parse(d)]


def build_stack(spec: FlySpec, recorder=None, sim_config=None, links=None, lanes=None):
    """The three nodes `quadsitl run --lockstep --gcs-sync 10` would run for spec, in one
    `runtime.lockstep.InProcessStack` (recording every datagram to `recorder`, a TlogWriter or a TlogBuffer).
    links: (LinkModel or four, speed, seed): the nodes in real time over emulated lossy links
    instead (`runtime.lossy.LossyStack`). lanes: settings tuples, one per instance of the scored
    filter beside the flown one (or the truth), each made with its own (`fly_lanes`); by
    default the one of spec.settings."""
    import estimator
    from mavlink_bridge.params import ParameterStore, estimator_options
    from mavlink_bridge.vehicle_main import make_face
    from runtime.estimator_node import EstimatorNode
    from runtime.lockstep import InProcessStack
    from runtime.sim_node import SimNode
    from runtime.vehicle_node import VehicleNode
    from sitl.faults import parse_injection
    from sitl.simulation import SimConfig, Simulation

    spec.declare()  # a worker of a sweep knows the filter's parameters only once it declares them
    lanes = [spec.settings] if lanes is None else list(lanes)
    with tempfile.TemporaryDirectory(prefix="quadsitl-sweep-") as tmp:
        params = write_params(tmp, spec.settings)
        store = ParameterStore(path=params, autosave=False) if params else ParameterStore()
        face = make_face(argparse.Namespace(params=params))
        lane_stores = []
        for settings in lanes:
            path = None if settings == spec.settings else write_params(tmp, settings)
            lane_stores.append(store if path is None else ParameterStore(path=path, autosave=False))

    def maker(name, store=store):
        options = estimator_options(store, name)
        return lambda **kw: estimator.make(name, **options, **kw)

    scored = [maker(spec.estimator, s) for s in lane_stores]
    policy = "lockstep" if links is None else "newest"
    sim = SimNode(Simulation(sim_config or SimConfig(), seed=spec.seed, faults=[parse_injection(f) for f in spec.faults]),
                  policy=policy)
    if spec.flown_filter == "truth":  # the scored filter runs beside the truth the vehicle flies on
        est = EstimatorNode(scored[0], also=scored[1:], component=ESTIMATOR_COMPONENT + 1)
    else:
        also = scored if spec.scored_component != 26 else []
        est = EstimatorNode(maker(spec.flown_filter), also=also)
    flown = "truth" if spec.flown_filter == "truth" else "estimate"
    if links is not None:
        from runtime.lossy import LossyStack
        model, speed, seed = links
        return LossyStack(sim, est, VehicleNode(face, gcs_sync_ticks=SYNC_TICKS, realtime=True), model, speed, seed,
                          recorder, flown)
    return InProcessStack(sim, est, VehicleNode(face, gcs_sync_ticks=SYNC_TICKS), recorder, flown)


def fly_in_process(spec: FlySpec, tlog_path: str | None = None, progress=None, on_tick=None,
                   sim_config=None, links=None) -> dict:
    """The flight fly_udp flies, in one process (`runtime.lockstep`); the same result but for wall
    time. tlog_path: also write the flight's tlog there. progress(t_s, script) at every sync;
    on_tick(stack) at every tick, before the simulator flies it (`InProcessStack.observer`: the
    nodes are stack.sim, stack.estimator, stack.vehicle). sim_config: another simulated world
    (`sitl.simulation.SimConfig`; the seed's by default), for studies of the world itself.
    links: (LinkModel or four, speed, seed): fly in emulated real time over lossy links
    (`runtime.lossy`), deterministic for its seed; the result then has a "links" summary."""
    spec.check(in_process=True)
    return _fly_in_process([spec.with_items()], tlog_path, progress, on_tick, sim_config, links)[0][0]


MAX_LANES = 8  # scored filters beside the flown one in a shared flight: components 27..34


def lane_parameters(spec: FlySpec) -> frozenset:
    """The names of spec's settings that only its scored filter reads, where that filter runs
    beside the flown one (or the truth): a flight differing from spec in these alone is the same
    flight, with another filter beside it. Empty when the scored filter is the flown one or an
    external process, or does not say its instances share no state (`SHARES_FLIGHTS = True` on
    its class, as the built-in filters say: no class attributes or module state changed, no
    global random stream), since instances in one flight would then interleave that state."""
    import estimator
    from mavlink_bridge.params import filter_reads
    if spec.estimator == EXTERNAL or spec.scored_component == ESTIMATOR_COMPONENT:
        return frozenset()
    if getattr(estimator.resolve(spec.estimator), "SHARES_FLIGHTS", False) is not True:
        return frozenset()
    scored = filter_reads(spec.estimator)
    flown = frozenset() if spec.flown_filter == "truth" else filter_reads(spec.flown_filter)
    return frozenset(name for name, _ in spec.settings if name in scored and name not in flown)


def shared_flight_key(spec: FlySpec):
    """A hashable key: specs with equal keys (not None) and the same mission items are one flight
    with different filters beside it (`fly_lanes`); None when spec's flight cannot be shared."""
    lane = lane_parameters(spec)
    if not lane:
        return None
    rest = tuple((n, v) for n, v in spec.settings if n not in lane)
    return replace(spec, settings=rest, items=()), tuple(sorted(lane))


def fly_lanes(specs) -> list[dict]:
    """Several runs that differ only in settings of the scored filter (`lane_parameters`), flown
    as one flight with one instance of that filter per run beside the flown one (as an autopilot
    runs EKF lanes on one sensor stream): what each filter is given (the simulator's datagrams)
    and what the vehicle flies do not depend on the filters beside it, so each run's result is
    fly_in_process(spec)'s but for the wall time (wall_s: the run's share of the flight's;
    realtime_factor: the flight's) and "shared_by", the number of runs. If a filter beside raised (a filter's failure stops the
    estimator node's estimates, and so changes the flight), the runs are flown apart instead.
    ValueError when the specs are not one flight."""
    specs = [s.with_items() for s in specs]
    if not 1 <= len(specs) <= MAX_LANES:
        raise ValueError(f"a shared flight takes 1 to {MAX_LANES} runs, got {len(specs)}")
    keys = [shared_flight_key(s) for s in specs]
    if len(specs) > 1 and (keys[0] is None or any(k != keys[0] or s.items != specs[0].items
                                                  for k, s in zip(keys, specs))):
        raise ValueError("these runs differ in more than their scored filter's settings, or their scored filter "
                         "is the flown one: they are not one flight")
    for s in specs:
        s.check(in_process=True)
    if len(specs) == 1:
        return [fly_in_process(specs[0])]
    results, failed = _fly_in_process(specs)
    if failed:
        return [fly_in_process(s) for s in specs]
    return results


def _fly_in_process(specs, tlog_path=None, progress=None, on_tick=None, sim_config=None, links=None) -> tuple:
    """specs[0]'s flight, with specs[i]'s scored filter as the i-th beside it: (one result per
    spec, whether a filter raised)."""
    spec = specs[0]
    script = MissionFlight(spec.items, spec.duration_s)
    recorder = TlogBuffer()  # every datagram, split into the tlog's records once the flight is over
    stack = build_stack(spec, recorder, sim_config, links, lanes=[s.settings for s in specs])
    stack.observer = on_tick
    link = MemoryLink(stack, script.observe)
    from mavlink_bridge.codec import warm_up_frames
    warm_up_frames()  # the frame writers loaded now, not in the first tick (the other kernels: in build_stack)
    wall0 = time.monotonic()
    end_us = int((spec.duration_s + 5.0) * 1e6)
    # The objects made so far (modules, the nodes) live for the whole flight: out of the cyclic
    # collector's way, whose full passes over them cost a fifth of the flight's time otherwise
    # (refcounting still frees everything; unfrozen when the flight is over).
    gc.freeze()
    try:
        with StallWatchdog(stack.estimator):  # a filter that never returns raises, and the vehicle lands
            outcome, t_s = _fly_ticks(stack, script, link, progress, end_us)
    finally:
        gc.unfreeze()
    blob = recorder.getvalue()  # the recording's split, counted in the flight's wall time
    wall_s = time.monotonic() - wall0
    if tlog_path is not None:
        with open(tlog_path, "wb") as f:
            f.write(blob)
    components = [spec.scored_component + i for i in range(len(specs))]
    out = []
    for s, component, data in zip(specs, components, FlightData.from_tlog_components(blob, components)):
        res = result(s, data, outcome, t_s, wall_s / len(specs), tlog_path)
        if len(specs) > 1:  # the run's share of the wall time; the speed of the flight it shared
            res["scored_component"], res["shared_by"] = component, len(specs)
            res["realtime_factor"] = round(t_s / wall_s, 2) if wall_s > 0 else None
        if links is not None:
            res["links"] = stack.summary()
        if stack.estimator.error is not None:  # the outcome is result()'s, from the estimator's STATUSTEXT
            res["estimator_error"] = stack.estimator.error.rstrip()  # the user's traceback, whole
        out.append(res)
    return out, stack.estimator.error is not None


def _fly_ticks(stack, script, link, progress, end_us: int) -> tuple:
    """Tick the stack, the ground station acting at each sync, until the flight is over:
    (outcome, sim time of the last sync)."""
    outcome, t_s = None, 0.0
    while outcome is None:
        ticking = stack.tick()
        for m in link.telemetry():
            if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                t_s = m.ts1 / 1e9
                if at_sync(script, link, m.ts1, progress):
                    outcome = script.outcome
                    break
            else:
                script.observe(m)
        if outcome is None and (not ticking or stack.time_us > end_us):
            outcome = crash_name(stack.outcome or "") or script.outcome or "STACK_EXITED"
    return outcome, t_s


# ---- the command ---------------------------------------------------------------------------------
def _fly_on(text: str) -> str:
    return text if text == "truth" else filter_argument(text)


def add_flight_options(p: argparse.ArgumentParser) -> None:
    """The options that say what a flight is, shared with quadsitl sweep."""
    p.add_argument("--estimator", type=estimator_argument, default="ins", metavar="NAME", help=(
        "the filter to score (default ins): seed, ins, an installed package's (entry point group "
        "quadsitl.estimators), your own as module:Class or path/to/file.py:Class (estimator/README.md), or "
        "'external': your estimator process, started by --estimator-command (docs/external-estimator.md)"))
    p.add_argument("--estimator-command", default="", metavar="CMD", help=(
        "with --estimator external: the command that starts your estimator process; it finds its addresses in "
        "QUADSITL_SIM_ADDR, QUADSITL_ESTIMATOR_ADDR and QUADSITL_ESTIMATE_TO (or {sim} {bind} {estimate_to} in CMD)"))
    p.add_argument("--fly-on", type=_fly_on, metavar="NAME", help=(
        "what the vehicle flies on, when not --estimator's estimate: another filter (ins, seed), or with "
        "--in-process the simulator's truth. The scored filter then runs beside it, judged without its errors "
        "flying the vehicle (the report's setting)"))
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help=f"give up after S s of sim time (default {DEFAULT_DURATION_S:g})")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE[@T[+D]]", help=(
        "a fault of the simulator (repeatable), as `quadsitl sim --fault`: e.g. gps_loss=1@60+10, "
        "gps_glitch=50,0,0@100+5, rotor=2,0.7@30"))


def parse_faults(texts) -> tuple:
    """--fault texts, each checked as the simulator will read it (ValueError naming what is wrong)."""
    from sitl.faults import parse_injection
    for text in texts:
        parse_injection(text)
    return tuple(texts)


def check_duration(duration_s: float) -> None:
    if not 1.0 <= duration_s <= 100_000.0:
        raise ValueError(f"--duration must be in [1, 100000] s, got {duration_s}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadsitl fly", description=(
        "Fly a mission through the simulator, the estimator and the vehicle in lockstep, from a ground-station "
        "client over UDP; record a tlog, score the estimate and the tracking against truth, print a table. "
        "Exit status 0 when the mission completed, 1 when not, 2 on bad arguments."))
    p.add_argument("mission", help="hover, box (the seed's scenarios, missions/*.waypoints) or a .waypoints/.plan file")
    add_flight_options(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator's noise and gusts (default 0)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help=(
        "a parameter for this flight (repeatable): the vehicle's, a built-in filter's (SEED_QT_GPS=100, "
        "EKF_GPS_H_NOISE=1.5) or one your filter declares in PARAMETERS"))
    p.add_argument("--tlog", metavar="PATH", help="keep the tlog here (default: a temporary file, removed)")
    p.add_argument("--json", metavar="PATH", help="write the result here as JSON")
    p.add_argument("--report", metavar="DIR", help="draw the report's figures into DIR (quadsitl report)")
    p.add_argument("--in-process", action="store_true",
                   help="fly the three processes' code in this process instead of over UDP (what sweep runs)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--verbose", action="store_true", help="show the processes' own log lines")
    return p


def _progress_printer():
    state = {"next": 0.0, "phase": None}

    def show(t_s: float, script: MissionFlight) -> None:
        if t_s >= state["next"] or script.phase != state["phase"]:
            state["next"] = t_s + 10.0
            state["phase"] = script.phase
            print(f"quadsitl fly: t = {t_s:6.1f} s  {script.phase:<10}  item {script.current_seq}",
                  file=sys.stderr, flush=True)
    return show


def format_table(res: dict) -> str:
    rows = [(k, res.get(k)) for k in RESULT_KEYS]
    rows += [(k, res.get(k)) for k in ("scored_from_s", "scored_to_s", "max_position_error_m", "saturated_ticks")]
    width = max(len(k) for k, _ in rows)
    table = "\n".join(f"{k:<{width}}  {v if not isinstance(v, float) else f'{v:.4g}'}" for k, v in rows)
    if res.get("nees_note") and res.get("position_rmse_m") is not None:
        table += f"\n{res['nees_note']}"
    if res.get("estimator_error") and res.get("estimator") == EXTERNAL:
        table += f"\n\nyour estimator process failed:\n{res['estimator_error']}"
    elif res.get("estimator_error"):  # its traceback as the estimator logged it, or the vehicle's words
        table += f"\n\nthe filter {res.get('estimator')} failed (its estimates stopped, the vehicle's EKF failsafe " \
                 f"took over):\n{res['estimator_error']}"
    return table


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        FlySpec(args.mission, args.estimator, fly_on=args.fly_on).declare()  # its parameters, for --set
        settings = parse_settings(args.set)
        check_duration(args.duration)
        if args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        check_folder("--tlog", args.tlog)
        check_folder("--json", args.json)
        if args.fly_on == "truth" and not args.in_process:
            raise ValueError("--fly-on truth needs --in-process: the estimator process never reads the "
                             "simulator's truth")
        # the mission is read (and checked) before anything starts
        spec = FlySpec(args.mission, args.estimator, args.seed, args.duration, settings, args.fly_on,
                       faults=parse_faults(args.fault), estimator_command=args.estimator_command)
        spec.check(in_process=args.in_process)
        spec = spec.with_items()
    except (ValueError, OSError, MissionFileError) as err:
        print(f"quadsitl fly: error: {err}", file=sys.stderr)
        return 2
    progress = None if args.quiet else _progress_printer()
    tmp = None
    tlog = args.tlog
    if tlog is None:
        tmp = tempfile.mkdtemp(prefix="quadsitl-fly-")
        tlog = os.path.join(tmp, "flight.tlog")
    stopping = {}

    def on_signal(signum, frame):
        stopping["signal"] = signum
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_signal)
    import logging
    logging.basicConfig(level=logging.ERROR if args.quiet else logging.WARNING, stream=sys.stderr,
                        format="%(name)s: %(levelname)s: %(message)s")  # in process: the processes' log lines
    try:
        if args.in_process:
            res = fly_in_process(spec, tlog, progress)
        else:
            res = fly_udp(spec, tlog, progress, quiet=not args.verbose)
        if args.report:
            from quadsitl.report import ReportError, write_report
            try:
                res["report"] = write_report(tlog, args.report, result=res)
            except (ReportError, OSError) as err:
                print(f"quadsitl fly: no report: {err}", file=sys.stderr)
    except KeyboardInterrupt:
        print("quadsitl fly: interrupted", file=sys.stderr)
        return 130
    finally:
        if tmp is not None:
            for name in os.listdir(tmp):
                os.remove(os.path.join(tmp, name))
            os.rmdir(tmp)
    if tmp is not None:
        res["tlog"] = None
    print(format_table(res))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(res, f, indent=2)
            f.write("\n")
    return 0 if res["outcome"] == "COMPLETED" else 1
