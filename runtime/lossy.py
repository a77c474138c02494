"""The three nodes in one process over emulated real-time links that lose, duplicate and delay
datagrams, on a simulated wall clock: what `tests/test_lossy_links.py` flies over UDP in real
time, made deterministic and as fast as the in-process path.

The real-time stack, as its processes run it (`runtime.sim_process`, policy "newest"): at wall
time k x T (T = 10 ms / speed) the simulator flies the tick that ends at t_k with the newest
command due (`runtime.sim_node`), then sends the datagram of t_k to the estimator and the
vehicle; a command counts for the tick that starts at t_k if it has come by (k+1) T. Each link here, one way,
loses a datagram with probability `loss`, duplicates it with `duplicate`, and delivers each copy
a uniform [0, max_delay_s] of wall time later (so datagrams of one link overtake each other), as
`tests/lossy_proxy.py` does between processes. The nodes take no time. The vehicle runs as the
vehicle process does in real time (`VehicleNode(realtime=True)`): a tick whose estimate has not
come within half a tick of its sensors is decided without it, a late estimate is applied for the
next decision. A command that reaches the simulator after the tick it was for has been flown is
still the newest one (held for the next tick), an older one is stale.

Not emulated: a process that gets no processor for a while (a loaded machine), the time the
nodes themselves take, and the ground station's link (its messages and the vehicle's telemetry
go over without loss, as in `runtime.lockstep`, so the same mission script can fly it). The
script answers the vehicle's ground-station sync (every 10th tick, as `quadsitl fly` runs it)
at the end of the period it came in, which the real-time test's vehicle does not wait for: a
sync tick decided late (its sensors came in the next period) holds the next decision to the end
of that period, a little harsher than the test.
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass

import numpy as np

from .lockstep import StackFace, TruthEstimates
from .sim_node import SimNode
from .vehicle_node import VehicleNode

SIM_TO_ESTIMATOR, SIM_TO_VEHICLE, ESTIMATOR_TO_VEHICLE, VEHICLE_TO_SIM = range(4)
LINK_NAMES = ("simulator -> estimator", "simulator -> vehicle", "estimator -> vehicle", "vehicle -> simulator")


@dataclass(frozen=True)
class LinkModel:
    """One way of every internal link: each datagram lost with probability `loss`, duplicated with
    `duplicate`, each copy delivered a uniform [0, max_delay_s] of wall time after it was sent.
    The defaults are `tests/test_lossy_links.py`'s (at 2x a tick is 5 ms of wall time)."""

    loss: float = 0.2
    duplicate: float = 0.02
    max_delay_s: float = 0.006

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"LinkModel.{name} must be in [0, 1), got {value!r}")
        if not 0.0 <= self.max_delay_s <= 1.0:
            raise ValueError(f"LinkModel.max_delay_s must be in [0, 1] s, got {self.max_delay_s!r}")


