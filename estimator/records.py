"""What a filter reports: per-channel innovation records, per-sensor status, health, the estimate.

All of these are immutable, so an `Estimate` handed to a controller or a logger cannot be changed
behind the filter's back (its arrays are read-only views of private copies).

Sign convention of the whole package: **innovation = observation - predicted observation**.
"""
from __future__ import annotations

from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from quadmodel.rotation import euler_to_dcm


class InnovationRecord(NamedTuple):
    """The last fusion attempt of one aiding channel (PX4 EKF2's `estimator_aid_source`).

    Tuples have one entry per component of the channel (e.g. north, east for `gnss_hpos`), in the
    channel's own units (m, m/s, Pa, rad, rad/s, T).
    """

    time_us: int | None  # sample time of the attempt; None before the first one
    observation: tuple[float, ...]
    observation_variance: tuple[float, ...]
    innovation: tuple[float, ...]  # observation - prediction
    innovation_variance: tuple[float, ...]  # diagonal of S = H P H^T + R
    test_ratio: tuple[float, ...]  # innovation^2 / (gate^2 * S_ii): > 1 fails the gate
    fused: bool  # the sample corrected the state
    rejected: bool  # the sample failed the innovation gate (then not fused)
    fused_count: int
    rejected_count: int
    reset_count: int  # resets of the channel's states after continuous rejection

    @property
    def max_test_ratio(self) -> float:
        return max(self.test_ratio) if self.test_ratio else 0.0


EMPTY_RECORD = InnovationRecord(None, (), (), (), (), (), False, False, 0, 0, 0)


class SensorStatus(NamedTuple):
    """Book-keeping of one input stream (imu, mag, baro, gnss, control)."""

    received: int  # samples handed to the filter
    dropped: int  # samples refused (NaN, out of range, out of order, no fix)
    last_time_us: int | None  # time of the last accepted sample
    timed_out: bool  # no accepted sample for longer than the stream's timeout
    last_drop_reason: str | None


class Health(NamedTuple):
    initialised: bool  # the filter has a state (after its first IMU sample)
    baro_calibrated: bool  # ground calibration of P_b, T_b finished (or not asked for)
    gnss_lost: bool  # no usable GNSS sample for longer than the timeout: no horizontal aiding
    baro_lost: bool
    imu_lost: bool
    numerical_errors: int  # updates skipped because S was not positive or the result not finite


class OutputSummary(NamedTuple):
    """What the estimator node's slower outputs (ODOMETRY, ESTIMATOR_STATUS, GPS_GLOBAL_ORIGIN,
    HEARTBEAT) say of an estimate: `summary_of(estimate)`, or a filter's
    `FilterBase.output_summary()`, which works it out without making the Estimate (its records
    and statuses are most of an estimate's cost, and these messages read three numbers of each).
    Each field is what the Estimate says, to the bit."""

    time_us: int | None
    values: tuple  # `Estimate.values`
    origin: tuple
    health: Health
    last_time_us: dict | None  # stream -> its SensorStatus's last_time_us (None: not asked for)
    channels: tuple | None  # (name, rejected, max_test_ratio, reset_count) of each record, in their order
    covariances: tuple | None  # (position_cov, velocity_cov, attitude_cov)


def summary_of(est, details: bool = True) -> OutputSummary:
    """The OutputSummary of an Estimate; details=False leaves out what its lazy details would have
    to be worked out for (the sensors, records and covariances: None then)."""
    if not details:
        return OutputSummary(est.time_us, est.values, est.origin, est.health, None, None, None)
    return OutputSummary(est.time_us, est.values, est.origin, est.health,
                         {name: s.last_time_us for name, s in est.sensors.items()},
                         tuple((name, r.rejected, r.max_test_ratio, r.reset_count) for name, r in est.records.items()),
                         (est.position_cov, est.velocity_cov, est.attitude_cov))


class _Lazy:
    """An attribute of `Estimate` worked out on first access by `fill(estimate)`, which puts it
    (and the others of its group) into the instance's __dict__, where every later access finds
    it directly. A non-data descriptor, so the refusing __setattr__ is not in the way."""

    def __init__(self, fill, doc: str) -> None:
        self.fill = fill
        self.__doc__ = doc

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        self.fill(obj)
        return obj.__dict__[self.name]


def _fill_vectors(est) -> None:
    flat = np.array(est.values, dtype=float)
    flat.flags.writeable = False  # its slices below are then read-only views
    est.__dict__.update(position_ned=flat[0:3], velocity_ned=flat[3:6], euler=flat[6:9], quaternion=flat[9:13],
                        omega_body=flat[13:16])


def _fill_health(est) -> None:
    est.__dict__.update(health=est._health(), _health=None)


