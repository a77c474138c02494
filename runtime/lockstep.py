"""Three nodes in one process, in lockstep, their datagrams handed over in memory.

    SimNode.publish() -> D_k --> EstimatorNode.receive(D_k) -> E_k
    D_k, E_k --> VehicleNode.receive_sim / receive_estimator, advance() -> command C_(k+delay)
    C --> SimNode.receive(C); SimNode.step() flies tick k

Every byte is made and parsed by the nodes the processes of `quadsitl run --lockstep` run, in
the order those processes receive them, so a flight here is that flight without the wake-ups of
three processes and the sockets between them: the path of `quadsitl fly --in-process`, sweeps,
benchmarks and tests. Ground-station datagrams go to the vehicle between ticks (`to_vehicle`);
its telemetry waits in `take_telemetry()`. With a `recorder` (a `TlogWriter`, or the
`TlogBuffer` of `quadsitl fly --in-process`) every frame of the flight is written as `quadsitl
fly` writes it over UDP: the simulator's and the estimators' datagrams, the vehicle's telemetry
and replies, the ground station's messages.

`flown="truth"` (in process only) gives the vehicle estimates made from the simulator's truth
(`TruthEstimates`, as component 26) while the estimator node runs beside as component 27: a
filter judged without its errors feeding back into the flight (the report's study flies so).
"""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import wire
from mavlink_bridge.codec import Codec

from .estimator_node import ESTIMATOR_COMPONENT, SYSTEM_ID, EstimatorNode
from .sim_node import SimNode
from .vehicle_node import VehicleNode

M = mavlink
TRUTH_FLAGS = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
               | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS
               | M.ESTIMATOR_PRED_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_ABS)


class TruthEstimates:
    """The simulator's truth as the estimator's datagrams (component 26): LOCAL_POSITION_NED and
    ATTITUDE every tick, ESTIMATOR_STATUS (every flag healthy, accuracies 0) at 10 Hz,
    GPS_GLOBAL_ORIGIN (the simulator's) and HEARTBEAT at 1 Hz. In process only: the estimator
    process never reads truth."""

    def __init__(self, sim: SimNode, component: int = ESTIMATOR_COMPONENT) -> None:
        self.sim = sim
        self.codec = Codec(SYSTEM_ID, component)
        self.steps = 0

    def datagram(self) -> bytes:
        t = self.sim.truth()
        x, k = t.x, self.steps
        self.steps += 1
        msgs = [wire.local_position_ned(t.time_us, x[9:12], t.v_ned_m_s), wire.attitude(t.time_us, x[0:3], x[3:6])]
        if k % 10 == 0:
            msgs.append(wire.estimator_status(t.time_us, TRUTH_FLAGS, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if k % 100 == 0:
            f = self.sim.sim.frame
            msgs.append(wire.gps_global_origin(t.time_us, f.lat0_deg, f.lon0_deg, f.alt0_m))
            msgs.append(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    M.MAV_STATE_ACTIVE, 3))
        return self.codec.pack_all(msgs)


class StackFace:
    """What the in-process stacks share: the simulator's clock, the recorder of every frame and
    the vehicle's telemetry for the ground station (`self.sim`, `.vehicle`, `.recorder`)."""

    @property
    def time_us(self) -> int:
        return self.sim.time_us

    def _record(self, data: bytes | None) -> None:
        if self.recorder is not None and data:
            self.recorder.write_datagram(data)

    def take_telemetry(self) -> list[bytes]:
        """What the vehicle sent every ground station since the last call, one datagram per tick."""
        out = self.vehicle.take_telemetry()
        for d in out:
            self._record(d)
        return out


class InProcessStack(StackFace):
    """sim, estimator and vehicle nodes flown tick by tick (`tick()`), in lockstep."""

    def __init__(self, sim: SimNode, estimator: EstimatorNode, vehicle: VehicleNode, recorder=None,
                 flown: str = "estimate") -> None:
        if flown not in ("estimate", "truth"):
            raise ValueError(f"flown must be 'estimate' or 'truth', got {flown!r}")
        if sim.policy != "lockstep":
            raise ValueError("the in-process stack runs in lockstep: give the SimNode policy='lockstep'")
        self.sim, self.estimator, self.vehicle = sim, estimator, vehicle
        self.recorder = recorder
        self.truth = TruthEstimates(sim) if flown == "truth" else None
        self.outcome: str | None = None
        # observer(stack), if set, is called at every tick once the estimator and the vehicle have
        # had tick k and before the simulator flies it: the sensors, the estimate, the vehicle's
        # decision and sim.truth() are all of t_k then (tests and benchmarks read the nodes there).
        self.observer = None

    def tick(self) -> bool:
        """One 10 ms tick of all three; False once the simulator's run is over (`outcome`)."""
        if self.outcome is not None:
            return False
        sim, vehicle = self.sim, self.vehicle
        d_sim = sim.publish()
        self._record(d_sim)
        out = self.estimator.receive(d_sim)
        self._record(out.estimate)
        for d in out.beside:
            self._record(d)
        d_est = out.estimate if self.truth is None else self.truth.datagram()
        if self.truth is not None:
            self._record(d_est)
        now = time.monotonic()
        vehicle.receive_sim(d_sim, now)
        if d_est is not None:
            vehicle.receive_estimator(d_est, now)
        vehicle.advance(now if d_est is not None else now + 1e6)  # no estimate: decided without it, at once
        for frame in vehicle.take_commands():
            sim.receive(frame)
        if self.observer is not None:
            self.observer(self)
        if not sim.ready:
            raise RuntimeError(f"no command for t = {sim.time_us} us: the vehicle did not answer the tick")
        if not sim.step():
            self.outcome = sim.outcome
            farewell = sim.farewell()
            self._record(farewell)
            if farewell:
                vehicle.receive_sim(farewell, now)  # a crash report reaches the pilot, as over UDP
            return False
        return True

    def to_vehicle(self, data: bytes) -> bytes:
        """A ground station's datagram, handled now (between ticks); the vehicle's reply datagram."""
        self._record(data)
        _, reply = self.vehicle.receive_gcs(data, time.monotonic())
        self._record(reply)
        return reply

