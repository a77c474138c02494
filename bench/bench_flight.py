"""Cost of the flight package's per-tick calls: controller step, mixer, trajectory sample.

  python bench/bench_flight.py
"""
from __future__ import annotations

import os
import sys
import time
import timeit

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from flight import CONTROLLERS, Mixer, gain_schedule, make_controller, make_scenario  # noqa: E402
from flight.lqr import LqrSettings  # noqa: E402


def best_us(fn, n=5000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main() -> None:
    for design in ("continuous", "sampled"):
        settings = LqrSettings(design=design)
        t0 = time.perf_counter()
        gain_schedule(settings)
        print(f"360 gains ({design}): {time.perf_counter() - t0:.2f} s")
    sc = make_scenario("box")
    ref = sc.trajectory.sample(55.0)
    x = [0.02, -0.03, 0.1, 0.01, -0.02, 0.005, 1.0, 2.0, -0.5, 3.0, 40.0, -12.0]
    for name in CONTROLLERS:
        ctl = make_controller(name)
        print(f"controller step ({name}): {best_us(lambda: ctl.control(x, ref)):.1f} us")
    mixer = Mixer()
    u = make_controller("tracking").control(x, ref)
    print(f"mixer allocate: {best_us(lambda: mixer.allocate(*u)):.1f} us")
    print(f"trajectory sample: {best_us(lambda: sc.trajectory.sample(55.0)):.1f} us")


if __name__ == "__main__":
    main()
