"""Control allocation (flight/mixer.py): inverse mixer, saturation priority, motor commands."""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadmodel.params import SEED_VEHICLE, SEED_WORLD, hover_rotor_speed
from flight.mixer import Mixer

MIXER = Mixer()
M = SEED_VEHICLE.mixer
W_MAX = SEED_VEHICLE.rotor_speed_max_rad_s ** 2
WEIGHT = SEED_VEHICLE.mass_kg * SEED_WORLD.gravity_m_s2


def test_round_trip_without_saturation():
    rng = np.random.default_rng(0)
    for _ in range(500):
        w = rng.uniform(0.02, 0.98, 4) * W_MAX
        u = M @ w
        out = MIXER.allocate(*u)
        assert not out.saturated
        np.testing.assert_allclose(out.omega_sq, w, rtol=1e-12)
        np.testing.assert_allclose(out.achieved, u, rtol=1e-12, atol=1e-12 * np.abs(u).max())
        np.testing.assert_allclose(np.array(out.commands) ** 2 * W_MAX, w, rtol=1e-12)
        # what the simulator does with the commands (Omega_cmd = c Omega_max) gives u back
        omega_cmd = np.array(out.commands) * SEED_VEHICLE.rotor_speed_max_rad_s
        np.testing.assert_allclose(M @ omega_cmd ** 2, u, rtol=1e-12, atol=1e-12 * np.abs(u).max())


def test_hover_gives_the_hover_rotor_speed():
    out = MIXER.allocate(WEIGHT, 0.0, 0.0, 0.0)
    omega_hover = hover_rotor_speed()
    np.testing.assert_allclose(np.sqrt(out.omega_sq), omega_hover, rtol=1e-12)
    np.testing.assert_allclose(out.commands, omega_hover / SEED_VEHICLE.rotor_speed_max_rad_s, rtol=1e-12)
    assert out.commands[0] == pytest.approx(math.sqrt(0.5), rel=1e-4)  # thrust/weight = 2 at full speed
    assert not out.saturated


def test_torque_signs_follow_the_rotor_layout():
    """+tau_x (roll right) speeds up the left rotors 1 and 4; +tau_y (nose up) the front 1 and 2."""
    c = MIXER.allocate(WEIGHT, 0.05, 0.0, 0.0).commands
    assert c[0] > c[1] and c[3] > c[2]
    c = MIXER.allocate(WEIGHT, 0.0, 0.05, 0.0).commands
    assert c[0] > c[3] and c[1] > c[2]
    c = MIXER.allocate(WEIGHT, 0.0, 0.0, 0.01).commands  # +yaw: rotors 2 and 4 (d row +1)
    assert c[1] > c[0] and c[3] > c[2]


def test_too_much_thrust_saturates_at_full_speed():
    out = MIXER.allocate(3.0 * WEIGHT, 0.0, 0.0, 0.0)
    assert out.saturated
    np.testing.assert_allclose(out.commands, 1.0, rtol=1e-12)
    assert out.achieved.f_t == pytest.approx(SEED_VEHICLE.thrust_max_n, rel=1e-12)


def test_yaw_is_dropped_before_thrust_and_roll():
    tau_x, tau_z = 0.3, 0.5  # 0.5 N m of yaw is far beyond what the rotors can give
    out = MIXER.allocate(WEIGHT, tau_x, 0.0, tau_z)
    assert out.saturated
    assert out.achieved.f_t == pytest.approx(WEIGHT, rel=1e-12)
    assert out.achieved.tau_x == pytest.approx(tau_x, rel=1e-12)
    assert out.achieved.tau_y == pytest.approx(0.0, abs=1e-12)
    assert 0.0 < out.achieved.tau_z < tau_z  # reduced, same sign
    w = np.array(out.omega_sq)
    assert w.min() == pytest.approx(0.0, abs=1e-6 * W_MAX) or w.max() == pytest.approx(W_MAX, rel=1e-12)


def test_roll_keeps_priority_over_thrust_near_full_thrust():
    thrust, tau_x = 0.97 * SEED_VEHICLE.thrust_max_n, 0.4
    out = MIXER.allocate(thrust, tau_x, 0.0, 0.0)
    assert out.saturated
    assert out.achieved.tau_x == pytest.approx(tau_x, rel=1e-12)
    assert out.achieved.f_t < thrust


def test_infeasible_roll_pitch_is_scaled_with_its_direction_kept():
    out = MIXER.allocate(WEIGHT, 4.0, -2.0, 0.0)
    assert out.saturated
    assert out.achieved.tau_x / out.achieved.tau_y == pytest.approx(-2.0, rel=1e-12)
    w = np.array(out.omega_sq)
    assert w.min() == pytest.approx(0.0, abs=1e-9 * W_MAX) and w.max() == pytest.approx(W_MAX, rel=1e-12)


def test_commands_always_in_range_for_wild_requests():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        u = rng.normal(0.0, 1.0, 4) * (40.0, 2.0, 2.0, 0.5)
        out = MIXER.allocate(*u)
        c = np.array(out.commands)
        assert np.all((c >= 0.0) & (c <= 1.0)), f"u = {u}: commands {c} outside [0, 1]"
        fits = np.all((np.linalg.solve(M, u) >= 0.0) & (np.linalg.solve(M, u) <= W_MAX))
        assert out.saturated == (not fits)
        np.testing.assert_allclose(out.achieved, M @ np.array(out.omega_sq), rtol=1e-12, atol=1e-12)


def test_negative_thrust_request_is_reported_and_clamped():
    out = MIXER.allocate(-5.0, 0.0, 0.0, 0.0)
    assert out.saturated
    assert out.commands == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("bad", (float("nan"), float("inf")))
def test_non_finite_request_is_refused(bad):
    with pytest.raises(ValueError, match="non-finite"):
        MIXER.allocate(WEIGHT, 0.0, bad, 0.0)
