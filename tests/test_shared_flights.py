"""Runs that differ only in settings of the filter scored beside the flown one share a flight
(`quadsitl.fly.fly_lanes`, `quadsitl sweep`): each still gives the numbers it gives alone."""
from __future__ import annotations

import pytest

from conftest import REPO
from quadsitl.fly import MAX_LANES, FlySpec, fly_in_process, fly_lanes, lane_parameters
from quadsitl.sweep import plan_flights

# What a shared flight reports differently from the same run alone: its wall time (the run's
# share), the component its filter was in that flight, and how many runs shared it.
FLIGHT_KEYS = {"wall_s", "realtime_factor", "tlog", "scored_component", "shared_by"}


def _numbers(res: dict) -> dict:
    return {k: v for k, v in res.items() if k not in FLIGHT_KEYS}


def _seed_beside_ins(seed: int, gps_var: float, duration_s: float = 400.0) -> FlySpec:
    return FlySpec("hover", "seed", seed, duration_s, (("EKF_BARO_NOISE", 3.0), ("SEED_QT_GPS", gps_var)), fly_on="ins")


def test_runs_sharing_a_flight_give_the_numbers_each_gives_alone():
    specs = [_seed_beside_ins(1, v, 30.0) for v in (10.0, 1000.0, 30.0)]
    shared = fly_lanes(specs)
    alone = [fly_in_process(s) for s in specs]
    assert [_numbers(r) for r in shared] == [_numbers(r) for r in alone]
    assert [r["scored_component"] for r in shared] == [27, 28, 29] and {r["shared_by"] for r in shared} == {3}
    assert len({r["seed_score_m"] for r in shared}) == 3  # three filters, not one scored three times
    assert {r["tracking_rmse_m"] for r in shared} == {alone[0]["tracking_rmse_m"]}  # one flight


def test_filters_beside_the_truth_share_a_flight_too():
    specs = [FlySpec("hover", "ins", 0, 25.0, (("EKF_BARO_NOISE", v),), fly_on="truth") for v in (1.0, 20.0)]
    shared = fly_lanes(specs)
    assert [_numbers(r) for r in shared] == [_numbers(fly_in_process(s)) for s in specs]
    assert shared[0]["position_rmse_m"] != shared[1]["position_rmse_m"]


FAILS_AT_HIGH_NOISE = '''
import sys
sys.path.insert(0, {examples!r})
from my_filter import MyFilter


class FailsAtHighNoise(MyFilter):
    """MyFilter with a bug that shows 15 s into a flight with a GNSS noise above 50 m."""

    SHARES_FLIGHTS = True  # its instances share no state

    def _gnss(self, t, p_ned, v_ned, accuracy):
        if t > 15_000_000 and self.r_pos > 50 ** 2:
            return 1 / 0
        return super()._gnss(t, p_ned, v_ned, accuracy)
'''


def test_a_filter_that_fails_in_a_shared_flight_has_the_runs_flown_apart(tmp_path):
    """A filter's failure stops the estimator node's estimates, which changes the flight for the
    filters beside it: the runs are flown apart then, and each is what it is alone."""
    path = tmp_path / "fails.py"
    path.write_text(FAILS_AT_HIGH_NOISE.format(examples=f"{REPO}/examples"))
    name = f"{path}:FailsAtHighNoise"
    specs = [FlySpec("hover", name, 1, 25.0, (("MYF_GPS_NOISE", v),), fly_on="ins") for v in (2.0, 60.0)]
    assert lane_parameters(specs[0]) == {"MYF_GPS_NOISE"}
    res = fly_lanes(specs)
    assert res[0]["outcome"] == "TIMEOUT" and res[1]["outcome"] == "ESTIMATOR_FAILED", res
    assert "ZeroDivisionError" in res[1]["estimator_error"] and "estimator_error" not in res[0]
    assert "shared_by" not in res[0] and _numbers(res[0]) == _numbers(fly_in_process(specs[0]))
    alone = fly_in_process(specs[1])
    assert {k: v for k, v in _numbers(res[1]).items() if k != "estimator_error"} \
        == {k: v for k, v in _numbers(alone).items() if k != "estimator_error"}


