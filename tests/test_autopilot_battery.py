"""Battery: hover current against independent estimates, exact charge integration, a voltage that
falls as charge is used, bad inputs counted or refused."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from autopilot.battery import LIPO_OCV_TABLE, Battery
from quadmodel.params import SEED_VEHICLE, SEED_WORLD

OMEGA_MAX = SEED_VEHICLE.rotor_speed_max_rad_s
AIR_DENSITY_KG_M3 = 1.225


def hover_command() -> float:
    """c with 4 b (c Omega_max)^2 = m g (with thrust/weight 2 at c = 1 this is 1/sqrt(2))."""
    weight = SEED_VEHICLE.mass_kg * SEED_WORLD.gravity_m_s2
    return math.sqrt(weight / (4.0 * SEED_VEHICLE.lift_coeff)) / OMEGA_MAX


def test_hover_current_against_the_rotor_constants_and_momentum_theory():
    bat = Battery()
    bat.update(0.01, [hover_command()] * 4)
    # independent estimate: per rotor T = m g / 4 and P = Q Omega = d Omega^3 with Omega = sqrt(T / b),
    # i.e. P = d (T / b)^(3/2), without going through motor commands
    thrust_n = SEED_VEHICLE.mass_kg * SEED_WORLD.gravity_m_s2 / 4.0
    p_mech_w = 4.0 * SEED_VEHICLE.yaw_coeff * (thrust_n / SEED_VEHICLE.lift_coeff) ** 1.5
    p_elec_w = p_mech_w / 0.7
    v_oc = 4 * 4.20  # a full 4S pack at rest
    r, i_av = 0.04, 0.5
    # the motor current I_m such that I_m (V_oc - R (I_m + I_av)) = P, by bracketing (not the model's closed form)
    i_m = brentq(lambda i: i * (v_oc - r * (i + i_av)) - p_elec_w, 0.0, 100.0, xtol=1e-14)
    assert p_mech_w == pytest.approx(128.47, abs=0.01)
    assert bat.current_a == pytest.approx(i_m + i_av, rel=1e-9)
    assert bat.motor_power_w == pytest.approx(p_elec_w, rel=1e-9)
    # plausible for a 0.92 kg quadcopter on 4S: 11.7 A, 16.3 V, 190 W (about 5 g/W)
    assert 8.0 < bat.current_a < 20.0, f"want a hover current of 8-20 A, got {bat.current_a:.2f} A"
    # momentum theory: ideal induced power (m g)^(3/2) / sqrt(2 rho A) of the largest rotors the
    # frame can carry (radius arm * sin 45 deg, where neighbouring discs touch) is a lower bound
    radius_m = SEED_VEHICLE.arm_m * math.sin(math.pi / 4)
    p_ideal_w = (4 * thrust_n) ** 1.5 / math.sqrt(2 * AIR_DENSITY_KG_M3 * 4 * math.pi * radius_m ** 2)
    assert p_ideal_w == pytest.approx(24.8, abs=0.1)
    assert p_mech_w > p_ideal_w
    # and 5-inch props (radius 0.0635 m) would need a figure of merit of 0.6, typical of real rotors
    p_ideal_5in_w = (4 * thrust_n) ** 1.5 / math.sqrt(2 * AIR_DENSITY_KG_M3 * 4 * math.pi * 0.0635 ** 2)
    assert 0.5 < p_ideal_5in_w / p_mech_w < 0.7


def test_consumed_charge_integrates_a_constant_current_exactly():
    # motors stopped: the avionics' 0.5 A alone, for an hour in 0.1 s steps
    bat = Battery(capacity_mah=5000.0)
    for _ in range(36_000):
        bat.update(0.1, (0.0, 0.0, 0.0, 0.0))
    assert bat.current_a == 0.5
    assert bat.consumed_mah == pytest.approx(500.0, rel=1e-9)
    assert bat.remaining_fraction == pytest.approx(0.9, rel=1e-9)


def test_consumed_charge_with_motors_running_is_current_times_time():
    # a flat voltage curve and no resistance make the current constant: I = P / V + I_av, known
    # in closed form, so the charge after t is I t exactly
    c = (0.5, 0.6, 0.7, 0.8)
    bat = Battery(internal_resistance_ohm=0.0, ocv_table=((0.0, 3.7), (1.0, 3.7)))
    p_elec_w = sum(SEED_VEHICLE.yaw_coeff * (ci * OMEGA_MAX) ** 3 for ci in c) / 0.7
    current = p_elec_w / (4 * 3.7) + 0.5
    for _ in range(6_000):  # 10 min
        bat.update(0.1, c)
    assert bat.current_a == pytest.approx(current, rel=1e-12)
    assert bat.consumed_mah == pytest.approx(current * 600.0 / 3.6, rel=1e-9)
    assert bat.energy_consumed_j == pytest.approx(current * 4 * 3.7 * 600.0, rel=1e-9)


def test_voltage_falls_monotonically_from_full_to_empty_at_hover():
    bat = Battery(capacity_mah=1000.0)
    volts, soc = [bat.voltage_v], [bat.remaining_fraction]
    c = hover_command()
    while bat.remaining_fraction > 0.0:
        bat.update(1.0, [c] * 4)
        volts.append(bat.voltage_v)
        soc.append(bat.remaining_fraction)
    volts = np.array(volts)
    assert np.all(np.diff(volts[1:]) < 0.0), "the voltage under hover load must fall at every step"
    # after the first second: the table's 0.9-1.0 segment at the charge left, less I R
    i_full = bat_current_at(1.0)
    soc_1s = 1.0 - i_full * 1.0 / 3600.0  # 1000 mAh = 3600 C
    assert volts[1] == pytest.approx(4 * (4.08 + (soc_1s - 0.9) / 0.1 * 0.12) - 0.04 * i_full, rel=1e-12)
    # empty: 4 x 3.30 V less I R (about 14 A there)
    assert volts[-1] == pytest.approx(13.2 - 0.04 * bat.current_a, abs=1e-9)
    assert 13.0 < bat.current_a < 15.0  # more current for the same power at a lower voltage
    assert bat.cell_voltages_v == pytest.approx((volts[-1] / 4,) * 4)
    # the loaded pack spends its 1000 mAh in about 5 min at hover
    assert 250 < len(volts) < 330


def bat_current_at(fraction: float) -> float:
    b = Battery(initial_fraction=fraction)
    b.update(0.0, [hover_command()] * 4)
    return b.current_a


def test_open_circuit_voltage_follows_the_table():
    for soc, v_cell in LIPO_OCV_TABLE:
        assert Battery(cells=3, initial_fraction=soc).open_circuit_voltage_v == pytest.approx(3 * v_cell, rel=1e-12)
    assert Battery(initial_fraction=0.55).open_circuit_voltage_v == pytest.approx(4 * 3.85, rel=1e-12)


def test_past_empty_the_charge_keeps_counting_and_the_voltage_stays_at_empty():
    bat = Battery(capacity_mah=100.0, initial_fraction=0.0)
    bat.update(36.0, (0.0, 0.0, 0.0, 0.0))  # 0.5 A for 36 s = 5 mAh
    assert bat.consumed_mah == pytest.approx(5.0)
    assert bat.remaining_fraction == 0.0
    assert bat.open_circuit_voltage_v == pytest.approx(4 * 3.30)


def test_nan_and_out_of_range_commands_are_ignored_and_counted():
    bat = Battery()
    bat.update(0.01, (0.7, 0.7, 0.7, 0.7))
    i0 = bat.current_a
    bat.update(0.01, (math.nan, 0.7, math.inf, 0.7))  # keep 0.7 for motors 1 and 3
    assert bat.current_a == pytest.approx(i0, rel=1e-5)  # only the state of charge moved
    assert bat.rejected_command_values == 2
    bat.update(0.01, (1.5, -0.2, 0.7, 0.7))  # clamped to 1 and 0
    assert bat.clamped_command_values == 2
    ref = Battery()
    ref.update(0.01, (0.7, 0.7, 0.7, 0.7))
    ref.update(0.01, (0.7, 0.7, 0.7, 0.7))
    ref.update(0.01, (1.0, 0.0, 0.7, 0.7))
    assert bat.current_a == ref.current_a and bat.consumed_mah == ref.consumed_mah
    with pytest.raises(ValueError, match="want 4 motor commands"):
        bat.update(0.01, (0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match=r"dt_s must be a finite number of seconds >= 0, got nan"):
        bat.update(math.nan, (0.5, 0.5, 0.5, 0.5))


def test_a_pack_that_cannot_give_the_power_says_so():
    bat = Battery(internal_resistance_ohm=1.0)  # 16.8 V, 1 ohm: at most (16.3 V)^2 / 4 ohm = 66 W
    bat.update(0.0, [hover_command()] * 4)  # asks 184 W (dt 0: the state of charge stays full)
    assert bat.power_limited and bat.power_limited_updates == 1
    assert bat.voltage_v == pytest.approx((16.8 - 0.5) / 2, rel=1e-9)  # the maximum-power point
    assert bat.motor_power_w < 70.0


@pytest.mark.parametrize("kwargs, message", [
    ({"capacity_mah": 0.0}, r"capacity_mah = 0.0 is not a number in \[10, 1e\+06\] mAh"),
    ({"capacity_mah": math.nan}, r"capacity_mah = nan is not a number in \[10, 1e\+06\] mAh"),
    ({"cells": 0}, r"cells = 0 is not an integer in \[1, 14\]"),
    ({"cells": 2.5}, r"cells = 2.5 is not an integer in \[1, 14\]"),
    ({"cells": 20}, r"cells = 20 is not an integer in \[1, 14\]"),
    ({"internal_resistance_ohm": -0.01}, r"internal_resistance_ohm = -0.01 is not a number in \[0, 1\] ohm"),
    ({"efficiency": 1.5}, r"efficiency = 1.5 is not a number in \[0.05, 1\]"),
    ({"avionics_current_a": "0.5"}, r"avionics_current_a = '0.5' is not a number in \[0, 20\] A"),
    ({"initial_fraction": 1.2}, r"initial_fraction = 1.2 is not a number in \[0, 1\]"),
    ({"ocv_table": ((0.0, 4.2), (1.0, 3.3))}, r"non-decreasing cell voltages"),
    ({"ocv_table": ((0.0, 3.3), (0.9, 4.2))}, r"from state of charge 0.0 to 1.0"),
])
def test_bad_constructor_arguments_name_the_value_and_the_range(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Battery(**kwargs)
