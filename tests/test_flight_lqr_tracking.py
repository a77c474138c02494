"""The seed's LQR as a tracking controller (flight.lqr_tracking): the flatness map against a
finite difference of the trajectory and against the model it inverts, the delayed design's
stability, the rotation shortcut of the schedule against the 360 solutions."""
import math

import numpy as np
import pytest

from flight.lqr import LqrSettings, hover_linearisation, lqr_gain, zoh_cost_discretisation
from flight import kernels
from flight.lqr_tracking import (LqrTrackingController, augmented_model, delayed_sampled_lqr_gain, flat_state,
                                 tracking_gain_schedule)
from quadmodel.params import SEED_VEHICLE, SEED_WORLD

FLAT = dict(mass_kg=SEED_VEHICLE.mass_kg, gravity_m_s2=SEED_WORLD.gravity_m_s2,
            inertia_kgm2=tuple(SEED_VEHICLE.inertia_kgm2), drag_coeff=0.1)


def trajectory(t):
    """A climbing, turning circle: p, v, a, jerk (NED) and yaw, yaw rate, analytically."""
    r, w = 6.0, 0.7
    c, s = math.cos(w * t), math.sin(w * t)
    p = (r * c, r * s, -10.0 - 2.0 * math.sin(0.5 * t))
    v = (-r * w * s, r * w * c, -1.0 * math.cos(0.5 * t))
    a = (-r * w * w * c, -r * w * w * s, 0.5 * math.sin(0.5 * t))
    j = (r * w ** 3 * s, -r * w ** 3 * c, 0.25 * math.cos(0.5 * t))
    return p, v, a, j, 0.3 * t + 0.1 * math.sin(t), 0.3 + 0.1 * math.cos(t)


