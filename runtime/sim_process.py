"""The simulator process (`python -m sitl`): a `SimNode`, one UDP transport and a clock.

Clocks:
- lockstep: tick k is flown once its command is in. If nothing comes for `lockstep_timeout_s` of
  wall time after the last send, the datagram of tick k is sent again, byte for byte (a peer that
  missed it, or joined late, catches up).
- real time (`speed` X): tick k is flown at wall time start + t_k / X with the newest command.
  When this process falls more than `max_lag_ticks` behind that (it got no processor for a while),
  the clock slips by the lag instead of flying the lost ticks in a burst on a held command, as a
  simulator's real-time factor is a target, not a promise; slips are counted and said.
- free run (benchmarks): as fast as possible with the newest command.
Lockstep and real time publish tick 0 only once `wait_for_peers` peers are known, so that every
one of them sees the vehicle on the ground at t = 0.
"""
from __future__ import annotations

import gc
import logging
import math
import sys
import time
from dataclasses import dataclass

from mavlink_bridge.signals import STOP, Shutdown
from mavlink_bridge.transport import UdpTransport

from .sim_node import SimNode

log = logging.getLogger("sitl")


@dataclass
class SimProcessConfig:
    bind: tuple[str, int] = ("127.0.0.1", 14560)
    outs: tuple = ()
    clock: str = "lockstep"  # lockstep | realtime | free
    speed: float = 1.0
    lockstep_timeout_s: float = 1.0
    max_lag_ticks: float = 2.0  # real time: further behind the wall clock than this, the clock slips
    wait_for_peers: int = 1  # lockstep and real time: publish tick 0 only once this many peers are known

    def validate(self) -> None:
        if self.clock not in ("lockstep", "realtime", "free"):
            raise ValueError(f"clock must be lockstep, realtime or free, got {self.clock!r}")
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 1000.0):
            raise ValueError(f"--speed must be in [0.01, 1000], got {self.speed}")
        if not 1 <= self.wait_for_peers <= 16:
            raise ValueError(f"--wait-for must be in 1..16 peers, got {self.wait_for_peers}")
        if not (math.isfinite(self.max_lag_ticks) and self.max_lag_ticks >= 0):
            raise ValueError(f"--max-lag must be >= 0 ticks, got {self.max_lag_ticks}")
        if not self.lockstep_timeout_s > 0:
            raise ValueError(f"--lockstep-timeout must be > 0 s, got {self.lockstep_timeout_s}")


@dataclass
class ClockStats:
    resends: int = 0
    slips: int = 0  # real time: the clock set back because this process fell behind it
    slipped_s: float = 0.0  # wall time the slips took out
    started_wall_s: float = 0.0


