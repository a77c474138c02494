"""Physics of the plant against analytic truth and conservation laws."""
import math

import numpy as np
import pytest

from quadmodel.dynamics import make_derivative, rigid_body_derivative
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, hover_rotor_speed
from quadmodel.rotation import euler_to_dcm
from sitl.plant import HARD_TOUCHDOWN_M_S, Outcome, Plant, PlantState, hovering

G = SEED_WORLD.gravity_m_s2
M = SEED_VEHICLE.mass_kg
I_DIAG = np.array(SEED_VEHICLE.inertia_kgm2)


def airborne(x, omega=(0.0, 0.0, 0.0, 0.0)):
    return PlantState(x=list(x), omega_rotor_rad_s=list(omega), landed=False)


def test_trim_hover_holds_position_to_1mm_for_10s():
    wh = hover_rotor_speed()
    plant = Plant(state=hovering(-10.0, wh), drag=True)
    for _ in range(1000):
        assert plant.step([wh] * 4) is None
    x = plant.state.x
    assert abs(x[9]) < 1e-3 and abs(x[10]) < 1e-3 and abs(x[11] + 10.0) < 1e-3, x
    assert not plant.state.landed


def test_hover_wrench_is_weight_and_no_torque():
    wh = hover_rotor_speed()
    f_t, tx, ty, tz = Plant().wrench([wh] * 4)
    assert f_t == pytest.approx(M * G, rel=1e-12)
    assert max(abs(tx), abs(ty), abs(tz)) < 1e-12


def test_front_rotors_faster_pitch_nose_up_and_left_rotors_roll_right():
    wh = hover_rotor_speed()
    plant = Plant()
    _, tx, ty, _ = plant.wrench([wh + 10, wh + 10, wh - 10, wh - 10])  # 1,2 are the front rotors
    assert ty > 0 and abs(tx) < 1e-12
    _, tx, ty, _ = plant.wrench([wh + 10, wh - 10, wh - 10, wh + 10])  # 1,4 are the left rotors
    assert tx > 0 and abs(ty) < 1e-12


def test_torque_free_rotation_conserves_energy_and_angular_momentum():
    # Zero thrust (free fall, no drag): gravity exerts no torque about the centre of mass.
    omega0 = (0.3, -0.2, 2.0)
    # 1.25 ms steps: at the default 10 ms the momentum drifts by 4.6e-7 (RK4 error goes as h^4, see the order test)
    plant = Plant(drag=False, substeps=8, state=airborne([0.1, -0.2, 0.3, *omega0, 0, 0, 0, 0, 0, -1e4]))

    def invariants():
        x = plant.state.x
        w = np.array(x[3:6])
        energy = 0.5 * float(w @ (I_DIAG * w))
        l_ned = euler_to_dcm(*x[0:3]) @ (I_DIAG * w)
        return energy, l_ned

    e0, l0 = invariants()
    for _ in range(1000):
        plant.step([0.0] * 4)
    e1, l1 = invariants()
    assert abs(e1 - e0) / e0 < 1e-9, (e0, e1)
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-9, (l0, l1)
    assert abs(plant.state.x[5] - omega0[2]) < 1e-12  # axisymmetric body: r is constant


def test_free_fall_matches_half_g_t_squared():
    plant = Plant(drag=False, state=airborne([0.0] * 11 + [-1000.0]))
    for _ in range(500):
        plant.step([0.0] * 4)
    t = 5.0
    assert plant.state.x[11] == pytest.approx(-1000.0 + 0.5 * G * t * t, abs=1e-9)
    assert plant.state.x[8] == pytest.approx(G * t, abs=1e-9)


def test_drag_alone_reaches_analytic_terminal_speed():
    plant = Plant(drag=True, state=airborne([0.0] * 11 + [-5000.0]))
    for _ in range(2000):
        plant.step([0.0] * 4)
    v_terminal = math.sqrt(M * G / SEED_VEHICLE.drag_coeff)
    assert plant.state.x[8] == pytest.approx(v_terminal, rel=1e-6)


def _manoeuvre(substeps, seconds=2.0):
    wh = hover_rotor_speed()
    plant = Plant(drag=True, substeps=substeps, state=hovering(-50.0, wh))
    n = int(round(seconds * 100))
    for k in range(n):
        # a smooth but rich command: roll, pitch and yaw torques and changing thrust
        t = k * 0.01
        plant.step([wh * (1 + 0.05 * math.sin(3 * t)), wh * (1 - 0.03 * math.cos(2 * t)),
                    wh * (1 + 0.02 * math.sin(5 * t)), wh * (1 - 0.04 * math.sin(t))], (0.2, -0.1, 0.05))
    return np.array(plant.state.x)