def stacked_covariances(p_cov, v_cov, a_cov, writeable: bool = True) -> tuple:
    """The three 3x3 covariances as float64 views of one private (3, 3, 3) copy (read-only with
    writeable=False), converted as an Estimate converts them."""
    cov = np.empty((3, 3, 3))
    cov[0], cov[1], cov[2] = p_cov, v_cov, a_cov
    cov.flags.writeable = writeable
    return cov[0], cov[1], cov[2]


def _fill_details(est) -> None:
    p_cov, v_cov, a_cov, records, sensors = est._details()
    position_cov, velocity_cov, attitude_cov = stacked_covariances(p_cov, v_cov, a_cov, writeable=False)
    est.__dict__.update(position_cov=position_cov, velocity_cov=velocity_cov, attitude_cov=attitude_cov,
                        records=MappingProxyType(records), sensors=MappingProxyType(sensors),
                        _details=None)  # drop the references to filter state


class Estimate:
    """One snapshot of a filter's output, SI units, NED / body FRD. Immutable.

    Vectors (read-only arrays): `position_ned` (3,) m about `origin` (lat_deg, lon_deg, alt_m);
    `velocity_ned` (3,) m/s; `euler` (3,) rad phi, theta, psi (Z-Y-X); `quaternion` (4,)
    scalar-first [w, x, y, z], body -> NED; `omega_body` (3,) rad/s FRD. `values` is the same 16
    numbers as a tuple of floats in that order (position 0-2, velocity 3-5, euler 6-8,
    quaternion 9-12, omega 13-15). `time_us` of the state, `filter_name`, `health`.

    Covariances (read-only 3x3): `position_cov` (m^2), `velocity_cov` ((m/s)^2) and
    `attitude_cov` of the Euler angles (rad^2), whatever the filter's internal attitude form;
    `records` (channel -> InnovationRecord) and `sensors` (stream -> SensorStatus).

    Everything but `values`, `time_us` and `origin` is computed on first access, from the
    filter's state as it was when the estimate was made (the filters replace and never modify
    the arrays and tuples kept here): a 100 Hz caller that needs the covariances at 10 Hz does
    not pay for them at every tick, and one that packs the floats of `values` makes no array at
    all. estimate() took 7.3 us with the arrays and the health made at every call, 3.8 us now
    (ins, in isolation); `FilterBase.estimate_values` gives `values` alone in 0.9 us.
    """

    def __init__(self, filter_name: str, time_us: int | None, values, origin, health, details) -> None:
        """values: 16 floats (position, velocity, euler, quaternion, omega); health: a function of
        no argument returning the Health; details: a function of no argument returning
        (position_cov, velocity_cov, attitude_cov, records, sensors)."""
        # one update of __dict__ past the refusing __setattr__ (this runs at every tick)
        self.__dict__.update(filter_name=filter_name, time_us=time_us, values=tuple(values), origin=tuple(origin),
                             _health=health, _details=details)

    def __setattr__(self, name, value):
        raise AttributeError(f"Estimate is immutable: cannot set {name!r}")

    def __delattr__(self, name):
        raise AttributeError(f"Estimate is immutable: cannot delete {name!r}")

    position_ned = _Lazy(_fill_vectors, "(3,) m, NED about origin")
    velocity_ned = _Lazy(_fill_vectors, "(3,) m/s, NED")
    euler = _Lazy(_fill_vectors, "(3,) rad: phi, theta, psi (Z-Y-X)")
    quaternion = _Lazy(_fill_vectors, "(4,) scalar-first [w, x, y, z], body -> NED")
    omega_body = _Lazy(_fill_vectors, "(3,) rad/s, body FRD")
    health = _Lazy(_fill_health, "Health")
    position_cov = _Lazy(_fill_details, "(3, 3) m^2")
    velocity_cov = _Lazy(_fill_details, "(3, 3) (m/s)^2")
    attitude_cov = _Lazy(_fill_details, "(3, 3) rad^2 of (phi, theta, psi)")
    records = _Lazy(_fill_details, "channel name -> InnovationRecord")
    sensors = _Lazy(_fill_details, "stream name -> SensorStatus")

    def seed_state(self) -> np.ndarray:
        """The 12-state vector of quadmodel.dynamics [phi theta psi p q r u v w X Y Z] (body
        velocity u v w = R_ned_body^T v_ned), as the controllers in flight/ take it."""
        R = euler_to_dcm(*self.euler)
        return np.concatenate([self.euler, self.omega_body, R.T @ self.velocity_ned, self.position_ned])

    def __repr__(self) -> str:
        return (f"Estimate({self.filter_name}, t={self.time_us} us, p_ned={self.position_ned.round(3).tolist()}, "
                f"v_ned={self.velocity_ned.round(3).tolist()}, euler={self.euler.round(4).tolist()}, {self.health})")
