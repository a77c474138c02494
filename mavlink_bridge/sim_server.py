"""The simulator process's MAVLink face: sensors out, actuator commands in, on one UDP port.

Per tick k (sim time t_k = k * 10 ms) the simulator sends one datagram to every peer holding, in
this order: the HIL_ACTUATOR_CONTROLS frame that drove tick k-1, forwarded verbatim (so the
estimator sees the applied command in order with the sensors it produced), HIGHRES_IMU (every
tick), SCALED_PRESSURE and GPS_RAW_INT (when due, 10 Hz),
HIL_STATE_QUATERNION (ground truth, --truth-rate), HEARTBEAT (1 Hz of sim time, component 25).
It then needs the command for tick k: a HIL_ACTUATOR_CONTROLS whose time_usec is t_k.

Clocks:
- lockstep: the simulator advances tick k only once that command has arrived. Commands stamped
  for later ticks (up to 100 ahead) are queued: a controller that computes the command for tick
  k+1 from the sensors of tick k (a fixed one-tick delay) sends it before the simulator needs
  it. Commands for ticks already flown are late, counted and dropped. If nothing comes for
  --lockstep-timeout seconds of wall time after the last send, the datagram of tick k is sent
  again, byte for byte.
- real time (--speed X): tick k is flown at wall time start + t_k / X with the newest command
  by its stamp (the zero-order hold of a real ESC). When this process falls more than
  --max-lag ticks behind that (it got no processor for a while), the clock slips by the lag
  instead of flying the lost ticks in a burst on a held command; slips are counted and said.
- free run (--free-run, for benchmarks): as fast as possible with the most recent command.
"""
from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.faults import SIM_PARAM_BY_NAME, SIM_PARAMS
from sitl.sensors import ticks_per_sample
from sitl.simulation import Simulation

from . import wire
from .link import MavLink2Udp
from .params import INT32, REAL32, Param, ParameterStore, SetOutcome, statustext
from .signals import STOP, Shutdown

log = logging.getLogger("sitl")

SIM_COMPONENT = mavlink.MAV_COMP_ID_USER1  # 25: a simulator is no autopilot; MAVLink has no id for it
SYSTEM_ID = 1


@dataclass
class ServerConfig:
    bind: tuple[str, int] = ("127.0.0.1", 14560)
    outs: tuple = ()
    mode: str = "lockstep"  # lockstep | realtime | free
    speed: float = 1.0
    duration_s: float = 0.0  # stop after this much sim time; 0 = run until stopped
    truth_rate_hz: float = 10.0
    lockstep_timeout_s: float = 1.0
    max_ticks_ahead: int = 100  # lockstep: commands stamped further ahead than this are dropped
    max_lag_ticks: float = 2.0  # real time: further behind the wall clock than this, the clock slips
    wait_for_peers: int = 1  # lockstep and real time: publish tick 0 only once this many peers are known

    def validate(self, tick_hz: float) -> None:
        if self.mode not in ("lockstep", "realtime", "free"):
            raise ValueError(f"mode must be lockstep, realtime or free, got {self.mode!r}")
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 1000.0):
            raise ValueError(f"--speed must be in [0.01, 1000], got {self.speed}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"--duration must be >= 0 s, got {self.duration_s}")
        if self.truth_rate_hz != 0:
            ticks_per_sample("--truth-rate", self.truth_rate_hz, tick_hz)
        if not 1 <= self.wait_for_peers <= 16:
            raise ValueError(f"--wait-for must be in 1..16 peers, got {self.wait_for_peers}")
        if not (math.isfinite(self.max_lag_ticks) and self.max_lag_ticks >= 0):
            raise ValueError(f"--max-lag must be >= 0 ticks, got {self.max_lag_ticks}")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"--lockstep-timeout must be > 0 s, got {self.lockstep_timeout_s}")


@dataclass
class ServerStats:
    ticks: int = 0
    commands: int = 0
    late_commands: int = 0
    dropped_commands: int = 0  # queue full or not on the tick grid
    stale_commands: int = 0  # real time: older than the newest one, arriving after it (reordered)
    resends: int = 0
    slips: int = 0  # real time: the clock set back because this process fell behind it
    slipped_s: float = 0.0  # wall time the slips took out
    started_wall_s: float = 0.0


