"""The estimator process (`python -m estimator`): an `EstimatorNode` and one UDP transport.

It registers with the simulator by sending it HEARTBEATs (the simulator sends its sensors to
whoever writes to it: once a second until they flow, then every 256 datagrams). Only the
simulator's datagrams are fed to the filters; anyone else who writes to the estimator (a vehicle,
a ground station, up to 16) is added to the outputs and gets the flown filter's estimates. The
filters beside it (`--also`) send to the --out addresses only.
"""
from __future__ import annotations

import gc
import logging
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec
from mavlink_bridge.signals import serve
from mavlink_bridge.transport import UdpTransport

from .estimator_node import ESTIMATOR_COMPONENT, SYSTEM_ID, EstimateRecorder, EstimatorNode
from .watchdog import StallWatchdog

log = logging.getLogger("estimator")
MAX_OUTS = 16


@dataclass
class EstimatorProcessConfig:
    bind: tuple[str, int] = ("127.0.0.1", 14561)
    sim: tuple[str, int] = ("127.0.0.1", 14560)
    outs: tuple = ()
    # Where the estimate goes from the first tick, as to anyone who writes to us (the beside
    # filters' outputs go to `outs` only): `quadsitl run` names its vehicle here, so that no
    # estimate of the first ticks is lost while the vehicle's first hello is still on its way
    # (a lockstep flight would then differ from run to run).
    consumers: tuple = ()
    record_path: str | None = None


class EstimatorProcess:
    def __init__(self, node: EstimatorNode, config: EstimatorProcessConfig) -> None:
        self.node = node
        self.config = config
        self.udp = UdpTransport(config.bind)
        # the vehicle first: in lockstep it waits for the estimate, a logger at --out does not
        self.outs = list(dict.fromkeys([*config.consumers, *config.outs]))
        self.recorder = EstimateRecorder(config.record_path) if config.record_path else None
        if self.recorder is not None:
            node.on_estimate = self.recorder.write
        self._hello_codec = Codec(SYSTEM_ID, ESTIMATOR_COMPONENT)  # presence, numbered apart from the estimates
        self._last_hello = -1e9

    def _hello(self) -> None:
        """Tell the simulator we are here."""
        now = time.monotonic()
        if now - self._last_hello >= 1.0:
            self._last_hello = now
            hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                   0, 0, mavlink.MAV_STATE_ACTIVE, 3)
            self.udp.send(self._hello_codec.pack(hb), to=self.config.sim)

    def run(self) -> None:
        udp, node, sim = self.udp, self.node, self.config.sim
        gc.freeze()  # what is made so far lives as long as the process: out of the cyclic collector's way
        self._hello()
        n = 0
        while True:
            got = udp.receive(0.5)
            n += 1
            if got is None or n % 256 == 0:
                self._hello()
            if got is None:
                continue
            data, addr = got
            if addr != sim:
                # A vehicle or a ground station: it gets our output; what it sends is not fed to
                # the filter (sensors come from the simulator only).
                if addr not in self.outs and len(self.outs) < MAX_OUTS:
                    self.outs.append(addr)
                    log.info("output to %s:%s", addr[0], addr[1])
                continue
            out = node.receive(data)
            if out.estimate is not None:  # first: in lockstep the vehicle waits for it
                for addr in self.outs:
                    udp.send(out.estimate, to=addr)
            for data in out.beside:
                for addr in self.config.outs:
                    udp.send(data, to=addr)

    def close(self) -> None:
        self.udp.close()
        if self.recorder is not None:
            self.recorder.close()


def main_loop(node: EstimatorNode, config: EstimatorProcessConfig, quiet: bool = False) -> int:
    process = EstimatorProcess(node, config)
    host, port = process.udp.address
    with StallWatchdog(node):  # a filter that never returns raises: the vehicle lands, we go on
        serve(process, None if quiet else f"estimator: {node.filter.name} on udp {host}:{port}, sensors from "
                                          f"{config.sim[0]}:{config.sim[1]}")
    if not quiet:
        est = node.filter.estimate()
        print(f"estimator: stopped after {node.core.imu_steps} IMU steps; sensors "
              f"{ {k: (s.received, s.dropped) for k, s in est.sensors.items()} } (received, dropped); "
              f"{node.bad_frames} malformed frames", file=sys.stderr, flush=True)
    return 0
