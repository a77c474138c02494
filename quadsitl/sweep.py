"""quadsitl sweep hover|box --set NAME=V1,V2,... : the seed's tuning study as a parallel sweep.

Every combination of the --set values, --seeds seeds each, flown by `quadsitl.fly.fly_in_process`
(with `--estimator external`, by `fly_udp`: the user's estimator is a process of its own):
the client, the vehicle, the estimator and the simulator of `quadsitl fly`, in one process and
without sockets, so each run gives exactly the numbers `quadsitl fly` gives for it (a test
compares them). Runs go to --workers local processes, or with --scheduler to a Dask cluster
(dask.distributed), whose workers need this package installed. It prints the seed score per
setting (mean and spread over the seeds) beside the report's Tables 3-4 when the setting is
SEED_QT_GPS, and plots it.

Runs that differ only in settings of a filter scored beside the flown one (the report's study:
SEED_QT_GPS, --fly-on ins) share a flight, one instance of that filter per run
(`plan_flights`, `quadsitl.fly.fly_lanes`): the same numbers, for a fraction of the time.
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from quadsitl.fly import (MAX_LANES, FlySpec, add_flight_options, check_duration, check_folder, fly_in_process,
                          fly_lanes, fly_udp, parse_faults, parse_settings, shared_flight_key)
from quadsitl.run import EXTERNAL

# Report Tables 3 and 4: the seed score against Q_t(7:8,7:8) (SEED.md).
REPORT_TABLES = {
    "hover": {1e-4: 3.20, 0.1: 2.70, 1.0: 2.00, 10.0: 1.27, 100.0: 0.789},
    "box": {10.0: 2.50, 30.0: 3.51, 100.0: 5.48, 1000.0: 14.3, 10000.0: 31.1},
}
REPORT_SETTING = "SEED_QT_GPS"


def parse_grid(texts) -> list[tuple]:
    """--set NAME=V1,V2 ... -> every combination, as settings tuples ((NAME, v), ...)."""
    axes = []
    for text in texts:
        name, sep, values = text.partition("=")
        if not sep or not values:
            raise ValueError(f"--set wants NAME=V1,V2,..., got {text!r}")
        settings = parse_settings(f"{name}={v}" for v in values.split(","))
        axes.append(settings)
    names = [a[0][0] for a in axes]
    if len(set(names)) != len(names):
        raise ValueError(f"--set names a parameter twice: {names}")
    return [tuple(combo) for combo in itertools.product(*axes)] if axes else [()]


def run_one(spec: FlySpec) -> dict:
    """One run of the sweep (module level, so that worker processes and Dask can pickle it). A run
    that fails is a result whose outcome says why, not the end of the sweep."""
    try:
        if spec.estimator == EXTERNAL:  # the user's estimator process: the stack over UDP, its tlog thrown away
            with tempfile.TemporaryDirectory(prefix="quadsitl-sweep-") as tmp:
                return fly_udp(spec, os.path.join(tmp, "flight.tlog"))
        return fly_in_process(spec)
    except Exception as err:  # noqa: BLE001 - any failure of one run: recorded, the others go on
        return {"mission": spec.mission, "estimator": spec.estimator, "flown_on": spec.flown_filter,
                "seed": spec.seed, "settings": dict(spec.settings), "outcome": f"ERROR: {type(err).__name__}: {err}",
                "sim_duration_s": 0.0, "wall_s": 0.0, "realtime_factor": None, "scored_complete": False,
                **{k: None for k in ("seed_score_m", "position_rmse_m", "tracking_rmse_m", "nees_mean")}}


def run_flight(specs) -> list[dict]:
    """The runs of one flight of the plan (`plan_flights`): one flown alone, or several sharing
    one flight (`quadsitl.fly.fly_lanes`); a run that fails is a result, as in `run_one`."""
    if len(specs) == 1:
        return [run_one(specs[0])]
    try:
        return fly_lanes(specs)
    except Exception:  # noqa: BLE001 - flown apart, so that each failure is its own run's
        return [run_one(spec) for spec in specs]


def plan_flights(specs, workers: int, separate: bool = False) -> list[list[int]]:
    """The flights that fly the runs, as lists of indices into specs, the largest first. Runs that
    differ only in settings of a scored filter flown beside the vehicle's (the report's study:
    the seed filter's SEED_QT_GPS, --fly-on ins) share a flight (`quadsitl.fly.fly_lanes`), at
    most MAX_LANES to one; the largest shared flights are split until the flights fill every
    worker's last round. The other runs fly alone, as all do with `separate`."""
    if separate:
        return [[i] for i in range(len(specs))]
    groups: dict = {}  # shared-flight key (or the run alone) -> indices, in the order first seen
    for i, spec in enumerate(specs):
        key = shared_flight_key(spec)
        groups.setdefault(("alone", i) if key is None else (key, id(spec.items)), []).append(i)
    members = list(groups.values())
    counts = [math.ceil(len(g) / MAX_LANES) for g in members]
    # A flight costs a fixed part (the simulator, the flown filter, the vehicle) and a part per
    # filter: as many flights as workers (or a multiple) leaves no worker idle in the last round.
    target = min(len(specs), math.ceil(sum(counts) / workers) * workers)
    while sum(counts) < target:
        j = max(range(len(members)), key=lambda j: len(members[j]) / counts[j])
        if len(members[j]) <= counts[j]:
            break
        counts[j] += 1
    flights = []
    for g, n in zip(members, counts):
        size, extra = divmod(len(g), n)
        start = 0
        for k in range(n):
            end = start + size + (k < extra)
            flights.append(g[start:end])
            start = end
    return sorted(flights, key=len, reverse=True)