class SimServer:
    def __init__(self, sim: Simulation, config: ServerConfig) -> None:
        config.validate(sim.config.tick_hz)
        self.sim = sim
        self.config = config
        self.link = MavLink2Udp(config.bind, config.outs, SYSTEM_ID, SIM_COMPONENT)
        self.stats = ServerStats()
        self._pending: dict[int, tuple] = {}  # tick time -> (commands, frame bytes)
        self._latest = ([0.0, 0.0, 0.0, 0.0], b"")
        self._latest_t_us = -1  # the stamp of _latest (real time: older commands are stale)
        self._applied_frame = b""  # the command frame that drove the last tick
        tick_hz = sim.config.tick_hz
        self._truth_every = ticks_per_sample("truth", config.truth_rate_hz, tick_hz) if config.truth_rate_hz else 0
        self._heartbeat_every = int(round(tick_hz))
        self._last_warning_wall = 0.0
        self._reported = (0, 0, 0, 0)
        self.outcome: str | None = None
        self.params = SimParamProtocol(sim)

    # --- datagrams ---------------------------------------------------------------------------
    def _datagram(self) -> bytes:
        sim = self.sim
        frame = sim.sample()
        pack = self.link.pack
        parts = [self._applied_frame]
        if frame.imu is not None:
            parts.append(pack(wire.highres_imu(frame.imu)))
        if frame.baro is not None:
            parts.append(pack(wire.scaled_pressure(frame.baro)))
        if frame.gnss is not None:
            parts.append(pack(wire.gps_raw_int(frame.gnss)))
        if sim.fault_changes:  # fault starts and ends of this tick, in its datagram (so in every tlog)
            for t_us, text in sim.fault_changes:
                parts.append(pack(statustext(text, mavlink.MAV_SEVERITY_WARNING)))
                log.warning("t = %.2f s: %s", t_us / 1e6, text)
            sim.fault_changes = []
        k = sim.tick
        if self._truth_every and k % self._truth_every == 0:
            t = sim.truth()
            lat, lon, alt = sim.frame.to_geodetic(t.x[9], t.x[10], t.x[11])
            parts.append(pack(wire.hil_state_quaternion(t.time_us, t.x, t.v_ned_m_s, t.specific_force_body_m_s2,
                                                        lat, lon, alt)))
        if k % self._heartbeat_every == 0:
            parts.append(pack(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)))
        return b"".join(parts)

    def _statustext(self, severity: int, text: str) -> None:
        self.link.send(self.link.pack(mavlink.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)))

    # --- commands ----------------------------------------------------------------------------
    def _handle(self, msgs, sender=None) -> None:
        tick_us = self.sim.tick_us
        for m in msgs:
            mid = m.get_msgId()
            if mid != mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                if mid in _PARAM_IDS:
                    try:
                        replies = self.params.handle(m)
                    except Exception as err:  # hostile input never stops the simulator
                        log.warning("parameter message %s refused: %s", m.get_type(), err)
                        replies = []
                    if replies and sender is not None:
                        self.link.send(b"".join(self.link.pack(r) for r in replies), to=sender)
                continue  # heartbeats and anything else: they only make the sender a peer
            t_us, cmd = wire.motor_commands(m)
            self.stats.commands += 1
            entry = (cmd, bytes(m.get_msgbuf()))
            if self.config.mode != "lockstep":
                # Real time flies the newest command: one for an earlier tick that arrives after it
                # (reordered on the way) is stale, unless the stamps went back a second or more
                # (a new controller on a clock of its own).
                if not (isinstance(t_us, int) and self._latest_t_us - 1_000_000 < t_us < self._latest_t_us):
                    self._latest, self._latest_t_us = entry, t_us if isinstance(t_us, int) else self._latest_t_us
                else:
                    self.stats.stale_commands += 1
                continue
            self._latest = entry
            if t_us % tick_us:
                self.stats.dropped_commands += 1
                self._warn(f"actuator command at {t_us} us is not on the {tick_us} us tick grid: dropped")
            elif t_us < self.sim.time_us:
                self.stats.late_commands += 1
            elif t_us > self.sim.time_us + self.config.max_ticks_ahead * tick_us:
                self.stats.dropped_commands += 1
                self._warn(f"actuator command for {t_us} us is more than {self.config.max_ticks_ahead} ticks ahead "
                           f"of the simulator ({self.sim.time_us} us): dropped")
            elif t_us not in self._pending:  # the first command for a tick wins; repeats are duplicates
                self._pending[t_us] = entry

    def _warn(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_warning_wall > 5.0:
            self._last_warning_wall = now
            log.warning(text)

    def _check_counters(self) -> None:
        s, l = self.sim, self.link.stats
        counters = (s.rejected_command_values, s.clamped_command_values, l.bad_frames, self.stats.late_commands)
        if counters != self._reported and time.monotonic() - self._last_warning_wall > 5.0:
            self._reported = counters
            self._warn(f"so far: {counters[0]} NaN/inf command values held at the previous value (expected finite "
                       f"numbers in [0, 1]), {counters[1]} clamped to [0, 1], {counters[2]} malformed frames "
                       f"ignored {dict(l.bad_frame_kinds)}, {counters[3]} late commands dropped", force=True)

    def _step(self, entry) -> bool:
        """Fly one tick with (commands, frame); False when the run is over."""
        outcome = self.sim.step(entry[0])
        self._applied_frame = entry[1]
        self.stats.ticks += 1
        if outcome is not None:
            self.outcome = outcome
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, f"SIM: {outcome} t={self.sim.time_us / 1e6:.2f}s")
            log.error("run ended: %s at t = %.2f s", outcome, self.sim.time_us / 1e6)
            return False
        d = self.config.duration_s
        if d and self.sim.time_us >= int(round(d * 1e6)):
            self.outcome = "DURATION_REACHED"
            return False
        if self.stats.ticks % 1000 == 0:
            self._check_counters()
        return True

    # --- loops -------------------------------------------------------------------------------
    def run(self) -> str | None:
        """Run until the duration is reached, the vehicle crashes or a signal arrives."""
        self.stats.started_wall_s = time.monotonic()
        mode = self.config.mode
        try:
            if mode == "lockstep":
                self._run_lockstep()
            elif mode == "realtime":
                self._run_realtime()
            else:
                self._run_free()
        except Shutdown:
            self.outcome = self.outcome or "STOPPED"
        finally:
            self._check_counters()
        return self.outcome

    def _wait_for_peers(self) -> None:
        """Hold tick 0 until everyone who must see it is here (--wait-for, --out included)."""
        link = self.link
        while len(link.peers) < self.config.wait_for_peers:
            got = link.receive(0.5)
            if got:
                self._handle(*got)
        self.stats.started_wall_s = time.monotonic()

    def _run_lockstep(self) -> None:
        link, sim = self.link, self.sim
        self._wait_for_peers()
        datagram = self._datagram()
        link.send(datagram)
        timeout = self.config.lockstep_timeout_s
        pending = self._pending
        resend_at = time.monotonic() + timeout
        while True:
            entry = pending.pop(sim.time_us, None)
            if entry is not None:
                STOP.check()
                if not self._step(entry):
                    return
                datagram = self._datagram()
                link.send(datagram)
                resend_at = time.monotonic() + timeout
                continue
            got = link.receive(max(0.0, resend_at - time.monotonic()))
            if got is not None:
                self._handle(*got)
            elif time.monotonic() >= resend_at:
                # Same bytes: a peer that missed it (or joined late) catches up. The deadline runs
                # from the last send, so chatter from other peers cannot postpone it.
                self.stats.resends += 1
                link.send(datagram)
                resend_at = time.monotonic() + timeout

    def _run_realtime(self) -> None:
        link, sim, stats = self.link, self.sim, self.stats
        self._wait_for_peers()  # the clock starts with them: they see the vehicle on the ground at t = 0
        period = sim.tick_us * 1e-6 / self.config.speed
        max_lag = self.config.max_lag_ticks * period
        start = time.monotonic()
        k = 0
        while True:
            link.send(self._datagram())
            k += 1
            target = start + k * period
            while True:
                left = target - time.monotonic()
                if left <= 0:
                    break
                got = link.receive(left)
                if got:
                    self._handle(*got)
            got = link.receive(0.0)  # behind: still read what came before flying on
            while got:
                self._handle(*got)
                got = link.receive(0.0)
            lag = time.monotonic() - target
            if lag > max_lag:
                # This process got no processor for a while. Flying the lost time now, tick after
                # tick with no command between them, would hold the motors for all of it: the
                # clock slips instead, as a simulator's real-time factor is a target, not a
                # promise. Counted, and said at most every 5 s.
                start += lag
                stats.slips += 1
                stats.slipped_s += lag
                self._warn(f"real time: {stats.slips} clock slips ({stats.slipped_s * 1e3:.0f} ms of wall time) so "
                           f"far, the latest {lag * 1e3:.1f} ms behind at t = {sim.time_us / 1e6:.2f} s (the "
                           f"machine does not keep {self.config.speed:g}x)")
            if not self._step(self._latest):
                return

    def _run_free(self) -> None:
        link = self.link
        while True:
            STOP.check()
            link.send(self._datagram())
            got = link.receive(0.0)
            while got:
                self._handle(*got)
                got = link.receive(0.0)
            if not self._step(self._latest):
                return

    def close(self) -> None:
        self.link.close()

    def summary(self) -> str:
        wall = max(1e-9, time.monotonic() - self.stats.started_wall_s)
        sim_s = self.sim.time_us / 1e6
        s, l = self.stats, self.link.stats
        return (f"sitl: {self.outcome or 'STOPPED'} after {sim_s:.2f} s of sim time in {wall:.2f} s "
                f"({sim_s / wall:.1f}x real time); {s.ticks} ticks, {s.commands} commands ({s.late_commands} late, "
                f"{s.stale_commands} stale, "
                f"{s.dropped_commands} dropped), {s.resends} resends, "
                + (f"{s.slips} clock slips ({s.slipped_s:.2f} s), " if self.config.mode == "realtime" else "")
                + f"{l.bad_frames} malformed frames, "
                f"{self.sim.rejected_command_values} NaN/inf and {self.sim.clamped_command_values} out-of-range "
                f"command values")


