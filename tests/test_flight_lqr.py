"""The seed's gain-scheduled LQR (flight/lqr.py) against independent computations."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from quadmodel.dynamics import rigid_body_derivative
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle
from flight.lqr import (
    SEED_INPUT_WEIGHT,
    SEED_STATE_WEIGHT,
    YAW_GAINS,
    LqrSettings,
    SeedLqrController,
    gain_index,
    gain_schedule,
    hover_linearisation,
    zoh_cost_discretisation,
)
from flight.trajectory import Reference

CONTINUOUS = LqrSettings(design="continuous")
SAMPLED = LqrSettings(design="sampled", sample_time_s=0.01)
YAWS_DEG = (0, 1, 37, 90, 179, 180, 271, 359)
Q = np.diag(SEED_STATE_WEIGHT)
R = np.diag(SEED_INPUT_WEIGHT)


def care_by_hamiltonian(A, B, Q, R):
    """P of the continuous ARE from the stable invariant subspace of the Hamiltonian matrix."""
    n = A.shape[0]
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    eigval, eigvec = np.linalg.eig(H)
    stable = eigvec[:, eigval.real < 0.0]
    assert stable.shape[1] == n, f"want {n} stable eigenvalues, got {stable.shape[1]}"
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return 0.5 * (P + P.T)


def dare_by_value_iteration(Ad, Bd, Qd, Rd, Nd, iterations=20000):
    """P of the discrete ARE with cross term by iterating the Riccati recursion from P = 0.

    Written in the Joseph-like form (cost of the closed loop under the current gain) and
    symmetrised every step: the textbook difference form loses symmetry and diverges here.
    """
    P = np.zeros_like(Ad)
    for _ in range(iterations):
        K = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Nd.T)
        Acl = Ad - Bd @ K
        P_next = Acl.T @ P @ Acl + Qd - Nd @ K - K.T @ Nd.T + K.T @ Rd @ K
        P_next = 0.5 * (P_next + P_next.T)
        if np.max(np.abs(P_next - P)) < 1e-14 * np.max(np.abs(P_next)):
            return P_next
        P = P_next
    raise AssertionError("Riccati recursion did not converge")


def hover_state(psi=0.0, X=0.0, Y=0.0, Z=-10.0):
    return [0.0, 0.0, psi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, X, Y, Z]


@pytest.mark.parametrize("psi_deg", (0.0, 30.0, 135.0, 250.0))
def test_linearisation_is_the_jacobian_of_the_model_at_hover(psi_deg):
    psi0 = math.radians(psi_deg)
    A, B = hover_linearisation(psi0)
    x0 = np.array(hover_state(psi0))
    u0 = np.array([SEED_VEHICLE.mass_kg * SEED_WORLD.gravity_m_s2, 0.0, 0.0, 0.0])
    f = lambda x, u: np.array(rigid_body_derivative(x, *u))
    h = 1e-6
    A_fd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(12)])
    B_fd = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("psi_deg", YAWS_DEG)
def test_continuous_schedule_matches_hamiltonian_care(psi_deg):
    A, B = hover_linearisation(math.radians(psi_deg))
    K_independent = np.linalg.solve(R, B.T @ care_by_hamiltonian(A, B, Q, R))
    K = gain_schedule(CONTINUOUS)[psi_deg]
    err = np.max(np.abs(K - K_independent))
    assert err < 1e-6, f"psi0 = {psi_deg} deg: want |K - K_hamiltonian| < 1e-6, got {err:.3g}"


def test_zoh_cost_discretisation_matches_quadrature():
    A, B = hover_linearisation(math.radians(37.0))
    dt = 0.01
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, dt)
    F = np.zeros((16, 16))
    F[:12, :12], F[:12, 12:] = A, B
    Qz = scipy.linalg.block_diag(Q, R)
    W, _ = scipy.integrate.quad_vec(lambda t: scipy.linalg.expm(F.T * t) @ Qz @ scipy.linalg.expm(F * t),
                                    0.0, dt, epsabs=1e-13, epsrel=1e-13)
    E = scipy.linalg.expm(F * dt)
    np.testing.assert_allclose(Ad, E[:12, :12], atol=1e-12)
    np.testing.assert_allclose(Bd, E[:12, 12:], atol=1e-12)
    scale = np.max(np.abs(W))
    np.testing.assert_allclose(Qd, W[:12, :12], atol=1e-10 * scale)
    np.testing.assert_allclose(Nd, W[:12, 12:], atol=1e-10 * scale)
    np.testing.assert_allclose(Rd, W[12:, 12:], atol=1e-10 * scale)


@pytest.mark.parametrize("psi_deg", (0, 90, 271))
def test_sampled_schedule_matches_riccati_recursion(psi_deg):
    A, B = hover_linearisation(math.radians(psi_deg))
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, SAMPLED.sample_time_s)
    P = dare_by_value_iteration(Ad, Bd, Qd, Rd, Nd)
    K_independent = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Nd.T)
    err = np.max(np.abs(gain_schedule(SAMPLED)[psi_deg] - K_independent))
    assert err < 1e-6, f"psi0 = {psi_deg} deg: want |K - K_recursion| < 1e-6, got {err:.3g}"


def test_all_360_continuous_gains_give_hurwitz_closed_loops():
    K = gain_schedule(CONTINUOUS)
    assert K.shape == (YAW_GAINS, 4, 12)
    worst = max(np.max(np.linalg.eigvals(A - B @ K[d]).real)
                for d in range(YAW_GAINS) for A, B in [hover_linearisation(math.radians(d))])
    assert worst < -0.1, f"want every eigenvalue of A - B K left of -0.1, got max real part {worst:.3g}"


def test_all_360_sampled_gains_give_stable_100hz_loops():
    K = gain_schedule(SAMPLED)
    worst = 0.0
    for d in range(YAW_GAINS):
        A, B = hover_linearisation(math.radians(d))
        Ad, Bd, *_ = zoh_cost_discretisation(A, B, Q, R, 0.01)
        worst = max(worst, np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K[d]))))
    assert worst < 0.999, f"want spectral radius of Ad - Bd K < 0.999 at every yaw, got {worst:.6f}"


def test_continuous_seed_gains_destabilise_a_100hz_zero_order_hold_loop():
    """Why "sampled" is the default: generate360LQR.m's gains need a loop faster than ~2 ms."""
    A, B = hover_linearisation(0.0)
    K = gain_schedule(CONTINUOUS)[0]
    radius = {}
    for dt in (0.01, 0.001):
        Ad, Bd, *_ = zoh_cost_discretisation(A, B, Q, R, dt)
        radius[dt] = np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K)))
    assert radius[0.01] > 4.0, f"want the 10 ms loop unstable (radius > 4), got {radius[0.01]:.3f}"
    assert radius[0.001] < 1.0, f"want the 1 ms loop stable, got {radius[0.001]:.6f}"


