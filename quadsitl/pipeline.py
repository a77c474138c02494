"""The three processes' code in one process: the same datagrams, in the same order, no sockets.

    sim datagram D_k  --(estimator's parse, feed, output)-->  E_k
    D_k, E_k          --(vehicle's lockstep: on_sim, on_estimator, step)-->  command C_k+delay
    C_k               --(simulator's parse, queue)-->  tick k flown

Every byte the processes would send each other is made here by the processes' own code
(`SimServer._datagram`, `EstimatorCore`, `VehicleLockstep`) and parsed by their own links, so a
flight here is the flight `quadsitl run --lockstep` flies, without the wake-ups of three
processes: the path of sweeps and benchmarks. Ground-station messages are handed to the
vehicle between ticks with `gcs()`, and its replies and telemetry are returned as messages.
"""
from __future__ import annotations

import time

import estimator
from mavlink_bridge.estimator_server import (ESTIMATOR_COMPONENT, MID_RUN_START_US, EstimatorCore, EstimatorLink,
                                             Shadows, feed_all)
from mavlink_bridge.link import MavLink2Udp
from mavlink_bridge.sim_server import ServerConfig, SimServer
from mavlink_bridge.vehicle import COMPONENT_ID, SYSTEM_ID, VehicleFace
from mavlink_bridge.vehicle_server import INTERNAL_MESSAGES, VehicleLockstep
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from sitl.simulation import SimConfig, Simulation



class Pipeline:
    def __init__(self, face: VehicleFace, estimator_name: str = "ins", seed: int = 0,
                 sim_config: SimConfig | None = None, delay_ticks: int = 1, truth_rate_hz: float = 10.0,
                 estimator_options: dict | None = None, gcs_sync_ticks: int = 0, also=(), faults=()) -> None:
        """also: (name, options) of filters run beside the flown one, as the estimator process's
        --also (their datagrams are kept in est_datagrams, never given to the vehicle). faults:
        the simulator's timed fault injections (sitl.faults.parse_injection), as its --fault."""
        self.sim = Simulation(sim_config or SimConfig(), seed=seed, faults=faults)
        self.sim_server = SimServer(self.sim, ServerConfig(bind=("127.0.0.1", 0), truth_rate_hz=truth_rate_hz))
        options = estimator_options or {}
        self.est = EstimatorCore(lambda **kw: estimator.make(estimator_name, **options, **kw),
                                 mid_run_start_us=MID_RUN_START_US)
        self.est_link = EstimatorLink(None, (), SYSTEM_ID, ESTIMATOR_COMPONENT, learn_peers=False)
        self.shadows = Shadows([lambda n=n, o=o, **kw: estimator.make(n, **o, **kw) for n, o in also])
        skip = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION}
        if not self.est.filter.uses_control and not self.shadows.use_control:
            skip.add(mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)
        self.est_skip = frozenset(skip)
        self.face = face
        self.veh_link = MavLink2Udp(None, (), SYSTEM_ID, COMPONENT_ID, learn_peers=False, fast_types=INTERNAL_MESSAGES)
        self.veh_skip = frozenset({mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
                                   mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_ODOMETRY})
        self._to_sim: list[bytes] = []
        self.telemetry: list = []  # what the vehicle sent ground stations since the last take_telemetry()
        self.lockstep = VehicleLockstep(face, self.veh_link.mav, self._to_sim.append, self.telemetry.extend,
                                        delay_ticks, gcs_sync_ticks=gcs_sync_ticks)
        self.sim_datagrams: list[bytes] | None = None  # set to a list to keep every D_k (truth included)
        self.est_datagrams: list[bytes] | None = None  # set to a list to keep every E_k
        self.outcome: str | None = None
        self._sim_parser = self.sim_server.link

    def close(self) -> None:
        for link in (self.sim_server.link, self.est_link, self.veh_link):
            link.close()
        self.shadows.close()

    @property
    def time_us(self) -> int:
        return self.sim.time_us

    def gcs(self, msg) -> list:
        """A ground station's message, handled now (between ticks); the vehicle's replies."""
        return self.face.handle_gcs(msg, self.face.now_us, time.monotonic())

    def take_telemetry(self) -> list:
        out = list(self.telemetry)
        self.telemetry.clear()
        return out

    def tick(self) -> bool:
        """One 10 ms tick of all three; False once the simulator's run is over."""
        if self.outcome is not None:
            return False
        d_sim = self.sim_server._datagram()
        if self.sim_datagrams is not None:
            self.sim_datagrams.append(d_sim)
        # estimator
        est, link = self.est, self.est_link
        msgs = link.parse(d_sim, self.est_skip)
        due = feed_all(est, msgs)
        d_est = _estimator_datagram(est, link) if due else None
        beside = self.shadows.feed(msgs) if self.shadows.cores else ()
        if self.est_datagrams is not None:
            if d_est is not None:
                self.est_datagrams.append(d_est)
            self.est_datagrams += beside
        # vehicle
        now = time.monotonic()
        lock = self.lockstep
        lock.on_sim(self.veh_link.parse(d_sim, self.veh_skip), now)
        if d_est is not None:
            lock.on_estimator(self.veh_link.parse(d_est, self.veh_skip))
        lock.advance(now if d_est is not None else now + 1e6)  # no estimate: decided without, at once
        # simulator
        server = self.sim_server
        for frame in self._to_sim:
            server._handle(self._sim_parser.parse(frame))
        self._to_sim.clear()
        entry = server._pending.pop(self.sim.time_us, None)
        if entry is None:
            raise RuntimeError(f"no command for t = {self.sim.time_us} us: the vehicle did not answer the tick")
        if not server._step(entry):
            self.outcome = server.outcome
            return False
        return True


def _estimator_datagram(core: EstimatorCore, link) -> bytes:
    """What EstimatorServer sends after an IMU step."""
    return core.datagram(link, None)