_PARAM_IDS = frozenset((mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                        mavlink.MAVLINK_MSG_ID_PARAM_SET))
SIM_PARAM_TABLE = tuple(Param(p.name, INT32 if p.integer else REAL32, 0, p.lo, p.hi, p.unit, p.text)
                        for p in SIM_PARAMS)


class SimParamProtocol:
    """The parameter protocol for the simulator's SIM_* fault parameters (sitl/faults.py).

    handle(msg) -> replies for the sender: PARAM_VALUE for PARAM_REQUEST_LIST / _READ and PARAM_SET
    addressed to system 1, component 25 (or 0: broadcast); a refused PARAM_SET (NaN, out of range,
    not an integer) gets the old value echoed and a STATUSTEXT naming the value and the range; an
    unknown name a STATUSTEXT. An accepted change applies at the next tick boundary; its start and
    end show as "SIM: FAULT ..." in the tick datagrams. Values always read what the simulator
    flies (a pending change included), so a timed CLI injection shows here too.
    """

    def __init__(self, sim: Simulation, sysid: int = SYSTEM_ID, compid: int = SIM_COMPONENT) -> None:
        self.sim = sim
        self.sysid, self.compid = sysid, compid
        self._check = ParameterStore(SIM_PARAM_TABLE)  # validation only: values live in sim.faults

    def value(self, name: str) -> float:
        p = SIM_PARAM_BY_NAME[name]
        return float(self.sim.faults.requested(p.fault)[p.index])

    def param_value(self, name: str):
        index = next(i for i, p in enumerate(SIM_PARAMS) if p.name == name)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), self.value(name),
                                                   SIM_PARAM_TABLE[index].type, len(SIM_PARAMS), index)

    def handle(self, msg) -> list:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return []
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.param_value(p.name) for p in SIM_PARAMS]
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                return [self.param_value(SIM_PARAMS[msg.param_index].name)] if msg.param_index < len(SIM_PARAMS) else []
            name = _param_id(msg.param_id)
            return [self.param_value(name)] if name in SIM_PARAM_BY_NAME else []
        if kind == "PARAM_SET":
            return self._set(_param_id(msg.param_id), msg.param_value)
        return []

    def _set(self, name: str, value: float) -> list:
        result = self._check.check(name, value)
        if result.outcome is SetOutcome.UNKNOWN_NAME:
            log.warning("PARAM_SET %r refused: unknown parameter", name)
            return [statustext(f"SIM: unknown parameter {name}"[:50])]
        if not result.ok:
            log.warning("PARAM_SET refused: %s", result.message)
            text = result.message if len(result.message) <= 50 else result.brief or result.message
            return [self.param_value(name), statustext(text)]
        p = SIM_PARAM_BY_NAME[name]
        values = list(self.sim.faults.requested(p.fault))
        values[p.index] = result.value
        try:
            self.sim.set_fault(p.fault, values)
        except ValueError as err:  # cannot happen with the table's ranges; never crash on it
            log.warning("PARAM_SET %s refused: %s", name, err)
            return [self.param_value(name), statustext(f"{name} refused")]
        log.info("PARAM_SET %s = %g: %s from the next tick", name, result.value, p.fault)
        return [self.param_value(name)]


def _param_id(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]


def main_loop(sim: Simulation, config: ServerConfig, quiet: bool = False) -> int:
    server = SimServer(sim, config)
    STOP.install()
    host, port = server.link.address
    if not quiet:
        print(f"sitl: {config.mode} on udp {host}:{port}, seed {sim.seed}; waiting for HIL_ACTUATOR_CONTROLS",
              file=sys.stderr, flush=True)
    try:
        outcome = server.run()
    finally:
        server.close()
    if not quiet:
        print(server.summary(), file=sys.stderr, flush=True)
    return 0 if outcome in (None, "STOPPED", "DURATION_REACHED") else 3
