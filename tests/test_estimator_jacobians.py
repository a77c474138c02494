"""Every analytic Jacobian of both filters against central differences at random states."""
import dataclasses
import math

import numpy as np
import pytest

from estimator import kalman
from estimator._seed_jacobian import G_FLAT_INDEX, seed_step
from estimator.ins_ekf import InsEkf, InsNominal, _transition_index, inject, mag_model, propagate
from estimator.quaternion import quat_conj, quat_log, quat_mul, quat_normalize
from estimator.seed_ekf import seed_measurement
from quadmodel.dynamics import make_derivative
from quadmodel.params import SEED_VEHICLE, SEED_WORLD

G = SEED_WORLD.gravity_m_s2
TOL = 1e-6
MODEL_CONSTANTS = (*SEED_VEHICLE.inertia_kgm2, 1.0 / SEED_VEHICLE.mass_kg, G)


def seed_G(mu, u, dt):
    G_a = np.eye(12)
    G_a.flat[list(G_FLAT_INDEX)] = seed_step(tuple(map(float, mu)), *u, dt, *MODEL_CONSTANTS)[1]
    return G_a


def numeric_jacobian(fun, x0, n, h=1e-6):
    """Central differences of fun: R^n -> R^m about the perturbation 0 (fun takes a length-n dx)."""
    cols = []
    for j in range(n):
        d = np.zeros(n)
        d[j] = h
        cols.append((np.asarray(fun(d)) - np.asarray(fun(-d))) / (2 * h))
    return np.column_stack(cols)


def rel_error(analytic, numeric) -> float:
    """max |A - N| / max |N|: the error relative to the Jacobian's scale."""
    return float(np.max(np.abs(analytic - numeric)) / np.max(np.abs(numeric)))


def random_seed_state(rng):
    return np.concatenate([rng.uniform(-0.8, 0.8, 3), rng.uniform(-2, 2, 3), rng.uniform(-6, 6, 3),
                           rng.uniform(-50, 50, 3)])


# ---- seed ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_seed_transition_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    mu = random_seed_state(rng)
    u = (rng.uniform(5, 15), *rng.uniform(-0.05, 0.05, 3))
    dt = 0.01
    f = make_derivative(SEED_VEHICLE, SEED_WORLD)
    G_a = seed_G(mu, u, dt)
    G_n = numeric_jacobian(lambda d: np.asarray(mu + d) + dt * np.asarray(f(mu + d, *u)), mu, 12)
    # Compare the model part (G - I) / dt = df/dx, so that small entries count.
    err = rel_error((G_a - np.eye(12)) / dt, (G_n - np.eye(12)) / dt)
    assert err < TOL, f"want df/dx within {TOL}, got relative error {err:.2e}"


def test_the_jacobian_check_catches_the_reports_appendix_b_error():
    """A test that cannot fail is worth nothing: the report's G_t(4,5) uses rdot where r belongs."""
    rng = np.random.default_rng(7)
    mu = random_seed_state(rng)
    dt = 0.01
    f = make_derivative(SEED_VEHICLE, SEED_WORLD)
    G_a = seed_G(mu, (9.0, 0.0, 0.0, 0.0), dt)
    ixx, iyy, izz = SEED_VEHICLE.inertia_kgm2
    q, r = mu[4], mu[5]
    G_a[3, 4] = dt * (iyy - izz) / ixx * (0.1 * r + q)  # a wrong entry of the report's kind
    G_n = numeric_jacobian(lambda d: np.asarray(mu + d) + dt * np.asarray(f(mu + d, 9.0, 0, 0, 0)), mu, 12)
    assert rel_error((G_a - np.eye(12)) / dt, (G_n - np.eye(12)) / dt) > 1e-3


