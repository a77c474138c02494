"""The Python work of a tick, counted: a measure of the interpreted overhead that the machine's
noise does not move.

  python bench/bench_work.py [--mission box] [--estimator ins] [--seed 0] [--duration 30] [--opcodes [--top N]]

Flies one mission in process (`quadsitl.fly.fly_in_process`, lockstep, fixed seeds) and counts,
for each node and each of the ten phases of a tenth of a second (the tick's index mod 10), the
Python functions called (`sys.setprofile`'s "call" events) and the built-in and compiled ones
(its "c_call" events: a numba kernel's dispatch is one), per tick. With `--opcodes` it counts
the bytecode instructions run instead (`sys.settrace` with `f_trace_opcodes`; about ten times
slower), and with `--top N` also the N functions that run the most of them in a quiet tick (phases
2 to 9), each function's own. A flight is the same flight every time, so two versions give counts that differ only by
the work their Python does: compare them with this where `bench/bench_ticks.py`'s times, which
the machine's other tenants move by a third within an hour, cannot resolve a change (the time
of compiled code is not counted: an opcode or a call is the same count whatever it costs).
"""
from __future__ import annotations

import argparse
import collections
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from mavlink_bridge.tlog import TlogBuffer  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process  # noqa: E402
from bench_ticks import ENTRY_POINTS as TIMED  # noqa: E402  (this folder's)
from runtime import lockstep  # noqa: E402

# the nodes' entry points, as bench_ticks times them, the vehicle's two columns as one
ENTRY_POINTS = tuple((cls, name, column.split()[0]) for cls, name, column in TIMED)
COLUMNS = ("simulator", "estimator", "vehicle", "recording", "runner")


def counted_flight(spec: FlySpec, opcodes: bool) -> tuple[dict, dict, collections.Counter]:
    """({(column, kind): {phase: count}}, {phase: ticks}, {function: opcodes in quiet ticks}) of one
    flight; kind "py" and "c" (calls), or "op" (opcodes). Work between the ticks outside the
    nodes' entry points (the runner's, the ground station's) is "runner"; before and after the
    ticks (the stack built, the recording split, the flight read back and scored) it is
    "outside", under phase 0."""
    counts = collections.defaultdict(collections.Counter)
    functions = collections.Counter()
    ticks = collections.Counter()
    column, phase = ["outside"], [0]
    originals = []

    def enter(cls, name, col):
        f = getattr(cls, name)
        originals.append((cls, name, f))

        def entered(self, *a, **k):
            outer, column[0] = column[0], col
            try:
                return f(self, *a, **k)
            finally:
                column[0] = outer
        setattr(cls, name, entered)

    fly_in_process(FlySpec(spec.mission, spec.estimator, seed=spec.seed, duration_s=2.0))  # loaded, compiled
    for cls, name, col in ENTRY_POINTS:
        enter(cls, name, col)
    tick = lockstep.InProcessStack.tick
    getvalue = TlogBuffer.getvalue

    def after_the_ticks(self):  # the recording split once the ticks are over: the read-back follows
        column[0], phase[0] = "outside", 0
        return getvalue(self)
    TlogBuffer.getvalue = after_the_ticks

    def counted_tick(self):
        column[0] = "runner"  # from the first tick on, what the nodes do not do is the runner's
        try:
            return tick(self)
        finally:
            ticks[phase[0]] += 1
            phase[0] = (phase[0] + 1) % 10
    lockstep.InProcessStack.tick = counted_tick

    own = counted_flight.__code__.co_filename  # this file's wrappers are not counted

    def profile(frame, event, arg):
        if frame.f_code.co_filename == own:
            return
        if event == "call":
            counts[column[0], "py"][phase[0]] += 1
        elif event == "c_call":
            counts[column[0], "c"][phase[0]] += 1

    def trace(frame, event, arg):
        if frame.f_code.co_filename == own:
            return None
        frame.f_trace_opcodes = True
        if event == "opcode":
            counts[column[0], "op"][phase[0]] += 1
            if phase[0] >= 2:
                code = frame.f_code
                functions[column[0], code.co_filename, getattr(code, "co_qualname", code.co_name)] += 1
        return trace

    try:
        if opcodes:
            sys.settrace(trace)
        else:
            sys.setprofile(profile)
        fly_in_process(spec)
    finally:
        sys.settrace(None)
        sys.setprofile(None)
        lockstep.InProcessStack.tick = tick
        TlogBuffer.getvalue = getvalue
        for cls, name, f in originals:
            setattr(cls, name, f)
    return counts, ticks, functions


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mission", default="box")
    p.add_argument("--estimator", default="ins")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=30.0, help="seconds of the mission flown (default 30)")
    p.add_argument("--opcodes", action="store_true", help="count bytecode instructions, not calls")
    p.add_argument("--top", type=int, default=0, metavar="N",
                   help="with --opcodes: the N functions that run the most of them in a quiet tick")
    args = p.parse_args(argv)
    if args.top and not args.opcodes:
        p.error("--top needs --opcodes (it names the functions by the opcodes they run)")
    spec = FlySpec(args.mission, args.estimator, seed=args.seed, duration_s=args.duration)
    counts, ticks, functions = counted_flight(spec, args.opcodes)
    kinds = ("op",) if args.opcodes else ("py", "c")
    unit = "opcodes" if args.opcodes else "calls (Python / built-in and compiled)"
    print(f"{args.mission}, {args.estimator}, seed {args.seed}, {sum(ticks.values())} ticks: {unit} a tick, "
          f"by the tick's index mod 10")
    print(f"{'phase':>6} " + " ".join(f"{c:>15}" for c in COLUMNS) + f" {'tick':>15}")

    def cell(col, ph):
        return " / ".join(f"{counts[col, k][ph] / ticks[ph]:.0f}" for k in kinds)

    def whole(ph):
        return " / ".join(f"{sum(counts[c, k][ph] for c in COLUMNS) / ticks[ph]:.0f}" for k in kinds)

    for ph in range(10):
        print(f"{ph:>6} " + " ".join(f"{cell(c, ph):>15}" for c in COLUMNS) + f" {whole(ph):>15}")
    quiet = range(2, 10)
    n = sum(ticks[ph] for ph in quiet)
    mean = " ".join(f"{' / '.join(f'{sum(counts[c, k][ph] for ph in quiet) / n:.0f}' for k in kinds):>15}"
                    for c in COLUMNS)
    total = " / ".join(f"{sum(counts[c, k][ph] for c in COLUMNS for ph in quiet) / n:.0f}" for k in kinds)
    print(f"{'quiet':>6} {mean} {total:>15}")
    every = sum(ticks.values())
    print(f"{'mean':>6} " + " ".join(
        f"{' / '.join(f'{sum(counts[c, k].values()) / every:.0f}' for k in kinds):>15}" for c in COLUMNS)
        + f" {' / '.join(f'{sum(sum(counts[c, k].values()) for c in COLUMNS) / every:.0f}' for k in kinds):>15}")
    print("outside the ticks (the stack built, the recording split, the flight read back and scored), "
          "per tick: " + " / ".join(f"{sum(counts['outside', k].values()) / every:.0f}" for k in kinds))
    if args.top:
        print(f"\nthe {args.top} functions that run the most opcodes in a quiet tick (their own):")
        for (col, path, name), count in functions.most_common(args.top):
            print(f"{count / n:8.1f}  {col:10s} {name} ({os.path.relpath(path, ROOT)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
