"""python -m sitl: the simulated quadcopter as a MAVLink process (runtime/sim_node.py, runtime/sim_process.py)."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import time

from .faults import FAULTS, SIM_PARAMS, parse_injection
from .sensors import BaroConfig, GnssConfig, ImuConfig
from .simulation import SimConfig, Simulation

EPILOG = """\
messages (MAVLink 2, system 1, component 25):
  out, one datagram per 10 ms tick, to every --out address and to every address that sends to us:
    HIL_ACTUATOR_CONTROLS  the command frame that drove the previous tick, forwarded verbatim
    HIGHRES_IMU            every tick (--imu-rate), time_usec = sim time
    SCALED_PRESSURE        --baro-rate (10 Hz)
    GPS_RAW_INT            --gnss-rate (10 Hz)
    HIL_STATE_QUATERNION   ground truth, --truth-rate (10 Hz); for evaluation tools only
    HEARTBEAT              1 Hz of sim time (type GENERIC, autopilot INVALID)
  in:
    HIL_ACTUATOR_CONTROLS  time_usec = the tick it drives; controls[0..3] = rotors 1..4 in [0, 1],
                           commanded rotor speed = c * 1389.35 rad/s (thrust/weight 2 at full);
                           mode without MAV_MODE_FLAG_SAFETY_ARMED (128) stops the motors

clocks:
  --lockstep (default)  advance tick k only when the command stamped t_k has arrived
  --speed X             real time times X, with the latest command
  --free-run            as fast as possible with the latest command (benchmarks)

--set SECTION.FIELD=VALUE changes any sensor setting, e.g.
  --set imu.accel_bias_m_s2=0.1,0,0  --set gnss.horizontal_noise_m=1.5  --set baro.pressure_offset_pa=20
  imu:  %s
  baro: %s
  gnss: %s

--fault NAME=VALUE[,VALUE...][@T[+D]] injects a fault at sim time T s (default 0) for D s (0 or no +D:
until changed); repeatable, e.g. --fault gps_loss=1@60+10 --fault gps_glitch=50,0,0@80+5 --fault rotor=2,0.7@30
  %s
  Each start and end is a STATUSTEXT "SIM: FAULT NAME on|off" (component 25) in that tick's datagram.

