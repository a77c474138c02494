"""The seed filter (report Algorithm 1 with the corrected model) on synthetic flights."""
import math

import numpy as np
import pytest

import estimator
from estimator.attitude_reference import ComplementaryAttitude
from estimator.seed_ekf import SEED_MEAS_NOISE, SEED_PROCESS_NOISE, SeedEkf
from estimator_truth import (box_path, constant_yaw, hover_path, make_truth, run_filter, seed_score, sensor_stream,
                             turning_yaw, wobbling_yaw)
from quadmodel.params import SEED_WORLD


def test_defaults_are_the_tuned_seed_matrices_in_si_units():
    f = estimator.make("seed")
    np.testing.assert_array_equal(f.process_noise, [1e-6] * 6 + [1e-4] * 3 + [1e-2, 1e-2, 1e-4])
    np.testing.assert_array_equal(f.meas_noise[:8], [3.0462e-4] * 3 + [1.9e-3] * 3 + [10.0, 10.0])
    assert f.meas_noise[8] == pytest.approx(64.0)  # 6.4e-3 hPa^2 = 64 Pa^2
    assert f.mu == [0.0] * 12
    np.testing.assert_array_equal(f.P, np.eye(12))
    assert tuple(SEED_PROCESS_NOISE) == tuple(f.process_noise) and tuple(SEED_MEAS_NOISE) == tuple(f.meas_noise)


def test_bad_configuration_is_refused_with_the_value():
    with pytest.raises(ValueError, match="process_noise"):
        SeedEkf(process_noise=[1e-6] * 11)
    with pytest.raises(ValueError, match="meas_noise"):
        SeedEkf(meas_noise=[0.0] * 9)
    with pytest.raises(ValueError, match="gnss_pos"):
        SeedEkf(gates={"gnss_pos": 3.0})
    with pytest.raises(ValueError, match="origin"):
        SeedEkf(origin="home")


def test_ground_calibration_of_p_b_and_t_b_ends_at_take_off():
    """Given 5 s at rest on the ground then a climb, when the filter calibrates the barometric
    formula, then P_b and T_b are within 4 sigma of the truth (101000 Pa, 273 K) from 50 samples."""
    truth = make_truth(hover_path(t_rest_s=5.0), 8.0)
    f = SeedEkf()
    run_filter(f, truth, sensor_stream(truth, seed=3), control=True)
    cal = f.calibration
    assert cal.done and cal.end_reason == "motion"
    # the climb starts smoothly: its specific force passes the 0.3 m/s^2 rest test ~0.4 s (7 mm) in
    assert 50 <= cal.samples <= 55, cal.samples
    n = cal.samples
    assert abs(cal.world.baro.p_base_pa - 101000.0) < 4 * 6.0 / math.sqrt(n)
    assert abs(cal.world.baro.t_base_k - 273.0) < 4 * 0.5 / math.sqrt(n)
    assert f.estimate().health.baro_calibrated


def test_on_the_ground_without_thrust_the_ground_holds_the_vehicle():
    """The report's model knows no ground: with u = 0 it would fall 1.2 m in 0.5 s."""
    truth = make_truth(hover_path(t_rest_s=20.0), 10.0)
    f = SeedEkf()  # no on_control: u = 0
    run_filter(f, truth, sensor_stream(truth, seed=4))
    e = f.estimate()
    assert abs(e.position_ned[2]) < 0.3 and np.linalg.norm(e.velocity_ned) < 0.1, e.position_ned


@pytest.mark.parametrize("seed", [0, 1])
def test_hover_with_the_wrench_as_input_reaches_the_reports_accuracy(seed):
    """Given the synthetic Hover (no drag, no gusts) with the exact wrench as input, the seed score
    is below the report's tuned Hover result (1.27 m, Table 3, Q(7:8) = 10) and the attitude
    follows the truth to 1 degree."""
    truth = make_truth(hover_path(), 68.0, constant_yaw())
    f = SeedEkf()
    pos, att = [], []
    run_filter(f, truth, sensor_stream(truth, seed), control=True,
               on_step=lambda k, f: (pos.append(f.mu[9:12]), att.append(np.subtract(f.mu[0:3], truth.euler[k]))))
    score = seed_score(np.array(pos), truth.p_ned)
    assert score < 1.27, f"want seed score < 1.27 m, got {score:.3f}"
    att_rms = np.sqrt(np.mean(np.square(att), axis=0))
    assert np.all(att_rms < math.radians(1.0)), att_rms


