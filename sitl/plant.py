"""The simulated vehicle: rigid body, motors, quadratic drag and the ground.

One `Plant.step` advances one controller tick with the motor commands and the gust force held
constant over it (the report's zero-order hold). Inside the tick:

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

from quadmodel.dynamics import make_derivative
from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World
from quadmodel.rotation import euler_to_dcm_rows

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
    """Rigid body + motors + drag + ground, advanced one zero-order-hold tick at a time."""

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
        self.state = state if state is not None else level_on_ground()
        self.outcome: str | None = None
        self._deriv = make_derivative(vehicle, world, self.drag_coeff, self.wind_ned_m_s)
        self._weight_n = vehicle.mass_kg * world.gravity_m_s2
        h = tick_s / substeps
        self._h = h
        tau = vehicle.motor_time_constant_s
        # Fraction of the initial rotor-speed error left at each stage time (0, h/2, h) of each substep.
        self._decay = [tuple(math.exp(-(i * h + c) / tau) for c in (0.0, 0.5 * h, h)) for i in range(substeps)]
        self._decay_tick = math.exp(-tick_s / tau)
        self._mix = self._mix_nominal = tuple(tuple(float(v) for v in row) for row in vehicle.mixer)
        self.rotor_factors = (1.0, 1.0, 1.0, 1.0)
        self._k1_cache = None  # (x, gust, dx/dt) left by specific_force_body for the next step
        # What the ground did in the last tick, as the IMU of the next sample sees it: the
        # velocity change (body, m/s) and the levelling rotation (rad) it applied, spread over
        # the tick. Clamping and levelling are instantaneous here, so without this the
        # accelerometer and gyro would never see the touchdown, and an inertial filter would go
        # on "descending" through the ground.
        self.contact_accel_body_m_s2 = (0.0, 0.0, 0.0)
        self.contact_rate_body_rad_s = (0.0, 0.0, 0.0)

    def set_rotor_factors(self, factors) -> None:
        """Rotor i gives factors[i] (0..1) of its nominal thrust and drag torque at any speed: a
        damaged propeller or a weak motor; 0 is a failed motor. Applies from the next step."""
        f = tuple(float(v) for v in factors)
        if len(f) != 4 or not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in f):
            raise ValueError(f"rotor factors must be four numbers in [0, 1], got {factors!r}")
        self.rotor_factors = f
        self._mix = self._mix_nominal if f == (1.0, 1.0, 1.0, 1.0) else \
            tuple(tuple(v * fi for v, fi in zip(row, f)) for row in self._mix_nominal)
        self._k1_cache = None

    def wrench(self, omega_rotor) -> tuple[float, float, float, float]:
        """(f_t, tau_x, tau_y, tau_z) of four rotor speeds (rad/s)."""
        return self._mix_squares([o * o for o in omega_rotor])

    def _mix_squares(self, s) -> tuple[float, float, float, float]:
        s1, s2, s3, s4 = s
        (a1, a2, a3, a4), (b1, b2, b3, b4), (c1, c2, c3, c4), (d1, d2, d3, d4) = self._mix
        return (a1 * s1 + a2 * s2 + a3 * s3 + a4 * s4, b1 * s1 + b2 * s2 + b3 * s3 + b4 * s4,
                c1 * s1 + c2 * s2 + c3 * s3 + c4 * s4, d1 * s1 + d2 * s2 + d3 * s3 + d4 * s4)

    def specific_force_body(self, gust_body=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """What an ideal accelerometer at the centre of mass reads now (m/s^2, body FRD)."""
        x = self.state.x
        g = self.world.gravity_m_s2
        ca = self.contact_accel_body_m_s2
        if self.state.landed:
            # The ground carries the weight: a = 0, so the reading is -g rotated into the body.
            phi, th = x[0], x[1]
            return (g * math.sin(th) + ca[0], -g * math.sin(phi) * math.cos(th) + ca[1],
                    -g * math.cos(phi) * math.cos(th) + ca[2])
        # Specific force = non-gravitational force / m = v_dot_body + omega x v_body - R^T g_ned,
        # taken from the model's own derivative so that drag and gusts are counted exactly once.
        f_t, tx, ty, tz = self.wrench(self.state.omega_rotor_rad_s)
        d = self._deriv(x, f_t, tx, ty, tz, gust_body[0], gust_body[1], gust_body[2])
        # The next step's first RK4 stage sees exactly this state, rotor speed and gust: keep it.
        self._k1_cache = (x, gust_body, d)
        phi, th = x[0], x[1]
        sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
        p, q, r, u, v, w = x[3], x[4], x[5], x[6], x[7], x[8]
        return (d[6] - (r * v - q * w) + sth * g + ca[0],
                d[7] - (p * w - r * u) - sph * cth * g + ca[1],
                d[8] - (q * u - p * v) - cph * cth * g + ca[2])

    def step(self, omega_cmd_rad_s, gust_body=(0.0, 0.0, 0.0)) -> str | None:
        """Advance one tick with rotor-speed commands and a body gust force held constant.

        omega_cmd_rad_s: four commanded rotor speeds (rad/s), already limited to [0, Omega_max].
        Returns the outcome if the run ended during this tick, else None.
        """
        if self.outcome is not None:
            return self.outcome
        st = self.state
        c1, c2, c3, c4 = omega_cmd_rad_s
        o1, o2, o3, o4 = st.omega_rotor_rad_s
        e1, e2, e3, e4 = o1 - c1, o2 - c2, o3 - c3, o4 - c4
        # Omega_i(t)^2 = c_i^2 + 2 c_i e_i d(t) + e_i^2 d(t)^2 with d(t) the decay factor, so the
        # wrench at any stage is a fixed combination of three mixed vectors.
        a0, a1, a2, a3 = self._mix_squares((c1 * c1, c2 * c2, c3 * c3, c4 * c4))
        b0, b1, b2, b3 = self._mix_squares((2.0 * c1 * e1, 2.0 * c2 * e2, 2.0 * c3 * e3, 2.0 * c4 * e4))
        g0, g1, g2, g3 = self._mix_squares((e1 * e1, e2 * e2, e3 * e3, e4 * e4))
        gx, gy, gz = gust_body
        h, h2, h6 = self._h, 0.5 * self._h, self._h / 6.0
        deriv = self._deriv
        x = st.x
        cache, self._k1_cache = self._k1_cache, None
        if self.contact_accel_body_m_s2 != (0.0, 0.0, 0.0) or self.contact_rate_body_rad_s != (0.0, 0.0, 0.0):
            self.contact_accel_body_m_s2 = self.contact_rate_body_rad_s = (0.0, 0.0, 0.0)
        for i, (d0, dm, d1) in enumerate(self._decay):
            dd0, ddm, dd1 = d0 * d0, dm * dm, d1 * d1
            if i == 0:
                # the tick's first stage sees the rotor speeds of now: the same expression as
                # specific_force_body, so that its cached derivative is bitwise the one computed here
                ft0, tx0, ty0, tz0 = self.wrench(st.omega_rotor_rad_s)
            else:
                ft0, tx0, ty0, tz0 = (a0 + b0 * d0 + g0 * dd0, a1 + b1 * d0 + g1 * dd0,
                                      a2 + b2 * d0 + g2 * dd0, a3 + b3 * d0 + g3 * dd0)
            ftm, ft1 = a0 + b0 * dm + g0 * ddm, a0 + b0 * d1 + g0 * dd1
            if st.landed and max(ft0, ftm, ft1) <= self._weight_n:
                continue  # resting on the ground: the ground reaction balances the weight
            txm, tym, tzm = a1 + b1 * dm + g1 * ddm, a2 + b2 * dm + g2 * ddm, a3 + b3 * dm + g3 * ddm
            if i == 0 and cache is not None and cache[0] is x and cache[1] is gust_body:
                k1 = cache[2]
            else:
                k1 = deriv(x, ft0, tx0, ty0, tz0, gx, gy, gz)
            k2 = deriv([a + h2 * b for a, b in zip(x, k1)], ftm, txm, tym, tzm, gx, gy, gz)
            k3 = deriv([a + h2 * b for a, b in zip(x, k2)], ftm, txm, tym, tzm, gx, gy, gz)
            k4 = deriv([a + h * b for a, b in zip(x, k3)], ft1, a1 + b1 * d1 + g1 * dd1, a2 + b2 * d1 + g2 * dd1,
                       a3 + b3 * d1 + g3 * dd1, gx, gy, gz)
            x = [a + h6 * (b1_ + 2.0 * (b2_ + b3_) + b4_) for a, b1_, b2_, b3_, b4_ in zip(x, k1, k2, k3, k4)]
            if x[11] >= 0.0:
                x = self._ground_contact(x, ft1)
                if self.outcome is not None:
                    break
            else:
                st.landed = False
        st.x = x
        dt_ = self._decay_tick
        st.omega_rotor_rad_s = [c1 + e1 * dt_, c2 + e2 * dt_, c3 + e3 * dt_, c4 + e4 * dt_]
        if self.outcome is None:
            if not math.isfinite(sum(x)):  # any NaN or inf poisons the sum
                self.outcome = Outcome.NUMERICAL_FAILURE
            elif math.cos(x[0]) * math.cos(x[1]) < 0.0:  # body z axis points up: tilt beyond 90 deg
                self.outcome = Outcome.CRASHED_FLIPPED
            elif abs(x[1]) > PITCH_LIMIT_RAD:
                self.outcome = Outcome.PITCH_BEYOND_MODEL
        return self.outcome

    def _ground_contact(self, x, thrust_n: float):
        """Apply the ground to a state at or below z = 0; sets `landed` and may end the run.

        While the rotors lift more than the weight (lift-off, a touch-and-go) the ground only
        stops the descent: z is clamped and the downward velocity removed, attitude and rates
        are kept so that the gyro has seen every rotation. Otherwise the vehicle settles on its
        legs: levelled and stopped.
        """
        st = self.state
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_to_dcm_rows(x[0], x[1], x[2])
        u, v, w = x[6], x[7], x[8]
        vz_ned = r31 * u + r32 * v + r33 * w
        if not st.landed and vz_ned > HARD_TOUCHDOWN_M_S:
            self.outcome = Outcome.CRASHED_HARD_TOUCHDOWN
        k = 1.0 / self.tick_s
        if thrust_n > self._weight_n and self.outcome is None:
            st.landed = False
            if vz_ned <= 0.0:
                return x[:11] + [0.0]
            # remove the downward NED velocity: v_body -= R^T (0, 0, vz_ned)
            self._contact(-r31 * vz_ned * k, -r32 * vz_ned * k, -r33 * vz_ned * k)
            return x[:6] + [u - r31 * vz_ned, v - r32 * vz_ned, w - r33 * vz_ned] + x[9:11] + [0.0]
        if not st.landed:
            # Settling: stopped (the accelerometer sees -v_body over the tick) and levelled (the
            # gyro sees the small-angle rates -phi/dt, -theta/dt; touchdowns are near level).
            self._contact(-u * k, -v * k, -w * k, -x[0] * k, -x[1] * k)
        st.landed = True
        return [0.0, 0.0, x[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, x[9], x[10], 0.0]

    def _contact(self, ax: float, ay: float, az: float, p: float = 0.0, q: float = 0.0) -> None:
        a = self.contact_accel_body_m_s2
        self.contact_accel_body_m_s2 = (a[0] + ax, a[1] + ay, a[2] + az)
        r = self.contact_rate_body_rad_s
        self.contact_rate_body_rad_s = (r[0] + p, r[1] + q, r[2])
