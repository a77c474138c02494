"""Per-step cost of the filters: median time of one 10 ms tick (predict + the updates due).

    python bench/bench_filters.py [--seconds 200] [--filters seed ins]

A tick is what a simulation loop hands the filter every 10 ms: one IMU sample, at 10 Hz also a
baro sample and a GNSS fix, and for the seed the commanded wrench. The samples are made up front
(a hover at 10 m with a slow circle and the simulator's noise figures), so only the filter is
timed. Prints the median step over all ticks, and over IMU-only ticks and ticks with aiding; with
the filter alone, with an `estimate()` after every tick (a 100 Hz caller that reads the whole
estimate), and with `estimate_values()` after every tick (what the estimator process reads at 9
ticks in 10). The output call is timed apart: its own median is the last column; the step itself
gets slower then, as the two share the processor's caches. A benchmark, not a test: numbers move
with the machine and its load.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # this checkout's packages

import estimator
from quadmodel import atmosphere
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_VEHICLE, SEED_WORLD
from quadmodel.samples import BaroSample, GnssSample, ImuSample


def make_ticks(seconds: float, seed: int = 0):
    """[(time_us, imu, baro | None, gnss | None, u)] of a hover at 10 m circling 2 m at 0.1 rad/s."""
    rng = np.random.default_rng(seed)
    frame = LocalFrame.seed()
    g = SEED_WORLD.gravity_m_s2
    mag_ned = np.array(SEED_WORLD.mag_ned_t)
    sg, sa, sm = math.radians(0.014) * 10, 150e-6 * 9.80665 * 10, 0.3e-6
    ticks = []
    for k in range(int(seconds * 100)):
        t = k * 0.01
        w = 0.1
        p = np.array([2 * math.cos(w * t), 2 * math.sin(w * t), -10.0])
        v = np.array([-2 * w * math.sin(w * t), 2 * w * math.cos(w * t), 0.0])
        a = -w * w * (p - [0.0, 0.0, -10.0])
        # small tilt that flies the circle (yaw 0), body rates of that tilt
        phi, theta = a[1] / g, -a[0] / g
        cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        R = np.array([[cth, sph * sth, cph * sth], [0.0, cph, -sph], [-sth, sph * cth, cph * cth]])
        f_body = R.T @ (a - [0.0, 0.0, g])
        omega = np.array([-2 * w ** 3 * math.cos(w * t) / g, -2 * w ** 3 * math.sin(w * t) / g, 0.0])  # d(phi, theta)/dt
        imu = ImuSample(k * 10_000, tuple((omega + sg * rng.standard_normal(3)).tolist()),
                        tuple((f_body + sa * rng.standard_normal(3)).tolist()),
                        tuple((R.T @ mag_ned + sm * rng.standard_normal(3)).tolist()), 298.15)
        baro = gnss = None
        if k % 10 == 0:
            baro = BaroSample(k * 10_000, atmosphere.pressure_pa(p[2]) + 6.0 * rng.standard_normal(),
                              atmosphere.temperature_k(p[2]) + 0.5 * rng.standard_normal())
            lat, lon, alt = frame.to_geodetic(*(p + rng.standard_normal(3) * [2.0, 2.0, 3.0]).tolist())
            gnss = GnssSample(k * 10_000, lat, lon, alt, tuple((v + 0.1 * rng.standard_normal(3)).tolist()), 3, 12,
                              2.0, 3.0, 0.1, 1.0, 1.5)
        u = (SEED_VEHICLE.mass_kg * float(np.linalg.norm(f_body)), 0.0, 0.0, 0.0)
        ticks.append((k * 10_000, imu, baro, gnss, u))
    return ticks


def time_filter(name: str, ticks, output: str | None, warmup: int = 500):
    """Per-tick step times (IMU-only ticks, aided ticks) and output times (empty without): output
    "estimate" or "estimate_values", the method called after each tick, or None."""
    f = estimator.make(name, baro_calibration=False)  # the flight starts in the air
    read = getattr(f, output) if output else None
    clock = time.perf_counter
    on_imu, on_baro, on_gnss, on_control = f.on_imu, f.on_baro, f.on_gnss, f.on_control
    seed = name == "seed"
    imu_only, aided, estimates = [], [], []
    for i, (t_us, imu, baro, gnss, u) in enumerate(ticks):
        t0 = clock()
        on_imu(imu)
        if baro is not None:
            on_baro(baro)
        if gnss is not None:
            on_gnss(gnss)
        if seed:
            on_control(t_us, u)
        t1 = clock()
        if read is not None:  # timed apart from the step
            read()
            t2 = clock()
            if i >= warmup:
                estimates.append(t2 - t1)
        if i >= warmup:
            (imu_only if baro is None and gnss is None else aided).append(t1 - t0)
    health = f.estimate().health
    if health.numerical_errors or health.gnss_lost:
        raise RuntimeError(f"{name}: the benchmark flight went wrong: {health}")
    return imu_only, aided, estimates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=200.0, help="simulated seconds per filter (100 ticks/s)")
    ap.add_argument("--filters", nargs="+", default=["seed", "ins"], choices=sorted(estimator.FILTERS))
    args = ap.parse_args()
    ticks = make_ticks(args.seconds)
    print(f"{len(ticks)} ticks of 10 ms (IMU 100 Hz; baro, GNSS 10 Hz); times in microseconds")
    print(f"{'filter':8s} {'each tick':17s} {'median':>8s} {'p90':>8s} {'mean':>8s} {'imu-only':>9s} {'aided':>8s}"
          f" {'output':>8s}")
    us = 1e6
    for name in args.filters:
        for output in (None, "estimate", "estimate_values"):
            imu_only, aided, estimates = time_filter(name, ticks, output)
            every = sorted(imu_only + aided)
            est = f"{statistics.median(estimates) * us:8.1f}" if estimates else f"{'-':>8s}"
            print(f"{name:8s} {output + '()' if output else '-':17s} {statistics.median(every) * us:8.1f} "
                  f"{every[int(0.9 * len(every))] * us:8.1f} {statistics.fmean(every) * us:8.1f} "
                  f"{statistics.median(imu_only) * us:9.1f} {statistics.median(aided) * us:8.1f} {est}")


if __name__ == "__main__":
    main()