def _quiet_worker() -> None:
    """A local worker process: the flights' own log lines would only garble the progress bar
    (each run's outcome says how it ended)."""
    logging.disable(logging.ERROR)


class Progress:
    """A progress bar on stderr: runs done, failures, elapsed time."""

    def __init__(self, total: int, quiet: bool = False) -> None:
        self.total, self.done, self.failed, self.quiet = total, 0, 0, quiet
        self.t0 = time.monotonic()
        self.show()

    def step(self, res: dict) -> None:
        self.done += 1
        self.failed += res["outcome"] != "COMPLETED"
        self.show()

    def show(self) -> None:
        if self.quiet:
            return
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        end = "\n" if self.done == self.total else ""
        print(f"\rquadsitl sweep: [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} runs, "
              f"{self.failed} not completed, {time.monotonic() - self.t0:.0f} s", end=end, file=sys.stderr,
              flush=True)


def run_local(specs, workers: int, progress: Progress, flights=None) -> list[dict]:
    """Every run of specs, flown as `flights` plans them (by default each alone) on local workers."""
    flights = [[i] for i in range(len(specs))] if flights is None else flights
    results = [None] * len(specs)

    def done(indices, flown) -> None:
        for i, res in zip(indices, flown):
            results[i] = res
            progress.step(res)

    if workers == 1:
        _quiet_worker()
        try:
            for indices in flights:
                done(indices, run_flight([specs[i] for i in indices]))
        finally:
            logging.disable(logging.NOTSET)
        return results
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_quiet_worker)
    try:
        futures = {pool.submit(run_flight, [specs[i] for i in indices]): indices for indices in flights}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)  # Ctrl-C: the queued runs are not started
        raise
    pool.shutdown()
    return results


def run_dask(specs, address: str, progress: Progress, plan=None) -> list[dict]:
    """Every run of specs on a Dask cluster, flown as plan(the cluster's worker threads) plans
    them (by default each alone)."""
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise RuntimeError("--scheduler needs dask.distributed: pip install 'quadsitl[cluster]'") from None
    results = [None] * len(specs)
    with Client(address, timeout=30) as client:
        threads = sum(client.nthreads().values()) or 1
        flights = [[i] for i in range(len(specs))] if plan is None else plan(threads)
        futures = client.map(run_flight, [[specs[i] for i in indices] for indices in flights], pure=False)
        index = {f.key: indices for f, indices in zip(futures, flights)}
        for fut in dask_completed(futures):
            for i, res in zip(index[fut.key], fut.result()):
                results[i] = res
                progress.step(res)
    return results