def test_covariance_stays_symmetric_positive_definite_over_the_box():
    truth = make_truth(box_path(), 208.0, wobbling_yaw())
    f = SeedEkf()
    worst = {"asym": 0.0, "min_eig": math.inf}

    def on_step(k, f):
        if k % 500 == 0:
            worst["asym"] = max(worst["asym"], float(np.max(np.abs(f.P - f.P.T))))
            worst["min_eig"] = min(worst["min_eig"], float(np.linalg.eigvalsh(f.P).min()))

    run_filter(f, truth, sensor_stream(truth, seed=5), control=True, on_step=on_step)
    assert worst["asym"] == 0.0, f"P must be exactly symmetric, max |P - P^T| = {worst['asym']:.1e}"
    assert worst["min_eig"] > 0.0, worst
    assert f.numerical_errors == 0


def test_yaw_state_wraps_and_follows_a_turn_through_180_degrees():
    truth = make_truth(hover_path(), 40.0, turning_yaw(psi0=math.pi - 0.3, rate_rad_s=0.3))
    f = SeedEkf()
    errs = []
    psis = []

    def on_step(k, f):
        psis.append(f.mu[2])
        if truth.t_s[k] > 10.0:
            errs.append((f.mu[2] - truth.euler[k, 2] + math.pi) % (2 * math.pi) - math.pi)

    run_filter(f, truth, sensor_stream(truth, seed=6), control=True, on_step=on_step)
    assert np.ptp(np.unwrap(truth.euler[:, 2])) > 2.0 * math.pi  # the truth turned through +-pi more than once
    assert all(-math.pi <= p < math.pi for p in psis)
    assert max(abs(e) for e in errs) < math.radians(3.0)


def test_attitude_reference_aligns_at_rest_from_accelerometer_and_magnetometer():
    truth = make_truth(hover_path(t_rest_s=20.0), 10.0, constant_yaw(0.7))
    ref = ComplementaryAttitude(SEED_WORLD.mag_ned_t, SEED_WORLD.gravity_m_s2)
    stream = sensor_stream(truth, seed=7)
    ref.reset(stream[0][1].accel_body_m_s2, stream[0][1].mag_body_t)
    for _, imu, _, _ in stream[1:]:
        ref.update(0.01, imu.gyro_body_rad_s, imu.accel_body_m_s2, imu.mag_body_t)
    phi, theta, psi = ref.euler()
    assert abs(phi) < 1e-3 and abs(theta) < 1e-3 and abs(psi - 0.7) < 5e-3, (phi, theta, psi)


def test_the_models_input_lags_the_command_by_the_motors_time_constant():
    """A torque step: the model's input after t is the command times 1 - exp(-t / 20 ms), the
    motors' first-order lag (the plant's); input_lag_s=0 is the report's model, the step at once."""
    from quadmodel.params import SEED_VEHICLE
    tau = SEED_VEHICLE.motor_time_constant_s
    f, g = SeedEkf(), SeedEkf(input_lag_s=0.0)
    for filt in (f, g):
        filt.mu[11] = -10.0  # in the air: the ground rule does not apply
        filt.u = filt.u_applied = (10.0, 0.0, 0.0, 0.0)
        filt.on_control(0, (10.0, 0.2, 0.0, 0.0))
        for _ in range(3):
            filt.predict(0.01)
    assert f.u_applied[1] == pytest.approx(0.2 * (1.0 - math.exp(-0.03 / tau)), rel=1e-12)
    assert g.u_applied[1] == 0.2
    with pytest.raises(ValueError, match="input_lag_s must be in"):
        SeedEkf(input_lag_s=-0.1)


def test_its_rates_go_back_to_the_gyro_after_five_samples_out_of_the_gate():
    """The model's rates wrong by 100 deg/s (an unmodelled torque): the gyro is out of the gate,
    and after 5 samples (0.05 s) the rates are reset to it, not after half a second."""
    f = SeedEkf()
    for k in range(20):  # at rest on the ground, aligned
        f.on_imu(_imu_at_rest(k * 10_000))
    f.mu[3] = math.radians(100.0)  # the model's roll rate, nowhere near the gyro's 0
    resets = f.channels["rates"].reset_count
    for k in range(20, 26):
        f.on_imu(_imu_at_rest(k * 10_000))
    assert f.channels["rates"].reset_count == resets + 1
    assert abs(f.mu[3]) < math.radians(5.0)


def _imu_at_rest(t_us):
    from quadmodel.samples import ImuSample
    g = SEED_WORLD.gravity_m_s2
    return ImuSample(t_us, (0.0, 0.0, 0.0), (0.0, 0.0, -g), tuple(SEED_WORLD.mag_ned_t), 293.0)