@pytest.mark.parametrize("settings", (CONTINUOUS, SAMPLED), ids=("continuous", "sampled"))
def test_gain_rotates_with_yaw(settings):
    """An error along the body x (y) axis commands the same pitch (roll) torque at every yaw."""
    ctl = SeedLqrController(settings)
    d = 2.0
    cmds = []
    for deg in range(YAW_GAINS):
        psi = math.radians(deg)
        c, s = math.cos(psi), math.sin(psi)
        ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), psi)
        behind = ctl.control(hover_state(psi, X=-d * c, Y=-d * s), ref)  # reference ahead of the nose
        left = ctl.control(hover_state(psi, X=d * s, Y=-d * c), ref)  # reference to the right
        cmds.append((behind.tau_x, behind.tau_y, left.tau_x, left.tau_y))
    cmds = np.array(cmds)
    pitch, roll = cmds[0, 1], cmds[0, 2]
    assert pitch < -1e-3, f"reference ahead: want a nose-down torque tau_y < 0, got {pitch}"
    assert roll > 1e-3, f"reference to the right: want a right-roll torque tau_x > 0, got {roll}"
    np.testing.assert_allclose(cmds[:, 1], pitch, rtol=1e-8)
    np.testing.assert_allclose(cmds[:, 2], roll, rtol=1e-8)
    np.testing.assert_allclose(cmds[:, [0, 3]], 0.0, atol=1e-8 * abs(pitch))