def test_integrator_is_fourth_order():
    reference = _manoeuvre(64)
    errors = [np.linalg.norm(_manoeuvre(n) - reference) for n in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    for r in ratios:
        assert 12.0 < r < 20.0, (errors, ratios)  # 2^4 = 16 for a 4th-order method


def test_motor_lag_is_exact_first_order():
    plant = Plant(state=hovering(-100.0, 0.0))
    wmax = SEED_VEHICLE.rotor_speed_max_rad_s
    plant.step([wmax] * 4)
    expected = wmax * (1 - math.exp(-0.01 / SEED_VEHICLE.motor_time_constant_s))
    assert plant.state.omega_rotor_rad_s[0] == pytest.approx(expected, rel=1e-12)
    assert SEED_VEHICLE.thrust_max_n / (M * G) == pytest.approx(2.0, abs=1e-4)


def test_euler_rates_match_finite_difference_of_the_dcm():
    # Erratum 1: R_dot = R [omega]x must hold for the model's Euler-angle rates.
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(-1, 1, 12)
        x[1] *= 1.2
        d = rigid_body_derivative(x, 0, 0, 0, 0)
        eps = 1e-6
        rp = euler_to_dcm(*(x[0:3] + eps * np.array(d[0:3])))
        rm = euler_to_dcm(*(x[0:3] - eps * np.array(d[0:3])))
        rdot = (rp - rm) / (2 * eps)
        p, q, r = x[3:6]
        skew = np.array([[0, -r, q], [r, 0, -p], [-q, p, 0]])
        assert np.allclose(rdot, euler_to_dcm(*x[0:3]) @ skew, atol=1e-7)


def test_on_ground_below_weight_stays_put_and_accelerometer_reads_minus_g():
    plant = Plant()
    wh = hover_rotor_speed()
    for _ in range(200):
        plant.step([0.9 * wh] * 4)
    assert plant.state.landed and plant.state.x[11] == 0.0
    assert plant.specific_force_body() == pytest.approx((0.0, 0.0, -G))


def test_take_off_and_gentle_landing():
    plant = Plant()
    wh = hover_rotor_speed()
    for _ in range(100):
        plant.step([1.1 * wh] * 4)
    assert not plant.state.landed and plant.state.x[11] < -0.1
    for _ in range(1000):
        w = plant.state.x[8]  # descend gently: a little less thrust, damped on vertical speed
        plant.step([wh * (1.0 + 0.05 * (w - 0.5))] * 4)
        if plant.state.landed:
            break
    assert plant.state.landed and plant.outcome is None


def test_hard_touchdown_ends_the_run():
    plant = Plant(state=airborne([0.0] * 11 + [-10.0]))  # free fall from 10 m: 14 m/s at impact
    outcome = None
    for _ in range(300):
        outcome = plant.step([0.0] * 4)
        if outcome:
            break
    assert math.sqrt(2 * G * 10) > HARD_TOUCHDOWN_M_S
    assert outcome == Outcome.CRASHED_HARD_TOUCHDOWN


def test_tilt_past_90_degrees_ends_the_run():
    wh = hover_rotor_speed()
    plant = Plant(state=hovering(-100.0, wh))
    outcome = None
    for _ in range(300):
        outcome = plant.step([wh * 1.05, wh * 0.95, wh * 0.95, wh * 1.05])  # steady roll torque
        if outcome:
            break
    assert outcome == Outcome.CRASHED_FLIPPED


def test_drag_uses_air_relative_velocity():
    deriv = make_derivative(SEED_VEHICLE, SEED_WORLD, 0.1, (5.0, 0.0, 0.0))
    x = [0.0] * 12
    d = deriv(x, M * G, 0, 0, 0)  # at rest in a 5 m/s north wind: pushed north by C v^2 / m
    assert d[6] == pytest.approx(0.1 * 25 / M)
    assert d[8] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("thrust_fraction", [0.9, 1.05])
def test_accelerometer_sees_the_touchdown(thrust_fraction):
    """Integrating the accelerometer (rotated to NED, plus g) through a touchdown gives the true
    velocity change: the ground's stop shows up as an impulse, whether the vehicle settles
    (thrust below weight) or only has its descent stopped (thrust above weight)."""
    omega = hover_rotor_speed() * math.sqrt(thrust_fraction)
    start = PlantState(x=[0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8, 0.0, 0.0, -0.4],
                       omega_rotor_rad_s=[omega] * 4, landed=False)
    plant = Plant(state=start)
    g = SEED_WORLD.gravity_m_s2
    vz_integrated = 0.8
    touched = False
    for _ in range(150):
        x = plant.state.x
        f = plant.specific_force_body()
        a_ned = euler_to_dcm(x[0], x[1], x[2]) @ np.array(f) + np.array([0.0, 0.0, g])
        vz_integrated += a_ned[2] * plant.tick_s
        plant.step([omega] * 4)
        touched |= plant.state.x[11] == 0.0
    x = plant.state.x
    vz_true = float((euler_to_dcm(x[0], x[1], x[2]) @ np.array(x[6:9]))[2])
    assert touched and plant.outcome is None
    assert vz_integrated == pytest.approx(vz_true, abs=0.02), (vz_integrated, vz_true)
