"""python -m estimator: the EKF as a MAVLink process (runtime/estimator_node.py, runtime/estimator_process.py)."""
from __future__ import annotations

import argparse
import logging
import sys

import estimator  # (this package: `python -m estimator` has imported it already)

EPILOG = """\
messages (MAVLink 2, system 1, component 26):
  in:  HIGHRES_IMU, SCALED_PRESSURE, GPS_RAW_INT from the simulator (we register with it by
       sending HEARTBEATs to --sim); HIL_ACTUATOR_CONTROLS (the seed filter's input u)
  out: after every IMU sample, to every --out address and to anyone else who writes to us:
       LOCAL_POSITION_NED and ATTITUDE (100 Hz), ODOMETRY with covariance and ESTIMATOR_STATUS
       (every --covariance-every IMU samples), GPS_GLOBAL_ORIGIN and HEARTBEAT (1 Hz).
       Time fields carry the simulator's time. HIL_STATE_QUATERNION (truth) is never read.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m estimator", description=(
        "The seed's 12-state EKF ('seed') or the IMU-driven EKF ('ins') on the simulator's MAVLink sensor stream."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", type=estimator.argument, default="ins", metavar="NAME", help=(
        "which filter: seed, ins (default), an installed package's (entry point group quadsitl.estimators), or "
        "your own as module:Class or path/to/file.py:Class (estimator/README.md)"))
    p.add_argument("--also", action="append", default=[], type=estimator.argument, metavar="NAME", help=(
        "also run this filter beside the flown one (repeatable): the same outputs as component 27, 28, ..., "
        "to the --out addresses only, for logging and evaluation"))
    p.add_argument("--port", type=int, default=14561, help="UDP port to listen on (default 14561)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--sim", default="127.0.0.1:14560", metavar="HOST:PORT", help="the simulator (default 127.0.0.1:14560)")
    p.add_argument("--out", action="append", default=[], metavar="HOST:PORT", help="send the estimate here (repeatable)")
    p.add_argument("--vehicle", action="append", default=[], metavar="HOST:PORT",
                   help="send the estimate here from the first tick, as to anyone who writes to us (repeatable; "
                        "quadsitl run names its vehicle: none of the first estimates is lost)")
    p.add_argument("--covariance-every", type=int, default=10, metavar="N",
                   help="ODOMETRY and ESTIMATOR_STATUS every N IMU samples (default 10: 10 Hz)")
    p.add_argument("--origin", default="seed", metavar="seed|first-fix|LAT,LON,ALT",
                   help="NED origin: the seed's (default, the simulator's), the first good GNSS fix, or a point")
    p.add_argument("--record", metavar="PATH", help="write full-precision estimates as JSON lines")
    p.add_argument("--params", metavar="PATH", help=(
        "the vehicle's parameter file: ins takes its EKF_* noises from it, seed SEED_QT_GPS (read at start)"))
    p.add_argument("--quiet", action="store_true")
    return p


def parse_origin(text: str):
    """None (the world's origin), "first_fix", or (lat_deg, lon_deg, alt_m)."""
    if text == "seed":
        return None
    if text in ("first-fix", "first_fix"):
        return "first_fix"
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--origin must be seed, first-fix or LAT,LON,ALT, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"--origin latitude must be in [-90, 90] and longitude in [-180, 180], got {text!r}")
    return lat, lon, alt


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="%(name)s: %(levelname)s: %(message)s")
    from mavlink_bridge.transport import parse_address
    from runtime.estimator_node import EstimatorNode
    from runtime.estimator_process import EstimatorProcessConfig, main_loop
    try:
        if args.covariance_every < 1:
            raise ValueError(f"--covariance-every must be >= 1, got {args.covariance_every}")
        origin = parse_origin(args.origin)
        config = EstimatorProcessConfig(bind=(args.bind, args.port), sim=parse_address(args.sim),
                                        outs=tuple(parse_address(o) for o in args.out),
                                        consumers=tuple(parse_address(v) for v in args.vehicle), record_path=args.record)
        store = None
        if args.params:
            from mavlink_bridge.params import ParameterStore, declare_filter
            for name in (args.estimator, *args.also):
                declare_filter(name)  # a filter of the user's: the parameters it declares, read from the file
            store = ParameterStore(path=args.params, autosave=False)
            for problem in store.load_report.problems():
                logging.getLogger("estimator").warning(problem)
        if args.also and not config.outs:
            raise ValueError("--also sends only to --out addresses: give at least one --out")

        def maker(name):
            from mavlink_bridge.params import estimator_options
            options = estimator_options(store, name) if store is not None else {}
            if options:
                logging.getLogger("estimator").info("filter %s with %s", name,
                                                    ", ".join(f"{k}={v!r}" for k, v in options.items()))
            return lambda **kw: estimator.make(name, origin=origin, **options, **kw)
        node = EstimatorNode(maker(args.estimator), also=[maker(n) for n in args.also],
                             covariance_every=args.covariance_every)
        from quadmodel.jit import warm_up
        warm_up(("estimator",), filters=(args.estimator, *args.also))  # compiled before it says hello to the simulator
        from mavlink_bridge.codec import warm_up_frames
        warm_up_frames()
        return main_loop(node, config, quiet=args.quiet)
    except (ValueError, OSError) as err:
        print(f"python -m estimator: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
