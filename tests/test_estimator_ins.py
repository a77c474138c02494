"""The IMU-driven error-state EKF: accuracy on the seed's scenarios, bias estimation, consistency.

Sensor figures (estimator_truth, the simulator's defaults): gyro 0.014 deg/s/rtHz, accelerometer
150 ug/rtHz (100 Hz), magnetometer 0.3 uT, baro 6 Pa (10 Hz), GNSS 2 m / 3 m / 0.1 m/s (10 Hz).
"""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.ins_ekf import InsEkf
from estimator.quaternion import quat_conj, quat_log, quat_mul
from estimator_truth import (SensorConfig, box_path, constant_yaw, hover_path, make_truth, run_filter, seed_score,
                             sensor_stream, wobbling_yaw)
from quadmodel import atmosphere


def fly(truth, stream, **options):
    f = InsEkf(**options)
    pos = []
    run_filter(f, truth, stream, on_step=lambda k, f: pos.append(f.nominal.p_ned))
    return f, np.array(pos)


def error_state(f: InsEkf, truth, k, config: SensorConfig) -> np.ndarray:
    """truth (-) estimate in the filter's error-state coordinates."""
    nom = f.nominal
    z = truth.p_ned[k, 2]
    # the true baro offset: the height the calibrated formula reads minus the true height
    z_baro = atmosphere.z_ned_from_pressure(atmosphere.pressure_pa(z) + config.baro_offset_pa, f.calibration.world)
    return np.concatenate([quat_log(quat_mul(truth.quaternion(k), quat_conj(nom.q))),
                           truth.v_ned[k] - nom.v_ned, truth.p_ned[k] - nom.p_ned,
                           np.subtract(config.gyro_bias, nom.gyro_bias), np.subtract(config.accel_bias, nom.accel_bias),
                           [z_baro - z - nom.baro_offset]])


@pytest.fixture(scope="module")
def hover_truth():
    """The seed's Hover: 2 s on the ground, climb to 10 m, hold to 208 s, constant yaw."""
    return make_truth(hover_path(), 208.0, constant_yaw())


def test_hover_seed_score_is_at_most_0_35_m(hover_truth):
    """Given the synthetic Hover flown with four noise seeds, the mean seed score over the whole
    run (take-off included) is <= 0.35 m (SEED.md: ideal bound ~0.31 m without GNSS velocity)."""
    scores = [seed_score(fly(hover_truth, sensor_stream(hover_truth, seed))[1], hover_truth.p_ned) for seed in range(4)]
    assert np.mean(scores) <= 0.35, f"want mean seed score <= 0.35 m, got {np.mean(scores):.3f} ({np.round(scores, 3)})"
    assert max(scores) < 0.45, scores


def test_box_seed_score_is_at_most_0_5_m_and_p_stays_symmetric_positive_definite():
    """The seed's Box (septic segments, 200 s, peak 6.6 m/s): mean seed score <= 0.5 m; along the
    way P stays exactly symmetric and positive definite (Cholesky succeeds)."""
    truth = make_truth(box_path(), 208.0, constant_yaw())
    scores = []
    for seed in (10, 11):
        f = InsEkf()
        pos = []

        def on_step(k, f):
            pos.append(f.nominal.p_ned)
            if k % 500 == 0:
                assert np.array_equal(f.P, f.P.T), f"P asymmetric at t = {k / 100} s"
                np.linalg.cholesky(f.P)

        run_filter(f, truth, sensor_stream(truth, seed), on_step=on_step)
        assert f.numerical_errors == 0
        scores.append(seed_score(np.array(pos), truth.p_ned))
    assert np.mean(scores) <= 0.5, f"want mean seed score <= 0.5 m, got {np.mean(scores):.3f} ({np.round(scores, 3)})"


BIAS_ACCEL = (0.1, -0.1, 0.1)
BIAS_GYRO = (0.01, -0.01, 0.01)


def test_estimates_accelerometer_and_gyro_biases_within_20_percent_in_60_s_of_flight():
    """Given a 0.1 m/s^2 accelerometer bias and a 0.01 rad/s gyro bias on every axis, and a hover
    with small heading changes (+-0.3 rad), when it has flown 60 s after take-off, then every
    bias component is estimated within 20 %."""
    truth = make_truth(hover_path(), 62.0, wobbling_yaw())
    config = SensorConfig(gyro_bias=BIAS_GYRO, accel_bias=BIAS_ACCEL)
    f, _ = fly(truth, sensor_stream(truth, 21, config))
    for name, est, true in (("accel", f.nominal.accel_bias, BIAS_ACCEL), ("gyro", f.nominal.gyro_bias, BIAS_GYRO)):
        rel = np.abs(np.subtract(est, true)) / np.abs(true)
        assert np.all(rel < 0.2), f"{name} bias: want within 20 %, got {np.round(est, 4)} for {true}"


