"""Scenario tests of the filters in the simulated world (given / when / then), fixed seeds.

They fly the seed's missions in process (`quadsitl.fly.fly_in_process`: the simulator, estimator
and vehicle nodes in lockstep, the vehicle flying on the filter's own estimate, every sample
through the MAVLink encoding as on the wire), and read the nodes at chosen ticks.
"""
import numpy as np
import pytest
from scipy.stats import chi2

from quadsitl.fly import FlySpec, fly_in_process

GYRO_BIAS = (0.01, -0.01, 0.01)  # rad/s
ACCEL_BIAS = (0.1, -0.1, 0.1)  # m/s^2


class Last:
    """The flown filter and, at the flight's last tick, its estimate and the truth of that tick."""

    def __init__(self) -> None:
        self.filter = self.estimate = self.truth = None

    def __call__(self, stack) -> None:
        self.filter = stack.estimator.filter

    def fix(self, stack) -> None:
        self(stack)
        self.estimate, self.truth = stack.estimator.filter.estimate(), stack.sim.truth()


def test_ins_estimates_accelerometer_and_gyro_biases_within_20_percent_in_60_s():
    # given biases on every axis of the simulated IMU from the start
    faults = (f"gyro_bias={','.join(map(str, GYRO_BIAS))}@0", f"accel_bias={','.join(map(str, ACCEL_BIAS))}@0")
    last = Last()
    # when the vehicle takes off and flies 60 s of the Box on the ins estimate
    res = fly_in_process(FlySpec("box", "ins", seed=2, duration_s=75.0, faults=faults), on_tick=last)
    assert res["outcome"] == "TIMEOUT" and res["sim_duration_s"] >= 75.0  # flying until cut short
    nominal = last.filter.nominal
    # then each bias is within 20 %
    for est, true in zip(nominal.gyro_bias, GYRO_BIAS):
        assert abs(est - true) < 0.2 * abs(true), f"gyro bias: want {true} +- 20 %, got {nominal.gyro_bias}"
    for est, true in zip(nominal.accel_bias, ACCEL_BIAS):
        assert abs(est - true) < 0.2 * abs(true), f"accel bias: want {true} +- 20 %, got {nominal.accel_bias}"


def test_mean_nees_of_a_hover_is_inside_its_95_percent_chi_square_interval():
    """Monte Carlo over independent runs (one NEES per run, at the same time), as Bar-Shalom:
    the position error's correlation time is 10-20 s, so samples of one run are not independent."""
    from estimator.ins_ekf import POS, VEL
    runs, at_us = 12, 60_000_000
    nees = []
    idx = list(range(POS.start, POS.stop)) + list(range(VEL.start, VEL.stop))
    for seed in range(runs):
        last = Last()
        fly_in_process(FlySpec("hover", "ins", seed=100 + seed, duration_s=61.0),
                       on_tick=lambda stack: last.fix(stack) if stack.time_us == at_us else None)
        est, truth = last.estimate, last.truth
        assert est.time_us == truth.time_us == at_us
        e = np.concatenate([np.subtract(est.position_ned, truth.x[9:12]), np.subtract(est.velocity_ned, truth.v_ned_m_s)])
        p = last.filter.P[np.ix_(idx, idx)]  # the full position-velocity block, cross terms too
        nees.append(float(e @ np.linalg.solve(p, e)))
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    mean = float(np.mean(nees))
    assert lo <= mean <= hi, f"want mean NEES of position+velocity in [{lo:.2f}, {hi:.2f}], got {mean:.2f}: {nees}"


def test_a_10_s_gnss_outage_in_flight():
    outage = (65.0, 75.0)  # sim time: 5 s on the ground, 6 s take-off, then the Box
    rows = []  # t, position error, gnss lost, horizontal position variance

    def sample(stack):
        if stack.time_us % 100_000 == 0:
            est, truth = stack.estimator.filter.estimate(), stack.sim.truth()
            err = float(np.linalg.norm(np.subtract(est.position_ned, truth.x[9:12])))
            rows.append((est.time_us / 1e6, err, est.health.gnss_lost, est.position_cov[0][0] + est.position_cov[1][1]))

    res = fly_in_process(FlySpec("box", "ins", seed=3, duration_s=95.0, faults=("gps_loss=1@65+10",)), on_tick=sample)
    assert res["outcome"] == "TIMEOUT"
    t, err, lost, pvar = (np.array(c) for c in zip(*rows))
    during = (t >= outage[0]) & (t < outage[1])
    after = (t >= outage[1] + 10.0)
    assert err[during].max() < 5.0, f"want < 5 m during the outage, got {err[during].max():.2f} m"
    assert err[after].max() < 1.0, f"want < 1 m from 10 s after the outage, got {err[after].max():.2f} m"
    # the filter said GNSS was lost (from 0.5 s into the outage), and its covariance grew meanwhile
    assert lost[during & (t >= outage[0] + 0.6)].all() and not lost[t < outage[0]].any() and not lost[after].any()
    assert np.all(np.diff(pvar[during][6:]) > 0) and pvar[during][-1] > 2 * pvar[during][0]


@pytest.mark.parametrize("scenario, limit", [("hover", 0.35), ("box", 0.5)])
def test_ins_meets_the_accuracy_targets(scenario, limit):
    res = fly_in_process(FlySpec(scenario, "ins", seed=0))
    assert res["outcome"] == "COMPLETED"
    assert res["seed_score_m"] < limit, f"{scenario}: want seed score < {limit} m, got {res['seed_score_m']:.3f} m"


@pytest.mark.parametrize("controller", [0, 1])
def test_the_seed_filter_flies_the_hover_with_either_controller(controller):
    """Flown on the seed filter's own estimate, the Hover completes with the LQR (CTRL_TYPE 0;
    it oscillated and flipped at take-off before the model's input lagged as the motors do) and
    with the tracking controller (it flipped at the landing before the rates went back to the
    gyro after five samples out of the gate). Seed 0 did both."""
    res = fly_in_process(FlySpec("hover", "seed", seed=0, settings=(("CTRL_TYPE", controller),)))
    assert res["outcome"] == "COMPLETED", res["outcome"]
    assert res["position_rmse_m"] < 2.0 and res["saturated_ticks"] <= 5, res