def rotation(phi, th, psi):
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    return np.array([[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
                     [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
                     [-st, sf * ct, cf * ct]])


@pytest.mark.parametrize("t", [0.0, 1.3, 4.2, 7.7])
def test_the_flat_state_gives_the_reference_acceleration_and_velocity(t):
    p, v, a, j, yaw, yaw_rate = trajectory(t)
    x, u = flat_state(a, v, yaw, yaw_rate, j, **FLAT)
    R = rotation(*x[:3])
    m, g = FLAT["mass_kg"], FLAT["gravity_m_s2"]
    speed = math.dist(v, (0, 0, 0))
    # the model: m a = R (0, 0, -f_t) + m g e_z - C |v| v
    accel = (R @ np.array([0.0, 0.0, -u[0]]) + np.array([0.0, 0.0, m * g]) - 0.1 * speed * np.array(v)) / m
    np.testing.assert_allclose(accel, a, atol=1e-12)
    np.testing.assert_allclose(R @ x[6:9], v, atol=1e-12)
    assert x[2] == yaw


@pytest.mark.parametrize("t", [0.4, 2.9, 6.1])
def test_the_flat_body_rates_match_a_finite_difference_of_the_attitude(t):
    h = 1e-5
    _, v, a, j, yaw, yaw_rate = trajectory(t)
    x, u = flat_state(a, v, yaw, yaw_rate, j, **FLAT)

    def angles(tt):
        _, vv, aa, jj, yy, yr = trajectory(tt)
        return flat_state(aa, vv, yy, yr, jj, **FLAT)[0][:3]

    phi_dot, th_dot, psi_dot = (angles(t + h) - angles(t - h)) / (2 * h)
    phi, th = x[0], x[1]
    p = phi_dot - math.sin(th) * psi_dot
    q = math.cos(phi) * th_dot + math.sin(phi) * math.cos(th) * psi_dot
    r = -math.sin(phi) * th_dot + math.cos(phi) * math.cos(th) * psi_dot
    np.testing.assert_allclose(x[3:6], (p, q, r), atol=2e-8)
    assert abs(x[3]) + abs(x[4]) > 0.01  # the jerk turns the vehicle: the test sees the rates
    ixx, iyy, izz = FLAT["inertia_kgm2"]
    w = x[3:6]
    np.testing.assert_allclose(u[1:], np.cross(w, np.diag([ixx, iyy, izz]) @ w), atol=1e-15)  # Euler: I w_dot + w x I w


def test_hover_needs_the_weight_and_nothing_else():
    x, u = flat_state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, **FLAT)
    np.testing.assert_allclose(x, [0, 0, 1.0, 0, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(u, [FLAT["mass_kg"] * FLAT["gravity_m_s2"], 0, 0, 0], atol=1e-12)


def test_with_the_loops_unit_delay_the_seed_gains_are_unstable_and_the_delayed_design_is_not():
    s = LqrSettings()
    A, B = hover_linearisation(0.0)
    Q, R = np.diag(s.state_weight), np.diag(s.input_weight)
    Ad, Bd, *_ = zoh_cost_discretisation(A, B, Q, R, 0.01)
    n, m = Bd.shape
    K = lqr_gain(0.0, s)
    delayed = np.block([[Ad, Bd], [-K, np.zeros((m, m))]])  # u decided at k acts from k+1
    assert max(abs(np.linalg.eigvals(delayed))) > 1.05
    Aa, Ba, Qa, Ra = augmented_model(0.0, s)
    Ad, Bd, *_ = zoh_cost_discretisation(Aa, Ba, Qa, Ra, 0.01)
    Kz = delayed_sampled_lqr_gain(Aa, Ba, Qa, Ra, 0.01, 1)
    n = Ad.shape[0]
    loop = np.block([[Ad, Bd], [-Kz[:, :n], -Kz[:, n:]]])
    assert max(abs(np.linalg.eigvals(loop))) < 0.998


def test_the_schedule_by_rotation_is_the_360_riccati_solutions():
    s = LqrSettings()
    K = tracking_gain_schedule(s)
    for deg in (0, 45, 91, 200, 359):
        A, B, Q, R = augmented_model(math.radians(deg), s)
        np.testing.assert_allclose(K[deg], delayed_sampled_lqr_gain(A, B, Q, R, 0.01, 1), atol=1e-9)
    unequal = LqrSettings(state_weight=s.state_weight[:9] + (100.0, 50.0, 120.0))
    K2 = tracking_gain_schedule(unequal)  # no shortcut: each solved
    A, B, Q, R = augmented_model(math.radians(30), unequal)
    np.testing.assert_allclose(K2[30], delayed_sampled_lqr_gain(A, B, Q, R, 0.01, 1), atol=1e-9)


def test_without_integrals_the_model_is_the_hover_model_and_the_motors():
    s = LqrSettings()
    A, B, Q, R = augmented_model(0.3, s, integrals=False)
    A0, B0 = hover_linearisation(0.3)
    tau = SEED_VEHICLE.motor_time_constant_s
    np.testing.assert_array_equal(A[:12, :12], A0)
    np.testing.assert_array_equal(A[:12, 12:], B0)  # the wrench the rotors give drives the body
    np.testing.assert_array_equal(A[12:, :12], 0.0)  # and follows nothing but the command
    np.testing.assert_allclose(A[12:, 12:], -np.eye(4) / tau)
    np.testing.assert_allclose(B[12:], np.eye(4) / tau)
    assert A.shape == (16, 16) and Q.shape == (16, 16)


def test_weights_that_leave_a_position_out_of_the_cost_give_no_controller():
    from flight import make_controller
    s = LqrSettings(state_weight=LqrSettings().state_weight[:11] + (0.0,))
    with pytest.raises(ValueError, match="no stabilising controller"):
        make_controller("seed", s)  # the seed's law: nothing else sees Z
    make_controller("lqr", s)  # with the integral of Z in the cost, it is seen


@pytest.mark.parametrize("t", [0.0, 2.9])
def test_with_an_external_force_the_flat_input_leaves_the_reference_acceleration(t):
    """A disturbance d (the controller's estimate): the rotors give m a - m g e_z + C |v| v - d."""
    _, v, a, j, yaw, yaw_rate = trajectory(t)
    d = np.array([0.4, -0.7, 0.3])
    x, u = flat_state(a, v, yaw, yaw_rate, j, force_ned=d, **FLAT)
    R = rotation(*x[:3])
    m, g = FLAT["mass_kg"], FLAT["gravity_m_s2"]
    speed = math.dist(v, (0, 0, 0))
    accel = (R @ np.array([0.0, 0.0, -u[0]]) + np.array([0.0, 0.0, m * g]) - 0.1 * speed * np.array(v) + d) / m
    np.testing.assert_allclose(accel, a, atol=1e-12)
    assert np.abs(x[:2] - flat_state(a, v, yaw, yaw_rate, j, **FLAT)[0][:2]).max() > 0.02  # it tilts the vehicle


def _disturbance_case(settings=LqrSettings()):
    """A controller's parameters and state, tilted and moving, the rotors giving 12 N: the
    specific force an accelerometer reads with the external force d, by the model of
    `test_the_flat_state_gives_the_reference_acceleration_and_velocity`."""
    ctl = LqrTrackingController(settings)
    x = np.array([0.2, -0.15, 1.1, 0, 0, 0, 3.0, -1.0, 0.5, 0, 0, 0])
    R = rotation(*x[:3])
    v_ned = R @ x[6:9]
    m, c_d = settings.vehicle.mass_kg, settings.drag_coeff
    s = ctl._s.copy()
    s[kernels.S_WRENCH] = 12.0
    d = np.array([0.8, -0.5, 0.6])
    f_ned = R @ np.array([0.0, 0.0, -12.0]) - c_d * np.linalg.norm(v_ned) * v_ned + d  # gravity is not sensed
    acc = R.T @ f_ned / m
    return ctl._p, s, x, acc, d


def test_the_disturbance_estimate_is_the_force_the_accelerometer_sees_beyond_thrust_and_drag():
    p, s, x, acc, d = _disturbance_case()
    kernels.disturbance(x, acc, p, s)
    gain = 1.0 - math.exp(-2.0 * math.pi * LqrSettings().disturbance_hz * 0.01)
    np.testing.assert_allclose(s[kernels.S_DIST:kernels.S_DIST + 3], gain * d, rtol=1e-12)  # one low-pass step
    for _ in range(200):
        kernels.disturbance(x, acc, p, s)
    np.testing.assert_allclose(s[kernels.S_DIST:kernels.S_DIST + 3], d, rtol=1e-9)


def test_the_disturbance_estimate_is_held_on_the_ground_without_a_sample_and_beyond_its_limit():
    p, s, x, acc, d = _disturbance_case()
    for _ in range(200):
        kernels.disturbance(x, acc, p, s)
    held = s[kernels.S_DIST:kernels.S_DIST + 3].copy()
    kernels.disturbance(x, np.full(3, math.nan), p, s)  # no accelerometer sample
    np.testing.assert_array_equal(s[kernels.S_DIST:kernels.S_DIST + 3], held)
    bump = acc + np.array([0.0, 0.0, -10.0])  # a touchdown's impulse (a 1 g step), more than any gust gives
    kernels.disturbance(x, bump, p, s)
    np.testing.assert_array_equal(s[kernels.S_DIST:kernels.S_DIST + 3], held)
    s[kernels.S_LANDED] = 1.0  # the ground's push is not a gust, and zeroing would step the thrust
    kernels.disturbance(x, np.zeros(3), p, s)
    np.testing.assert_array_equal(s[kernels.S_DIST:kernels.S_DIST + 3], held)


def test_the_disturbance_estimate_is_zero_when_off_and_after_a_reset_or_a_resume():
    p, s, x, acc, d = _disturbance_case(LqrSettings(disturbance_hz=0.0))
    kernels.disturbance(x, acc, p, s)
    assert not s[kernels.S_DIST:kernels.S_DIST + 3].any()
    ctl = LqrTrackingController()
    ctl._s[kernels.S_DIST:kernels.S_DIST + 3] = (0.3, -0.2, 0.1)
    ctl.resume((9.0, 0.0, 0.0, 0.0))  # after an interlude of another controller: stale
    assert not ctl.disturbance_ned.any()
    ctl._s[kernels.S_DIST:kernels.S_DIST + 3] = (0.3, -0.2, 0.1)
    ctl.reset()
    assert not ctl.disturbance_ned.any()


@pytest.mark.parametrize("hz", [-1.0, 50.0, math.nan])
def test_a_disturbance_cut_off_outside_0_to_nyquist_is_refused(hz):
    with pytest.raises(ValueError, match="disturbance_hz"):
        LqrSettings(disturbance_hz=hz)
