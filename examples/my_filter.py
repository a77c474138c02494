"""A filter of your own, to copy and change: a linear Kalman filter on GNSS and the barometer with
an IMU-driven prediction, in plain numpy.

    quadsitl fly box --estimator examples/my_filter.py:MyFilter --report out/
    quadsitl replay flight.tlog --estimator examples/my_filter.py:MyFilter
    quadsitl sweep box --estimator examples/my_filter.py:MyFilter --set MYF_GPS_NOISE=1,2,4 --seeds 3

State x = [p_ned (3) m, v_ned (3) m/s]. The attitude comes from a complementary filter of the IMU
(the one the seed filter uses as its attitude "sensor"), so this filter only has to rotate the
specific force to NED and integrate it:

    predict  a = R(attitude) f_body + g_ned;  p += v dt + a dt^2 / 2;  v += a dt
             P = F P F^T + Q,  Q from white acceleration of accel_noise_m_s2
    update   GNSS position and horizontal velocity, baro height; the gate, the records and the
             resets are FilterBase's (estimator/base.py), so the report, the NEES and the
             vehicle's EKF failsafe work for it as for the built-in filters.

What a filter must have is in estimator/README.md ("Your own filter"): subclass FilterBase and
implement _imu, _baro, _gnss, _correct, _reset_channel and _snapshot.
"""
from __future__ import annotations

import numpy as np

from estimator import FilterBase
from estimator.attitude_reference import ComplementaryAttitude
from quadmodel import atmosphere
from quadmodel.rotation import euler_to_dcm, euler_to_quat


class MyFilter(FilterBase):
    name = "my_filter"
    uses_control = False  # the commanded wrench is not an input of this filter
    # Parameters of this filter, set as the built-in filters' are: `--set MYF_GPS_NOISE=3` on fly,
    # `--set MYF_GPS_NOISE=1,2,4` on sweep, or a line of a --params file (run). NAME ->
    # (keyword argument, min, max, unit, description); the default is the keyword's.
    PARAMETERS = {
        "MYF_ACC_NOISE": ("accel_noise_m_s2", 0.01, 10.0, "m/s^2", "white acceleration noise of the prediction"),
        "MYF_GPS_NOISE": ("gnss_pos_noise_m", 0.1, 100.0, "m", "GNSS position noise, 1 sigma"),
        "MYF_GPS_VEL_NSE": ("gnss_vel_noise_m_s", 0.01, 10.0, "m/s", "GNSS velocity noise, 1 sigma"),
        "MYF_BARO_NOISE": ("baro_noise_m", 0.01, 10.0, "m", "barometric height noise, 1 sigma"),
    }

    def __init__(self, *, accel_noise_m_s2: float = 0.5, gnss_pos_noise_m: float = 2.0,
                 gnss_vel_noise_m_s: float = 0.2, baro_noise_m: float = 0.5, **options) -> None:
        super().__init__(**options)  # origin, timeouts, the baro's ground calibration
        for name, value in (("accel_noise_m_s2", accel_noise_m_s2), ("gnss_pos_noise_m", gnss_pos_noise_m),
                            ("gnss_vel_noise_m_s", gnss_vel_noise_m_s), ("baro_noise_m", baro_noise_m)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        self.q_accel = accel_noise_m_s2 ** 2
        self.r_pos, self.r_vel, self.r_baro = gnss_pos_noise_m ** 2, gnss_vel_noise_m_s ** 2, baro_noise_m ** 2
        self.x = np.zeros(6)
        self.P = np.diag([100.0, 100.0, 1.0, 1.0, 1.0, 1.0])
        self.attitude = ComplementaryAttitude(self.world.mag_ned_t, self.world.gravity_m_s2)
        self.omega = (0.0, 0.0, 0.0)
        self.g_ned = np.array([0.0, 0.0, self.world.gravity_m_s2])
        self.gnss = self.add_channel("gnss", gate=5.0, reset_after_s=5.0)
        self.baro = self.add_channel("baro", gate=5.0, reset_after_s=5.0)

    # ---- prediction: at every IMU sample ------------------------------------------------------
    def _imu(self, t, gyro, accel, mag) -> None:
        if self.time_us is None:
            self.attitude.reset(accel, mag)
        else:
            dt = (t - self.time_us) * 1e-6
            self.attitude.update(dt, gyro, accel, mag)
            a = euler_to_dcm(*self.attitude.euler()) @ np.asarray(accel) + self.g_ned
            F = np.eye(6)
            F[0:3, 3:6] = dt * np.eye(3)
            self.x = F @ self.x + np.concatenate([0.5 * dt * dt * a, dt * a])
            q = self.q_accel
            Q = np.block([[q * dt ** 3 / 3 * np.eye(3), q * dt ** 2 / 2 * np.eye(3)],
                          [q * dt ** 2 / 2 * np.eye(3), q * dt * np.eye(3)]])
            self.P = F @ self.P @ F.T + Q
        self.time_us = t
        self.omega = self.attitude.rates(gyro)

    # ---- updates: FilterBase gates them and keeps the records ----------------------------------
    def _gnss(self, t, p_ned, v_ned, accuracy) -> None:
        obs = (p_ned[0], p_ned[1], p_ned[2], v_ned[0], v_ned[1])
        innovation = tuple(o - self.x[i] for i, o in enumerate(obs))
        self._fuse(t, np.eye(6)[0:5], ((self.gnss, obs, innovation, (self.r_pos,) * 3 + (self.r_vel,) * 2),))

    def _baro(self, t, pressure_pa) -> None:
        z = atmosphere.z_ned_from_pressure(pressure_pa, self.calibration.world)
        self._fuse(t, np.eye(6)[2:3], ((self.baro, (z,), (z - self.x[2],), (self.r_baro,)),))

    def _correct(self, dx) -> None:
        self.x = self.x + dx

    def _reset_channel(self, name, observation, variance) -> None:
        idx = (0, 1, 2, 3, 4) if name == "gnss" else (2,)
        self.x = self.x.copy()
        self.x[list(idx)] = observation
        self._reset_states(idx, variance)

    # ---- output: what estimate() reports --------------------------------------------------------
    def _snapshot(self):
        phi, theta, psi = self.attitude.euler()
        values = (*self.x.tolist(), phi, theta, psi, *euler_to_quat(phi, theta, psi), *self.omega)
        P = self.P

        def covariances():  # position, velocity, attitude (unknown here: NaN)
            return P[0:3, 0:3], P[3:6, 3:6], np.full((3, 3), np.nan)

        return values, covariances