def summarise(results: list[dict]) -> list[dict]:
    """One row per setting: mean and standard deviation of the scores over the seeds whose
    scenario was flown whole (`scored_complete`: a crash on the landing after it still counts)."""
    rows: dict[tuple, list] = {}
    for r in results:
        rows.setdefault(tuple(sorted(r["settings"].items())), []).append(r)
    out = []
    for key, runs in rows.items():
        done = [r for r in runs if r["scored_complete"] and r["seed_score_m"] is not None]
        row = {"settings": dict(key), "runs": len(runs), "scored": len(done),
               "completed": sum(r["outcome"] == "COMPLETED" for r in runs),
               "outcomes": sorted({r["outcome"] for r in runs if r["outcome"] != "COMPLETED"})}
        for metric in ("seed_score_m", "position_rmse_m", "tracking_rmse_m", "nees_mean"):
            values = [r[metric] for r in done if r[metric] is not None]
            row[metric] = _mean(values)
            row[metric + "_std"] = _std(values)
        out.append(row)
    return out


def _mean(values):
    return round(sum(values) / len(values), 6) if values else None


def _std(values):
    if len(values) < 2:
        return None
    m = sum(values) / len(values)
    return round(math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1)), 6)


def report_value(mission: str, settings: dict):
    """The report's own seed score for this setting, when it has one."""
    if set(settings) != {REPORT_SETTING}:
        return None
    table = REPORT_TABLES.get(mission, {})
    value = settings[REPORT_SETTING]
    return next((v for k, v in table.items() if math.isclose(k, value, rel_tol=1e-6)), None)


def format_table(mission: str, estimator: str, rows: list[dict]) -> str:
    names = sorted({n for r in rows for n in r["settings"]})
    head = [*names, "scored/completed/runs", "seed score (m)", "+-", "RMSE (m)", "tracking (m)", "NEES", "report"]
    lines = [" | ".join(head)]
    for r in rows:
        rep = report_value(mission, r["settings"])
        cells = [f"{r['settings'][n]:g}" for n in names]
        cells += [f"{r['scored']}/{r['completed']}/{r['runs']}", _cell(r["seed_score_m"]), _cell(r["seed_score_m_std"]),
                  _cell(r["position_rmse_m"]), _cell(r["tracking_rmse_m"]), _cell(r["nees_mean"]),
                  "" if rep is None else f"{rep:g}"]
        if r["outcomes"]:
            cells.append(", ".join(r["outcomes"]))
        lines.append(" | ".join(cells))
    return f"{mission}, estimator {estimator}:\n" + "\n".join(lines)


