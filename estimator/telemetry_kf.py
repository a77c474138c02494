"""The telemetry-rate filter: a flight's estimate from what a ground station's tlog carries.

A tlog recorded over a telemetry link holds the sensors at 1-15 Hz with gaps of seconds: far too
slow to predict with an IMU (`ins` integrates the gyro and the accelerometer at 100 Hz and
diverges by hundreds of metres on such a log). What the log does carry at that rate is enough
for a filter of another kind, which this is:

- the recording autopilot's ATTITUDE as an attitude measurement, as the seed's filter measures
  the BNO055's fused Euler angles (report section 2), propagated between samples with the body
  rates of ATTITUDE or the gyro (whichever is newer);
- GPS_RAW_INT: position, and the horizontal velocity from ground speed and course;
- SCALED_PRESSURE: height through the barometric formula, with a barometer offset state (the
  baro drifts with temperature and the rotors' downwash; GNSS height pins the offset down);
- the accelerometer where present: its specific force, rotated to NED with the attitude, drives
  the velocity between fixes for `accel_hold_s` after each sample (a single sample at 1 Hz says
  little about the next second, so it is not held longer).

State x = [p_ned (3) m, v_ned (3) m/s, euler (3) rad (Z-Y-X), baro_offset (1) m], a linear
constant-velocity model for position and velocity and the Euler kinematics for the attitude;
the measurement models are all linear (direct observations, the baro's z + offset). The filter
predicts to each sample's time, whatever its sensor: samples must come in time order
(`runtime.replay` sorts them); each `on_*` returns whether the sample was used.

It follows the interface of the other filters (`FilterBase`: on_imu, on_baro, on_gnss, estimate,
innovation records, health) and adds `on_attitude(AttitudeSample)`. It is not a filter to fly on
(the live estimator has the IMU at 100 Hz: use ins); `quadsitl replay` picks it when a log's IMU
is too slow (`runtime.replay`).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quadmodel import atmosphere
from quadmodel.rotation import euler_to_dcm_rows, euler_to_quat, wrap_pi

from .base import FilterBase, SensorBook

N = 10
POS, VEL, ATT, BARO = slice(0, 3), slice(3, 6), slice(6, 9), 9
ATTITUDE_LIMIT_RAD = (math.pi, math.pi / 2, 2 * math.pi)  # |roll|, |pitch|, |yaw| beyond these: a fault
UNKNOWN_VELOCITY_M_S = 5.0
MAX_GAP_S = 60.0  # a longer silence of every sensor is a new flight: the state is started again

DEFAULT_NOISE = {
    "accel_noise_m_s2": 3.0,  # white acceleration the constant-velocity model leaves out (1 sigma)
    "accel_input_noise_m_s2": 1.5,  # of the accelerometer's NED acceleration while held (vibration, attitude)
    "rate_noise_rad_s": 0.15,  # unmodelled body rate between attitude samples
    "baro_offset_rw_m_s": 0.3,  # random walk of the baro offset (m / sqrt(s)): in forward flight the static port sees part of the dynamic pressure, which changes with the airspeed within seconds
    "attitude_noise_rad": 0.02,  # the recording autopilot's attitude, taken as a measurement
    "baro_noise_m": 0.5,
    "gnss_hpos_noise_m": 1.5,  # when the receiver gives no h_acc (GPS_RAW_INT of MAVLink 1 has none)
    "gnss_vpos_noise_m": 3.0,  # when it gives no v_acc
    "gnss_vel_noise_m_s": 0.5,  # when it gives no vel_acc
}
DEFAULT_GATES = {"attitude": 10.0, "gnss_hpos": 10.0, "gnss_vpos": 10.0, "gnss_vel": 10.0, "baro": 10.0}
DEFAULT_RESET_AFTER_S = {"attitude": 2.0, "gnss_hpos": 10.0, "gnss_vpos": 10.0, "gnss_vel": 10.0, "baro": 10.0}


class AttitudeSample(NamedTuple):
    """An attitude estimate taken as a measurement: ATTITUDE's angles and body rates, SI."""

    time_us: int
    euler_rad: tuple  # roll, pitch, yaw (Z-Y-X)
    omega_body_rad_s: tuple  # p, q, r (NaN: not given)


