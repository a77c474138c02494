"""The simulated vehicle: rigid body, motors, quadratic drag and the ground.

One `Plant.step` advances one controller tick with the motor commands and the gust force held
constant over it (the report's zero-order hold); its arithmetic is `sitl.kernels.tick`, compiled.
Inside the tick:

- motors are first-order lags on rotor speed, Omega_dot = (Omega_cmd - Omega) / tau, integrated
  exactly (the command is constant over the tick, so Omega(t) is an exponential);
- the 12-state rigid body (quadmodel.dynamics: corrected Euler kinematics and Euler equations,
  the report's drag -C |v_air| v_air in body axes) is integrated by classical RK4 with
  `substeps` steps per tick, seeing the exact rotor thrust and torques at each stage time.

Ground: NED z = 0 is the ground plane. The vehicle starts landed there and stays put while the
rotors lift less than its weight. Whenever a step ends at z >= 0 the vehicle is on the ground:
z clamped to 0; if the rotors lift less than the weight it settles (velocities and rates zeroed,
roll and pitch levelled, yaw kept), otherwise only its descent is stopped. A touchdown
faster than `HARD_TOUCHDOWN_M_S`, or a tilt beyond 90 degrees, ends the run with a named outcome.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadmodel.dynamics import model_constants
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

from . import kernels

HARD_TOUCHDOWN_M_S = 3.0
# The Z-Y-X Euler angles are singular at 90 deg of pitch (the report's assumption A.1 excludes it);
# past this the state is no longer trustworthy and the run ends.
PITCH_LIMIT_RAD = math.radians(85.0)


class Outcome:
    """Names of the ways a run can end early (None while it goes on)."""

    CRASHED_HARD_TOUCHDOWN = "CRASHED_HARD_TOUCHDOWN"
    CRASHED_FLIPPED = "CRASHED_FLIPPED"
    PITCH_BEYOND_MODEL = "PITCH_BEYOND_MODEL"
    NUMERICAL_FAILURE = "NUMERICAL_FAILURE"


OUTCOMES = {kernels.HARD_TOUCHDOWN: Outcome.CRASHED_HARD_TOUCHDOWN, kernels.FLIPPED: Outcome.CRASHED_FLIPPED,
            kernels.PITCH_BEYOND: Outcome.PITCH_BEYOND_MODEL, kernels.NUMERICAL: Outcome.NUMERICAL_FAILURE}


@dataclass
class PlantState:
    """Mutable truth of the plant. `x` is the 12-state vector of quadmodel.dynamics."""

    x: list  # [phi theta psi p q r u v w X Y Z]
    omega_rotor_rad_s: list  # four rotor speeds, seed numbering
    landed: bool = True


def level_on_ground(yaw_rad: float = 0.0, north_m: float = 0.0, east_m: float = 0.0) -> PlantState:
    """The vehicle at rest on the ground, motors stopped."""
    return PlantState(x=[0.0, 0.0, yaw_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, north_m, east_m, 0.0],
                      omega_rotor_rad_s=[0.0, 0.0, 0.0, 0.0], landed=True)


def hovering(z_ned_m: float, omega_hover_rad_s: float, yaw_rad: float = 0.0) -> PlantState:
    """The vehicle at rest in the air at height z, rotors at a given speed."""
    return PlantState(x=[0.0, 0.0, yaw_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, z_ned_m],
                      omega_rotor_rad_s=[omega_hover_rad_s] * 4, landed=False)


class Plant:
    """Rigid body + motors + drag + ground, advanced one zero-order-hold tick at a time.

    The arithmetic of a tick is `sitl.kernels.tick` (compiled); the state lives in arrays the
    kernel updates in place: `x` (12,), `omega` (4,) and the landed flag and ground contact
    (`landed`, `contact_accel_body_m_s2`, `contact_rate_body_rad_s`). `state` is a PlantState
    copy of them.
    """

    def __init__(self, vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD,
                 tick_s: float = 0.01, substeps: int = 1, drag: bool = True,
                 wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 state: PlantState | None = None) -> None:
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.vehicle = vehicle
        self.world = world
        self.tick_s = tick_s
        self.substeps = substeps
        self.drag_coeff = vehicle.drag_coeff if drag else 0.0
        self.wind_ned_m_s = tuple(float(w) for w in wind_ned_m_s)
        initial = state if state is not None else level_on_ground()
        self.x = np.array(initial.x, dtype=float)
        self.omega = np.array(initial.omega_rotor_rad_s, dtype=float)
        self._contact = np.zeros(kernels.STATE_SIZE)  # landed, contact accel (3), contact rates (3)
        self._contact[kernels.LANDED] = 1.0 if initial.landed else 0.0
        self.outcome: str | None = None
        self.constants = model_constants(vehicle, world, self.drag_coeff, self.wind_ned_m_s)
        h = tick_s / substeps
        tau = vehicle.motor_time_constant_s
        self._weight_n = vehicle.mass_kg * world.gravity_m_s2
        # Fraction of the initial rotor-speed error left at each stage time (0, h/2, h) of each substep.
        self._decay = np.array([[math.exp(-(i * h + c) / tau) for c in (0.0, 0.5 * h, h)] for i in range(substeps)])
        # the tick's scalars: h, tick, weight, hard touchdown speed, pitch limit, decay over the tick
        self._tick_params = np.array([h, tick_s, self._weight_n, HARD_TOUCHDOWN_M_S, PITCH_LIMIT_RAD,
                                      math.exp(-tick_s / tau)])
        self._mix_nominal = np.array(vehicle.mixer, dtype=float)
        self._mix = self._mix_nominal.copy()
        self.rotor_factors = (1.0, 1.0, 1.0, 1.0)
        self._cmd = np.zeros(4)
        self._gust = np.zeros(3)
        self._force = np.zeros(3)

    # --- state ----------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """A copy of the state (lists of floats)."""
        return PlantState(self.x.tolist(), self.omega.tolist(), self.landed)

    @property
    def arrays(self) -> tuple:
        """(x, omega, mix, constants, contact): the arrays the compiled kernels of `sitl.kernels`
        read, for a sensor model that samples the plant in one compiled call (read them only)."""
        return self.x, self.omega, self._mix, self.constants, self._contact

    @property
    def landed(self) -> bool:
        return self._contact[kernels.LANDED] != 0.0

    @property
    def contact_accel_body_m_s2(self) -> tuple[float, float, float]:
        """What the ground did in the last tick, as the IMU of the next sample sees it: the velocity
        change (body, m/s) it applied, spread over the tick. Clamping and levelling are
        instantaneous here, so without this the accelerometer and gyro would never see the
        touchdown, and an inertial filter would go on "descending" through the ground."""
        c = self._contact
        return (float(c[kernels.CONTACT_ACCEL]), float(c[kernels.CONTACT_ACCEL + 1]), float(c[kernels.CONTACT_ACCEL + 2]))

    @property
    def contact_rate_body_rad_s(self) -> tuple[float, float, float]:
        """The levelling rotation of the last tick's touchdown (rad), spread over the tick."""
        c = self._contact
        return (float(c[kernels.CONTACT_RATE]), float(c[kernels.CONTACT_RATE + 1]), float(c[kernels.CONTACT_RATE + 2]))

    def set_rotor_factors(self, factors) -> None:
        """Rotor i gives factors[i] (0..1) of its nominal thrust and drag torque at any speed: a
        damaged propeller or a weak motor; 0 is a failed motor. Applies from the next step."""
        f = tuple(float(v) for v in factors)
        if len(f) != 4 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in f):
            raise ValueError(f"rotor factors must be four numbers in [0, 1], got {factors!r}")
        self.rotor_factors = f
        self._mix = self._mix_nominal * np.array(f)

    # --- the physics ----------------------------------------------------------------------------
    def wrench(self, omega_rotor) -> tuple[float, float, float, float]:
        """(f_t, tau_x, tau_y, tau_z) of four rotor speeds (rad/s)."""
        out = np.empty(4)
        o1, o2, o3, o4 = (float(o) for o in omega_rotor)
        kernels.mix_squares(self._mix, o1 * o1, o2 * o2, o3 * o3, o4 * o4, out)
        return tuple(out.tolist())

    def specific_force_body(self, gust_body=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """What an ideal accelerometer at the centre of mass reads now (m/s^2, body FRD)."""
        g = self._gust
        g[0], g[1], g[2] = gust_body
        kernels.specific_force(self.x, self.omega, g, self._mix, self.constants, self._contact, self._force)
        return tuple(self._force.tolist())

    def step(self, omega_cmd_rad_s, gust_body=(0.0, 0.0, 0.0)) -> str | None:
        """Advance one tick with rotor-speed commands and a body gust force held constant.

        omega_cmd_rad_s: four commanded rotor speeds (rad/s), already limited to [0, Omega_max].
        Returns the outcome if the run ended during this tick, else None.
        """
        if self.outcome is not None:
            return self.outcome
        c, g = self._cmd, self._gust
        c[0], c[1], c[2], c[3] = omega_cmd_rad_s
        g[0], g[1], g[2] = gust_body
        code = kernels.tick(self.x, self.omega, c, g, self._mix, self._decay, self._tick_params, self.constants,
                            self._contact)
        if code:
            self.outcome = OUTCOMES[code]
        return self.outcome
