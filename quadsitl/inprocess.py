"""A whole flight in one process: simulator, estimator and controller composed without sockets.

This is the path of tests, benchmarks and sweeps: the same numerics as the processes, without
the wire. One tick (10 ms):

    frame = sim.sample()                   # sensors at t_k
    filter.on_control / on_imu / on_baro / on_gnss
    estimate -> 12-state x_hat             # or the truth, with feedback="truth"
    u = controller(x_hat, reference(t_k))  # [f_t, tau], allocated to motor commands
    sim.step(commands)                     # held over [t_k, t_k+1)

Samples and commands pass through `mavlink_bridge.wire.Loopback` (pack and parse, no socket), so
the filter sees exactly what the estimator process sees: float32 fields, degE7, no v_down.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

import estimator
from flight import Mixer, make_controller, make_scenario
from mavlink_bridge.wire import Loopback
from quadmodel.params import commanded_wrench
from sitl.simulation import SimConfig, Simulation


@dataclass
class FlightLog:
    """Arrays sampled every `log_every` ticks. Positions NED m, angles rad."""

    t_s: list = field(default_factory=list)
    truth_p: list = field(default_factory=list)
    truth_v: list = field(default_factory=list)
    truth_euler: list = field(default_factory=list)
    est_p: list = field(default_factory=list)
    est_v: list = field(default_factory=list)
    est_euler: list = field(default_factory=list)
    est_p_cov: list = field(default_factory=list)
    est_v_cov: list = field(default_factory=list)
    ref_p: list = field(default_factory=list)
    saturated: list = field(default_factory=list)
    gnss_lost: list = field(default_factory=list)  # the filter's health flag
    outcome: str = "COMPLETED"
    scored_from_s: float = 0.0  # sim time when the scenario proper starts (after ground time and take-off)
    extra: dict = field(default_factory=dict)

    def arrays(self) -> dict:
        return {k: np.asarray(v) for k, v in self.__dict__.items() if isinstance(v, list)}


def fly(scenario: str = "hover", filter_name: str = "ins", controller: str = "tracking", seed: int = 0,
        sim_config: SimConfig | None = None, feedback: str = "estimate",
        duration_s: float | None = None, filter_options: dict | None = None, log_every: int = 10,
        events: Callable[[int, Simulation], None] | None = None, ground_s: float = 5.0) -> FlightLog:
    """Fly a scenario ("hover" or "box") and return its log.

    The vehicle first sits ground_s seconds on the ground, motors stopped, while the filter
    aligns (as an autopilot waits for its EKF before arming); then the scenario's clock starts:
    take-off, then the scenario proper. duration_s counts from the start, ground time included.

    feedback: "estimate" flies on the filter's output (what the vehicle does), "truth" on the
    simulator's state (to judge a filter without its errors feeding back).
    events(tick, sim) is called before each tick, to inject faults (e.g. sim.gnss_enabled = False).
    """
    if feedback not in ("estimate", "truth"):
        raise ValueError(f"feedback must be 'estimate' or 'truth', got {feedback!r}")
    sc = make_scenario(scenario)
    sim = Simulation(sim_config or SimConfig(), seed=seed)
    filt = estimator.make(filter_name, **(filter_options or {}))
    ctl = make_controller(controller)
    mixer = Mixer(sim.config.vehicle)
    vehicle = sim.config.vehicle
    end_s = ground_s + sc.t_end_s if duration_s is None else duration_s
    n_ticks = int(round(end_s * sim.config.tick_hz))
    ground_ticks = int(round(ground_s * sim.config.tick_hz))
    log = FlightLog(scored_from_s=ground_s + sc.t_start_s)
    wire = Loopback()
    tick_s = 1.0 / sim.config.tick_hz
    for k in range(n_ticks):
        if events is not None:
            events(k, sim)
        frame = sim.sample()
        t_us = frame.time_us
        if frame.imu is not None:
            filt.on_imu(wire.imu(frame.imu))
        if frame.baro is not None:
            filt.on_baro(wire.baro(frame.baro))
        if frame.gnss is not None:
            filt.on_gnss(wire.gnss(frame.gnss))
        est = filt.estimate()
        truth = sim.truth()
        ref = sc.trajectory.sample(max(0, k - ground_ticks) * tick_s)
        if k < ground_ticks:
            wanted, saturated = (0.0, 0.0, 0.0, 0.0), False  # disarmed on the ground
        else:
            x = list(truth.x) if feedback == "truth" else est.seed_state()
            alloc = mixer.allocate(*ctl.control(x, ref))
            wanted, saturated = alloc.commands, alloc.saturated
        commands = wire.commands(t_us, wanted)
        # The seed filter's input is the command that drives the coming tick.
        filt.on_control(t_us, commanded_wrench(vehicle, commands))
        if k % log_every == 0:
            log.t_s.append(t_us * 1e-6)
            log.truth_p.append(truth.x[9:12])
            log.truth_v.append(truth.v_ned_m_s)
            log.truth_euler.append(truth.x[0:3])
            log.est_p.append(np.array(est.position_ned))
            log.est_v.append(np.array(est.velocity_ned))
            log.est_euler.append(np.array(est.euler))
            log.est_p_cov.append(np.array(est.position_cov))
            log.est_v_cov.append(np.array(est.velocity_cov))
            log.ref_p.append(ref.p_ned)
            log.saturated.append(bool(saturated))
            log.gnss_lost.append(bool(est.health.gnss_lost))
        log.extra["last"] = (est, truth)  # the final tick's estimate and truth, before its step
        outcome = sim.step(commands)
        if outcome is not None:
            log.outcome = outcome
            break
    log.extra["filter"] = filt
    log.extra["scenario"] = sc
    return log


def seed_score(log: FlightLog, t_from_s: float | None = None) -> float:
    """The seed's 'MSE': mean|e_X| + mean|e_Y| + mean|e_Z| of estimate against truth (m), from
    t_from_s (default: the start of the scenario proper)."""
    a = log.arrays()
    keep = a["t_s"] >= (log.scored_from_s if t_from_s is None else t_from_s)
    e = a["est_p"][keep] - a["truth_p"][keep]
    return float(np.sum(np.mean(np.abs(e), axis=0)))


def position_rmse(log: FlightLog, t_from_s: float | None = None) -> float:
    a = log.arrays()
    keep = a["t_s"] >= (log.scored_from_s if t_from_s is None else t_from_s)
    e = a["est_p"][keep] - a["truth_p"][keep]
    return float(math.sqrt(np.mean(np.sum(e * e, axis=1))))
