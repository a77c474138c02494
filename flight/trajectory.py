"""Reference trajectories: the seed's Hover and Box (repository `Functions/nominal_trajectory.m`)
and cubic segments between arbitrary NED setpoints.

All positions are NED (m), velocities m/s, accelerations m/s^2, times seconds on the
simulation clock. A trajectory is sampled once per controller tick with `sample(t)`, which
returns a `Reference` of plain floats (no numpy: it runs every 10 ms inside the lockstep loop).

Each segment between two waypoints p0 -> p1 of duration T is the cubic with zero velocity at
both ends (s = (t - t0) / T in [0, 1]):

    p(s) = p0 + (p1 - p0) (3 s^2 - 2 s^3)
    v(s) = (p1 - p0) 6 s (1 - s) / T            peak 1.5 |p1 - p0| / T at s = 1/2
    a(s) = (p1 - p0) 6 (1 - 2 s) / T^2          peak 6 |p1 - p0| / T^2 at the ends

Acceleration jumps at the waypoints (the seed's segments are cubic, not quintic); a tracking
controller sees a step in its feed-forward there.

Take-off (not in the seed, whose Box starts at 10 m): `make_scenario` puts the vehicle on the
ground at the origin at t = 0 and prepends one cubic climb to (0, 0, -10) lasting `takeoff_s`
(10 s by default: peak climb rate 1.5 m/s, PX4's default MPC_TKO_SPEED; peak acceleration
0.6 m/s^2). The seed's scenario clock starts when the climb ends, at `Scenario.t_start_s`;
score a run over [t_start_s, t_end_s].
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

HOVER_ALTITUDE_M = 10.0
SEED_DURATION_S = 200.0  # the report's Box flight
TAKEOFF_S = 10.0

# The seed's Box in its z-up frame (x, y, up), SEED.md "Scenarios"; NED is (x, -y, -up).
BOX_WAYPOINTS_XYUP_M = (
    (0.0, 0.0, 10.0),
    (0.0, -100.0, 10.0),
    (100.0, -100.0, 10.0),
    (100.0, -100.0, 100.0),
    (100.0, 0.0, 100.0),
    (0.0, 0.0, 100.0),
    (0.0, 0.0, 10.0),
)


class Reference(NamedTuple):
    """What a controller tracks at one instant (NED, SI)."""

    p_ned: tuple[float, float, float]  # m
    v_ned: tuple[float, float, float]  # m/s
    a_ned: tuple[float, float, float]  # m/s^2
    yaw_rad: float = 0.0


def reference_into(ref: Reference, out) -> None:
    """ref as the kernels take it: out (10,) = p_ned, v_ned, a_ned, yaw."""
    out[0], out[1], out[2] = ref.p_ned
    out[3], out[4], out[5] = ref.v_ned
    out[6], out[7], out[8] = ref.a_ned
    out[9] = ref.yaw_rad


def xyup_to_ned(point_xyup) -> tuple[float, float, float]:
    """(x, y, up) of the seed's z-up frame -> NED (x, -y, -up), metres."""
    x, y, up = point_xyup
    return (float(x), -float(y), -float(up))