def test_the_compiled_attitude_reference_step_is_its_python_bit_for_bit(monkeypatch):
    """Given random attitudes, biases and samples through every branch of the reference's step
    (the tilt correction on and off, no magnetometer, a heading error beyond +/- pi, the bias
    integral off, on and clamped), the compiled `reference_step` returns what its Python returns
    with quadmodel.rotation's own quat_step, quat_to_euler and wrap_pi, to the bit, Euler
    angles included."""
    from estimator import attitude_reference as ar
    from quadmodel import rotation
    python_step = getattr(ar.reference_step, "py_func", ar.reference_step)
    monkeypatch.setattr(ar, "quat_step_kernel", rotation.quat_step)  # what py_func calls: CPython's
    monkeypatch.setattr(ar, "quat_to_euler_kernel", rotation.quat_to_euler)
    monkeypatch.setattr(ar, "wrap_pi_kernel", rotation.wrap_pi)
    rng = np.random.default_rng(11)
    seen = set()
    for k in range(600):
        q = rng.standard_normal(4)
        q = tuple((q / np.linalg.norm(q)).tolist())
        accel = tuple((rng.uniform(-3.0, 3.0, 3) + [0.0, 0.0, -9.8 if k % 4 else -30.0]).tolist())
        use_mag, ki = bool(k % 5), (0.0, 0.02, 50.0)[k % 3]  # 50: the 0.1 rad/s clamp bites
        args = (q, tuple(rng.uniform(-0.1, 0.1, 3).tolist()), 0.01, tuple(rng.uniform(-2.0, 2.0, 3).tolist()), accel,
                tuple(rng.uniform(-5e-5, 5e-5, 3).tolist()), use_mag, 9.80665, float(rng.uniform(-3.0, 3.0)), 0.5, ki,
                0.1)
        compiled, python = ar.reference_step(*args), python_step(*args)
        assert compiled == python, (k, compiled, python)
        seen.add((k % 4 != 0, use_mag, ki, max(abs(b) for b in compiled[4:7]) == 0.1))
    assert len(seen) >= 14, seen


def test_the_compiled_imu_step_wraps_and_refuses_as_its_python(monkeypatch):
    """Given a seed state whose heading is near +pi while the reference's is near -pi (the mean's
    psi and the innovation both wrapped), and one whose mean holds a NaN (the prediction not
    finite: mu and P kept), the compiled `seed_ekf.imu_step` returns and writes what its Python
    does (quadmodel.rotation's wrap_pi), to the bit."""
    from estimator import seed_ekf
    from quadmodel import rotation
    python_step = getattr(seed_ekf.imu_step, "py_func", seed_ekf.imu_step)
    f = SeedEkf()
    H = np.eye(12)[:6]
    var = np.asarray(SEED_MEAS_NOISE[:6], dtype=float)
    gates = np.full(6, 100.0)
    rng = np.random.default_rng(2)
    cases = []
    for k in range(40):
        mu = [float(v) for v in 0.01 * rng.standard_normal(12)]
        mu[2] = math.pi - 1e-4 * (k + 1)  # turning through +pi within the step
        mu[5] = 0.5  # yaw rate
        mu[11] = -10.0
        obs = (mu[0], mu[1], -math.pi + 1e-3 * k, 0.0, 0.0, 0.5)
        if k % 10 == 0:
            mu[4] = math.nan
        cases.append((tuple(mu), obs))
    results = {}
    for name, step in (("compiled", seed_ekf.imu_step), ("python", python_step)):
        with monkeypatch.context() as m:
            if name == "python":
                m.setattr(seed_ekf, "wrap_pi_kernel", rotation.wrap_pi)
            out = []
            for mu, obs in cases:
                work = [np.zeros(12), np.zeros(6), np.zeros(12), np.zeros(6), np.zeros(6)]
                P, finite, P_new, status = step(mu, 5.0, 0.0, 0.0, 0.0, 0.01, *f._model_constants, f._g_index,
                                                np.eye(12) * 0.01, f._q_step, obs, H, var, gates, *work)
                out.append((P.tolist(), finite, P_new.tolist(), status, [w.tolist() for w in work[:2]]))
            results[name] = out
    assert repr(results["compiled"]) == repr(results["python"])
    finites = [r[1] for r in results["compiled"]]
    assert finites.count(False) == 4 and finites.count(True) == 36
    means = [r[4][0] for r in results["compiled"] if r[1]]
    assert all(-math.pi <= m[2] < math.pi for m in means) and any(m[2] < 0.0 for m in means)  # wrapped
    assert all(abs(r[4][1][2]) < 0.1 for r in results["compiled"] if r[1])  # the innovation wrapped too