live over MAVLink: the parameter protocol on --port, system 1 component 25 (PARAM_REQUEST_LIST, _READ,
PARAM_SET; ArduPilot SITL's names, SI units; a change applies at the next tick):
  %s
""" % (tuple(", ".join(f.name for f in dataclasses.fields(c)) for c in (ImuConfig, BaroConfig, GnssConfig))
       + ("\n  ".join(f"{f.name:<12} {f.unit:<13} {f.text}" for f in FAULTS.values()),
          "\n  ".join(f"{p.name:<16} {p.unit or '-':<7} [{p.lo:g}, {p.hi:g}] {p.text}" for p in SIM_PARAMS)))


def _floats(text: str, n: int, name: str) -> tuple:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"{name} must be {n} comma-separated numbers, got {text!r}")
    return values


def apply_settings(config: SimConfig, settings: list[str]) -> SimConfig:
    """Apply SECTION.FIELD=VALUE overrides to the sensor configs; errors name the setting."""
    sections = {"imu": config.imu, "baro": config.baro, "gnss": config.gnss}
    for item in settings:
        key, sep, value = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot or section not in sections:
            raise ValueError(f"--set expects SECTION.FIELD=VALUE with SECTION in imu, baro, gnss; got {item!r}")
        cfg = sections[section]
        fields = {f.name: f for f in dataclasses.fields(cfg)}
        if name not in fields:
            raise ValueError(f"--set {section}.{name}: no such setting; {section} has {', '.join(fields)}")
        current = getattr(cfg, name)
        try:
            if isinstance(current, tuple):
                parsed = _floats(value, len(current), key)
            elif isinstance(current, int):
                parsed = int(value)
            else:
                parsed = float(value)
        except (ValueError, argparse.ArgumentTypeError) as err:
            raise ValueError(f"--set {key}: cannot read {value!r} as {type(current).__name__}: {err}") from None
        sections[section] = dataclasses.replace(cfg, **{name: parsed})
    return dataclasses.replace(config, imu=sections["imu"], baro=sections["baro"], gnss=sections["gnss"])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl", description=(
        "The seed quadcopter (rigid body, motors, drag, gusts, IMU, barometer, GNSS) as a MAVLink process. "
        "It starts at rest on the ground at the seed origin (59.2816353 N, 18.1076279 E, 48 m)."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=14560, help="UDP port to listen on (default 14560)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="address to listen on (default 127.0.0.1; anything else exposes the simulator)")
    p.add_argument("--out", action="append", default=[], metavar="HOST:PORT",
                   help="also send sensor datagrams here (repeatable)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="lockstep clock (the default)")
    clock.add_argument("--speed", type=float, metavar="X", help="real-time clock, X times real time")
    clock.add_argument("--free-run", action="store_true", help="run as fast as possible (benchmarks)")
    p.add_argument("--seed", type=int, default=0, help="seed of every noise and gust generator (default 0)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds of sim time (0: never)")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, metavar="S",
                   help="resend the current tick's datagram after S s of wall time without its command (default 1)")
    p.add_argument("--max-lag", type=float, default=2.0, metavar="TICKS",
                   help="real time: this far behind the wall clock, the clock slips rather than fly the lost ticks "
                        "in a burst (default 2 ticks)")
    p.add_argument("--wait-for", type=int, default=1, metavar="N",
                   help="lockstep and real time: start the clock once N peers (--out addresses included) are known "
                        "(default 1)")
    p.add_argument("--truth-rate", type=float, default=10.0, metavar="HZ", help="HIL_STATE_QUATERNION rate (0: off)")
    p.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ")
    p.add_argument("--baro-rate", type=float, default=10.0, metavar="HZ")
    p.add_argument("--gnss-rate", type=float, default=10.0, metavar="HZ")
    p.add_argument("--substeps", type=int, default=1, help="RK4 steps per 10 ms tick (default 1)")
    p.add_argument("--gust", type=float, default=1.0, metavar="SCALE", help="gust strength, 1 = the seed's (default)")
    p.add_argument("--no-drag", action="store_true", help="switch off the quadratic drag")
    p.add_argument("--wind", default="0,0,0", metavar="N,E,D", help="steady wind the air moves with, m/s NED")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="any sensor setting")
    p.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE[@T[+D]]",
                   help="inject a fault (repeatable; see below)")
    p.add_argument("--quiet", action="store_true", help="print nothing but warnings and errors")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, stream=sys.stderr,
                        format="%(name)s: %(levelname)s: %(message)s")
    from mavlink_bridge.transport import parse_address
    from runtime.sim_node import SimNode
    from runtime.sim_process import SimProcessConfig, main_loop
    try:
        config = SimConfig(substeps=args.substeps, drag=not args.no_drag, gust_strength=args.gust,
                           wind_ned_m_s=_floats(args.wind, 3, "--wind"),
                           imu=ImuConfig(rate_hz=args.imu_rate), baro=BaroConfig(rate_hz=args.baro_rate),
                           gnss=GnssConfig(rate_hz=args.gnss_rate))
        config = apply_settings(config, args.set)
        clock = "free" if args.free_run else "realtime" if args.speed is not None else "lockstep"
        process = SimProcessConfig(bind=(args.bind, args.port), outs=tuple(parse_address(o) for o in args.out),
                                   clock=clock, speed=args.speed or 1.0, lockstep_timeout_s=args.lockstep_timeout,
                                   wait_for_peers=args.wait_for, max_lag_ticks=args.max_lag)
        process.validate()
        if not (math.isfinite(args.duration) and args.duration >= 0):
            raise ValueError(f"--duration must be >= 0 s, got {args.duration}")
        faults = [parse_injection(text) for text in args.fault]
        sim = Simulation(config, seed=args.seed, faults=faults)
        node = SimNode(sim, truth_rate_hz=args.truth_rate, policy="lockstep" if clock == "lockstep" else "newest",
                       duration_s=args.duration, warn_clock=time.monotonic)
        from quadmodel.jit import warm_up
        warm_up(("sim",))  # compiled before the clock can start, not at its first tick
        return main_loop(node, process, quiet=args.quiet)
    except (ValueError, argparse.ArgumentTypeError, OSError, OverflowError) as err:
        print(f"python -m sitl: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