def test_a_filter_of_yours_shares_flights_only_when_it_says_its_instances_share_no_state():
    example = f"{REPO}/examples/my_filter.py:MyFilter"
    spec = FlySpec("hover", example, 0, 25.0, (("MYF_GPS_NOISE", 2.0),), fly_on="ins")
    assert lane_parameters(spec) == set()  # the example does not say so


def test_only_runs_that_differ_in_the_scored_filters_settings_share_a_flight():
    assert lane_parameters(_seed_beside_ins(0, 10.0)) == {"SEED_QT_GPS"}
    assert lane_parameters(FlySpec("box", "ins", 0, settings=(("EKF_BARO_NOISE", 3.0),))) == set()  # flown
    assert lane_parameters(FlySpec("box", "seed", 0, settings=(("LQR_I_XY", 2.0),), fly_on="ins")) == set()
    assert lane_parameters(FlySpec("box", "ins", 0, settings=(("EKF_BARO_NOISE", 3.0),), fly_on="seed")) \
        == {"EKF_BARO_NOISE"}
    with pytest.raises(ValueError, match="not one flight"):
        fly_lanes([_seed_beside_ins(0, 10.0), _seed_beside_ins(1, 30.0)])  # two seeds: two flights
    with pytest.raises(ValueError, match="not one flight"):  # the flown filter's own parameter
        fly_lanes([FlySpec("box", "ins", 0, settings=(("EKF_BARO_NOISE", v),)) for v in (1.0, 2.0)])


@pytest.mark.parametrize("workers, sizes", [(1, [5, 5, 5]), (2, [5, 5, 3, 2]), (4, [5, 5, 3, 2]),
                                            (6, [3, 3, 3, 2, 2, 2]), (32, [1] * 15)])
def test_the_report_study_is_planned_as_few_flights_as_keep_the_workers_busy(workers, sizes):
    """5 settings x 3 seeds: a flight per seed, split until the last round fills the workers."""
    specs = [_seed_beside_ins(seed, v) for v in (10.0, 30.0, 100.0, 1000.0, 10000.0) for seed in range(3)]
    flights = plan_flights(specs, workers)
    assert [len(f) for f in flights] == sizes
    assert sorted(i for f in flights for i in f) == list(range(15))
    assert all(len({specs[i].seed for i in f}) == 1 for f in flights)
    assert plan_flights(specs, workers, separate=True) == [[i] for i in range(15)]


def test_a_flight_takes_at_most_max_lanes_filters():
    specs = [_seed_beside_ins(0, 10.0 + i) for i in range(MAX_LANES + 2)]
    flights = plan_flights(specs, 1)
    assert [len(f) for f in flights] == [5, 5]
    with pytest.raises(ValueError, match=f"1 to {MAX_LANES}"):
        fly_lanes(specs)


def test_a_sweep_flies_shared_flights_with_the_numbers_of_separate_ones(tmp_path):
    """Through the command, on two workers: 2 settings x 2 seeds as 2 shared flights, run by run
    the numbers of the 4 flights of --separate-flights."""
    import json
    import subprocess
    import sys
    args = ["sweep", "hover", "--estimator", "seed", "--fly-on", "ins", "--set", "SEED_QT_GPS=10,1000",
            "--seeds", "2", "--duration", "25", "--workers", "2", "--plot", ""]
    runs = {}
    for name, extra in (("shared", []), ("separate", ["--separate-flights"])):
        proc = subprocess.run([sys.executable, "-m", "quadsitl", *args, *extra, "--json", str(tmp_path / f"{name}.json")],
                              cwd=REPO, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        runs[name] = json.loads((tmp_path / f"{name}.json").read_text())["runs"]
        runs[name + "_out"] = proc.stdout
    assert [r.get("shared_by") for r in runs["shared"]] == [2, 2, 2, 2]
    assert all("shared_by" not in r for r in runs["separate"])
    assert [_numbers(r) for r in runs["shared"]] == [_numbers(r) for r in runs["separate"]]
    assert [(r["seed"], r["settings"]["SEED_QT_GPS"]) for r in runs["shared"]] == [(0, 10.0), (1, 10.0), (0, 1000.0),
                                                                                   (1, 1000.0)]
    assert "2 flights for 4 runs" in runs["shared_out"] and "flights for" not in runs["separate_out"]
