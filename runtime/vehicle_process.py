"""The vehicle process (`quadsitl vehicle`): a `VehicleNode` on three UDP transports.

Links:
- internal (default 127.0.0.1:14562): the estimator's datagrams; the vehicle makes itself known
  to the estimator with a heartbeat every second (it sends to whoever writes to it).
- the simulator's: a socket of its own (an ephemeral port the simulator learns from our
  heartbeats) for the sensors of each tick and our HIL_ACTUATOR_CONTROLS. The loop does not wait
  on it while estimates flow: each tick's sensors are read when its estimate wakes the vehicle,
  one wake-up per tick instead of two (each costs ~25 us on these machines, PERFORMANCE.md).
- ground stations (bound to --gcs-bind, default an ephemeral port on 127.0.0.1): telemetry to
  every --out (default 127.0.0.1:14550, where QGroundControl, MAVProxy and MAVSDK listen) and to
  whoever writes to us; replies go to the sender. --tlog records every frame of this link.
"""
from __future__ import annotations

import gc
import logging
import select
import subprocess
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec
from mavlink_bridge.signals import STOP, serve
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.transport import UdpTransport
from mavlink_bridge.vehicle import COMPONENT_ID, SYSTEM_ID

from .vehicle_node import VehicleNode

log = logging.getLogger("vehicle")


@dataclass
class VehicleProcessConfig:
    bind: tuple[str, int] = ("127.0.0.1", 14562)
    sim: tuple[str, int] = ("127.0.0.1", 14560)
    estimator: tuple[str, int] = ("127.0.0.1", 14561)
    gcs_bind: tuple[str, int] = ("127.0.0.1", 0)
    outs: tuple = (("127.0.0.1", 14550),)
    delay_ticks: int = 1
    estimate_wait_s: float = 0.05
    silent_wait_s: float = 0.002
    tlog_path: str | None = None  # every frame to and from ground stations
    gcs_sync_ticks: int = 0  # > 0: wait for a ground station's TIMESYNC answer every so many ticks
    realtime: bool = False  # the simulator's clock is the wall's: a tick's estimate is waited for at most half a tick

    def validate(self) -> None:
        if self.delay_ticks not in (0, 1):
            raise ValueError(f"--delay must be 0 or 1 tick, got {self.delay_ticks}")
        if not 0 < self.estimate_wait_s <= 10:
            raise ValueError(f"--estimate-wait must be in (0, 10] s, got {self.estimate_wait_s}")
        if not 0 <= self.gcs_sync_ticks <= 100_000:
            raise ValueError(f"--gcs-sync must be in 0..100000 ticks, got {self.gcs_sync_ticks}")

    def node_options(self) -> dict:
        return dict(delay_ticks=self.delay_ticks, estimate_wait_s=self.estimate_wait_s,
                    silent_wait_s=self.silent_wait_s, gcs_sync_ticks=self.gcs_sync_ticks, realtime=self.realtime)


def git_version() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=8", "HEAD"], capture_output=True, text=True, timeout=2,
                             cwd=__file__.rsplit("/", 2)[0])
        return out.stdout.strip()[:8]
    except (OSError, subprocess.SubprocessError):
        return ""


