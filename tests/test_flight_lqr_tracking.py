"""The seed's LQR as a tracking controller (flight.lqr_tracking): the flatness map against a
finite difference of the trajectory and against the model it inverts, the delayed design's
stability, the rotation shortcut of the schedule against the 360 solutions."""
import math

import numpy as np
import pytest

from flight.lqr import LqrSettings, hover_linearisation, lqr_gain, zoh_cost_discretisation
from flight import kernels
from flight.lqr_tracking import (ARRIVALS, LqrTrackingController, arrival_level, augmented_model,
                                 delayed_sampled_lqr_gain, flat_state, lossy_gain_schedule, lossy_link_gain,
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


# ---- the law for a link that loses commands ------------------------------------------------------
def _lossy_closed_loop_cost(K, arrival, settings=LqrSettings()):
    """The expected cost, from a roll rate of 1 rad/s, of the law K ([K_x K_i K_w K_u K_a]) as
    `flight.kernels.lqr_tracking` flies it (the motors' wrench from its own model, the command
    decided a tick ago taken as acting now and the one before as having acted) in a loop whose
    decided command acts with probability `arrival` and is otherwise held: the stochastic
    Lyapunov equation of the closed loop, P = Q_K + E[Phi' P Phi], solved in its Kronecker form
    (independent of the Riccati iteration that designs the lossy law)."""
    A, B, Q, R = augmented_model(0.0, settings, True)
    Ad, Bd, Qd, Rd, Nd = zoh_cost_discretisation(A, B, Q, R, settings.sample_time_s)
    n, m = Bd.shape  # x: the 12 states, the 4 integrals and the rotors' true wrench
    lag = math.exp(-settings.sample_time_s / settings.vehicle.motor_time_constant_s)
    ia, iw, iu, ip = n, n + m, n + 2 * m, n + 3 * m  # true a_prev, model wrench, u_prev, model a_prev
    N = n + 4 * m
    eye = np.eye(m)
    phis, costs = [], []
    for on_time in (1.0, 0.0):
        acting = np.zeros((m, N))
        acting[:, iu:iu + m], acting[:, ia:ia + m] = on_time * eye, (1 - on_time) * eye
        Phi = np.zeros((N, N))
        Phi[:n, :n] = Ad
        Phi[:n] += Bd @ acting
        Phi[ia:ia + m] = acting
        Phi[iw:iw + m, iw:iw + m], Phi[iw:iw + m, iu:iu + m] = lag * eye, (1 - lag) * eye
        Phi[iu:iu + m, :n - m] = -K[:, :n - m]
        Phi[iu:iu + m, iw:iw + m] = -K[:, n - m:n]
        Phi[iu:iu + m, iu:iu + m] = -K[:, n:n + m]
        Phi[iu:iu + m, ip:ip + m] = -K[:, n + m:n + 2 * m]
        Phi[ip:ip + m, iu:iu + m] = eye
        X = np.zeros((n, N))
        X[:, :n] = np.eye(n)
        costs.append(X.T @ Qd @ X + X.T @ Nd @ acting + acting.T @ Nd.T @ X + acting.T @ Rd @ acting)
        phis.append(Phi)
    T = arrival * np.kron(phis[0].T, phis[0].T) + (1 - arrival) * np.kron(phis[1].T, phis[1].T)
    assert max(abs(np.linalg.eigvals(T))) < 1.0  # mean-square stable, or the cost is infinite
    Qk = arrival * costs[0] + (1 - arrival) * costs[1]
    P = np.linalg.solve(np.eye(N * N) - T, Qk.reshape(-1)).reshape(N, N)
    return P[3, 3]


def test_the_lossy_link_law_at_full_arrival_is_the_one_tick_design():
    s = LqrSettings()
    A, B, Q, R = augmented_model(0.0, s, True)
    K1 = delayed_sampled_lqr_gain(A, B, Q, R, s.sample_time_s, 1)
    K = lossy_link_gain(A, B, Q, R, s.sample_time_s, 1.0)
    np.testing.assert_allclose(K[:, :K1.shape[1]], K1, rtol=1e-7, atol=1e-9)
    assert not K[:, K1.shape[1]:].any()  # nothing on the command that acted: it is the decided one
    schedule = lossy_gain_schedule(s, True, 1.0)
    np.testing.assert_array_equal(schedule[:, :, :K1.shape[1]], tracking_gain_schedule(s))  # bit for bit
    assert not schedule[:, :, K1.shape[1]:].any() and not schedule.flags.writeable


def test_on_a_lossy_link_the_lossy_law_costs_less_than_the_one_tick_law():
    """Its expected cost, evaluated independently of its design and as the kernel flies it, is the
    lower on the link it is designed for (from a roll rate of 1 rad/s: 21.7 for both on a link
    that loses nothing; at 60 % arrival 55 against 262), and the two are the same law on a link
    that loses nothing."""
    s = LqrSettings()
    A, B, Q, R = augmented_model(0.0, s, True)
    one_tick = np.hstack([delayed_sampled_lqr_gain(A, B, Q, R, s.sample_time_s, 1), np.zeros((4, 4))])
    assert _lossy_closed_loop_cost(one_tick, 1.0) == pytest.approx(
        _lossy_closed_loop_cost(lossy_link_gain(A, B, Q, R, s.sample_time_s, 1.0), 1.0), rel=1e-6)
    for arrival, ratio in ((0.8, 0.5), (0.6, 0.25)):  # measured: 0.48 and 0.21
        lossy = lossy_link_gain(A, B, Q, R, s.sample_time_s, arrival)
        assert _lossy_closed_loop_cost(lossy, arrival) < ratio * _lossy_closed_loop_cost(one_tick, arrival)
        # and it is the softer law: the roll rate and attitude gains
        assert lossy[1, 3] < 0.5 * one_tick[1, 3] and lossy[1, 0] < 0.5 * one_tick[1, 0]
    assert lossy[1, 3] < 0.25 * one_tick[1, 3] and lossy[1, 0] < 0.25 * one_tick[1, 0]  # at 0.6: 0.23, 0.22


def test_the_law_follows_the_measured_arrival_with_hysteresis():
    assert arrival_level(0.97, 1.0) == 1.0  # the noise of a quick link
    assert arrival_level(0.93, 1.0) == 0.9
    assert arrival_level(0.62, 0.9) == 0.6
    assert arrival_level(0.66, 0.6) == 0.6  # within the band around the law flying
    assert arrival_level(0.67, 0.6) == 0.7
    assert arrival_level(0.1, 0.6) == min(ARRIVALS)
    assert arrival_level(float("nan"), 0.8) == 0.8
    ctl = LqrTrackingController()
    assert ctl.arrival == 1.0 and ctl._gains is lossy_gain_schedule(LqrSettings(), True, 1.0)
    ctl.arrival = 0.62
    assert ctl.arrival == 0.6 and ctl._gains is lossy_gain_schedule(LqrSettings(), True, 0.6)
    ctl.arrival = 1.0
    assert ctl.arrival == 1.0


def test_the_arrival_setter_returns_at_once_where_arrival_level_keeps_the_law():
    """The setter's shortcut (the measure is the level flying: every tick in lockstep) is
    arrival_level's answer there, for every level; the law and its gains stay as they are."""
    for level in ARRIVALS:
        assert arrival_level(level, level) == level
    ctl = LqrTrackingController()
    for measured, level in ((1.0, 1.0), (0.62, 0.6), (0.6, 0.6), (0.6, 0.6), (0.66, 0.6), (1.0, 1.0), (1.0, 1.0)):
        ctl.arrival = measured
        assert ctl.arrival == level and ctl._gains is lossy_gain_schedule(LqrSettings(), True, level)


def test_weights_without_a_law_for_a_lossy_link_keep_the_law_flying():
    """Unequal X and Y weights (360 designs of 0.3 s a level) have no lossy law: refused with the
    reason, and the controller keeps flying the one-tick law. A same-tick loop (delay 0) has
    nothing on its way to lose."""
    unequal = LqrSettings(state_weight=LqrSettings().state_weight[:9] + (2.0, 1.0) + LqrSettings().state_weight[11:])
    with pytest.raises(ValueError, match="equal X and Y weights"):
        lossy_gain_schedule(unequal, True, 0.6)
    ctl = LqrTrackingController(unequal)
    assert set(ctl.prepare_lossy_laws()) == set(ARRIVALS) - {1.0}
    ctl.arrival = 0.5
    assert ctl.arrival == 1.0 and ctl._gains is lossy_gain_schedule(unequal, True, 1.0)
    same_tick = LqrTrackingController(LqrSettings(delay_ticks=0))
    same_tick.arrival = 0.5
    assert same_tick.arrival == 1.0 and same_tick.prepare_lossy_laws() == {}


def test_a_lossy_link_law_that_cannot_converge_is_refused():
    s = LqrSettings()
    A, B, Q, R = augmented_model(0.0, s, True)
    with pytest.raises(ValueError, match="arrival must be in"):
        lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.0)
    with pytest.raises(ValueError, match="did not converge"):
        lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.9, max_iter=3)