def test_at_constant_heading_the_vertical_and_gyro_biases_are_still_estimated():
    """At constant yaw, a horizontal accelerometer bias trades against a rotation about the earth
    field's direction, which neither the magnetometer nor a still hover can see (README); the
    vertical accelerometer bias and all gyro biases remain observable."""
    truth = make_truth(hover_path(), 62.0, constant_yaw())
    config = SensorConfig(gyro_bias=BIAS_GYRO, accel_bias=BIAS_ACCEL)
    f, _ = fly(truth, sensor_stream(truth, 22, config))
    assert abs(f.nominal.accel_bias[2] - BIAS_ACCEL[2]) < 0.2 * abs(BIAS_ACCEL[2]), f.nominal.accel_bias
    rel = np.abs(np.subtract(f.nominal.gyro_bias, BIAS_GYRO)) / np.abs(BIAS_GYRO)
    assert np.all(rel < 0.2), f.nominal.gyro_bias


def nees_runs(n_runs, draw_biases, yaw=constant_yaw):
    """Mean NEES (16 states) and of position/velocity/attitude (9) over hovers, sampled every
    second from 30 s to 60 s."""
    full, pva = [], []
    for run in range(n_runs):
        rng = np.random.default_rng(500 + run)
        f0 = InsEkf()
        config = SensorConfig()
        if draw_biases:  # the truth drawn from the filter's own prior, the textbook NEES set-up
            config = SensorConfig(gyro_bias=tuple(rng.normal(0, f0.noise["gyro_bias_std0"], 3)),
                                  accel_bias=tuple(rng.normal(0, f0.noise["accel_bias_std0"], 3)))
        truth = make_truth(hover_path(), 60.0, yaw())
        f = InsEkf()

        def on_step(k, f):
            if truth.t_s[k] >= 30.0 and k % 100 == 0:
                e = error_state(f, truth, k, config)
                full.append(float(e @ np.linalg.solve(f.P, e)))
                pva.append(float(e[:9] @ np.linalg.solve(f.P[:9, :9], e[:9])))

        run_filter(f, truth, sensor_stream(truth, 600 + run, config), on_step=on_step)
    return np.mean(full), np.mean(pva)


def chi2_interval(dof_per_run, n_runs, p=0.95):
    """95 % interval of the mean NEES over n_runs: chi2(n_runs * dof) / n_runs. Samples within a
    run are correlated, so a run counts as one draw (the conservative, wider interval)."""
    a = (1 - p) / 2
    return chi2.ppf(a, n_runs * dof_per_run) / n_runs, chi2.ppf(1 - a, n_runs * dof_per_run) / n_runs


@pytest.mark.parametrize("draw_biases,yaw", [(True, constant_yaw), (False, constant_yaw), (True, wobbling_yaw)],
                         ids=["biases-from-prior", "no-biases", "biases-from-prior-heading-changes"])
def test_hover_nees_is_inside_its_95_percent_chi_square_interval(draw_biases, yaw):
    """Given ten hovers whose biases are drawn from the filter's prior (or are zero, the
    simulator's default), the mean NEES from 30 s to 60 s is inside its 95 % interval."""
    n_runs = 10
    full, pva = nees_runs(n_runs, draw_biases, yaw)
    lo, hi = chi2_interval(16, n_runs)
    assert lo <= full <= hi, f"want mean NEES (16 states) in [{lo:.1f}, {hi:.1f}], got {full:.2f}"
    lo9, hi9 = chi2_interval(9, n_runs)
    assert lo9 <= pva <= hi9, f"want mean NEES (pos, vel, att) in [{lo9:.1f}, {hi9:.1f}], got {pva:.2f}"


def test_at_rest_on_the_ground_the_attitude_is_within_its_reported_uncertainty():
    """Standing still, tilt trades against the accelerometer bias (prior 0.05 m/s^2 = 5 mrad) in
    the one direction the magnetometer cannot see: the filter must say so, and be right."""
    truth = make_truth(hover_path(t_rest_s=30.0), 20.0, constant_yaw(-2.0))
    f, pos = fly(truth, sensor_stream(truth, 31))
    e = f.estimate()
    err = (e.euler - truth.euler[-1] + math.pi) % (2 * math.pi) - math.pi
    sd = np.sqrt(np.diag(e.attitude_cov))
    assert np.all(np.abs(err) < 3 * sd), f"want |error| < 3 sigma, got {err} for sigma {sd}"
    assert np.all(sd < [0.02, 0.02, 0.07]), sd
    assert np.linalg.norm(e.velocity_ned) < 0.05
    assert f.calibration.done and f.calibration.end_reason == "duration"


@pytest.mark.parametrize("option", ["gnss_velocity_fusion", "gnss_height_fusion", "mag_fusion"])
def test_each_optional_aid_can_be_switched_off(option, hover_truth):
    stream = sensor_stream(hover_truth, 41)[:4000]
    f = InsEkf(**{option: False})
    run_filter(f, hover_truth, stream)
    e = f.estimate()
    channel = {"gnss_velocity_fusion": "gnss_vel", "gnss_height_fusion": "gnss_vpos", "mag_fusion": "mag"}[option]
    assert e.records[channel].fused_count == 0
    assert np.linalg.norm(e.position_ned - hover_truth.p_ned[3999]) < 3.0