class VehicleProcess:
    def __init__(self, node: VehicleNode, config: VehicleProcessConfig) -> None:
        config.validate()
        self.node = node
        self.config = config
        self.internal = UdpTransport(config.bind, blocking=False)  # run() drains each socket after select
        try:
            self.gcs = UdpTransport(config.gcs_bind, config.outs, blocking=False)
        except OSError:
            self.internal.close()
            raise
        try:
            self.sim = UdpTransport(("127.0.0.1", 0), blocking=False)
        except OSError:
            self.internal.close()
            self.gcs.close()
            raise
        self.tlog = TlogWriter(config.tlog_path) if config.tlog_path else None
        # Each command goes to the simulator as soon as it is decided, before the tick's telemetry
        # is made and sent: the simulator flies the next tick meanwhile, on the other core.
        node.command_sink = self._to_sim
        self._hello_codec = Codec(SYSTEM_ID, COMPONENT_ID)  # presence, numbered apart from the commands
        self._last_hello = -1e9
        self._last_idle_heartbeat = time.monotonic()
        self.bugs = 0

    def _hello(self, now: float) -> None:
        if now - self._last_hello < 1.0:
            return
        self._last_hello = now
        hb = self._hello_codec.pack(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
        self.sim.send(hb, to=self.config.sim)
        self.internal.send(hb, to=self.config.estimator)

    def _to_gcs(self, data: bytes, to=None) -> None:
        self.gcs.send(data, to=to)
        if self.tlog is not None:
            self.tlog.write_datagram(data)

    def _to_sim(self, frame: bytes) -> None:
        self.sim.send(frame, to=self.config.sim)

    def _flush(self) -> None:
        """What the node has for the simulator and the ground stations, sent."""
        node = self.node
        for frame in node.take_commands():  # none while command_sink is set; kept for a node without it
            self._to_sim(frame)
        for data in node.take_telemetry():
            self._to_gcs(data)

    def _bug(self, what: str) -> None:
        self.bugs += 1
        if self.bugs <= 5:
            log.exception("internal error handling %s (message dropped; the vehicle goes on)", what)

    def _drain(self, ready, now: float) -> None:
        node, config = self.node, self.config
        while (got := self.sim.read()) is not None:  # first: tick k's sensors before its estimate
            if got[1] == config.sim:
                self._guarded(node.receive_sim, got[0], now)
        while self.internal.sock in ready and (got := self.internal.read()) is not None:
            if got[1] == config.estimator:
                self._guarded(node.receive_estimator, got[0], now)
        while self.gcs.sock in ready and (got := self.gcs.read()) is not None:
            data, addr = got
            try:
                msgs, reply = node.receive_gcs(data, now)
            except Exception:  # a bug in handling one datagram must not stop the vehicle
                self._bug("a datagram from %s:%s" % addr)
                continue
            if msgs:
                self.gcs.heard(addr)
                if self.tlog is not None:
                    self.tlog.write_messages(msgs)
            if reply:
                self._to_gcs(reply, to=addr)

    def _guarded(self, receive, data: bytes, now: float) -> None:
        try:
            receive(data, now)
        except Exception:  # a bug in handling one datagram must not stop the vehicle
            self._bug("an internal datagram")

    def run(self) -> None:
        node = self.node
        gc.freeze()  # what is made so far lives as long as the process: out of the cyclic collector's way
        quiet_set = (self.internal.sock, self.gcs.sock, STOP.wake_fd)
        full_set = quiet_set + (self.sim.sock,)
        deadline = None
        while True:
            now = time.monotonic()
            self._hello(now)
            if now - max(node.last_tick_wall, self._last_idle_heartbeat) > 1.0:
                # no ticks (simulator stopped or not started): stay visible
                self._last_idle_heartbeat = now
                node.send_gcs([node.face.heartbeat()])
                self._flush()
            # Wait on the simulator too only when no estimate is expected to wake us; in real time
            # always, as a tick whose estimate is lost must be decided within half a tick.
            flowing = node.ticks > 0 and not node.estimator_silent and not node.realtime
            if deadline is not None:
                timeout = max(0.0, min(0.5, deadline - now))
            else:
                timeout = node.estimate_wait_s if flowing else 0.5
            ready, _, _ = select.select(quiet_set if flowing else full_set, (), (), timeout)
            if STOP.wake_fd in ready:
                STOP.drain()
            STOP.check()
            self._drain(ready, time.monotonic())
            try:
                deadline = node.advance(time.monotonic())
            except Exception:
                deadline = None
                self._bug("a tick")
            self._flush()

    def close(self) -> None:
        for t in (self.internal, self.gcs, self.sim):
            t.close()
        if self.tlog is not None:
            self.tlog.close()


def main_loop(node: VehicleNode, config: VehicleProcessConfig, quiet: bool = False) -> int:
    process = VehicleProcess(node, config)
    host, port = process.gcs.address
    outs = ", ".join(f"{h}:{p}" for h, p in config.outs) or "none"
    face = node.face
    signing = face.signing
    serve(process, None if quiet else f"vehicle: ArduCopter-compatible, system {SYSTEM_ID}; telemetry to udp {outs}; "
                                      f"ground stations may also send to udp {host}:{port}"
                                      + ("; MAVLink 2 signing on (unsigned commands are ignored)" if signing else ""))
    if not quiet:
        ap = face.autopilot
        signed = (f"; signed frames accepted {signing.accepted}, refused {signing.rejected or 'none'}"
                  if signing is not None else "")
        print(f"vehicle: stopped at t = {face.now_us / 1e6:.2f} s after {node.ticks} ticks "
              f"({node.ticks_without_estimate} without an estimate"
              + (f", {node.late_estimates} late estimates applied after their tick; {ap.command_arrival:.0%} of the "
                 f"commands acting in their tick lately" if config.realtime else "")
              + f"); {ap.mode_name}, "
              f"{'armed' if ap.armed else 'disarmed'}; commands {face.counts}; "
              f"{node.bad_frames} malformed frames{signed}",
              file=sys.stderr, flush=True)
    return 0
