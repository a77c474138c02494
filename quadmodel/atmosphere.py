"""The report's barometric formula, eq. (11), and its inverse. Pressure in Pa, NED Z in m.

The formula's temperature reaches zero T_b / L_b = 43 km above the base; above that the pressure
is taken as zero (a diverged filter may ask), never a complex number.
"""
from __future__ import annotations


from .params import SEED_WORLD, World


def _exponent(world: World) -> float:
    b = world.baro
    return world.gravity_m_s2 * b.molar_mass_kg_mol / (b.gas_constant_j_molk * b.lapse_rate_k_m)


def _base(z_ned_m: float, world: World) -> float:
    """T / T_b at height z, floored at 0 (the top of the model atmosphere)."""
    b = world.baro
    return max(0.0, (b.t_base_k - (-z_ned_m + b.h_base_m) * b.lapse_rate_k_m) / b.t_base_k)


def pressure_pa(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """Static pressure (Pa) at NED height z (m, down positive): P_b ((T_b - (-z + h_b) L_b) / T_b)^(gM/(R L_b))."""
    return world.baro.p_base_pa * _base(z_ned_m, world) ** _exponent(world)


def z_ned_from_pressure(pressure_pa_: float, world: World = SEED_WORLD) -> float:
    """Inverse of `pressure_pa`: NED z (m) at which the formula gives this pressure (> 0 Pa)."""
    b = world.baro
    if not pressure_pa_ > 0.0:
        raise ValueError(f"pressure must be > 0 Pa, got {pressure_pa_}")
    ratio = (pressure_pa_ / b.p_base_pa) ** (1.0 / _exponent(world))
    # the formula's height above the base level is (-z + h_b)
    height_above_base_m = b.t_base_k * (1.0 - ratio) / b.lapse_rate_k_m
    return b.h_base_m - height_above_base_m


def dpressure_dz(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """d pressure / d z_ned (Pa/m): positive, pressure rises as the vehicle goes down."""
    b = world.baro
    n = _exponent(world)
    return b.p_base_pa * n * _base(z_ned_m, world) ** (n - 1.0) * b.lapse_rate_k_m / b.t_base_k


def temperature_k(z_ned_m: float, world: World = SEED_WORLD) -> float:
    """Air temperature of the same model: T_b - L_b * height."""
    b = world.baro
    return b.t_base_k - (-z_ned_m + b.h_base_m) * b.lapse_rate_k_m

