"""quadsitl vehicle (python -m mavlink_bridge.vehicle_main): the vehicle process alone.

`quadsitl run` starts it with the simulator and the estimator; start it by hand to put a
vehicle of your own in front of another simulator or estimator.
"""
from __future__ import annotations

import argparse
import logging
import sys

EPILOG = """\
links (MAVLink 2, system 1, component 1, HEARTBEAT of an ArduCopter quadrotor):
  --port      sensors from the simulator (--sim), estimates from the estimator (--estimator),
              HIL_ACTUATOR_CONTROLS to the simulator
  --gcs-port  ground stations: telemetry to every --out (default 127.0.0.1:14550, where
              QGroundControl, MAVProxy and MAVSDK listen) and to whoever sends to this port

signing (--signing-key / --signing-key-file): MAVLink 2 message signing on the ground-station
  link only; the links to the simulator and the estimator (127.0.0.1, one machine) are never
  signed. The vehicle then signs every frame it sends to ground stations and acts only on
  correctly signed, fresh frames (timestamps increase per link; a new link may start at most a
  minute behind): commands, modes, setpoints, sticks, missions, parameters, TIMESYNC answers.
  Anything else gets no ACK, and a STATUSTEXT to its sender says why, e.g. "unsigned
  COMMAND_LONG ignored: signing is on" (at most once a second per message and reason). Unsigned
  HEARTBEAT and RADIO_STATUS are dropped quietly; an unsigned HEARTBEAT does not count as a
  ground station for the GCS failsafe. Telemetry still reaches every --out and every sender
  (signing authenticates, it does not encrypt). With MAVProxy: `signing key PASSPHRASE`; with
  pymavlink: conn.setup_signing(hashlib.sha256(PASSPHRASE.encode()).digest(), sign_outgoing=True).
  A key on the command line is visible to other users in `ps`: prefer --signing-key-file.
"""


def build_parser(prog: str = "quadsitl vehicle") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=(
        "The vehicle a ground station flies: modes, arming, missions, parameters, GUIDED setpoints and "
        "failsafes, flying the estimator's estimate with the seed's LQR or the tracking controller."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_vehicle_options(p)
    p.add_argument("--port", type=int, default=14562, help="internal UDP port (default 14562)")
    p.add_argument("--sim", default="127.0.0.1:14560", metavar="HOST:PORT", help="the simulator")
    p.add_argument("--estimator", default="127.0.0.1:14561", metavar="HOST:PORT", help="the estimator")
    p.add_argument("--lockstep", action="store_true",
                   help="the simulator runs in lockstep: wait for each estimate (deterministic)")
    p.add_argument("--estimate-wait", type=float, default=None, metavar="S",
                   help="wall seconds a tick waits for its estimate (default 0.05; 2 with --lockstep)")
    p.add_argument("--quiet", action="store_true")
    return p


def add_vehicle_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", action="append", default=None, metavar="HOST:PORT",
                   help="send telemetry here (repeatable; default 127.0.0.1:14550)")
    p.add_argument("--gcs-port", type=int, default=0, metavar="PORT",
                   help="UDP port ground stations may send to (default: any free port, printed at start)")
    p.add_argument("--gcs-bind", default="127.0.0.1", metavar="HOST",
                   help="address of that port (default 127.0.0.1; 0.0.0.0 opens it to the network)")
    p.add_argument("--delay", type=int, choices=(0, 1), default=1,
                   help="ticks from sensing to actuation: 1 (default, the report's unit delay) or 0")
    p.add_argument("--params", metavar="PATH", help="parameter file: loaded at start, rewritten on every change")

    p.add_argument("--tlog", metavar="PATH", help="record every frame to and from ground stations")
    p.add_argument("--gcs-sync", type=int, default=0, metavar="TICKS",
                   help=("lockstep with a ground-station script: every TICKS ticks send a TIMESYNC request and wait "
                         "for its answer before going on (deterministic scripted flights; 0: off, the default)"))
    key = p.add_mutually_exclusive_group()
    key.add_argument("--signing-key", metavar="KEY", help=(
        "MAVLink 2 signing on the ground-station link: KEY is a passphrase, hashed to the 32-byte secret with "
        "SHA-256 as MAVProxy's `signing key` does, or 64 hex digits taken as the secret itself (default: no "
        "signing; the internal links are never signed)"))
    key.add_argument("--signing-key-file", metavar="PATH", help=(
        "read KEY from this file (its first line, as --signing-key: passphrase or 64 hex digits); keeps the key "
        "out of the process list"))