class CubicSegments:
    """Piecewise cubic through waypoints with zero velocity at every waypoint.

    waypoints_ned: (N, 3) NED positions (m), N >= 1. times_s: (N,) strictly increasing times (s)
    at which each waypoint is reached. Before times_s[0] the trajectory holds the first
    waypoint, after times_s[-1] the last one, with zero velocity and acceleration. With a
    single waypoint it is a hold (the Hover).
    """

    def __init__(self, waypoints_ned, times_s, yaw_rad: float = 0.0) -> None:
        wp = np.asarray(waypoints_ned, dtype=float)
        ts = np.asarray(times_s, dtype=float).reshape(-1)
        if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 1:
            raise ValueError(f"waypoints_ned must have shape (N, 3) with N >= 1, got {wp.shape}")
        if ts.shape != (wp.shape[0],):
            raise ValueError(f"times_s must have one time per waypoint ({wp.shape[0]}), got {ts.shape}")
        if not np.all(np.isfinite(wp)) or not np.all(np.isfinite(ts)):
            raise ValueError("waypoints_ned and times_s must be finite")
        if np.any(np.diff(ts) <= 0.0):
            raise ValueError(f"times_s must be strictly increasing, got {ts.tolist()}")
        self.waypoints_ned = wp
        self.times_s = ts
        self.yaw_rad = float(yaw_rad)
        # Plain-float copies for the per-tick path.
        self._t = ts.tolist()
        self._p = [tuple(row) for row in wp.tolist()]
        self._hold_first = Reference(self._p[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.yaw_rad)
        self._hold_last = Reference(self._p[-1], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.yaw_rad)

    @classmethod
    def from_speed_limit(
        cls,
        waypoints_ned,
        speed_max_m_s: float,
        t_start_s: float = 0.0,
        accel_max_m_s2: float | None = None,
        min_segment_s: float = 0.5,
        yaw_rad: float = 0.0,
    ) -> "CubicSegments":
        """Segments timed so that no segment's peak speed 1.5 d / T exceeds speed_max_m_s.

        Each duration is T = max(1.5 d / speed_max, sqrt(6 d / accel_max) if given,
        min_segment_s), d the segment length (m). A repeated waypoint becomes a hold of
        min_segment_s. The first waypoint is reached at t_start_s. For GUIDED/AUTO flight
        start from the current position (the vehicle should be at rest: the cubic starts
        with zero velocity).
        """
        if not speed_max_m_s > 0.0:
            raise ValueError(f"speed_max_m_s must be > 0, got {speed_max_m_s}")
        if accel_max_m_s2 is not None and not accel_max_m_s2 > 0.0:
            raise ValueError(f"accel_max_m_s2 must be > 0 or None, got {accel_max_m_s2}")
        if not min_segment_s > 0.0:
            raise ValueError(f"min_segment_s must be > 0, got {min_segment_s}")
        wp = np.asarray(waypoints_ned, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3:
            raise ValueError(f"waypoints_ned must have shape (N, 3), got {wp.shape}")
        lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        durations = np.maximum(1.5 * lengths / speed_max_m_s, min_segment_s)
        if accel_max_m_s2 is not None:
            durations = np.maximum(durations, np.sqrt(6.0 * lengths / accel_max_m_s2))
        times = t_start_s + np.concatenate(([0.0], np.cumsum(durations)))
        return cls(wp, times, yaw_rad=yaw_rad)

    @property
    def t_end_s(self) -> float:
        return self._t[-1]

    def peak_speed_m_s(self) -> float:
        """Largest speed over all segments, 1.5 d / T (m/s)."""
        if len(self._t) < 2:
            return 0.0
        d = np.linalg.norm(np.diff(self.waypoints_ned, axis=0), axis=1)
        return float(np.max(1.5 * d / np.diff(self.times_s)))

    def sample(self, t: float) -> Reference:
        """Position, velocity, acceleration (NED) and yaw at time t (s)."""
        ts = self._t
        if t <= ts[0]:
            return self._hold_first
        if t >= ts[-1]:
            return self._hold_last
        i = bisect.bisect_right(ts, t) - 1  # ts[i] <= t < ts[i + 1]
        t0, t1 = ts[i], ts[i + 1]
        T = t1 - t0
        s = (t - t0) / T
        (x0, y0, z0), (x1, y1, z1) = self._p[i], self._p[i + 1]
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        hp = s * s * (3.0 - 2.0 * s)
        hv = 6.0 * s * (1.0 - s) / T
        ha = 6.0 * (1.0 - 2.0 * s) / (T * T)
        return Reference(
            (x0 + dx * hp, y0 + dy * hp, z0 + dz * hp),
            (dx * hv, dy * hv, dz * hv),
            (dx * ha, dy * ha, dz * ha),
            self.yaw_rad,
        )


def box_waypoints_ned() -> np.ndarray:
    """(7, 3) NED waypoints (m) of the seed's Box."""
    return np.array([xyup_to_ned(p) for p in BOX_WAYPOINTS_XYUP_M])


def box_trajectory(duration_s: float = SEED_DURATION_S, t_start_s: float = 0.0) -> CubicSegments:
    """The seed's Box: 7 waypoints reached at evenly spaced times over duration_s (6 segments)."""
    wp = box_waypoints_ned()
    return CubicSegments(wp, np.linspace(t_start_s, t_start_s + duration_s, len(wp)))


def hover_trajectory() -> CubicSegments:
    """The seed's Hover: hold (0, 0) at 10 m altitude (NED Z = -10) forever."""
    return CubicSegments([(0.0, 0.0, -HOVER_ALTITUDE_M)], [0.0])


SCENARIOS = ("hover", "box")


@dataclass(frozen=True)
class Scenario:
    """A trajectory from the ground and the window [t_start_s, t_end_s] (s) that the seed scores."""

    name: str
    trajectory: CubicSegments
    t_start_s: float
    t_end_s: float
    initial_p_ned: tuple[float, float, float]  # where the vehicle is at t = 0 (m)


def make_scenario(name: str, duration_s: float = SEED_DURATION_S, takeoff_s: float = TAKEOFF_S) -> Scenario:
    """The seed's "hover" or "box", preceded by a take-off from the origin lasting takeoff_s.

    With takeoff_s = 0 the vehicle starts in the air at (0, 0, -10) as in the seed, and the
    scenario starts at t = 0.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {SCENARIOS}")
    if not duration_s > 0.0:
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    if takeoff_s < 0.0:
        raise ValueError(f"takeoff_s must be >= 0, got {takeoff_s}")
    if name == "box":
        wp = box_waypoints_ned()
        times = takeoff_s + np.linspace(0.0, duration_s, len(wp))
    else:
        wp = np.array([(0.0, 0.0, -HOVER_ALTITUDE_M)])
        times = np.array([takeoff_s])
    if takeoff_s > 0.0:
        wp = np.vstack(([0.0, 0.0, 0.0], wp))
        times = np.concatenate(([0.0], times))
    return Scenario(
        name=name,
        trajectory=CubicSegments(wp, times),
        t_start_s=float(takeoff_s),
        t_end_s=float(takeoff_s + duration_s),
        initial_p_ned=tuple(float(c) for c in wp[0]),
    )
