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

All per-tick arithmetic is plain floats (about 4 us per call in CPython).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from quadmodel.params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

from .interface import ControlInput
from .trajectory import Reference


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
        self.reset()

    @property
    def rate_int_rad_s2(self) -> tuple[float, float, float]:
        """What the rate integrators add now (body p, q, r; rad/s^2): the learnt torque trim / I."""
        return (self._ip, self._iq, self._ir)

    def set_rate_integrators(self, trim_rad_s2) -> None:
        """Start the rate loop's integrators from another controller's (p, q, r) trim, rad/s^2,
        held to their limits."""
        s = self.settings
        lim_rp, lim_y = s.rate_int_limit_rp_rad_s2, s.rate_int_limit_yaw_rad_s2
        p, q, r = (float(v) for v in trim_rad_s2)
        if not math.isfinite(p + q + r):
            return
        self._ip, self._iq = max(-lim_rp, min(lim_rp, p)), max(-lim_rp, min(lim_rp, q))
        self._ir = max(-lim_y, min(lim_y, r))

    def reset(self) -> None:
        self._int_x = self._int_y = self._int_z = 0.0  # integrals of position error (m s)
        self._ip = self._iq = self._ir = 0.0  # rate integrators: the trim angular accelerations (rad/s^2)
        self.a_cmd_ned = (0.0, 0.0, 0.0)  # last commanded acceleration (m/s^2)
        self.attitude_ref_rad = (0.0, 0.0, 0.0)  # last (phi, theta, psi) reference (rad)

    def control(self, x, ref: Reference) -> ControlInput:
        """x: (12,) state estimate [phi theta psi p q r u v w X Y Z]; ref: NED p, v, a and yaw."""
        s = self.settings
        if hasattr(x, "tolist"):
            x = x.tolist()  # Python floats: math on numpy scalars costs twice as much
        phi, th, psi, p, q, r, u, v, w, X, Y, Z = x
        sph, cph = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        sps, cps = math.sin(psi), math.cos(psi)
        r11, r12, r13 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
        r21, r22, r23 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
        r31, r32, r33 = -sth, sph * cth, cph * cth
        vn = r11 * u + r12 * v + r13 * w
        ve = r21 * u + r22 * v + r23 * w
        vd = r31 * u + r32 * v + r33 * w

        # 1. Position loop with acceleration feed-forward.
        (pxr, pyr, pzr), (vxr, vyr, vzr), (axr, ayr, azr) = ref.p_ned, ref.v_ned, ref.a_ned
        ex, ey, ez = pxr - X, pyr - Y, pzr - Z
        dt, lim = s.sample_time_s, s.int_limit_m_s2
        if s.int_gain_xy > 0.0:
            bound = lim / s.int_gain_xy
            self._int_x = min(max(self._int_x + ex * dt, -bound), bound)
            self._int_y = min(max(self._int_y + ey * dt, -bound), bound)
        if s.int_gain_z > 0.0:
            bound = lim / s.int_gain_z
            self._int_z = min(max(self._int_z + ez * dt, -bound), bound)
        ax = axr + s.pos_gain_xy * ex + s.vel_gain_xy * (vxr - vn) + s.int_gain_xy * self._int_x
        ay = ayr + s.pos_gain_xy * ey + s.vel_gain_xy * (vyr - ve) + s.int_gain_xy * self._int_y
        az = azr + s.pos_gain_z * ez + s.vel_gain_z * (vzr - vd) + s.int_gain_z * self._int_z
        self.a_cmd_ned = (ax, ay, az)

        # 2. Force the rotors must produce (NED), drag feed-forward at the reference velocity.
        m = self._m
        cv = s.drag_coeff * math.sqrt(vxr * vxr + vyr * vyr + vzr * vzr)
        fx = m * ax + cv * vxr
        fy = m * ay + cv * vyr
        fz = min(m * (az - self._g) + cv * vzr, -self._f_min)
        fh = math.hypot(fx, fy)
        fh_max = -fz * self._tan_tilt
        if fh > fh_max:
            fx, fy = fx * fh_max / fh, fy * fh_max / fh

        # 3. Tilt reference from the force direction at the reference yaw; thrust by projection.
        psi_ref = ref.yaw_rad
        cr, sr = math.cos(psi_ref), math.sin(psi_ref)
        fx_h = cr * fx + sr * fy  # force in the reference heading frame
        fy_h = -sr * fx + cr * fy
        fnorm = math.sqrt(fx * fx + fy * fy + fz * fz)
        phi_ref = math.asin(fy_h / fnorm)
        th_ref = math.atan2(-fx_h, -fz)
        self.attitude_ref_rad = (phi_ref, th_ref, psi_ref)
        f_t = max(-(fx * r13 + fy * r23 + fz * r33), 0.0)

        # 4. Attitude: Euler-rate commands -> body-rate commands -> torques.
        return self._attitude(x, phi_ref, th_ref, psi_ref, f_t, 0.0)

    def attitude_control(self, x, phi_ref: float, theta_ref: float, yaw_ref: float, f_t: float,
                         yaw_rate_ff_rad_s: float = 0.0) -> ControlInput:
        """Stage 4 alone, for the manual modes (STABILIZE, ALT_HOLD) and attitude-only landing:
        track (phi_ref, theta_ref, yaw_ref) (rad) with total thrust f_t (N). yaw_rate_ff_rad_s
        is added to the yaw-rate command (a pilot's yaw stick). x as in `control`; only the
        attitude and body rates are read."""
        if hasattr(x, "tolist"):
            x = x.tolist()
        return self._attitude(x, phi_ref, theta_ref, yaw_ref, max(f_t, 0.0), yaw_rate_ff_rad_s)

    def _attitude(self, x, phi_ref: float, th_ref: float, psi_ref: float, f_t: float,
                  yaw_rate_ff: float) -> ControlInput:
        s = self.settings
        phi, th, psi, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
        sph, cph = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        kr, ky = s.attitude_gain_rp, s.attitude_gain_yaw
        phi_dot = kr * (phi_ref - phi)
        th_dot = kr * (th_ref - th)
        psi_dot = ky * ((psi_ref - psi + math.pi) % (2.0 * math.pi) - math.pi) + yaw_rate_ff
        rmax, ymax = s.rate_max_rp_rad_s, s.rate_max_yaw_rad_s
        p_cmd = min(max(phi_dot - sth * psi_dot, -rmax), rmax)
        q_cmd = min(max(cph * th_dot + sph * cth * psi_dot, -rmax), rmax)
        r_cmd = min(max(-sph * th_dot + cph * cth * psi_dot, -ymax), ymax)
        ep, eq, er = p_cmd - p, q_cmd - q, r_cmd - r
        ip, iq, ir = self._ip, self._iq, self._ir  # the integrals of the errors of past ticks
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        krp, kry = s.rate_gain_rp, s.rate_gain_yaw
        tau_x = ixx * (krp * ep + ip) - (iyy - izz) * q * r
        tau_y = iyy * (krp * eq + iq) - (izz - ixx) * p * r
        tau_z = izz * (kry * er + ir) - (ixx - iyy) * p * q
        if f_t > self._f_trim:  # airborne thrust: learn the trim (held on the ground and at idle)
            kip, kiy, lrp, ly = self._rate_int
            ip, iq, ir = ip + kip * ep, iq + kip * eq, ir + kiy * er
            # clamped (anti-windup); comparisons rather than min/max calls: this runs every tick
            self._ip = lrp if ip > lrp else -lrp if ip < -lrp else ip
            self._iq = lrp if iq > lrp else -lrp if iq < -lrp else iq
            self._ir = ly if ir > ly else -ly if ir < -ly else ir
        return ControlInput(f_t, tau_x, tau_y, tau_z)
