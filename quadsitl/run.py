"""quadsitl run: the simulator, the estimator and the vehicle, wired over UDP, until Ctrl-C.

    simulator (sitl, :14560) --sensors--> estimator (:14561) --estimate--> vehicle (:14562)
        ^   \\__________________________sensors___________________________/    |
        \\_______________________HIL_ACTUATOR_CONTROLS_________________________/
    vehicle (:14552) <--MAVLink--> ground stations (telemetry to 127.0.0.1:14550 by default)

Each process is a child of this one. SIGINT or SIGTERM stops all three (SIGTERM, then SIGKILL
after 5 s for any that hangs); if one of them exits on its own, the others are stopped too and
its exit status is ours.
"""
from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import time

from mavlink_bridge.vehicle_main import add_vehicle_options

STOP_GRACE_S = 5.0


EXTERNAL = "external"  # --estimator external: an estimator process of the user's (docs/external-estimator.md)


def filter_argument(text: str) -> str:
    """argparse type of a filter name (`estimator.argument`) for `run`, `fly` and `sweep`."""
    if text in ("ins", "seed"):  # the built-ins (argparse passes the default too): no numba import to parse
        return text
    import estimator
    return estimator.argument(text)


def estimator_argument(text: str) -> str:
    """argparse type of --estimator: a filter name, or `external`."""
    return text if text == EXTERNAL else filter_argument(text)


def external_environment(sim_port: int, estimator_port: int, estimate_to) -> dict:
    """What an external estimator process is told, in its environment (docs/external-estimator.md):
    where to bind, where the simulator is, where every estimate goes (the vehicle first)."""
    return {"QUADSITL_SIM_ADDR": f"127.0.0.1:{sim_port}", "QUADSITL_ESTIMATOR_ADDR": f"127.0.0.1:{estimator_port}",
            "QUADSITL_ESTIMATE_TO": ",".join(estimate_to)}


def external_command(text: str, env: dict | None = None) -> list[str]:
    """The --estimator-command as argv: split as a POSIX shell splits it, {sim}, {bind} and
    {estimate_to} replaced by the addresses of `external_environment` (env None: left as they
    are, to check the command). ValueError naming what is wrong with it."""
    import shlex
    words = {} if env is None else {"{sim}": env["QUADSITL_SIM_ADDR"], "{bind}": env["QUADSITL_ESTIMATOR_ADDR"],
                                    "{estimate_to}": env["QUADSITL_ESTIMATE_TO"]}
    try:
        argv = shlex.split(text)
    except ValueError as err:
        raise ValueError(f"--estimator-command {text!r}: {err}") from None
    if not argv:
        raise ValueError("--estimator-command is empty: give the command that starts your estimator")
    for i, word in enumerate(argv):
        for key, value in words.items():
            word = word.replace(key, value)
        argv[i] = word
    return argv


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadsitl run", description=(
        "Start the simulator, the estimator and the vehicle, print where to connect a ground station, and stop all "
        "three on Ctrl-C or SIGTERM. Real time by default, as ArduPilot's SITL; --lockstep flies as fast as the "
        "three processes go, deterministically."))
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--speed", type=float, metavar="X", help="real-time clock, X times real time (default 1)")
    clock.add_argument("--lockstep", action="store_true", help="lockstep: sim time advances when the vehicle has decided")
    p.add_argument("--estimator", type=estimator_argument, default="ins", metavar="NAME", help=(
        "which filter (default ins): seed, ins, an installed package's, or module:Class / path/to/file.py:Class; "
        "'external': no estimator of ours, yours binds the estimator port (docs/external-estimator.md)"))
    p.add_argument("--estimator-cwd", metavar="DIR", help=(
        "with --estimator-command: the folder CMD starts in (default: this one; quadsitl fly passes its own)"))
    p.add_argument("--estimator-command", metavar="CMD", help=(
        "with --estimator external: start CMD as the estimator (stopped with the others), its addresses in "
        "QUADSITL_SIM_ADDR, QUADSITL_ESTIMATOR_ADDR, QUADSITL_ESTIMATE_TO and in {sim} {bind} {estimate_to}"))
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator's noise and gusts (default 0)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S s of sim time (0: never)")
    p.add_argument("--sim-port", type=int, default=14560)
    p.add_argument("--estimator-port", type=int, default=14561)
    p.add_argument("--vehicle-port", type=int, default=14562)
    p.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                   help="pass ARG to the simulator (repeatable), e.g. --sim-arg=--gust --sim-arg=0")
    p.add_argument("--also-estimator", action="append", default=[], type=filter_argument, metavar="NAME", help=(
        "also run this filter in the estimator process, not flown (repeatable); its outputs (component 27, ...) "
        "go to the --monitor addresses"))
    p.add_argument("--monitor", action="append", default=[], metavar="HOST:PORT", help=(
        "also send the simulator's and the estimator's datagrams here (repeatable): sensors, truth, "
        "estimates, for a logger or an evaluation tool such as quadsitl fly"))
    add_vehicle_options(p)
    p.set_defaults(gcs_port=14552)
    p.add_argument("--quiet", action="store_true", help="children print warnings and errors only")
    return p


