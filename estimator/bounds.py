"""The ideal filter's covariance along a run: the bound a real filter's RMSE is compared with.

Per NED axis, the ideal filter knows the attitude perfectly and has no biases: it integrates the
accelerometer (white noise sigma_a per sample at the IMU rate: the only process noise) as a
double integrator and fuses GNSS position and velocity (and barometric height on the vertical
axis) at their rates. The model is linear and Gaussian, so the Kalman covariance is the posterior Cramer-Rao
bound; the accelerometer noise is isotropic, so the bound does not depend on the trajectory,
only on the sample times and on the prior.
"""
from __future__ import annotations

import math

import numpy as np


def axis_bound(duration_s: float, imu_rate_hz: float, accel_sigma_m_s2: float, aiding: list,
               p0_var_m2: float = 25.0, v0_var_m2_s2: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, position variance m^2) of one axis at every IMU tick.

    aiding: [(rate_hz, sigma, kind), ...] measurements of that axis: kind "p" for position (m:
    GNSS, baro height), "v" for velocity (m/s: GNSS).
    """
    dt = 1.0 / imu_rate_hz
    n = int(round(duration_s * imu_rate_hz))
    f = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([0.5 * dt * dt, dt])
    q = np.outer(g, g) * accel_sigma_m_s2 ** 2
    every = [(int(round(imu_rate_hz / rate)), sigma * sigma, 0 if kind == "p" else 1) for rate, sigma, kind in aiding]
    p = np.diag([p0_var_m2, v0_var_m2_s2])
    out = np.empty(n)
    for k in range(n):
        if k:
            p = f @ p @ f.T + q
        for period, r, i in every:
            if k % period == 0:
                s = p[i, i] + r
                k_gain = p[:, i] / s
                p = p - np.outer(k_gain, p[i, :])
        out[k] = p[0, 0]
    return np.arange(n) * dt, out


def ideal_bound(duration_s: float, imu_rate_hz: float = 100.0, accel_sigma_m_s2: float = 0.0147,
                gnss_rate_hz: float = 10.0, gnss_h_sigma_m: float = 2.0, gnss_v_sigma_m: float = 3.0,
                gnss_vel_sigma_m_s: float | None = None, baro_rate_hz: float = 10.0,
                baro_height_sigma_m: float = 0.51, t_from_s: float = 0.0) -> dict:
    """RMS of the ideal filter's position error from t_from_s on: horizontal, vertical, 3D, and the
    seed score it implies (sum over axes of E|e| = sigma sqrt(2/pi)).

    gnss_vel_sigma_m_s: None for the bound SEED.md states (position aiding only); a figure to
    include GNSS horizontal velocity (GPS_RAW_INT carries no vertical velocity).
    """
    h_aid = [(gnss_rate_hz, gnss_h_sigma_m, "p")]
    if gnss_vel_sigma_m_s is not None:
        h_aid.append((gnss_rate_hz, gnss_vel_sigma_m_s, "v"))
    _, var_h = axis_bound(duration_s, imu_rate_hz, accel_sigma_m_s2, h_aid)
    t, var_v = axis_bound(duration_s, imu_rate_hz, accel_sigma_m_s2,
                          [(gnss_rate_hz, gnss_v_sigma_m, "p"), (baro_rate_hz, baro_height_sigma_m, "p")])
    keep = t >= t_from_s
    vh, vv = var_h[keep], var_v[keep]
    mean_abs = math.sqrt(2.0 / math.pi)
    return {
        "horizontal_rms_m": float(math.sqrt(np.mean(2.0 * vh))),
        "vertical_rms_m": float(math.sqrt(np.mean(vv))),
        "position_rms_m": float(math.sqrt(np.mean(2.0 * vh + vv))),
        "seed_score_m": float(mean_abs * (2.0 * np.mean(np.sqrt(vh)) + np.mean(np.sqrt(vv)))),
        "horizontal_axis_sigma_m": float(math.sqrt(vh[-1])),
        "vertical_sigma_m": float(math.sqrt(vv[-1])),
    }