class LossyStack(StackFace):
    """sim, estimator and vehicle over lossy links on a simulated wall clock; `tick()` runs one
    period of the simulator's clock. The same face as `runtime.lockstep.InProcessStack` (`tick`,
    `to_vehicle`, `take_telemetry`, `time_us`, `outcome`, `observer`), so `quadsitl.fly` flies a
    mission on it unchanged. links: a LinkModel, or four (in the order of LINK_NAMES)."""

    def __init__(self, sim: SimNode, estimator, vehicle: VehicleNode, links=LinkModel(), speed: float = 2.0,
                 seed: int = 0, recorder=None, flown: str = "estimate") -> None:
        if sim.policy != "newest":
            raise ValueError("a real-time stack flies the newest command: give the SimNode policy='newest'")
        if not vehicle.realtime:
            raise ValueError("a real-time stack needs a VehicleNode(realtime=True)")
        if not speed > 0:
            raise ValueError(f"speed must be > 0 (times real time), got {speed!r}")
        self.links = tuple(links) if isinstance(links, (tuple, list)) else (links,) * 4
        if len(self.links) != 4:
            raise ValueError(f"give one LinkModel or four ({', '.join(LINK_NAMES)}), got {len(self.links)}")
        self.sim, self.estimator, self.vehicle = sim, estimator, vehicle
        self.truth = TruthEstimates(sim) if flown == "truth" else None
        self.recorder = recorder
        self.period_s = sim.sim.tick_us * 1e-6 / speed
        self.rng = np.random.default_rng(seed)
        self.now = 0.0  # the simulated wall clock, s
        self._events: list = []  # (wall time, order, kind, data)
        self._order = itertools.count()
        self._k = 0
        self.outcome: str | None = None
        self.observer = None
        self.sent = [0] * 4  # datagrams per link, before loss
        self.lost = [0] * 4

    def _send(self, link: int, data: bytes | None) -> None:
        if not data:
            return
        model = self.links[link]
        self.sent[link] += 1
        rng = self.rng
        copies = 0 if rng.random() < model.loss else 1
        if copies and rng.random() < model.duplicate:
            copies = 2
        if not copies:
            self.lost[link] += 1
        for _ in range(copies):
            heapq.heappush(self._events, (self.now + rng.uniform(0.0, model.max_delay_s), next(self._order), link, data))

    def _vehicle_acts(self) -> None:
        deadline = self.vehicle.advance(self.now)
        for frame in self.vehicle.take_commands():
            self._send(VEHICLE_TO_SIM, frame)
        if deadline is not None:
            heapq.heappush(self._events, (deadline, next(self._order), "deadline", None))

    def _deliver(self, link, data) -> None:
        if link == SIM_TO_ESTIMATOR:
            out = self.estimator.receive(data)
            self._record(out.estimate)
            for d in out.beside:
                self._record(d)
            if self.truth is None:
                self._send(ESTIMATOR_TO_VEHICLE, out.estimate)
        elif link == SIM_TO_VEHICLE:
            self.vehicle.receive_sim(data, self.now)
            self._vehicle_acts()
        elif link == ESTIMATOR_TO_VEHICLE:
            self.vehicle.receive_estimator(data, self.now)
            self._vehicle_acts()
        elif link == VEHICLE_TO_SIM:
            self.sim.receive(data)
        else:  # a vehicle's deadline
            self._vehicle_acts()

    def tick(self) -> bool:
        """The simulator's tick k at wall time k T (flown with the newest command, then its
        datagram sent), and everything that happens until (k+1) T. False once the run is over."""
        if self.outcome is not None:
            return False
        sim = self.sim
        self.now = self._k * self.period_s
        if self._k > 0:
            if self.observer is not None:
                self.observer(self)
            if not sim.step():
                self.outcome = sim.outcome
                farewell = sim.farewell()
                self._record(farewell)
                if farewell:
                    self.vehicle.receive_sim(farewell, self.now)
                return False
        d_sim = sim.publish()
        self._record(d_sim)
        self._send(SIM_TO_ESTIMATOR, d_sim)
        self._send(SIM_TO_VEHICLE, d_sim)
        if self.truth is not None:  # the truth's estimate goes the estimator's way
            d_est = self.truth.datagram()
            self._record(d_est)
            self._send(ESTIMATOR_TO_VEHICLE, d_est)
        self._k += 1
        end = self._k * self.period_s
        events = self._events
        while events and events[0][0] < end:
            self.now, _, link, data = heapq.heappop(events)
            self._deliver(link, data)
        self.now = end
        return True

    def to_vehicle(self, data: bytes) -> bytes:
        """A ground station's datagram, handled now (without loss); the vehicle's reply datagram."""
        self._record(data)
        _, reply = self.vehicle.receive_gcs(data, self.now)
        self._record(reply)
        self._vehicle_acts()  # a sync answered: the ticks waiting for it are decided now
        return reply

    def summary(self) -> str:
        v, s = self.vehicle, self.sim.stats
        lost = ", ".join(f"{name} {lost}/{sent}" for name, lost, sent in zip(LINK_NAMES, self.lost, self.sent))
        return (f"lost {lost}; vehicle: {v.ticks} ticks, {v.ticks_without_estimate} decided without their estimate, "
                f"{v.late_estimates} late estimates applied, {v.face.autopilot.command_arrival:.0%} of the commands "
                f"acting in their tick lately; simulator: {s.commands} commands, {s.stale_commands} stale")