@pytest.mark.parametrize("seed", range(3))
def test_generated_seed_step_is_the_euler_step_of_quadmodels_dynamics(seed):
    rng = np.random.default_rng(50 + seed)
    mu = random_seed_state(rng)
    u = (rng.uniform(5, 15), *rng.uniform(-0.05, 0.05, 3))
    f = make_derivative(SEED_VEHICLE, SEED_WORLD)
    want = mu + 0.01 * np.asarray(f(mu, *u))
    np.testing.assert_allclose(seed_step(tuple(map(float, mu)), *u, 0.01, *MODEL_CONSTANTS)[0], want, rtol=1e-13, atol=1e-13)


def test_generated_seed_jacobian_is_up_to_date():
    pytest.importorskip("sympy")
    from estimator import derive_seed_jacobian

    assert derive_seed_jacobian.OUT.read_text() == derive_seed_jacobian.derive(), \
        "estimator/_seed_jacobian.py is stale: run python -m estimator.derive_seed_jacobian"


@pytest.mark.parametrize("seed", range(5))
def test_seed_measurement_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(100 + seed)
    mu = random_seed_state(rng)
    baro = dataclasses.replace(SEED_WORLD.baro, p_base_pa=rng.uniform(98000, 103000), t_base_k=rng.uniform(260, 300))
    world = dataclasses.replace(SEED_WORLD, baro=baro)
    _, H = seed_measurement(mu, world)
    H_n = numeric_jacobian(lambda d: seed_measurement(mu + d, world)[0], mu, 12, h=1e-4)
    err = rel_error(H, H_n)
    assert err < TOL, f"want H within {TOL}, got relative error {err:.2e}"


# ---- ins ----------------------------------------------------------------------------------------
def random_nominal(rng) -> InsNominal:
    q = quat_normalize(tuple(rng.normal(size=4)))
    return InsNominal(q, tuple(rng.uniform(-5, 5, 3)), tuple(rng.uniform(-50, 50, 3)), tuple(rng.uniform(-0.05, 0.05, 3)),
                      tuple(rng.uniform(-0.5, 0.5, 3)), float(rng.uniform(-2, 2)))


def difference(a: InsNominal, b: InsNominal) -> np.ndarray:
    """a (-) b in the error-state coordinates: exp(dtheta) * q_b = q_a."""
    dth = quat_log(quat_mul(a.q, quat_conj(b.q)))
    return np.concatenate([dth, np.subtract(a.v_ned, b.v_ned), np.subtract(a.p_ned, b.p_ned),
                           np.subtract(a.gyro_bias, b.gyro_bias), np.subtract(a.accel_bias, b.accel_bias),
                           [a.baro_offset - b.baro_offset]])


@pytest.mark.parametrize("seed,dt", [(s, dt) for s in range(4) for dt in (0.01, 0.05)])
def test_ins_transition_jacobian_matches_central_differences(seed, dt):
    rng = np.random.default_rng(200 + seed)
    x = random_nominal(rng)
    g0, g1 = tuple(rng.uniform(-2, 2, 3)), tuple(rng.uniform(-2, 2, 3))
    a0 = tuple(np.array([0, 0, -G]) + rng.uniform(-5, 5, 3))
    a1 = tuple(np.array([0, 0, -G]) + rng.uniform(-5, 5, 3))
    g_ned = (0.0, 0.0, G)
    x1, values = propagate(x, g0, g1, a0, a1, dt, g_ned)
    F = np.eye(16)
    F.flat[_transition_index()] = values
    F_n = numeric_jacobian(lambda d: difference(propagate(inject(x, d), g0, g1, a0, a1, dt, g_ned)[0], x1), None, 16,
                           h=1e-5)
    err = rel_error(F - np.eye(16), F_n - np.eye(16))
    assert err < TOL, f"want F within {TOL}, got relative error {err:.2e}"