class SimProcess:
    def __init__(self, node: SimNode, config: SimProcessConfig) -> None:
        config.validate()
        if (node.policy == "lockstep") != (config.clock == "lockstep"):
            raise ValueError(f"a {config.clock} clock needs the node's {'lockstep' if config.clock == 'lockstep' else 'newest'}"
                             f" command policy, not {node.policy}")
        self.node = node
        self.config = config
        self.udp = UdpTransport(config.bind, config.outs)
        self.stats = ClockStats()
        self._slip_said_wall = -1e9

    def _receive(self, timeout_s: float) -> bool:
        """Hand one datagram (waited for up to timeout_s) to the node; False when none came."""
        got = self.udp.receive(timeout_s)
        if got is None:
            return False
        data, addr = got
        reply = self.node.receive(data)
        if reply is not None:
            self.udp.heard(addr)
            self.udp.send(reply, to=addr)
        return True

    def _drain(self) -> None:
        while self._receive(0.0):
            pass

    def _end(self) -> None:
        self.udp.send(self.node.farewell())

    def run(self) -> str | None:
        """Run until the duration is reached, the vehicle crashes or a signal arrives."""
        self.stats.started_wall_s = time.monotonic()
        gc.freeze()  # what is made so far lives as long as the process: out of the cyclic collector's way
        try:
            if self.config.clock == "lockstep":
                self._run_lockstep()
            elif self.config.clock == "realtime":
                self._run_realtime()
            else:
                self._run_free()
        except Shutdown:
            self.node.outcome = self.node.outcome or "STOPPED"
        finally:
            self.node.report_counters()
        return self.node.outcome

    def _wait_for_peers(self) -> None:
        while len(self.udp.peers) < self.config.wait_for_peers:
            self._receive(0.5)
        self.stats.started_wall_s = time.monotonic()

    def _run_lockstep(self) -> None:
        node, udp = self.node, self.udp
        self._wait_for_peers()
        timeout = self.config.lockstep_timeout_s
        datagram = node.publish()
        udp.send(datagram)
        resend_at = time.monotonic() + timeout
        while True:
            if node.ready:
                STOP.check()
                if not node.step():
                    return self._end()
                datagram = node.publish()
                udp.send(datagram)
                resend_at = time.monotonic() + timeout
                continue
            if not self._receive(max(0.0, resend_at - time.monotonic())) and time.monotonic() >= resend_at:
                # The deadline runs from the last send, so chatter from other peers cannot postpone it.
                self.stats.resends += 1
                udp.send(datagram)
                resend_at = time.monotonic() + timeout

    def _run_realtime(self) -> None:
        node, udp, stats = self.node, self.udp, self.stats
        self._wait_for_peers()
        period = node.sim.tick_us * 1e-6 / self.config.speed
        max_lag = self.config.max_lag_ticks * period
        start = time.monotonic()
        k = 0
        while True:
            udp.send(node.publish())
            k += 1
            target = start + k * period
            while (left := target - time.monotonic()) > 0:
                self._receive(left)
            self._drain()  # behind: still read what came before flying on
            lag = time.monotonic() - target
            if lag > max_lag:
                start += lag
                stats.slips += 1
                stats.slipped_s += lag
                if time.monotonic() - self._slip_said_wall > 5.0:  # said at most every 5 s
                    self._slip_said_wall = time.monotonic()
                    log.warning(f"real time: {stats.slips} clock slips ({stats.slipped_s * 1e3:.0f} ms of wall time) "
                                f"so far, the latest {lag * 1e3:.1f} ms behind at t = {node.time_us / 1e6:.2f} s (the "
                                f"machine does not keep {self.config.speed:g}x)")
            if not node.step():
                return self._end()

    def _run_free(self) -> None:
        node, udp = self.node, self.udp
        while True:
            STOP.check()
            udp.send(node.publish())
            self._drain()
            if not node.step():
                return self._end()

    def close(self) -> None:
        self.udp.close()

    def summary(self) -> str:
        wall = max(1e-9, time.monotonic() - self.stats.started_wall_s)
        node = self.node
        sim_s = node.time_us / 1e6
        s, c = node.stats, self.stats
        return (f"sitl: {node.outcome or 'STOPPED'} after {sim_s:.2f} s of sim time in {wall:.2f} s "
                f"({sim_s / wall:.1f}x real time); {s.ticks} ticks, {s.commands} commands ({s.late_commands} late, "
                f"{s.stale_commands} stale, {s.dropped_commands} dropped), {c.resends} resends, "
                + (f"{c.slips} clock slips ({c.slipped_s:.2f} s), " if self.config.clock == "realtime" else "")
                + f"{node.bad_frames} malformed frames, "
                f"{node.sim.rejected_command_values} NaN/inf and {node.sim.clamped_command_values} out-of-range "
                f"command values")


def main_loop(node: SimNode, config: SimProcessConfig, quiet: bool = False) -> int:
    process = SimProcess(node, config)
    STOP.install()
    host, port = process.udp.address
    if not quiet:
        print(f"sitl: {config.clock} on udp {host}:{port}, seed {node.sim.seed}; waiting for HIL_ACTUATOR_CONTROLS",
              file=sys.stderr, flush=True)
    try:
        outcome = process.run()
    finally:
        process.close()
    if not quiet:
        print(process.summary(), file=sys.stderr, flush=True)
    return 0 if outcome in (None, "STOPPED", "DURATION_REACHED") else 3