class TelemetryKf(FilterBase):
    """Position, velocity, attitude and the barometer's offset from telemetry-rate samples."""

    name = "telemetry"
    uses_control = False
    state_names = ("N", "E", "D", "vN", "vE", "vD", "phi", "theta", "psi", "baro_offset")

    def __init__(self, *, noise=None, gates=None, reset_after_s=None, accel_input: bool = True,
                 accel_hold_s: float = 1.0, **options) -> None:
        options.setdefault("max_sample_age_s", 1e9)  # samples come sorted; gaps of seconds are normal
        options.setdefault("gnss_timeout_s", 5.0)
        options.setdefault("baro_timeout_s", 5.0)
        options.setdefault("imu_timeout_s", 5.0)
        options.setdefault("baro_calibration", False)  # the offset state takes the site's pressure
        super().__init__(**options)
        unknown = set(noise or {}) - set(DEFAULT_NOISE)
        if unknown:
            raise ValueError(f"noise: unknown name(s) {sorted(unknown)}, expected some of {sorted(DEFAULT_NOISE)}")
        self.noise = dict(DEFAULT_NOISE, **(noise or {}))
        for k, v in self.noise.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"noise {k} must be a finite number > 0, got {v!r}")
        if not (0.0 <= accel_hold_s <= 5.0):
            raise ValueError(f"accel_hold_s must be in [0, 5] s, got {accel_hold_s}")
        self.accel_input = bool(accel_input)
        self.accel_hold_us = int(accel_hold_s * 1e6)
        g = self.channel_options("gates", DEFAULT_GATES, gates)
        ra = self.channel_options("reset_after_s", DEFAULT_RESET_AFTER_S, reset_after_s)
        self._att_ch = self.add_channel("attitude", g["attitude"], ra["attitude"])
        self._hpos_ch = self.add_channel("gnss_hpos", g["gnss_hpos"], ra["gnss_hpos"])
        self._vpos_ch = self.add_channel("gnss_vpos", g["gnss_vpos"], ra["gnss_vpos"])
        self._vel_ch = self.add_channel("gnss_vel", g["gnss_vel"], ra["gnss_vel"])
        self._baro_ch = self.add_channel("baro", g["baro"], ra["baro"])
        self.attitude_book = SensorBook("attitude", 5.0)
        self._books = self._books + (self.attitude_book,)
        self.x = np.zeros(N)
        self.P = np.diag([1e6] * 6 + [10.0] * 3 + [1e4])
        self.t_state: int | None = None  # time of x: the last sample of any sensor
        self.have_position = self.have_attitude = False
        self._omega = (0.0, 0.0, 0.0)  # body rates held between samples, and their time
        self._omega_us: int | None = None
        self._accel_ned: tuple | None = None  # acceleration from the last accelerometer sample, and its time
        self._accel_us = 0
        self._baro_z0: float | None = None  # z of the first pressure, through the world's constants

    # ---- prediction ---------------------------------------------------------------------------
    def _predict_to(self, t: int) -> None:
        """The state at time t (us): constant velocity (plus the held acceleration), Euler kinematics."""
        if self.t_state is None or t <= self.t_state:
            if self.t_state is None:
                self.t_state = t
            return
        dt = (t - self.t_state) * 1e-6
        self.t_state = t
        if dt > MAX_GAP_S:
            self.P = np.diag([1e6] * 6 + [10.0] * 3 + [1e4])
            self.have_position = self.have_attitude = False
            return
        n = self.noise
        x = self.x
        phi, theta = x[6], x[7]
        p, q, r = self._omega if self._omega_us is not None and t - self._omega_us <= 2_000_000 else (0.0, 0.0, 0.0)
        sph, cph, cth = math.sin(phi), math.cos(phi), max(math.cos(theta), 1e-3)
        tth = math.tan(theta)
        x[6] = wrap_pi(phi + dt * (p + (q * sph + r * cph) * tth))
        x[7] = theta + dt * (q * cph - r * sph)
        x[8] = wrap_pi(x[8] + dt * (q * sph + r * cph) / cth)
        accel = None
        if self.accel_input and self._accel_ned is not None and t - self._accel_us <= self.accel_hold_us:
            accel = self._accel_ned
        if accel is not None:
            a = np.asarray(accel)
            x[0:3] += dt * x[3:6] + 0.5 * dt * dt * a
            x[3:6] += dt * a
            qa = n["accel_input_noise_m_s2"] ** 2
        else:
            x[0:3] += dt * x[3:6]
            qa = n["accel_noise_m_s2"] ** 2
        F = np.eye(N)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        Q = np.zeros((N, N))
        for i in range(3):  # white acceleration: the discrete constant-velocity model's Q
            Q[i, i] = qa * dt ** 3 / 3.0
            Q[i, 3 + i] = Q[3 + i, i] = qa * dt ** 2 / 2.0
            Q[3 + i, 3 + i] = qa * dt
            Q[6 + i, 6 + i] = n["rate_noise_rad_s"] ** 2 * dt
        Q[9, 9] = n["baro_offset_rw_m_s"] ** 2 * dt
        self.P = F @ self.P @ F.T + Q
        self.time_us = t

    # ---- inputs -------------------------------------------------------------------------------
    def _imu(self, t, gyro, accel, mag) -> None:
        self._predict_to(t)
        self.time_us = t
        self._omega, self._omega_us = tuple(float(g) for g in gyro), t
        if self.have_attitude:
            r = euler_to_dcm_rows(*self.x[6:9].tolist())
            ax, ay, az = accel
            g = self.world.gravity_m_s2
            self._accel_ned = (r[0] * ax + r[1] * ay + r[2] * az, r[3] * ax + r[4] * ay + r[5] * az,
                               r[6] * ax + r[7] * ay + r[8] * az + g)
            self._accel_us = t

    def on_attitude(self, sample: AttitudeSample) -> bool:
        """Fuse an attitude measurement (the recording autopilot's ATTITUDE)."""
        book = self.attitude_book
        book.received += 1
        try:
            t = int(sample.time_us)
            euler = [float(a) for a in sample.euler_rad]
            omega = [float(w) for w in sample.omega_body_rad_s]
            ok = len(euler) == 3 and all(abs(a) <= lim for a, lim in zip(euler, ATTITUDE_LIMIT_RAD))
        except (TypeError, ValueError, AttributeError, OverflowError):
            return book.drop("malformed")
        if not ok:  # NaN fails the comparison too
            return book.drop("out_of_range")
        if book.last_time_us is not None and t <= book.last_time_us:
            return book.drop("out_of_order")
        book.last_time_us = t
        self._predict_to(t)
        self.time_us = t
        if len(omega) == 3 and all(math.isfinite(w) for w in omega):
            self._omega, self._omega_us = tuple(omega), t
        var = self.noise["attitude_noise_rad"] ** 2
        if not self.have_attitude:
            self._set_states((6, 7, 8), euler, (var,) * 3)
            self.have_attitude = True
            return True
        x = self.x
        innov = (wrap_pi(euler[0] - x[6]), euler[1] - x[7], wrap_pi(euler[2] - x[8]))
        self._fuse(t, ATT, ((self._att_ch, tuple(euler), innov, (var,) * 3),))
        return True

    def _baro(self, t, pressure_pa) -> None:
        self._predict_to(t)
        z = atmosphere.z_ned_from_pressure(pressure_pa, self.world)
        var = self.noise["baro_noise_m"] ** 2
        if not self.have_position:
            self._baro_z0 = z  # held until the first fix says where z is
            return
        x = self.x
        if self.P[9, 9] >= 1e4:  # the offset still unknown: the first pressure after the first fix
            self._set_states((9,), (z - x[2],), (self.P[2, 2] + var,))
            return
        H = np.zeros((1, N))
        H[0, 2] = H[0, 9] = 1.0
        self._fuse(t, H, ((self._baro_ch, (z,), (z - x[2] - x[9],), (var,)),))

    def on_gnss(self, sample) -> bool:
        self._start_clock(sample)
        return super().on_gnss(sample)

    def on_baro(self, sample) -> bool:
        self._start_clock(sample)
        return super().on_baro(sample)

    def _start_clock(self, sample) -> None:
        """The first sample of any sensor starts the state's clock (FilterBase fuses GNSS and
        baro only once there is one; the other filters start it at their first IMU sample)."""
        if self.time_us is None:
            try:
                self.time_us = self.t_state = int(sample.time_us)
            except (TypeError, ValueError, AttributeError, OverflowError):
                pass  # a malformed sample: FilterBase drops and counts it

    def _gnss(self, t, p_ned, v_ned, accuracy) -> None:
        self._predict_to(t)
        self.time_us = t
        n = self.noise
        eph, epv, sacc = accuracy
        sh = eph if math.isfinite(eph) and eph > 0.0 else n["gnss_hpos_noise_m"]
        sv = epv if math.isfinite(epv) and epv > 0.0 else n["gnss_vpos_noise_m"]
        svel = sacc if math.isfinite(sacc) and sacc > 0.0 else n["gnss_vel_noise_m_s"]
        axes = [i for i in range(3) if v_ned[i] == v_ned[i]]
        if not self.have_position:
            self._set_states((0, 1, 2), p_ned, (sh * sh, sh * sh, sv * sv))
            self._set_states(tuple(3 + i for i in axes), [v_ned[i] for i in axes], (svel * svel,) * len(axes))
            # a component the receiver does not give (GPS_RAW_INT has no vertical velocity): a
            # multicopter's climb rate, not knowledge
            unknown = tuple(3 + i for i in range(3) if i not in axes)
            self._set_states(unknown, [0.0] * len(unknown), (UNKNOWN_VELOCITY_M_S ** 2,) * len(unknown))
            self.have_position = True
            if self._baro_z0 is not None:
                self._set_states((9,), (self._baro_z0 - p_ned[2],), (sv * sv + n["baro_noise_m"] ** 2,))
                self._baro_z0 = None
            return
        x = self.x
        parts, rows = [], []
        if axes:
            parts.append((self._vel_ch, tuple(v_ned[i] for i in axes), tuple(v_ned[i] - x[3 + i] for i in axes),
                          (svel * svel,) * len(axes)))
            rows += [3 + i for i in axes]
        parts.append((self._hpos_ch, tuple(p_ned[0:2]), (p_ned[0] - x[0], p_ned[1] - x[1]), (sh * sh,) * 2))
        parts.append((self._vpos_ch, (p_ned[2],), (p_ned[2] - x[2],), (sv * sv,)))
        rows += [0, 1, 2]
        self._fuse(t, np.eye(N)[rows], parts)

    # ---- corrections --------------------------------------------------------------------------
    def _correct(self, dx) -> None:
        x = self.x
        x += dx
        x[6], x[8] = wrap_pi(x[6]), wrap_pi(x[8])

    def _set_states(self, idx, values, variances) -> None:
        for i, v in zip(idx, values):
            self.x[i] = float(v)
        self._reset_states(idx, variances)

    def _reset_channel(self, name, observation, variance) -> None:
        idx = {"attitude": (6, 7, 8), "gnss_hpos": (0, 1), "gnss_vpos": (2,), "baro": (9,)}.get(name)
        if name == "gnss_vel":
            return  # the velocity follows the position once that is reset
        if name == "baro":
            self._set_states(idx, (observation[0] - self.x[2],), (self.P[2, 2] + variance[0],))
            return
        self._set_states(idx, observation, variance)

    # ---- output -------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        """A position and an attitude: what `runtime.replay` waits for before taking estimates."""
        return self.have_position and self.have_attitude

    def _snapshot(self):
        x = self.x.tolist()
        phi, theta, psi = x[6:9]
        values = (*x[0:6], phi, theta, psi, *euler_to_quat(phi, theta, psi), *self._omega)
        P = self.P

        def covariances():
            return P[POS, POS].copy(), P[VEL, VEL].copy(), P[ATT, ATT].copy()

        return values, covariances