def test_a_lossy_link_design_is_kept_in_the_users_cache_and_read_back_bit_for_bit(tmp_path, monkeypatch):
    """Designed once (0.2-0.3 s) and kept: a second design of the same inputs is read from the
    cache folder, not computed, and is the same bits; a damaged file is designed again; another
    arrival is another design; no cache folder, and every design is computed."""
    import flight.lqr_tracking as lt
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(lt, "_design_folder", lt._find_design_folder)  # the folder read afresh each time
    s = LqrSettings()
    A, B, Q, R = augmented_model(0.0, s, True)
    K = lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.7)
    [kept] = list((tmp_path / "quadsitl").glob("lqr-*/*.npy"))
    design = lt._lossy_link_gain
    monkeypatch.setattr(lt, "_lossy_link_gain", lambda *a: pytest.fail("designed again"))
    np.testing.assert_array_equal(lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.7), K)
    monkeypatch.setattr(lt, "_lossy_link_gain", design)
    for damage in (b"not a gain", b"", None):  # garbage, an empty file (EOFError), another array
        if damage is None:
            np.save(kept, K[:, :-1])
        else:
            kept.write_bytes(damage)
        np.testing.assert_array_equal(lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.7), K)
        assert np.array_equal(np.load(kept), K)  # and written again
    other = lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.6)
    assert not np.array_equal(other, K) and len(list(kept.parent.glob("*.npy"))) == 2
    designs = []
    monkeypatch.setattr(lt, "_lossy_link_gain", lambda *a: designs.append(a) or design(*a))
    monkeypatch.setenv("XDG_CACHE_HOME", str(kept))  # a file: no folder can be made under it
    np.testing.assert_array_equal(lossy_link_gain(A, B, Q, R, s.sample_time_s, 0.7), K)
    assert len(designs) == 1  # computed, the kept file not read


