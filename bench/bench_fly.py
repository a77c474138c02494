"""`quadsitl fly` end to end: how fast a mission flies, and where the time goes.

  python bench/bench_fly.py [--mission box|hover] [--estimator ins|seed] [--runs N] [--seed N]

Over UDP (`fly_udp`: `quadsitl run --lockstep --gcs-sync 10`, the client, the tlog): the
realtime factor of the flight (sim seconds over wall seconds from the first sync to the end),
and each process's CPU time per tick from /proc (simulator, estimator, vehicle, and the client
itself, which also writes the tlog). In process (`fly_in_process`, the sweep's path): the
realtime factor, and its wall time split into the three processes' code (InProcessStack.tick),
the client with the recording, and the scoring of the records afterwards.

It also runs on the code before the runtime issue (quadsitl.pipeline.Pipeline.tick), so that a
`git worktree` of an older commit can be measured alternately with this one on one machine.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "bench"))

from bench_stack import children_of, cpu_seconds  # noqa: E402

import quadsitl.flightdata as flightdata  # noqa: E402
from quadsitl.fly import FlySpec, fly_in_process, fly_udp  # noqa: E402

try:
    from runtime.lockstep import InProcessStack as Ticker  # noqa: E402
except ImportError:  # a checkout from before the runtime issue
    from quadsitl.pipeline import Pipeline as Ticker  # noqa: E402


def own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def udp_run(spec: FlySpec) -> dict:
    cpu = {}

    def probe(stage, run_pid):
        pids = children_of(run_pid)
        cpu[stage] = {name: cpu_seconds(pid) for name, pid in pids.items()}
        cpu[stage]["client"] = own_cpu_s()

    with tempfile.TemporaryDirectory() as tmp:
        res = fly_udp(spec, os.path.join(tmp, "f.tlog"), probe=probe)
    ticks = res["sim_duration_s"] * 100
    res["cpu_us_per_tick"] = {k: (cpu["end"][k] - cpu["start"][k]) / ticks * 1e6 for k in cpu["end"]}
    return res


def in_process_run(spec: FlySpec) -> dict:
    spent = {"tick": 0.0, "score": 0.0}
    tick = Ticker.tick
    data_class = flightdata.FlightData
    read = data_class.__dict__["from_tlog_components"]  # the classmethod: the tlog read back and collected

    def timed_tick(self):
        t = time.perf_counter()
        try:
            return tick(self)
        finally:
            spent["tick"] += time.perf_counter() - t

    def timed_read(cls, *args, **kw):
        t = time.perf_counter()
        try:
            return read.__func__(cls, *args, **kw)
        finally:
            spent["score"] += time.perf_counter() - t

    Ticker.tick, data_class.from_tlog_components = timed_tick, classmethod(timed_read)
    try:
        t0 = time.perf_counter()
        res = fly_in_process(spec)
        total = time.perf_counter() - t0
    finally:
        Ticker.tick, data_class.from_tlog_components = tick, read
    ticks = res["sim_duration_s"] * 100
    res["split_us_per_tick"] = {"three processes' code": spent["tick"] / ticks * 1e6,
                                "client and recording": (res["wall_s"] - spent["tick"]) / ticks * 1e6,
                                "scoring afterwards": spent["score"] / ticks * 1e6,
                                "total": total / ticks * 1e6}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mission", default="box")
    ap.add_argument("--estimator", choices=("ins", "seed"), default="ins")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    spec = FlySpec(args.mission, args.estimator, args.seed)
    print(f"{args.mission}, {args.estimator}, seed {args.seed}, {args.runs} runs each")
    udp = [udp_run(spec) for _ in range(args.runs)]
    rf = [r["realtime_factor"] for r in udp]
    print(f"over UDP: {statistics.median(rf):.1f}x real time (runs {', '.join(f'{x:.1f}' for x in rf)}), "
          f"{udp[0]['sim_duration_s']:.0f} s of flight, outcome {udp[0]['outcome']}")
    for name in ("simulator", "estimator", "vehicle", "client"):
        values = [r["cpu_us_per_tick"].get(name, float("nan")) for r in udp]
        print(f"  CPU {name:9} {statistics.median(values):5.0f} us per tick")
    inproc = [in_process_run(spec) for _ in range(args.runs)]
    rf = [r["realtime_factor"] for r in inproc]
    print(f"in process: {statistics.median(rf):.1f}x real time (runs {', '.join(f'{x:.1f}' for x in rf)})")
    for name in inproc[0]["split_us_per_tick"]:
        print(f"  {name:22} {statistics.median(r['split_us_per_tick'][name] for r in inproc):5.0f} us per tick")
    same = all({k: v for k, v in r.items() if k in ("seed_score_m", "position_rmse_m", "tracking_rmse_m")}
               == {k: v for k, v in udp[0].items() if k in ("seed_score_m", "position_rmse_m", "tracking_rmse_m")}
               for r in udp + inproc)
    print(f"numbers identical across all runs and both paths: {same}; seed score {udp[0]['seed_score_m']:.3f} m, "
          f"tracking RMSE {udp[0]['tracking_rmse_m']:.3f} m")


if __name__ == "__main__":
    main()