@pytest.mark.parametrize("seed", range(5))
def test_ins_magnetometer_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(300 + seed)
    x = random_nominal(rng)
    mag_ned = SEED_WORLD.mag_ned_t
    _, H_th = mag_model(x.q, mag_ned)
    H = np.zeros((3, 16))
    H[:, 0:3] = np.array(H_th).reshape(3, 3)
    H_n = numeric_jacobian(lambda d: mag_model(inject(x, d).q, mag_ned)[0], None, 16, h=1e-5)
    err = rel_error(H, H_n)
    assert err < TOL, f"want H_mag within {TOL}, got relative error {err:.2e}"


@pytest.mark.parametrize("seed", range(3))
def test_ins_baro_and_gnss_jacobians_match_central_differences(seed):
    rng = np.random.default_rng(400 + seed)
    x = random_nominal(rng)
    f = InsEkf()
    cases = {
        "baro": (f._H_baro, lambda n: [n.p_ned[2] + n.baro_offset]),
        "gnss vel + hpos + vpos": (kalman.as_matrix(slice(3, 9), 16), lambda n: [*n.v_ned, *n.p_ned]),
        "gnss hpos + vpos": (kalman.as_matrix(slice(6, 9), 16), lambda n: list(n.p_ned)),
    }
    for name, (H, h) in cases.items():
        H_n = numeric_jacobian(lambda d: h(inject(x, d)), None, 16, h=1e-5)
        err = rel_error(H, H_n)
        assert err < TOL, f"{name}: want H within {TOL}, got relative error {err:.2e}"


def test_left_jacobian_series_and_closed_form_agree_at_the_switch():
    from estimator.quaternion import left_jacobian

    for t in (0.0999, 0.1001):
        v = np.array([0.3, -0.5, 0.8]) / math.sqrt(0.98) * t
        J = np.array(left_jacobian(*v)).reshape(3, 3)
        # J_l(phi) phi = phi, and J_l(phi) J_l(-phi)^-1 = exp(phi)
        assert np.allclose(J @ v, v, atol=1e-15)
        Jm = np.array(left_jacobian(*(-v))).reshape(3, 3)
        from quadmodel.rotation import quat_to_dcm
        from estimator.quaternion import quat_exp
        assert np.allclose(J @ np.linalg.inv(Jm), quat_to_dcm(quat_exp(*v)), atol=1e-12)


# ---- output transforms (Estimate's covariances) ----------------------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_seed_velocity_covariance_uses_the_exact_jacobian_of_r_v_body(seed):
    from estimator.seed_ekf import SeedEkf
    from quadmodel.rotation import euler_to_dcm

    rng = np.random.default_rng(500 + seed)
    f = SeedEkf()
    f.mu = list(random_seed_state(rng))
    A = rng.normal(size=(12, 12))
    f.P = A @ A.T
    e = f.estimate()
    vn = lambda x: euler_to_dcm(*x[0:3]) @ np.asarray(x[6:9])  # noqa: E731
    J = numeric_jacobian(lambda d: vn(np.asarray(f.mu) + d), None, 12)
    np.testing.assert_allclose(e.velocity_ned, vn(f.mu), atol=1e-12)
    assert rel_error(e.velocity_cov, J @ f.P @ J.T) < TOL


@pytest.mark.parametrize("seed", range(3))
def test_ins_euler_covariance_uses_the_exact_jacobian_of_the_euler_angles(seed):
    from quadmodel.rotation import quat_to_euler

    rng = np.random.default_rng(600 + seed)
    f = InsEkf()
    q = quat_normalize(tuple(rng.normal(size=4)))
    f.nominal = InsNominal(q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    A = rng.normal(size=(16, 16))
    f.P = A @ A.T
    e = f.estimate()

    def euler(d):
        eu = np.array(quat_to_euler(inject(f.nominal, d).q))
        return (eu - np.array(quat_to_euler(q)) + math.pi) % (2 * math.pi) - math.pi

    J = numeric_jacobian(euler, None, 16, h=1e-6)
    assert rel_error(e.attitude_cov, J @ f.P @ J.T) < TOL
