"""Cost of autopilot.fallback.FallbackEstimator's per-tick calls (target: on_imu < 15 us).

  python bench/bench_fallback.py

The samples are the simulator's, from 10 s of the seed's Box flown on truth, so every branch of
a flight is taken (magnetometer used, tilt weight between 0 and 1). Best of 5 passes.
"""
from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from autopilot.fallback import FallbackEstimator  # noqa: E402
from flight import Mixer, TrackingController, make_scenario  # noqa: E402
from quadmodel.params import hover_rotor_speed  # noqa: E402
from sitl.plant import hovering  # noqa: E402
from sitl.simulation import SimConfig, Simulation  # noqa: E402


def flight_samples(seconds: float = 10.0):
    sc = make_scenario("box", takeoff_s=0.0)
    sim = Simulation(SimConfig(), seed=1, initial=hovering(-10.0, hover_rotor_speed()))
    ctl, mixer = TrackingController(), Mixer()
    frames, truths = [], []
    for k in range(int(seconds * 100)):
        frame = sim.sample()
        frames.append(frame)
        truths.append(sim.truth())
        sim.step(mixer.allocate(*ctl.control(list(sim.truth().x), sc.trajectory.sample(k * 0.01))).commands)
    return frames, truths


def seeded(frames, truths) -> FallbackEstimator:
    fb = FallbackEstimator()
    fb.on_imu(frames[0].imu)
    x = truths[0].x
    fb.seed_from(frames[0].time_us, x[0:3], x[3:6], x[11], truths[0].v_ned_m_s[2])
    return fb


def best_us_per_call(run, n_calls: int, repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        elapsed = run()
        best = min(best, elapsed)
    return best / n_calls * 1e6


def main() -> None:
    frames, truths = flight_samples()
    imus = [f.imu for f in frames[1:]]
    baros = [f.baro for f in frames[1:] if f.baro is not None]

    def run_imu():
        fb = seeded(frames, truths)
        on_imu = fb.on_imu
        t0 = time.perf_counter()
        for s in imus:
            on_imu(s)
        return time.perf_counter() - t0

    def run_baro():
        fb = seeded(frames, truths)  # baro samples alone: each fused against the seeded state
        t0 = time.perf_counter()
        for s in baros:
            fb.on_baro(s)
        return time.perf_counter() - t0

    fb = seeded(frames, truths)
    for s in imus:
        fb.on_imu(s)
    x = truths[-1].x
    t_last = frames[-1].time_us

    def run_seed():
        t0 = time.perf_counter()
        for _ in range(len(imus)):
            fb.seed_from(t_last, x[0:3], x[3:6], x[11], -0.5)
        return time.perf_counter() - t0

    def run_state():
        t0 = time.perf_counter()
        for _ in range(len(imus)):
            fb.state()
        return time.perf_counter() - t0

    print(f"on_imu:    {best_us_per_call(run_imu, len(imus)):.2f} us per call ({len(imus)} flight samples)")
    print(f"on_baro:   {best_us_per_call(run_baro, len(baros)):.2f} us per call")
    print(f"seed_from: {best_us_per_call(run_seed, len(imus)):.2f} us per call")
    print(f"state():   {best_us_per_call(run_state, len(imus)):.2f} us per call")


if __name__ == "__main__":
    main()