LOCKSTEP_ESTIMATE_WAIT_S = 2.0


def signing_from(args):
    """The `GcsSigning` of --signing-key / --signing-key-file, or None (ValueError/OSError if bad)."""
    from mavlink_bridge.signing import GcsSigning, signing_key
    text = getattr(args, "signing_key", None)
    path = getattr(args, "signing_key_file", None)
    if path is not None:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
        text = lines[0] if lines else ""
        if not text.strip():
            raise ValueError(f"--signing-key-file {path}: no key in its first line")
    if text is None:
        return None
    return GcsSigning(signing_key(text))


def make_face(args, signing=None):
    """The vehicle's face with its parameter store, fallback attitude and battery."""
    from autopilot.core import Autopilot
    from mavlink_bridge.params import PARAMETERS, ParameterStore, declared_names
    from mavlink_bridge.vehicle import VehicleFace, settings_from
    from runtime.vehicle_process import git_version

    # The vehicle's own table: a filter's parameters (`params.declare_filter`) are the estimator's,
    # read where it runs; the vehicle keeps their lines in the file and, in process (where they are
    # declared), says nothing of them.
    store = ParameterStore(PARAMETERS, path=args.params)
    if store.load_report is not None:
        for problem in store.load_report.problems(ignore=declared_names()):
            logging.getLogger("vehicle").warning(problem)
    settings, lqr, tracking = settings_from(store)
    try:
        from flight import controller_settings, make_controller
        make_controller(settings.controller, controller_settings(settings.controller, lqr, tracking))
    except Exception as err:  # noqa: BLE001 - any failure to build it means the same: defaults
        logging.getLogger("vehicle").error("%s: the controller parameters give no controller (%s): using the "
                                           "defaults for CTRL_TYPE, LQR_* and TRK_*", args.params, err)
        for p in store.table:
            if p.name == "CTRL_TYPE" or p.name.startswith(("LQR_", "TRK_")):
                store.set(p.name, p.default)
        settings, lqr, tracking = settings_from(store)
    fallback = battery = None
    try:
        from autopilot.fallback import FallbackEstimator
        fallback = FallbackEstimator()
    except ImportError:
        pass
    try:
        from autopilot.battery import Battery
        battery = Battery(capacity_mah=store.get("BATT_CAPACITY"))
    except ImportError:
        pass
    ap = Autopilot(settings, lqr=lqr, tracking=tracking, fallback=fallback, battery=battery,
                   loop_delay_ticks=getattr(args, "delay", 1))  # what the node's --delay gives
    return VehicleFace(ap, store, git_version=git_version(), signing=signing)


def main(argv=None, prog: str = "quadsitl vehicle") -> int:
    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="%(name)s: %(levelname)s: %(message)s")
    from mavlink_bridge.transport import parse_address
    from runtime.vehicle_node import VehicleNode
    from runtime.vehicle_process import VehicleProcessConfig, main_loop
    try:
        outs = tuple(parse_address(o) for o in (args.out if args.out is not None else ["127.0.0.1:14550"]))
        config = VehicleProcessConfig(bind=("127.0.0.1", args.port), sim=parse_address(args.sim),
                                     estimator=parse_address(args.estimator), gcs_bind=(args.gcs_bind, args.gcs_port),
                                     outs=outs, delay_ticks=args.delay,
                                     tlog_path=args.tlog, gcs_sync_ticks=args.gcs_sync, realtime=not args.lockstep,
                                     estimate_wait_s=args.estimate_wait if args.estimate_wait is not None
                                     else LOCKSTEP_ESTIMATE_WAIT_S if args.lockstep else 0.05)
        config.validate()
        face = make_face(args, signing_from(args))
        from quadmodel.jit import warm_up
        warm_up(("vehicle",))  # compiled before it says hello to the simulator and the estimator
        from mavlink_bridge.codec import warm_up_frames
        warm_up_frames()
        if config.realtime:  # the LQR's laws for lossy links designed now, not in a tick (or read from the cache)
            face.autopilot.pilot.prepare_for_real_time()
        return main_loop(VehicleNode(face, **config.node_options()), config, quiet=args.quiet)
    except (ValueError, OSError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(prog="python -m mavlink_bridge.vehicle_main"))