def test_control_and_mix_is_control_then_the_mixer_then_applied_to_the_bit():
    """The vehicle's position controller tick in one compiled call (`control_and_mix`,
    `flight.kernels.lqr_mixed`) against the three calls it stands for, over 600 ticks of one
    controller each: hover and far-off references (the mixer cutting the command), turning yaws
    (the schedule), missing accelerometer samples, ticks on the ground and states with NaN (the
    mixer refuses the command; nothing is applied). Commands, allocations and every number the
    controller keeps are compared bit for bit."""
    from flight.mixer import Mixer
    from flight.trajectory import Reference
    rng = np.random.default_rng(7)
    mixer = Mixer()
    apart, fused = LqrTrackingController(), LqrTrackingController()
    kinds = {"cut": 0, "refused": 0, "landed": 0}
    for k in range(600):
        x = np.zeros(12)
        x[:3] = rng.normal(0.0, 0.15, 3)
        x[2] = rng.uniform(-math.pi, math.pi)
        x[3:9] = rng.normal(0.0, 0.5, 6)
        x[9:12] = rng.normal((0.0, 0.0, -10.0), 2.0)
        far = k % 4 == 3  # a reference 40 m off: more than the rotors give
        p_ref = x[9:12] + (rng.normal(0.0, 40.0, 3) if far else rng.normal(0.0, 0.5, 3))
        ref = Reference(tuple(p_ref), tuple(rng.normal(0.0, 1.0, 3)), tuple(rng.normal(0.0, 0.5, 3)),
                        float(rng.uniform(-4.0, 4.0)))
        if k % 53 == 11:
            x[rng.integers(12)] = math.nan
        sf = (math.nan,) * 3 if k % 5 == 0 else tuple(rng.normal((0.0, 0.0, -9.8), 0.5))
        landed = k % 31 == 0
        for ctl in (apart, fused):
            ctl.landed, ctl.specific_force = landed, sf
        u = apart.control(list(x), ref)
        try:
            alloc = mixer.allocate(*u)
        except ValueError:
            alloc = None
        else:
            apart.applied(alloc.achieved, alloc.saturated)
        u_f, alloc_f = fused.control_and_mix(list(x), ref, mixer)
        assert np.array(u).tobytes() == np.array(u_f).tobytes()
        assert (alloc is None) == (alloc_f is None)
        if alloc is not None:
            assert np.array(alloc[:3]).tobytes() == np.array(alloc_f[:3]).tobytes() and alloc.saturated == alloc_f.saturated
            kinds["cut"] += alloc.saturated
        kinds["refused"] += alloc is None
        kinds["landed"] += landed
        assert apart._s.tobytes() == fused._s.tobytes() and apart._out.tobytes() == fused._out.tobytes()
        if alloc is None or not np.isfinite(apart._s).all():  # a NaN state stays in the memory: start again
            apart.reset()
            fused.reset()
    assert kinds["cut"] >= 20 and kinds["refused"] >= 5 and kinds["landed"] >= 10, kinds


