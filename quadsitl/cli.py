"""quadsitl: one command for the processes and tools of the project."""
from __future__ import annotations

import sys

USAGE = """usage: quadsitl COMMAND [ARGS...]

commands:
  sim        the simulated quadcopter as a MAVLink process (python -m sitl)
  estimator  the EKF as a MAVLink process (python -m estimator)
  run        simulator, estimator and vehicle together: connect a ground station and fly
  vehicle    the vehicle process alone (modes, missions, failsafes; flies the estimate)
  replay     run a filter over the sensor messages of a tlog and score it
  telemetry-log  a flight's tlog as a ground station records an ArduPilot vehicle (few-hertz streams, SIMSTATE)
  score      fly Hover or Box in one process and print the filter's score beside the ideal bound
  fly        fly a mission (hover, box, a file) through the three processes in lockstep; tlog, JSON, table
  report     draw a flight's figures from its tlog (PNG)
  sweep      the seed's tuning study: every combination of --set values, several seeds, in parallel

Each command has its own --help.
"""


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE, end="")
        return 0
    command, rest = argv[0], argv[1:]
    if command == "sim":
        from sitl.__main__ import main as sim_main
        return sim_main(rest)
    if command == "estimator":
        from estimator.__main__ import main as estimator_main
        return estimator_main(rest)
    if command == "run":
        from quadsitl.run import main as run_main
        return run_main(rest)
    if command == "vehicle":
        from mavlink_bridge.vehicle_main import main as vehicle_main
        return vehicle_main(rest)
    if command == "replay":
        return replay_main(rest)
    if command == "telemetry-log":
        from quadsitl.telemetry_log import main as telemetry_log_main
        return telemetry_log_main(rest)
    if command == "score":
        return score_main(rest)
    if command == "fly":
        from quadsitl.fly import main as fly_main
        return fly_main(rest)
    if command == "report":
        from quadsitl.report import main as report_main
        return report_main(rest)
    if command == "sweep":
        from quadsitl.sweep import main as sweep_main
        return sweep_main(rest)
    print(f"quadsitl: unknown command {command!r}\n\n{USAGE}", file=sys.stderr, end="")
    return 2


def score_main(argv) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="quadsitl score", description=(
        "Fly the seed's Hover or Box as a mission in one process (`quadsitl fly --in-process`: the simulator "
        "with the seed's gusts, drag and sensors, the estimator, the vehicle flying on the estimate), and print "
        "the filter's seed score and RMSE against truth beside the ideal-filter bound."))
    p.add_argument("scenario", choices=("hover", "box"))
    p.add_argument("--estimator", choices=("seed", "ins"), default="ins")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator's noise and gusts")
    p.add_argument("--feedback", choices=("estimate", "truth"), default="estimate",
                   help="what the vehicle flies on (default: the estimate, as a vehicle does; truth: the filter "
                        "runs beside, as `quadsitl fly --in-process --fly-on truth`)")
    args = p.parse_args(argv)
    from estimator.bounds import ideal_bound
    from quadsitl.fly import FlySpec, fly_in_process

    if args.feedback == "truth":
        print("quadsitl score: WARNING: the vehicle flies on the simulator's TRUTH, not on the estimate. "
              "This is for comparisons only: no vehicle can do it.", file=sys.stderr)
    try:
        res = fly_in_process(FlySpec(args.scenario, args.estimator, args.seed,
                                     fly_on="truth" if args.feedback == "truth" else None))
    except ValueError as err:
        print(f"quadsitl score: {err}", file=sys.stderr)
        return 2
    print(f"{args.scenario} with {args.estimator}, seed {args.seed}, flying on the {args.feedback}: {res['outcome']} "
          f"after {res['sim_duration_s']:.1f} s of sim time in {res['wall_s']:.1f} s")
    if res["outcome"] == "COMPLETED":
        scored_s = res["scored_to_s"] - res["scored_from_s"]
        bound = ideal_bound(scored_s + 10.0, gnss_vel_sigma_m_s=0.1, t_from_s=10.0)
        print(f"  seed score {res['seed_score_m']:.3f} m, position RMSE {res['position_rmse_m']:.3f} m "
              f"(ideal bound: {bound['seed_score_m']:.3f} m, {bound['position_rms_m']:.3f} m)")
    return 0 if res["outcome"] == "COMPLETED" else 3


def replay_main(argv) -> int:
    import argparse
    import json

    from runtime.replay import ESTIMATORS, MODES

    p = argparse.ArgumentParser(prog="quadsitl replay", description=(
        "Run a filter over the sensor messages of a tlog, as fast as it goes, and print its position and attitude "
        "error against the log's truth (HIL_STATE_QUATERNION, SIM_STATE, SIMSTATE) or, failing that, against the "
        "recording autopilot's own estimate (GLOBAL_POSITION_INT / LOCAL_POSITION_NED, ATTITUDE), over the flight "
        "and over the whole log. Logs whose IMU is too slow to predict with (a ground station's tlog: 1-15 Hz) are "
        "replayed with the telemetry-rate filter (mode telemetry); the output says which mode ran and why."))
    p.add_argument("tlog", help="a .tlog file (MAVLink 1 or 2)")
    p.add_argument("--estimator", type=_replay_filter, default="auto", metavar="NAME", help=(
        "the filter: " + ", ".join(ESTIMATORS) + " (default auto: ins when the log's IMU is at 40 Hz or more, else "
        "telemetry), or your own as module:Class or path/to/file.py:Class"))
    p.add_argument("--mode", choices=MODES, default="auto", help="imu or telemetry, whatever the log (default auto)")
    p.add_argument("--imu", type=int, metavar="N", help=(
        "the IMU to use, ArduPilot's numbering from 1 (RAW_IMU or HIGHRES_IMU id 0 = 1, SCALED_IMU2 = 2, "
        "SCALED_IMU3 = 3; default the first in the log); never several interleaved"))
    p.add_argument("--json", metavar="PATH", help="also write the result as JSON (with the NED origin and the time base)")
    p.add_argument("--record", metavar="PATH", help=(
        "write every estimate as a JSON line (full precision, with its NED origin), after a header line naming "
        "the time base"))
    p.add_argument("--report", metavar="DIR", help="draw the replay's figures into DIR (PNG)")
    args = p.parse_args(argv)
    from runtime.replay import ReplayError, replay

    series = {} if args.report else None
    try:
        result = replay(args.tlog, None, args.estimator, args.record, imu=args.imu, mode=args.mode, series_out=series)
    except ReplayError as err:
        print(f"quadsitl replay: {err}", file=sys.stderr)
        return 2
    print(result.table())
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(_no_nan(result.as_dict()), f, indent=2)  # JSON has no NaN: a missing number is null
    if args.report:
        from quadsitl.report import write_replay_report
        for path in write_replay_report(series, result, args.report):
            print(f"  wrote {path}")
    return 0


def _replay_filter(text: str) -> str:
    from runtime.replay import ESTIMATORS
    if text in ESTIMATORS:
        return text
    import estimator
    return estimator.argument(text)


def _no_nan(obj):
    import math
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_no_nan(v) for v in obj]
    return obj


if __name__ == "__main__":
    sys.exit(main())
