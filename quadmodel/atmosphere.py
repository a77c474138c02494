"""The report's barometric formula, eq. (11), and its inverse. Pressure in Pa, NED Z in m."""
from __future__ import annotations

import math

from .params import SEED_WORLD, World


def _exponent(world: World) -> float:
    b = world.baro
    return world.gravity_m_s2 * b.molar_mass_kg_mol / (b.gas_constant_j_molk * b.lapse_rate_k_m)


def pressure_pa(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """Static pressure (Pa) at NED height z (m, down positive): P_b ((T_b - (-z + h_b) L_b) / T_b)^(gM/(R L_b))."""
    b = world.baro
    return b.p_base_pa * ((b.t_base_k - (-z_ned_m + b.h_base_m) * b.lapse_rate_k_m) / b.t_base_k) ** _exponent(world)


def z_ned_from_pressure(pressure_pa_: float, world: World = SEED_WORLD) -> float:
    """Inverse of `pressure_pa`: NED z (m) at which the formula gives this pressure."""
    b = world.baro
    ratio = (pressure_pa_ / b.p_base_pa) ** (1.0 / _exponent(world))
    # the formula's height above the base level is (-z + h_b)
    height_above_base_m = b.t_base_k * (1.0 - ratio) / b.lapse_rate_k_m
    return b.h_base_m - height_above_base_m


def dpressure_dz(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """d pressure / d z_ned (Pa/m): positive, pressure rises as the vehicle goes down."""
    b = world.baro
    n = _exponent(world)
    base = (b.t_base_k - (-z_ned_m + b.h_base_m) * b.lapse_rate_k_m) / b.t_base_k
    return b.p_base_pa * n * base ** (n - 1.0) * b.lapse_rate_k_m / b.t_base_k


def temperature_k(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """Air temperature of the same model: T_b - L_b * height."""
    b = world.baro
    return b.t_base_k - (-z_ned_m + b.h_base_m) * b.lapse_rate_k_m