def test_the_tick_on_a_segment_is_the_tick_on_its_reference_and_state_to_the_bit():
    """`control_and_mix_segment` (`flight.kernels.lqr_segment_mixed`: the cubic's reference, the
    estimate's state and the yaw's gain in the same compiled call) against `control_and_mix` of
    the reference `Navigator._cubic` gives and the state `autopilot.belief.state_vector` makes,
    over 600 ticks: the commands, the allocations and every number the controllers keep, bit for
    bit; yaws from -50 to 50 rad (the schedule's index wrapping both ways), commands the mixer
    cuts or refuses; a yaw beyond 1e6 rad declined with nothing changed."""
    from autopilot import belief
    from autopilot.interface import Estimate
    from autopilot.navigator import Navigator
    from flight import kernels
    from flight.mixer import Mixer
    rng = np.random.default_rng(11)
    mixer = Mixer()
    nav = Navigator()
    nav.reset(0.0, (0.0, 0.0, -10.0))
    on_ref, on_segment = LqrTrackingController(), LqrTrackingController()
    values = np.zeros(kernels.N_ESTIMATE)
    kinds = {"cut": 0, "refused": 0, "wrapped": 0}
    for k in range(600):
        t = 0.05 * k
        if k % 40 == 0:
            far = k % 80 == 40  # a target 300 m off within a second's segment: more than the rotors give
            nav.go_to(t, tuple(rng.normal(0.0, 300.0 if far else 10.0, 3)), yaw_rad=float(rng.uniform(-50, 50)))
        p = tuple(rng.normal((0.0, 0.0, -10.0), 5.0))
        euler = (*rng.normal(0.0, 0.2, 2), float(rng.uniform(-50.0, 50.0)))
        if k % 53 == 11:
            p = (math.nan, p[1], p[2])
        est = Estimate(0, p, tuple(rng.normal(0.0, 2.0, 3)), euler, tuple(rng.normal(0.0, 0.5, 3)))
        sf = (math.nan,) * 3 if k % 5 == 0 else tuple(rng.normal((0.0, 0.0, -9.8), 0.5))
        for ctl in (on_ref, on_segment):
            ctl.landed, ctl.specific_force = False, sf
        u, alloc = on_ref.control_and_mix(belief.state_vector(est, None, 0), nav._cubic(t), mixer)
        values[:] = (*est.p_ned, *est.v_ned, *est.euler, *est.omega_body)
        u_s, alloc_s = on_segment.control_and_mix_segment(t, nav.segment, values, mixer)
        assert np.array(u).tobytes() == np.array(u_s).tobytes()
        assert (alloc is None) == (alloc_s is None)
        if alloc is not None:
            assert np.array(alloc[:3]).tobytes() == np.array(alloc_s[:3]).tobytes() and alloc.saturated == alloc_s.saturated
            kinds["cut"] += alloc.saturated
        kinds["refused"] += alloc is None
        kinds["wrapped"] += not 0.0 <= euler[2] < 2.0 * math.pi
        for a, b in ((on_ref._s, on_segment._s), (on_ref._out, on_segment._out), (on_ref._x, on_segment._x),
                     (on_ref._ref, on_segment._ref), (on_ref._z, on_segment._z)):
            assert a.tobytes() == b.tobytes()
        if alloc is None or not np.isfinite(on_ref._s).all():  # a NaN state stays in the memory: start again
            on_ref.reset()
            on_segment.reset()
    assert kinds["cut"] >= 20 and kinds["refused"] >= 5 and kinds["wrapped"] >= 400, kinds
    before = (on_segment._s.tobytes(), on_segment._out.tobytes(), on_segment._x.tobytes())
    values[8] = 2e6
    assert on_segment.control_and_mix_segment(1.0, nav.segment, values, mixer) is None
    assert (on_segment._s.tobytes(), on_segment._out.tobytes(), on_segment._x.tobytes()) == before
