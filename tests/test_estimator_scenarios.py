"""Scenario tests of the filters in the simulated world (given / when / then), fixed seeds.

They fly in process (quadsitl.inprocess: simulator, filter and the tracking controller flying on
the filter's own estimate, samples passed through the MAVLink encoding as on the wire).
"""
import numpy as np
import pytest
from scipy.stats import chi2

from quadsitl.inprocess import fly, seed_score
from sitl.sensors import ImuConfig
from sitl.simulation import SimConfig

GYRO_BIAS = (0.01, -0.01, 0.01)  # rad/s
ACCEL_BIAS = (0.1, -0.1, 0.1)  # m/s^2


def test_ins_estimates_accelerometer_and_gyro_biases_within_20_percent_in_60_s():
    # given biases on every axis of the simulated IMU
    cfg = SimConfig(imu=ImuConfig(gyro_bias_rad_s=GYRO_BIAS, accel_bias_m_s2=ACCEL_BIAS))
    # when the vehicle takes off (10 s) and flies 60 s of the Box on the ins estimate
    log = fly("box", "ins", seed=2, sim_config=cfg, duration_s=75.0)  # 5 s on the ground first
    assert log.outcome == "COMPLETED"
    nominal = log.extra["filter"].nominal
    # then each bias is within 20 %
    for est, true in zip(nominal.gyro_bias, GYRO_BIAS):
        assert abs(est - true) < 0.2 * abs(true), f"gyro bias: want {true} +- 20 %, got {nominal.gyro_bias}"
    for est, true in zip(nominal.accel_bias, ACCEL_BIAS):
        assert abs(est - true) < 0.2 * abs(true), f"accel bias: want {true} +- 20 %, got {nominal.accel_bias}"


def test_mean_nees_of_a_hover_is_inside_its_95_percent_chi_square_interval():
    """Monte Carlo over independent runs (one NEES per run, at the same time), as Bar-Shalom:
    the position error's correlation time is 10-20 s, so samples of one run are not independent."""
    from estimator.ins_ekf import POS, VEL
    runs = 12
    nees = []
    idx = list(range(POS.start, POS.stop)) + list(range(VEL.start, VEL.stop))
    for seed in range(runs):
        log = fly("hover", "ins", seed=100 + seed, duration_s=65.0)
        assert log.outcome == "COMPLETED"
        est, truth = log.extra["last"]
        e = np.concatenate([np.subtract(est.position_ned, truth.x[9:12]), np.subtract(est.velocity_ned, truth.v_ned_m_s)])
        p = log.extra["filter"].P[np.ix_(idx, idx)]  # the full position-velocity block, cross terms too
        nees.append(float(e @ np.linalg.solve(p, e)))
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    mean = float(np.mean(nees))
    assert lo <= mean <= hi, f"want mean NEES of position+velocity in [{lo:.2f}, {hi:.2f}], got {mean:.2f}: {nees}"


def test_a_10_s_gnss_outage_in_flight():
    outage = (65.0, 75.0)  # sim time: 5 s on the ground, 10 s take-off, then 50 s into the Box

    def gnss_off(k, sim):
        sim.gnss_enabled = not (outage[0] <= k * 0.01 < outage[1])

    log = fly("box", "ins", seed=3, duration_s=95.0, events=gnss_off)
    assert log.outcome == "COMPLETED"
    a = log.arrays()
    err = np.linalg.norm(a["est_p"] - a["truth_p"], axis=1)
    t = a["t_s"]
    during = (t >= outage[0]) & (t < outage[1])
    after = (t >= outage[1] + 10.0)
    assert err[during].max() < 5.0, f"want < 5 m during the outage, got {err[during].max():.2f} m"
    assert err[after].max() < 1.0, f"want < 1 m from 10 s after the outage, got {err[after].max():.2f} m"
    # the filter said GNSS was lost (from 0.5 s into the outage), and its covariance grew meanwhile
    lost = a["gnss_lost"]
    assert lost[during & (t >= outage[0] + 0.6)].all() and not lost[t < outage[0]].any() and not lost[after].any()
    pvar = np.trace(a["est_p_cov"][during][:, :2, :2], axis1=1, axis2=2)
    assert np.all(np.diff(pvar[6:]) > 0) and pvar[-1] > 2 * pvar[0]


@pytest.mark.parametrize("scenario, limit", [("hover", 0.35), ("box", 0.5)])
def test_ins_meets_the_accuracy_targets(scenario, limit):
    log = fly(scenario, "ins", seed=0)
    assert log.outcome == "COMPLETED"
    score = seed_score(log)
    assert score < limit, f"{scenario}: want seed score < {limit} m, got {score:.3f} m"