def test_gain_index_rounds_to_nearest_degree_and_wraps():
    cases = {0.49: 0, 0.5: 1, -0.4: 0, -0.6: 359, 359.4: 359, 359.6: 0, 720.2: 0, -180.0: 180, 45.7: 46}
    got = {deg: gain_index(math.radians(deg)) for deg in cases}
    assert got == cases


def test_controller_uses_the_gain_of_the_estimated_yaw():
    ctl = SeedLqrController(CONTINUOUS)
    K = gain_schedule(CONTINUOUS)
    x = hover_state(math.radians(90.3), X=1.0, Y=-2.0, Z=-9.0)
    x[3:9] = [0.1, -0.2, 0.05, 0.3, -0.4, 0.2]
    ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.radians(90.0))
    e = np.array(x) - [0, 0, ref.yaw_rad, 0, 0, 0, 0, 0, 0, 0, 0, -10.0]
    want = np.array([SEED_VEHICLE.mass_kg * SEED_WORLD.gravity_m_s2, 0, 0, 0]) - K[90] @ e
    np.testing.assert_allclose(ctl.control(x, ref), want, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(K[90] - K[91])) > 1e-3  # the test would notice the wrong gain


def test_yaw_error_is_wrapped():
    ctl = SeedLqrController(CONTINUOUS)
    ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.radians(-179.0))
    x = hover_state(math.radians(179.0))
    e_psi = ctl.state_error(x, ref)[2]
    assert e_psi == pytest.approx(math.radians(-2.0), abs=1e-12)
    u = ctl.control(x, ref)
    assert u.tau_z > 0.0, f"2 deg short of the reference yaw: want a positive yaw torque, got {u.tau_z}"
    assert u.tau_z < 0.01


def test_at_the_reference_the_output_is_hover_thrust():
    mass = 1.4
    ctl = SeedLqrController(LqrSettings(vehicle=Vehicle(mass_kg=mass)))
    ref = Reference((3.0, -4.0, -12.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.7)
    u = ctl.control(hover_state(0.7, 3.0, -4.0, -12.0), ref)
    assert u == pytest.approx((mass * SEED_WORLD.gravity_m_s2, 0.0, 0.0, 0.0), abs=1e-12)


def test_settings_change_the_gains_and_are_cached_read_only():
    assert gain_schedule(LqrSettings()) is gain_schedule(LqrSettings())
    K = gain_schedule(LqrSettings())
    with pytest.raises(ValueError):
        K[0, 0, 0] = 1.0
    heavier = gain_schedule(LqrSettings(vehicle=Vehicle(mass_kg=1.5)))
    assert abs(heavier[0][0, 8]) > abs(K[0][0, 8]) * 1.2  # thrust-on-w gain grows with mass
    z_heavy = list(SEED_STATE_WEIGHT)
    z_heavy[11] = 1200.0
    assert abs(gain_schedule(LqrSettings(state_weight=z_heavy))[0][0, 11]) > abs(K[0][0, 11]) * 2


@pytest.mark.parametrize("kwargs", (
    {"state_weight": (1.0,) * 11},
    {"input_weight": (1.0, 1.0, 0.0, 1.0)},
    {"design": "discrete"},
    {"sample_time_s": 0.0},
))
def test_invalid_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        LqrSettings(**kwargs)
