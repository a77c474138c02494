"""Cost of the flight package's per-tick calls: controller step, mixer, trajectory sample, and
the vehicle's whole tick in the air (reference, state, LQR, mixer).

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
    air_tick(mixer)


def air_tick(mixer) -> None:
    """The vehicle's tick in the air on a go_to (`autopilot.pilot`): the navigator's reference,
    the estimate's state and the LQR with the mixer, as three Python steps and one compiled call
    (`control_and_mix`), against the whole in one call (`control_and_mix_segment`)."""
    import numpy as np

    from autopilot import belief
    from autopilot.interface import Estimate
    from autopilot.navigator import Navigator
    from flight import kernels
    nav = Navigator()
    nav.reset(0.0, (0.0, 0.0, -10.0))
    nav.go_to(0.0, (20.0, -5.0, -15.0))
    est = Estimate(0, (1.0, 0.2, -10.5), (1.5, -0.3, -0.2), (0.02, -0.03, 0.1), (0.01, -0.02, 0.005))
    ctl = make_controller("lqr")
    ctl.specific_force = (0.0, 0.0, -9.8)
    values = np.zeros(kernels.N_ESTIMATE)

    def apart():
        return ctl.control_and_mix(belief.state_vector(est, None, 0), nav.sample(2.0), mixer)

    def one_call():
        values[:] = (*est.p_ned, *est.v_ned, *est.euler, *est.omega_body)
        return ctl.control_and_mix_segment(2.0, nav.segment, values, mixer)
    for _ in range(2):  # alternately: the machine's drift falls on both
        print(f"the air tick, reference + state + control_and_mix: {best_us(apart):.1f} us; "
              f"control_and_mix_segment (the estimate's array filled too): {best_us(one_call):.1f} us")


if __name__ == "__main__":
    main()