def _cell(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def plot(mission: str, estimator: str, rows: list[dict], path: str) -> str | None:
    """Seed score against the (single) swept setting, with the report's values; None when the
    sweep has not exactly one setting to put on the x axis."""
    names = sorted({n for r in rows for n in r["settings"]})
    if len(names) != 1:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = names[0]
    xs = [r["settings"][name] for r in rows if r["seed_score_m"] is not None]
    ys = [r["seed_score_m"] for r in rows if r["seed_score_m"] is not None]
    err = [r["seed_score_m_std"] or 0.0 for r in rows if r["seed_score_m"] is not None]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=f"quadsitl, {estimator} (mean +- 1 sd over seeds)")
    report = [(r["settings"][name], report_value(mission, r["settings"])) for r in rows]
    report = [(x, y) for x, y in report if y is not None]
    if report:
        ax.plot(*zip(*sorted(report)), marker="s", linestyle="--", label="report (Tables 3-4)")
    if xs and min(xs) > 0 and max(xs) / min(xs) > 50:
        ax.set_xscale("log")
    values = ys + [y for _, y in report]
    if values and min(values) > 0 and max(values) / min(values) > 20:
        ax.set_yscale("log")
    ax.set_xlabel(f"{name} ({_unit(name)})")
    ax.set_ylabel("seed score: mean|eX| + mean|eY| + mean|eZ| (m)")
    ax.set_title(f"{mission}: seed score against {name}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _unit(name: str) -> str:
    from mavlink_bridge.params import PARAMETERS
    return next((p.unit for p in PARAMETERS if p.name == name), "") or "-"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadsitl sweep", description=(
        "Fly a mission for every combination of parameter values and several seeds, in parallel, and print and "
        "plot the scores against the setting (beside the report's Tables 3-4 for SEED_QT_GPS). Each run is the "
        "run `quadsitl fly` makes with the same mission, estimator, seed and --set, without its sockets."))
    p.add_argument("mission", help="hover, box, or a .waypoints/.plan file")
    p.add_argument("--set", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="a vehicle parameter and its values (repeatable: every combination is flown)")
    add_flight_options(p)
    p.add_argument("--seeds", type=int, default=3, metavar="N", help="N seeds for every setting (default 3)")
    p.add_argument("--seed-offset", type=int, default=0, metavar="K", help="the first seed (default 0: seeds 0..N-1)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="K",
                   help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster instead")
    p.add_argument("--json", metavar="PATH", help="write every run's result and the summary here")
    p.add_argument("--plot", metavar="PATH", help="the figure's path (default sweep-MISSION.png; '' for none)")
    p.add_argument("--separate-flights", action="store_true", help=(
        "fly every run alone; by default runs that differ only in settings of a --estimator filter flown beside "
        "--fly-on's share a flight, one instance of the filter per run (the same numbers, in less time)"))
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        what = FlySpec(args.mission, args.estimator, fly_on=args.fly_on, estimator_command=args.estimator_command)
        what.check()
        what.declare()  # the filter's parameters, for --set
        grid = parse_grid(args.set)
        if not 1 <= args.seeds <= 100_000:
            raise ValueError(f"--seeds must be in 1..100000, got {args.seeds}")
        if not 1 <= args.workers <= 1024:
            raise ValueError(f"--workers must be in 1..1024, got {args.workers}")
        check_duration(args.duration)
        faults = parse_faults(args.fault)
        if args.seed_offset < 0:
            raise ValueError(f"--seed-offset must be >= 0, got {args.seed_offset}")
        # read here, once: the specs carry the items, so a worker elsewhere needs no file
        items = FlySpec(args.mission, duration_s=args.duration).with_items().items
        check_folder("--json", args.json)
        check_folder("--plot", args.plot)
    except (ValueError, OSError) as err:
        print(f"quadsitl sweep: error: {err}", file=sys.stderr)
        return 2
    specs = [FlySpec(args.mission, args.estimator, seed, args.duration, settings, args.fly_on, items, faults,
                     args.estimator_command)
             for settings in grid for seed in range(args.seed_offset, args.seed_offset + args.seeds)]
    progress = Progress(len(specs), args.quiet)
    t0 = time.monotonic()
    try:
        if args.scheduler:
            results = run_dask(specs, args.scheduler, progress,
                               lambda threads: plan_flights(specs, threads, args.separate_flights))
        else:
            flights = plan_flights(specs, args.workers, args.separate_flights)
            results = run_local(specs, min(args.workers, len(flights)), progress, flights)
    except (RuntimeError, OSError) as err:
        print(f"\nquadsitl sweep: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nquadsitl sweep: interrupted", file=sys.stderr)
        return 130
    wall_s = time.monotonic() - t0
    rows = summarise(results)
    flown = f"{args.estimator}" + (f", flown on {args.fly_on}" if args.fly_on and args.fly_on != args.estimator else "")
    print(format_table(args.mission, flown, rows))
    sim_s = sum(r["sim_duration_s"] for r in results)
    shared = sum(1 for r in results if r.get("shared_by"))
    if shared:
        flights = len(results) - shared + sum(1 / r["shared_by"] for r in results if r.get("shared_by"))
        print(f"{shared} of the runs shared their flights with runs of other settings of the scored filter: "
              f"{round(flights)} flights for {len(results)} runs (--separate-flights to fly each alone)")
    print(f"{len(results)} runs, {sim_s:.0f} s of flight in {wall_s:.1f} s of wall time "
          f"({sim_s / wall_s:.0f}x real time over all workers; per run "
          f"{sum(r['realtime_factor'] or 0 for r in results) / len(results):.0f}x)")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"mission": args.mission, "estimator": args.estimator, "flown_on": args.fly_on or args.estimator,
                       "seeds": args.seeds, "wall_s": round(wall_s, 3), "summary": rows, "runs": results}, f, indent=2)
            f.write("\n")
    plot_path = f"sweep-{os.path.basename(args.mission).split('.')[0]}.png" if args.plot is None else args.plot
    if plot_path:
        try:
            written = plot(args.mission, flown, rows, plot_path)
        except (OSError, ValueError) as err:
            print(f"quadsitl sweep: no plot: {err}", file=sys.stderr)
        else:
            if written:
                print(f"plot: {written}")
    return 0
