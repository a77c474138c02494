"""Position accuracy of the filters on the seed's scenarios, against the ideal-filter bound.

  python bench/bench_accuracy.py [--seeds 3] [--workers 2] [--feedback estimate|truth]

Every run is the seed's mission (missions/hover.waypoints, box.waypoints) in the seed's world
(gusts, drag, sensors of SEED.md), flown in process (`quadsitl fly --in-process`: simulator,
estimator and vehicle nodes in lockstep); by default on the filter's own estimate, as the vehicle
flies, or with --feedback truth on the simulator's truth (the filter running beside,
`--fly-on truth`). The vehicle arms after 5 s on the ground, takes off, then flies the scenario
(200 s); scores cover the scenario proper:
  seed score = mean|e_X| + mean|e_Y| + mean|e_Z| (the report's "MSE"), RMSE = sqrt(mean |e|^2),
  bound = RMS error of the ideal filter (perfect attitude, no biases) with the same sensors,
  with GNSS velocity (our receiver reports it) and without (SEED.md's figure).
Then the seed filter's tuning study: its score against Q_t(7:8,7:8), beside report Tables 3-4.
"""
from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from estimator.bounds import ideal_bound  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402

REPORT = {
    "hover": {1e-4: 3.20, 0.1: 2.70, 1.0: 2.00, 10.0: 1.27, 100.0: 0.789},
    "box": {10.0: 2.50, 30.0: 3.51, 100.0: 5.48, 1000.0: 14.3, 10000.0: 31.1},
}


def run(args) -> tuple:
    scenario, name, seed, feedback, gps_var = args
    settings = (("SEED_QT_GPS", gps_var),) if gps_var is not None else ()
    res = fly_in_process(FlySpec(scenario, name, seed, settings=settings,
                                 fly_on="truth" if feedback == "truth" else None))
    if not res.get("scored_complete"):  # the scenario was not flown to its end: no number
        return args, res["outcome"], float("nan"), float("nan")
    # scored over the scenario proper, also when the flight failed after it (a landing flipped)
    return args, res["outcome"], res["seed_score_m"], res["position_rmse_m"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--feedback", choices=("estimate", "truth"), default="estimate")
    ap.add_argument("--no-study", action="store_true", help="skip the seed filter's Q_t study")
    a = ap.parse_args()
    jobs = [(sc, name, s, a.feedback, None) for sc in ("hover", "box") for name in ("ins", "seed")
            for s in range(a.seeds)]
    if not a.no_study:
        jobs += [(sc, "seed", s, a.feedback, v) for sc, table in REPORT.items() for v in table for s in range(a.seeds)]
    with ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(run, jobs))

    duration = 200.0
    b_vel = ideal_bound(duration + 10.0, gnss_vel_sigma_m_s=0.1, t_from_s=10.0)
    b_pos = ideal_bound(duration + 10.0, t_from_s=10.0)
    print(f"sensors: accel 150 ug/rtHz, GNSS 2 m / 3 m / 0.1 m/s at 10 Hz, baro 0.06 hPa at 10 Hz; "
          f"{a.seeds} seeds; flying on {a.feedback}")
    print(f"ideal bound: RMSE {b_vel['position_rms_m']:.3f} m, seed score {b_vel['seed_score_m']:.3f} m "
          f"(without GNSS velocity: {b_pos['position_rms_m']:.3f} m, {b_pos['seed_score_m']:.3f} m)")
    print(f"{'scenario':8s} {'filter':6s} {'seed score m':>14s} {'RMSE m':>10s} {'RMSE/bound':>11s}  outcomes")
    for sc in ("hover", "box"):
        for name in ("ins", "seed"):
            rows = [r for r in results if r[0][:2] == (sc, name) and r[0][4] is None]
            scores = [r[2] for r in rows]
            rmses = [r[3] for r in rows]
            outcomes = sorted({r[1] for r in rows})
            print(f"{sc:8s} {name:6s} {np.mean(scores):14.3f} {np.mean(rmses):10.3f} "
                  f"{np.mean(rmses) / b_vel['position_rms_m']:11.2f}  {','.join(outcomes)}")
    if a.no_study:
        return
    print("\nseed filter: seed score against Q_t(7:8,7:8) (GNSS variance, m^2)")
    for sc, table in REPORT.items():
        print(f"  {sc}: " + "  ".join(
            f"{v:g}: {np.mean([r[2] for r in results if r[0][0] == sc and r[0][4] == v]):.3f} (report {table[v]})"
            for v in table))


if __name__ == "__main__":
    main()
