"""The seed's vehicle and world, in SI units (../shared/SEED.md, repository `init_drone.m`).

Everything here is a plain frozen dataclass so that a simulator, a filter and a controller can
share one description of the vehicle while each keeps its own copy of the numbers it assumes
(an estimator may deliberately be given a wrong mass, for instance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

STANDARD_GRAVITY_M_S2 = 9.80665  # for figures in g and mG (datasheets, MAVLink); the seed's world uses 9.82


@dataclass(frozen=True)
class Vehicle:
    """Rigid body, rotors and mixer of the seed quadcopter (X configuration, body FRD).

    Rotor numbering is the seed's (`Functions/act_mat.m`): 1 front-left, 2 front-right,
    3 rear-right, 4 rear-left. Rotors 1 and 3 react with negative yaw torque, 2 and 4 with
    positive (that is what the mixer's d row says; the report's Table 1 and Table 5 disagree).
    """

    mass_kg: float = 0.923
    inertia_kgm2: tuple[float, float, float] = (0.006, 0.006, 0.0011)  # diag(I_xx, I_yy, I_zz)
    arm_m: float = 0.28  # motor to centre of mass
    lift_coeff: float = 2.347795774410792e-06  # b [N s^2]: rotor thrust f_i = b * Omega_i^2
    yaw_coeff: float = 3.387174887404395e-08  # d [N m s^2]: rotor reaction torque d * Omega_i^2
    # Motors (not in the seed, which commands thrust and torque directly): first-order lag on
    # rotor speed. 20 ms is typical of a 5" brushless motor with its ESC; the maximum speed gives
    # thrust/weight = 2.0 (4 b Omega_max^2 = 2 m g with the seed's g = 9.82).
    motor_time_constant_s: float = 0.02
    rotor_speed_max_rad_s: float = 1389.35
    drag_coeff: float = 0.1  # C [N s^2/m^2] of the report's quadratic drag, eq. (10)

    @property
    def mixer(self) -> np.ndarray:
        """M (4x4): [f_t, tau_x, tau_y, tau_z] = M @ [Omega_1^2 .. Omega_4^2] (N, N m)."""
        b, d, k = self.lift_coeff, self.yaw_coeff, self.lift_coeff * self.arm_m / math.sqrt(2.0)
        return np.array([
            [b, b, b, b],
            [k, -k, -k, k],
            [k, k, -k, -k],
            [-d, d, -d, d],
        ])

    @property
    def mixer_rows(self) -> tuple:
        """The mixer as a tuple of four 4-tuples of floats."""
        return tuple(tuple(float(v) for v in row) for row in self.mixer)

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.lift_coeff * self.rotor_speed_max_rad_s ** 2


@dataclass(frozen=True)
class Barometric:
    """Constants of the report's barometric formula, eq. (11) (repository `Classes/WORLD.m`)."""

    t_base_k: float = 273.0  # T_b
    h_base_m: float = 0.0  # h_b
    molar_mass_kg_mol: float = 0.0289644  # M
    gas_constant_j_molk: float = 8.3144598  # R
    lapse_rate_k_m: float = 0.0063  # L_b, temperature falls by this much per metre up
    p_base_pa: float = 101000.0  # P_b = 1010 hPa


@dataclass(frozen=True)
class World:
    """Gravity, geodetic origin of the NED frame, atmosphere and the earth's magnetic field."""

    gravity_m_s2: float = 9.82
    origin_lat_deg: float = 59.2816353
    origin_lon_deg: float = 18.1076279
    origin_alt_m: float = 48.0  # WGS84; the geoid separation is taken as zero
    baro: Barometric = field(default_factory=Barometric)
    # Earth field at the origin in NED (tesla). Approximately WMM2025 at 59.28 N 18.11 E
    # (declination about +6 deg, inclination about 73 deg, 52 uT); the seed gives no figure.
    mag_ned_t: tuple[float, float, float] = (15.1e-6, 1.6e-6, 49.7e-6)


SEED_VEHICLE = Vehicle()
SEED_WORLD = World()


def commanded_wrench(vehicle: Vehicle, commands) -> list:
    """[f_t, tau_x, tau_y, tau_z] (N, N m) that four motor commands in [0, 1] ask for, through
    Omega_cmd = c * Omega_max and the mixer (the motor lag aside): the seed filter's input u."""
    w = vehicle.rotor_speed_max_rad_s
    # plain floats: this runs every tick, and numpy's per-call overhead is most of a 4x4 product
    sq = [(min(1.0, max(0.0, c)) * w) ** 2 if c == c else math.nan for c in commands]
    return [r[0] * sq[0] + r[1] * sq[1] + r[2] * sq[2] + r[3] * sq[3] for r in vehicle.mixer_rows]


def hover_rotor_speed(vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD) -> float:
    """Rotor speed (rad/s) at which four rotors carry the vehicle's weight."""
    return math.sqrt(vehicle.mass_kg * world.gravity_m_s2 / (4.0 * vehicle.lift_coeff))
