"""Trajectory-tracking controller: the improvement the seed report names as the largest left.

Cascade, evaluated once per tick on the state estimate x (no truth needed):

1. Position loop (NED): a_cmd = a_ref + Kp (p_ref - p) + Kd (v_ref - v_ned) + Ki integral(p_ref - p),
   v_ned = R_ned_body v_body from the estimated attitude. The integral's contribution is
   clamped per axis (anti-windup).
2. Rotor force: F_ned = m (a_cmd - g e_z) - f_drag_ned, where f_drag_ned = -C |v_ref| v_ref is
   the report's quadratic drag (eq. 10) at the *reference* velocity (feed-forward: noise-free,
   and equal to the body-frame law -C |v_b| v_b rotated into NED). Vertical first: F_z is
   kept at least `thrust_min_fraction` m g upwards, then the horizontal part is limited to
   the tilt limit.
3. Thrust and tilt reference: the desired body z axis is -F/|F|; with the reference yaw this
   gives (phi_ref, theta_ref) in closed form for Z-Y-X Euler angles. f_t is F projected on
   the current body -z axis (thrust is not wasted while the attitude is still turning).
4. Attitude: Euler-angle errors (yaw wrapped) times `attitude_gain` are Euler-rate commands,
   mapped exactly to body rates (inverse Euler kinematics); body-rate errors times `rate_gain`
   plus their integrals (PI rate loop, as ArduPilot's and PX4's rate controllers) are angular
   accelerations alpha, and tau = I alpha + omega x (I omega) cancels the gyroscopic terms of
   Euler's equations. The integrators learn the torque trim the model does not know: a weak or
   damaged rotor, an offset centre of mass. They are clamped (anti-windup) and hold while the
   thrust is below half the weight (on the ground, at idle). Without them a yaw trim greater
   than I_zz K_r r_max (0.011 N m) cannot be held at all: the yaw loop runs at its rate limit
   and the vehicle turns for good. Rotor 2 at 70 % makes the trim 0.014 N m (flight/README.md).

The per-tick arithmetic is `flight.kernels.tracking` and `.attitude` (compiled, the same
operations as written out here); this class holds the gains, the integrators and the outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

from . import kernels
from .interface import ControlInput
from .trajectory import Reference, reference_into


def _param(default: float, unit: str, lo: float, hi: float, doc: str):
    return field(default=default, metadata={"unit": unit, "min": lo, "max": hi, "doc": doc})


@dataclass(frozen=True)
class TrackingSettings:
    """Gains and limits of `TrackingController`. Every float field carries unit/min/max/doc in
    its dataclass metadata (for a parameter table); out-of-range values are refused."""

    vehicle: Vehicle = SEED_VEHICLE  # the model the controller assumes (mass, inertia)
    world: World = SEED_WORLD  # g
    sample_time_s: float = _param(0.01, "s", 1e-4, 1.0, "controller tick (integrator step)")
    pos_gain_xy: float = _param(2.0, "1/s^2", 0.0, 50.0, "horizontal position gain Kp")
    vel_gain_xy: float = _param(2.8, "1/s", 0.0, 50.0, "horizontal velocity gain Kd")
    int_gain_xy: float = _param(0.3, "1/s^3", 0.0, 10.0, "horizontal position integral gain Ki")
    pos_gain_z: float = _param(3.0, "1/s^2", 0.0, 50.0, "vertical position gain Kp")
    vel_gain_z: float = _param(3.5, "1/s", 0.0, 50.0, "vertical velocity gain Kd")
    int_gain_z: float = _param(0.5, "1/s^3", 0.0, 10.0, "vertical position integral gain Ki")
    int_limit_m_s2: float = _param(1.5, "m/s^2", 0.0, 10.0, "largest acceleration the integrators may add, per axis")
    tilt_max_rad: float = _param(math.radians(35.0), "rad", 0.05, 1.4, "largest commanded tilt")
    thrust_min_fraction: float = _param(0.1, "1", 0.01, 1.0, "least upward rotor force, as a fraction of m g")
    attitude_gain_rp: float = _param(6.0, "1/s", 0.0, 50.0, "roll/pitch angle error -> Euler-rate command")
    attitude_gain_yaw: float = _param(2.5, "1/s", 0.0, 50.0, "yaw angle error -> yaw-rate command")
    rate_gain_rp: float = _param(25.0, "1/s", 0.0, 200.0, "roll/pitch rate error -> angular acceleration")
    rate_gain_yaw: float = _param(10.0, "1/s", 0.0, 200.0, "yaw rate error -> angular acceleration")
    rate_max_rp_rad_s: float = _param(3.0, "rad/s", 0.1, 20.0, "largest commanded roll/pitch rate")
    rate_max_yaw_rad_s: float = _param(1.0, "rad/s", 0.1, 20.0, "largest commanded yaw rate")
    rate_int_gain_rp: float = _param(25.0, "1/s^2", 0.0, 1000.0, "roll/pitch rate error integral -> angular acceleration")
    rate_int_gain_yaw: float = _param(10.0, "1/s^2", 0.0, 1000.0, "yaw rate error integral -> angular acceleration")
    rate_int_limit_rp_rad_s2: float = _param(40.0, "rad/s^2", 0.0, 1000.0,
                                             "largest roll/pitch angular acceleration the rate integrators may add")
    rate_int_limit_yaw_rad_s2: float = _param(25.0, "rad/s^2", 0.0, 1000.0,
                                              "largest yaw angular acceleration the rate integrator may add")
    drag_coeff: float = _param(SEED_VEHICLE.drag_coeff, "N s^2/m^2", 0.0, 10.0,
                               "C of the compensated drag -C|v|v (0 disables the feed-forward)")

    def __post_init__(self) -> None:
        for f in fields(self):
            if "min" not in f.metadata:
                continue
            value = getattr(self, f.name)
            lo, hi = f.metadata["min"], f.metadata["max"]
            if not (isinstance(value, (int, float)) and lo <= value <= hi):
                raise ValueError(f"TrackingSettings.{f.name} = {value!r} is outside [{lo}, {hi}] {f.metadata['unit']}")


class TrackingController:
    """Position/velocity/acceleration tracking with thrust and tilt feed-forward (see module doc)."""

    def __init__(self, settings: TrackingSettings = TrackingSettings()) -> None:
        self.settings = settings
        self.sample_time_s = settings.sample_time_s
        s = settings
        self._m = s.vehicle.mass_kg
        self._g = s.world.gravity_m_s2
        self._ixx, self._iyy, self._izz = s.vehicle.inertia_kgm2
        self._tan_tilt = math.tan(s.tilt_max_rad)
        self._f_min = s.thrust_min_fraction * self._m * self._g
        self._f_trim = 0.5 * self._m * self._g  # the rate integrators hold below this thrust (N)
        self._rate_int = (s.rate_int_gain_rp * s.sample_time_s, s.rate_int_gain_yaw * s.sample_time_s,
                          s.rate_int_limit_rp_rad_s2, s.rate_int_limit_yaw_rad_s2)
        g = np.empty(kernels.N_TRACKING_GAINS)  # the kernels' gains (flight.kernels, by index)
        k = kernels
        for i, v in ((k.DT, s.sample_time_s), (k.INT_LIMIT, s.int_limit_m_s2), (k.KI_XY, s.int_gain_xy),
                     (k.KI_Z, s.int_gain_z), (k.KP_XY, s.pos_gain_xy), (k.KD_XY, s.vel_gain_xy), (k.KP_Z, s.pos_gain_z),
                     (k.KD_Z, s.vel_gain_z), (k.MASS, self._m), (k.GRAVITY, self._g), (k.DRAG, s.drag_coeff),
                     (k.F_MIN, self._f_min), (k.TAN_TILT, self._tan_tilt), (k.K_ATT_RP, s.attitude_gain_rp),
                     (k.K_ATT_YAW, s.attitude_gain_yaw), (k.RATE_MAX_RP, s.rate_max_rp_rad_s),
                     (k.RATE_MAX_YAW, s.rate_max_yaw_rad_s), (k.IXX, self._ixx), (k.IYY, self._iyy), (k.IZZ, self._izz),
                     (k.K_RATE_RP, s.rate_gain_rp), (k.K_RATE_YAW, s.rate_gain_yaw), (k.F_TRIM, self._f_trim),
                     (k.KI_RATE_RP, self._rate_int[0]), (k.KI_RATE_YAW, self._rate_int[1]),
                     (k.RATE_INT_LIMIT_RP, self._rate_int[2]), (k.RATE_INT_LIMIT_YAW, self._rate_int[3])):
            g[i] = v
        self._gains = g
        # integrals of position error x, y, z (m s); rate integrators p, q, r: the trim angular
        # accelerations (rad/s^2)
        self._state = np.zeros(6)
        self._x = np.empty(12)
        self._ref = np.empty(10)
        self._out = np.empty(10)
        self.reset()

    # the integrators, as the kernels keep them
    _int_x = property(lambda self: float(self._state[0]))
    _int_y = property(lambda self: float(self._state[1]))
    _int_z = property(lambda self: float(self._state[2]))

    @property
    def rate_int_rad_s2(self) -> tuple[float, float, float]:
        """What the rate integrators add now (body p, q, r; rad/s^2): the learnt torque trim / I."""
        return tuple(self._state[3:6].tolist())

    def set_rate_integrators(self, trim_rad_s2) -> None:
        """Start the rate loop's integrators from another controller's (p, q, r) trim, rad/s^2,
        held to their limits."""
        s = self.settings
        lim_rp, lim_y = s.rate_int_limit_rp_rad_s2, s.rate_int_limit_yaw_rad_s2
        p, q, r = (float(v) for v in trim_rad_s2)
        if not math.isfinite(p + q + r):
            return
        st = self._state
        st[3], st[4] = max(-lim_rp, min(lim_rp, p)), max(-lim_rp, min(lim_rp, q))
        st[5] = max(-lim_y, min(lim_y, r))

    def reset(self) -> None:
        self._state[:] = 0.0
        self.a_cmd_ned = (0.0, 0.0, 0.0)  # last commanded acceleration (m/s^2)
        self.attitude_ref_rad = (0.0, 0.0, 0.0)  # last (phi, theta, psi) reference (rad)

    def control(self, x, ref: Reference) -> ControlInput:
        """x: (12,) state estimate [phi theta psi p q r u v w X Y Z]; ref: NED p, v, a and yaw.

        1. position loop with acceleration feed-forward; 2. the rotors' NED force with the drag
        at the reference velocity, vertical first, tilt-limited; 3. tilt reference from the
        force direction at the reference yaw, thrust by projection; 4. `attitude_control`'s
        stage (see the module docstring): `flight.kernels.tracking`."""
        xb, rb, out = self._x, self._ref, self._out
        xb[:] = x
        reference_into(ref, rb)
        kernels.tracking(xb, rb, self._gains, self._state, out)
        f_t, tau_x, tau_y, tau_z, ax, ay, az, phi_ref, th_ref, psi_ref = out.tolist()
        self.a_cmd_ned = (ax, ay, az)
        self.attitude_ref_rad = (phi_ref, th_ref, psi_ref)
        return ControlInput(f_t, tau_x, tau_y, tau_z)

    def attitude_control(self, x, phi_ref: float, theta_ref: float, yaw_ref: float, f_t: float,
                         yaw_rate_ff_rad_s: float = 0.0) -> ControlInput:
        """Stage 4 alone, for the manual modes (STABILIZE, ALT_HOLD) and attitude-only landing:
        track (phi_ref, theta_ref, yaw_ref) (rad) with total thrust f_t (N). yaw_rate_ff_rad_s
        is added to the yaw-rate command (a pilot's yaw stick). x as in `control`; only the
        attitude and body rates are read."""
        xb, out = self._x, self._out
        xb[:] = x
        kernels.attitude(xb, float(phi_ref), float(theta_ref), float(yaw_ref), max(f_t, 0.0), float(yaw_rate_ff_rad_s),
                         self._gains, self._state, out)
        return ControlInput(*out[:4].tolist())
