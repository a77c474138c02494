"""Where the vehicle should be now: the smooth reference the position controller tracks.

Every position mode (GUIDED, AUTO, LOITER, RTL, BRAKE, LAND) asks the navigator for a motion and
samples a `flight.Reference` (NED position, velocity, acceleration, yaw) once per tick. Three
motions, each starting from the reference's own position and velocity at the moment it is
asked for, so a new target never makes the reference jump (only its acceleration may step, as
in the seed's cubic trajectories):

- `go_to`: one cubic Hermite segment from (p0, v0) to (p1, 0) over a duration T, the seed's
  cubic with a non-zero start velocity allowed:

      p(s) = h00 p0 + h10 T v0 + h01 p1,    s = (t - t0) / T,
      h00 = 2s^3 - 3s^2 + 1,  h10 = s^3 - 2s^2 + s,  h01 = -2s^3 + 3s^2.

  With v0 = 0 the peak speed is 1.5 d / T and the peak acceleration 6 d / T^2 (d the distance),
  so T = max(1.5 d_h / v_h, 1.5 |d_z| / v_z, sqrt(6 d / a_max), T_min) keeps the horizontal
  speed under WPNAV_SPEED, the climb or descent rate under WPNAV_SPEED_UP/DN and the
  acceleration under WPNAV_ACCEL. After T the reference holds p1.
- `velocity`: the reference velocity slews to a target velocity at no more than a_max and the
  position integrates it (GUIDED velocity setpoints, LOITER with sticks).
- `descend`: hold a horizontal position and sink at a constant rate, without end (LAND; the land
  detector, not the navigator, decides when the ground is reached).

Plain floats throughout: this runs every 10 ms in the vehicle's lockstep loop. The current
cubic is also kept in one float array, `segment`, from which the position controller's compiled
tick samples it itself (`flight.kernels.hermite_reference`, this module's `_cubic` in the same
operations; `autopilot.pilot`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flight import kernels
from flight.trajectory import Reference

ZERO3 = (0.0, 0.0, 0.0)
FOLLOW_BLEND_MIN_S = 0.2  # a followed target's offset is taken out over at least this long
FOLLOW_ACCEL_S = 1.0  # a followed target's acceleration is extrapolated this long, then its velocity


@dataclass(frozen=True)
class Limits:
    """Speeds (m/s) and acceleration (m/s^2) of the navigator; the vehicle fills them from its
    parameters (WPNAV_SPEED, WPNAV_SPEED_UP, WPNAV_SPEED_DN, WPNAV_ACCEL)."""

    speed_h_m_s: float = 5.0
    speed_up_m_s: float = 2.5
    speed_dn_m_s: float = 1.5
    accel_m_s2: float = 2.5
    min_segment_s: float = 1.0


def segment_duration(p0, p1, limits: Limits) -> float:
    """Duration (s) of a rest-to-rest cubic from p0 to p1 (NED, m) within the limits."""
    dx, dy, dz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    d_h = math.hypot(dx, dy)
    d = math.sqrt(d_h * d_h + dz * dz)
    v_z = limits.speed_up_m_s if dz < 0.0 else limits.speed_dn_m_s
    return max(1.5 * d_h / limits.speed_h_m_s, 1.5 * abs(dz) / v_z, math.sqrt(6.0 * d / limits.accel_m_s2),
               limits.min_segment_s)


class Navigator:
    """The reference generator of the position modes. Times are seconds of sim time."""

    def __init__(self, limits: Limits = Limits()) -> None:
        self.limits = limits
        self._kind = "hold"
        self._ref = Reference(ZERO3, ZERO3, ZERO3, 0.0)
        self._t_last = 0.0
        # the cubic of go_to (and of follow's offset), also in `segment` (`flight.kernels.SEG_*`)
        self.segment = np.zeros(kernels.N_SEGMENT)
        self._yaw_rad = 0.0
        self._set_segment(0.0, 1.0, ZERO3, ZERO3, ZERO3)
        # velocity / descend
        self._v_target = ZERO3
        self._descent_rate = 0.0

    def _set_segment(self, t0: float, T: float, p0, p1, v0T) -> None:
        self._t0, self._T, self._p0, self._p1, self._v0T = t0, T, p0, p1, v0T
        seg, k = self.segment, kernels
        seg[k.SEG_T0], seg[k.SEG_T] = t0, T
        seg[k.SEG_P0:k.SEG_P0 + 3], seg[k.SEG_P1:k.SEG_P1 + 3], seg[k.SEG_V0T:k.SEG_V0T + 3] = p0, p1, v0T

    @property
    def yaw_rad(self) -> float:
        """The yaw every motion's reference holds (rad)."""
        return self._yaw_rad

    @yaw_rad.setter
    def yaw_rad(self, yaw_rad: float) -> None:
        yaw_rad = float(yaw_rad)  # the same float in both places, or neither changed
        self.segment[kernels.SEG_YAW] = yaw_rad
        self._yaw_rad = yaw_rad

    # --- motions -------------------------------------------------------------------------------
    def reset(self, t_s: float, p_ned, v_ned=ZERO3, yaw_rad: float = 0.0) -> None:
        """Start from the vehicle's state (take-off, a mode change, a failsafe hand-over): hold
        where it is, with its velocity brought to rest by a `go_to` of the stopping point."""
        self.yaw_rad = float(yaw_rad)
        self._ref = Reference(tuple(p_ned), tuple(v_ned), ZERO3, self.yaw_rad)
        self._t_last = t_s
        self._kind = "hold"
        self.go_to(t_s, stopping_point(p_ned, v_ned, self.limits.accel_m_s2))

    def go_to(self, t_s: float, p_target_ned, yaw_rad: float | None = None, limits: Limits | None = None) -> float:
        """A cubic from the current reference to p_target_ned, ending at rest. Returns its duration (s)."""
        ref = self.sample(t_s)
        lim = limits or self.limits
        p0, v0 = ref.p_ned, ref.v_ned
        p1 = (float(p_target_ned[0]), float(p_target_ned[1]), float(p_target_ned[2]))
        T = segment_duration(p0, p1, lim)
        # A start velocity lengthens the path: give it the time to be absorbed at a_max.
        v0_norm = math.sqrt(v0[0] ** 2 + v0[1] ** 2 + v0[2] ** 2)
        T = max(T, 2.0 * v0_norm / lim.accel_m_s2)
        if yaw_rad is not None:
            self.yaw_rad = float(yaw_rad)
        self._kind = "go_to"
        self._set_segment(t_s, T, p0, p1, (v0[0] * T, v0[1] * T, v0[2] * T))
        return T

    def velocity(self, t_s: float, v_target_ned, yaw_rad: float | None = None) -> None:
        """Slew the reference velocity to v_target_ned (m/s) at no more than a_max."""
        ref = self.sample(t_s)
        self._ref = ref
        self._t_last = t_s
        if yaw_rad is not None:
            self.yaw_rad = float(yaw_rad)
        self._kind = "velocity"
        self._v_target = (float(v_target_ned[0]), float(v_target_ned[1]), float(v_target_ned[2]))

    def follow(self, t_s: float, p_ned, v_ned, a_ned=ZERO3, yaw_rad: float | None = None) -> float:
        """Follow a moving target: position, velocity and acceleration at t_s, extrapolated at
        constant acceleration until the next one (a ground station streaming a trajectory, as
        ArduCopter's GUIDED position-velocity targets). The target's velocity is held to the
        limits (horizontal speed, climb, descent) and its acceleration to the acceleration limit;
        the offset of the current reference from the target, in position and velocity, is taken
        out by a cubic over a blend time within the limits, so a target that jumps is reached
        smoothly and one that continues the stream (the usual case) changes nothing. Returns the
        blend time (s)."""
        ref = self.sample(t_s)
        lim = self.limits
        p = (float(p_ned[0]), float(p_ned[1]), float(p_ned[2]))
        v = _within_speeds((float(v_ned[0]), float(v_ned[1]), float(v_ned[2])), lim)
        a = (float(a_ned[0]), float(a_ned[1]), float(a_ned[2]))
        a_norm = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        if a_norm > lim.accel_m_s2:
            k = lim.accel_m_s2 / a_norm
            a = (a[0] * k, a[1] * k, a[2] * k)
        ep = tuple(ref.p_ned[i] - p[i] for i in range(3))
        ev = tuple(ref.v_ned[i] - v[i] for i in range(3))
        ev_norm = math.sqrt(ev[0] ** 2 + ev[1] ** 2 + ev[2] ** 2)
        T = max(segment_duration(ep, ZERO3, lim), 2.0 * ev_norm / lim.accel_m_s2, FOLLOW_BLEND_MIN_S)
        if yaw_rad is not None:
            self.yaw_rad = float(yaw_rad)
        self._kind = "follow"
        self._follow = (p, v, a)
        self._set_segment(t_s, T, ep, ZERO3, (ev[0] * T, ev[1] * T, ev[2] * T))
        return T

    def descend(self, t_s: float, rate_m_s: float, p_hold_ne=None) -> None:
        """Sink at rate_m_s over the current horizontal reference (or p_hold_ne, m N/E)."""
        ref = self.sample(t_s)
        if p_hold_ne is not None:
            ref = ref._replace(p_ned=(float(p_hold_ne[0]), float(p_hold_ne[1]), ref.p_ned[2]))
        self._ref = ref._replace(v_ned=(0.0, 0.0, ref.v_ned[2]))
        self._t_last = t_s
        self._kind = "descend"
        self._descent_rate = float(rate_m_s)

    def set_descent_rate(self, rate_m_s: float) -> None:
        """The sink rate of a descent in progress (LAND's stages change it on the way down)."""
        self._descent_rate = float(rate_m_s)

    def set_yaw(self, yaw_rad: float) -> None:
        self.yaw_rad = float(yaw_rad)

    # --- sampling ------------------------------------------------------------------------------
    @property
    def v_target_ned(self) -> tuple:
        """The commanded velocity of a velocity motion (NED, m/s)."""
        return self._v_target

    @property
    def kind(self) -> str:
        return self._kind

    @property
    def target_ned(self) -> tuple[float, float, float]:
        """Where a go_to ends (or the current reference position for the other motions)."""
        if self._kind == "go_to":
            return self._p1
        return self._follow[0] if self._kind == "follow" else self._ref.p_ned

    def arrived(self, t_s: float) -> bool:
        """A go_to's segment is over (the reference is at rest on its target)."""
        return self._kind == "go_to" and t_s >= self._t0 + self._T

    def sample(self, t_s: float) -> Reference:
        kind = self._kind
        if kind == "go_to":
            return self._cubic(t_s)
        if kind == "follow":
            return self._followed(t_s)
        if kind == "hold":
            return self._ref
        dt = t_s - self._t_last
        if dt <= 0.0:
            return self._ref
        self._t_last = t_s
        (px, py, pz), (vx, vy, vz) = self._ref.p_ned, self._ref.v_ned
        if kind == "velocity":
            tx, ty, tz = self._v_target
        else:  # descend
            tx, ty, tz = 0.0, 0.0, self._descent_rate
        ex, ey, ez = tx - vx, ty - vy, tz - vz
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        a_max = self.limits.accel_m_s2
        if e > a_max * dt:  # slew-limited: accelerate at a_max towards the target velocity
            k = a_max / e
            ax, ay, az = ex * k, ey * k, ez * k
        else:
            ax, ay, az = ex / dt, ey / dt, ez / dt
        nvx, nvy, nvz = vx + ax * dt, vy + ay * dt, vz + az * dt
        p = (px + 0.5 * (vx + nvx) * dt, py + 0.5 * (vy + nvy) * dt, pz + 0.5 * (vz + nvz) * dt)
        if kind == "descend":
            p = (px, py, p[2])
            nvx = nvy = ax = ay = 0.0
        self._ref = Reference(p, (nvx, nvy, nvz), (ax, ay, az), self.yaw_rad)
        return self._ref

    def _followed(self, t_s: float) -> Reference:
        """The target extrapolated to t_s (its acceleration for FOLLOW_ACCEL_S at most, then its
        velocity) plus what is left of the blend's offset."""
        (px, py, pz), (vx, vy, vz), (ax, ay, az) = self._follow
        dt = max(0.0, t_s - self._t0)
        da = min(dt, FOLLOW_ACCEL_S)
        h = 0.5 * da * da + da * (dt - da)  # the acceleration's share of the displacement
        if dt > FOLLOW_ACCEL_S:
            ax_now = ay_now = az_now = 0.0
        else:
            ax_now, ay_now, az_now = ax, ay, az
        off = self._cubic(t_s)
        p = (px + vx * dt + ax * h + off.p_ned[0], py + vy * dt + ay * h + off.p_ned[1],
             pz + vz * dt + az * h + off.p_ned[2])
        v = (vx + ax * da + off.v_ned[0], vy + ay * da + off.v_ned[1], vz + az * da + off.v_ned[2])
        a = (ax_now + off.a_ned[0], ay_now + off.a_ned[1], az_now + off.a_ned[2])
        return Reference(p, v, a, self.yaw_rad)

    def _cubic(self, t_s: float) -> Reference:
        T = self._T
        s = (t_s - self._t0) / T
        p0, p1, v0T = self._p0, self._p1, self._v0T
        if s >= 1.0:
            return Reference(p1, ZERO3, ZERO3, self.yaw_rad)
        if s < 0.0:
            s = 0.0
        s2 = s * s
        s3 = s2 * s
        h00, h10, h01 = 2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, -2.0 * s3 + 3.0 * s2
        d00, d10, d01 = (6.0 * s2 - 6.0 * s) / T, (3.0 * s2 - 4.0 * s + 1.0) / T, (6.0 * s - 6.0 * s2) / T
        T2 = T * T
        a00, a10, a01 = (12.0 * s - 6.0) / T2, (6.0 * s - 4.0) / T2, (6.0 - 12.0 * s) / T2
        (p0x, p0y, p0z), (p1x, p1y, p1z), (vx, vy, vz) = p0, p1, v0T
        p = (h00 * p0x + h10 * vx + h01 * p1x, h00 * p0y + h10 * vy + h01 * p1y, h00 * p0z + h10 * vz + h01 * p1z)
        v = (d00 * p0x + d10 * vx + d01 * p1x, d00 * p0y + d10 * vy + d01 * p1y, d00 * p0z + d10 * vz + d01 * p1z)
        a = (a00 * p0x + a10 * vx + a01 * p1x, a00 * p0y + a10 * vy + a01 * p1y, a00 * p0z + a10 * vz + a01 * p1z)
        return Reference(p, v, a, self.yaw_rad)


def _within_speeds(v_ned, lim: Limits) -> tuple[float, float, float]:
    """v_ned with its horizontal speed at most lim.speed_h_m_s and its climb and descent within
    lim.speed_up_m_s and lim.speed_dn_m_s."""
    vn, ve, vd = v_ned
    h = math.hypot(vn, ve)
    if h > lim.speed_h_m_s:
        vn, ve = vn * lim.speed_h_m_s / h, ve * lim.speed_h_m_s / h
    return vn, ve, min(max(vd, -lim.speed_up_m_s), lim.speed_dn_m_s)


def stopping_point(p_ned, v_ned, accel_m_s2: float) -> tuple[float, float, float]:
    """Where a vehicle at p_ned moving at v_ned comes to rest braking at accel_m_s2 (m)."""
    vx, vy, vz = v_ned
    v = math.sqrt(vx * vx + vy * vy + vz * vz)
    if v < 1e-9:
        return (float(p_ned[0]), float(p_ned[1]), float(p_ned[2]))
    d = 0.5 * v / accel_m_s2  # v^2 / (2 a), per unit of velocity
    return (p_ned[0] + vx * d, p_ned[1] + vy * d, p_ned[2] + vz * d)