class Processes:
    """Child processes that are stopped together."""

    def __init__(self) -> None:
        self.children: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, *args: str, argv=None, env=None, cwd=None, stdout=None) -> subprocess.Popen:
        """`python args...` (or argv as given), a child that dies with us."""
        proc = subprocess.Popen(argv if argv is not None else [sys.executable, *args], preexec_fn=die_with_parent,
                                env=None if env is None else {**os.environ, **env}, cwd=cwd, stdout=stdout)
        self.children.append((name, proc))
        return proc

    def first_exit(self, ignore=()):
        for name, proc in self.children:
            if name not in ignore and proc.poll() is not None:
                return name, proc.returncode
        return None

    def stop(self) -> None:
        for _, proc in self.children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for name, proc in self.children:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"quadsitl run: {name} did not stop in {STOP_GRACE_S:.0f} s: killed", file=sys.stderr)
                proc.kill()
                proc.wait()


def die_with_parent() -> None:
    """In a child before exec: SIGTERM it when its parent dies, even by SIGKILL (Linux prctl
    PR_SET_PDEATHSIG); elsewhere the parent's own stop is all there is."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _status(rc: int) -> str:
    return f"{rc}" if rc >= 0 else f"{128 - rc} (signal {signal.Signals(-rc).name})"


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    speed = args.speed if args.speed is not None else 1.0
    if not args.lockstep and not 0.01 <= speed <= 1000:
        print(f"quadsitl run: error: --speed must be in [0.01, 1000], got {speed}", file=sys.stderr)
        return 2
    for name in ("sim_port", "estimator_port", "vehicle_port", "gcs_port"):
        if not 0 < getattr(args, name) < 65536:
            print(f"quadsitl run: error: --{name.replace('_', '-')} must be in 1..65535, got {getattr(args, name)}",
                  file=sys.stderr)
            return 2
    external = args.estimator == EXTERNAL
    if args.estimator_command and not external:
        print("quadsitl run: error: --estimator-command needs --estimator external", file=sys.stderr)
        return 2
    if args.estimator_command:
        try:
            external_command(args.estimator_command)
        except ValueError as err:
            print(f"quadsitl run: error: {err}", file=sys.stderr)
            return 2
    if external and args.also_estimator:
        print("quadsitl run: error: --also-estimator runs in our estimator process, which --estimator external "
              "does not start", file=sys.stderr)
        return 2
    if args.also_estimator and not args.monitor:
        print("quadsitl run: error: --also-estimator needs a --monitor to send its outputs to", file=sys.stderr)
        return 2
    sim = f"127.0.0.1:{args.sim_port}"
    est_addr = f"127.0.0.1:{args.estimator_port}"
    quiet = ["--quiet"] if args.quiet else []
    monitors = [f"--out={m}" for m in args.monitor]
    # the simulator's clock starts once the estimator and the vehicle (and every --out) are known
    clock = ["--lockstep"] if args.lockstep else ["--speed", str(speed)]
    clock += ["--wait-for", str(2 + len(monitors))]
    outs = args.out if args.out is not None else ["127.0.0.1:14550"]
    stopping = {"signal": None}

    def on_signal(signum, frame):
        stopping["signal"] = signum

    from quadmodel.jit import ensure_compiled
    ensure_compiled()  # numba compiles here once (the processes then load the kernels from its cache)
    from mavlink_bridge.codec import warm_up_frames
    warm_up_frames()  # and the wire's frame writers
    from runtime import kernels
    kernels.warm_up()  # and the nodes' chains
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    procs = Processes()
    code = 0
    try:
        procs.start("simulator", "-m", "sitl", "--port", str(args.sim_port), "--seed", str(args.seed),
                    "--duration", str(args.duration), *clock, *monitors, *args.sim_arg, *quiet)
        if external:
            env = external_environment(args.sim_port, args.estimator_port,
                                       [f"127.0.0.1:{args.vehicle_port}", *args.monitor])
            if args.estimator_command:
                try:
                    # in the user's folder (a relative path in CMD is theirs), its stdout with our stderr
                    # (a program's last words go to either)
                    procs.start("estimator", argv=external_command(args.estimator_command, env), env=env,
                                cwd=args.estimator_cwd, stdout=sys.stderr)
                except (OSError, ValueError) as err:
                    print(f"quadsitl run: error: --estimator-command {args.estimator_command!r} did not start: "
                          f"{err}", file=sys.stderr)
                    return 2
            else:
                print(f"quadsitl run: waiting for your estimator: bind udp {env['QUADSITL_ESTIMATOR_ADDR']}, send a "
                      f"HEARTBEAT to the simulator at {env['QUADSITL_SIM_ADDR']} for its sensors, and each estimate "
                      f"to {env['QUADSITL_ESTIMATE_TO']} (docs/external-estimator.md; "
                      f"examples/estimator_process.py does it)", file=sys.stderr, flush=True)
        else:
            est = ["-m", "estimator", "--estimator", args.estimator, "--port", str(args.estimator_port), "--sim", sim,
                   "--vehicle", f"127.0.0.1:{args.vehicle_port}", *monitors,
                   *(f"--also={n}" for n in args.also_estimator), *quiet]
            if args.params:
                est += ["--params", args.params]  # the EKF_* noises, read at its start
            procs.start("estimator", *est)
        vehicle = ["-m", "mavlink_bridge.vehicle_main", *(["--lockstep"] if args.lockstep else []),
                   "--port", str(args.vehicle_port), "--sim", sim,
                   "--estimator", est_addr, "--gcs-port", str(args.gcs_port), "--gcs-bind", args.gcs_bind,
                   "--delay", str(args.delay), "--gcs-sync", str(args.gcs_sync), *(f"--out={o}" for o in outs),
                   *quiet]
        if args.params:
            vehicle += ["--params", args.params]
        if args.tlog:
            vehicle += ["--tlog", args.tlog]
        if args.signing_key_file:  # MAVLink 2 signing on the ground-station link (the file keeps it out of ps)
            vehicle += [f"--signing-key-file={args.signing_key_file}"]
        elif args.signing_key:
            vehicle += [f"--signing-key={args.signing_key}"]
        procs.start("vehicle", *vehicle)
        where = ", ".join(f"udp:{o}" for o in outs)
        print(f"quadsitl run: {'lockstep' if args.lockstep else f'{speed:g}x real time'}, estimator "
              f"{args.estimator}, seed {args.seed}. The vehicle sends telemetry to {where} (QGroundControl listens "
              f"on udp 14550; MAVProxy: mavproxy.py --master=udp:127.0.0.1:14550; MAVSDK: udpin://0.0.0.0:14550) and "
              f"takes commands on udp {args.gcs_bind}:{args.gcs_port}. Ctrl-C stops.", file=sys.stderr, flush=True)
        estimator_gone = False
        while stopping["signal"] is None:
            ended = procs.first_exit()
            if ended is not None and ended[0] == "estimator":
                # The vehicle's EKF failsafe is for exactly this: let it land; the others go on.
                if not estimator_gone:
                    estimator_gone = True
                    print(f"quadsitl run: the estimator exited with status {_status(ended[1])}; the vehicle "
                          f"flies on without it (EKF failsafe)", file=sys.stderr)
                ended = procs.first_exit(ignore=("estimator",))
            if ended is not None:
                name, rc = ended
                print(f"quadsitl run: the {name} exited with status {_status(rc)}: stopping the others",
                      file=sys.stderr)
                code = rc if rc >= 0 else 128 - rc
                break
            time.sleep(0.1)
    finally:
        procs.stop()
    return code


if __name__ == "__main__":
    sys.exit(main())
