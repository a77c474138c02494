"""Synthetic truth for the estimator tests: smooth analytic flights and the sensor samples they
produce, with seeded noise. Deterministic for a given seed.

A trajectory gives position, velocity and acceleration (NED) and yaw as functions of time. The
attitude is the one a quadcopter needs to fly it (differential flatness: the body z axis along
-(a - g), thrust only), body rates come from the attitude's time derivative (central differences
of the analytic rotation, h = 1e-5 s: exact to ~1e-10 rad/s), and the IMU reads exactly these
(specific force R^T (a - g) in body FRD, R^T m_ned). Sensor noise as the simulator's defaults:
gyro 0.014 deg/s/rtHz, accel 150 ug/rtHz at 100 Hz, mag 0.3 uT, baro 6 Pa / 0.5 K at 10 Hz,
GNSS 2 m horizontal, 3 m vertical, 0.1 m/s at 10 Hz.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadmodel import atmosphere
from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_VEHICLE, SEED_WORLD
from quadmodel.samples import BaroSample, GnssSample, ImuSample

G = SEED_WORLD.gravity_m_s2
MAG_NED = np.array(SEED_WORLD.mag_ned_t)
IMU_DT_US = 10_000
GYRO_SIGMA = math.radians(0.014) * 10.0  # per 100 Hz sample
ACCEL_SIGMA = 150e-6 * 9.80665 * 10.0


def _smooth_step(tau):
    """s, s', s'' (per unit time) of the septic 35 t^4 - 84 t^5 + 70 t^6 - 20 t^7 on [0, 1], clamped.

    Velocity, acceleration and jerk are zero at both ends, so the body rates (which follow the
    jerk) are continuous across waypoints, as a real vehicle's are.
    """
    tau = np.clip(tau, 0.0, 1.0)
    u = 1.0 - tau
    s = tau ** 4 * (35.0 - 84.0 * tau + 70.0 * tau ** 2 - 20.0 * tau ** 3)
    ds = 140.0 * tau ** 3 * u ** 3
    dds = 420.0 * tau ** 2 * u ** 2 * (1.0 - 2.0 * tau)
    return s, ds, dds


def _fade_in(tt, tau0=3.0):
    """r, r', r'' of (1 - exp(-t / tau0))^3 for t >= 0: starts like t^3, so multiplying a smooth
    signal by it keeps velocity, acceleration and jerk continuous at t = 0."""
    e = np.exp(-tt / tau0)
    u, du, ddu = 1.0 - e, e / tau0, -e / tau0 ** 2
    return u ** 3, 3.0 * u * u * du, 6.0 * u * du * du + 3.0 * u * u * ddu


def waypoint_path(times_s, waypoints_ned):
    """Position function through waypoints at given times, septic segments, rest at each waypoint."""
    times_s = np.asarray(times_s, dtype=float)
    wps = np.asarray(waypoints_ned, dtype=float)

    def pva(t):
        t = np.asarray(t, dtype=float)
        p = np.repeat(wps[:1], len(t), axis=0)
        v = np.zeros((len(t), 3))
        a = np.zeros((len(t), 3))
        for k in range(len(times_s) - 1):
            t0, t1 = times_s[k], times_s[k + 1]
            T = t1 - t0
            d = wps[k + 1] - wps[k]
            s, ds, dds = _smooth_step((t - t0) / T)
            inside = t >= t0
            p[inside] = wps[k] + np.outer(s[inside], d)
            v[inside] = np.outer(ds[inside] / T, d)
            a[inside] = np.outer(dds[inside] / T ** 2, d)
        return p, v, a

    return pva


def hover_path(height_m=10.0, t_rest_s=2.0, t_climb_s=6.0, wobble_m=0.3):
    """At rest on the ground at the origin, a smooth climb to `height_m`, then a hover with a
    small smooth wobble (sinusoids of incommensurate periods, faded in from the hover's start)."""
    climb = waypoint_path([t_rest_s, t_rest_s + t_climb_s], [[0.0, 0.0, 0.0], [0.0, 0.0, -height_m]])
    t_h = t_rest_s + t_climb_s
    w = np.array([[wobble_m, 2 * math.pi / 11.0], [wobble_m, 2 * math.pi / 13.0], [0.3 * wobble_m, 2 * math.pi / 7.0]])

    def pva(t):
        t = np.asarray(t, dtype=float)
        p, v, a = climb(t)
        on = (t > t_h)[:, None]
        tt = np.maximum(t - t_h, 0.0)
        ramp, dramp, ddramp = _fade_in(tt)
        for i in range(3):
            amp, om = w[i]
            s, c = np.sin(om * tt), np.cos(om * tt)
            x = amp * s
            dx = amp * om * c
            ddx = -amp * om * om * s
            p[:, i] += np.where(on[:, 0], ramp * x, 0.0)
            v[:, i] += np.where(on[:, 0], dramp * x + ramp * dx, 0.0)
            a[:, i] += np.where(on[:, 0], ddramp * x + 2 * dramp * dx + ramp * ddx, 0.0)
        return p, v, a

    return pva


def box_path(duration_s=200.0, t_rest_s=2.0, t_climb_s=6.0):
    """The seed's Box (SEED.md), NED: (0,0,-10) -> (0,100,-10) -> (100,100,-10) -> (100,100,-100)
    -> (100,0,-100) -> (0,0,-100) -> (0,0,-10), waypoints evenly spaced over `duration_s`, after a
    rest and a climb to 10 m. Septic segments (the seed's are cubic, whose acceleration jumps at
    the waypoints: a quadcopter cannot tilt in no time), so the peak speed over 200 s is 6.6 m/s
    rather than the seed's 4.5 (292 s gives 4.5)."""
    z_up = [(0, 0, 10), (0, -100, 10), (100, -100, 10), (100, -100, 100), (100, 0, 100), (0, 0, 100), (0, 0, 10)]
    wps = [(0.0, 0.0, 0.0)] + [(x, -y, -u) for x, y, u in z_up]
    t0 = t_rest_s + t_climb_s
    times = [t_rest_s] + list(t0 + np.linspace(0.0, duration_s, len(z_up)))
    return waypoint_path(times, wps)


def constant_yaw(psi=0.0):
    return lambda t: (np.full(len(t), psi), None)


def turning_yaw(psi0=0.0, rate_rad_s=0.1, t_start_s=8.0):
    """Yaw psi0, then turning at a constant rate from t_start_s (faded in)."""

    tau0 = 3.0

    def yaw(t):
        tt = np.maximum(np.asarray(t, dtype=float) - t_start_s, 0.0)
        e = np.exp(-tt / tau0)
        # integral of rate * (1 - e)^3: the yaw rate fades in like the wobble
        turned = tt + 3 * tau0 * (e - 1) - 1.5 * tau0 * (e * e - 1) + tau0 / 3 * (e ** 3 - 1)
        return psi0 + rate_rad_s * turned, None

    return yaw


def wobbling_yaw(amplitude=0.3, period_s=17.0, t_start_s=8.0):
    om = 2 * math.pi / period_s

    def yaw(t):
        tt = np.maximum(np.asarray(t, dtype=float) - t_start_s, 0.0)
        return amplitude * np.sin(om * tt) * _fade_in(tt)[0], None

    return yaw


def _attitude(a_ned, psi):
    """R_ned_body (N, 3, 3) flying acceleration a with yaw psi, and the specific force (N, 3)."""
    f = a_ned - np.array([0.0, 0.0, G])
    zb = -f / np.linalg.norm(f, axis=1, keepdims=True)
    xc = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb, axis=1, keepdims=True)
    xb = np.cross(yb, zb)
    return np.stack([xb, yb, zb], axis=2), f


@dataclass
class Truth:
    t_s: np.ndarray  # (N,)
    p_ned: np.ndarray  # (N, 3)
    v_ned: np.ndarray
    a_ned: np.ndarray
    R: np.ndarray  # (N, 3, 3) R_ned_body
    omega_body: np.ndarray  # (N, 3)
    omega_dot_body: np.ndarray
    f_body: np.ndarray  # specific force, body FRD

    @property
    def euler(self) -> np.ndarray:
        R = self.R
        return np.stack([np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(np.clip(R[:, 2, 0], -1, 1)),
                         np.arctan2(R[:, 1, 0], R[:, 0, 0])], axis=1)

    def quaternion(self, k: int):
        """Scalar-first quaternion of R[k] (Shepperd's method), w >= 0."""
        R = self.R[k]
        tr = R[0, 0] + R[1, 1] + R[2, 2]
        if tr > 0:
            s = 2.0 * math.sqrt(1.0 + tr)
            q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
        else:
            i = int(np.argmax([R[0, 0], R[1, 1], R[2, 2]]))
            j, k2 = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k2, k2])
            v = [0.0, 0.0, 0.0]
            v[i] = 0.25 * s
            v[j] = (R[j, i] + R[i, j]) / s
            v[k2] = (R[k2, i] + R[i, k2]) / s
            w = (R[k2, j] - R[j, k2]) / s
            q = (w, *v)
        if q[0] < 0:
            q = tuple(-c for c in q)
        return q

    def control(self, k: int, vehicle=SEED_VEHICLE):
        """The wrench [f_t, tau_x, tau_y, tau_z] (N, N m) that flies the truth at sample k."""
        inertia = np.array(vehicle.inertia_kgm2)
        w, wd = self.omega_body[k], self.omega_dot_body[k]
        tau = inertia * wd + np.cross(w, inertia * w)
        return (vehicle.mass_kg * float(np.linalg.norm(self.f_body[k])), *tau.tolist())


def make_truth(path, duration_s: float, yaw=constant_yaw(), dt_s: float = 0.01) -> Truth:
    n = int(round(duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    h = 1e-5

    def attitude_at(tt):
        _, _, a = path(tt)
        psi, _ = yaw(tt)
        return _attitude(a, psi)

    p, v, a = path(t)
    R, f_ned = attitude_at(t)
    Rp, _ = attitude_at(t + h)
    Rm, _ = attitude_at(t - h)
    Rdot = (Rp - Rm) / (2 * h)
    W = np.einsum("nji,njk->nik", R, Rdot)  # R^T Rdot = [omega]x
    omega = np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], axis=1) * 0.5
    # omega_dot by differencing omega at +-h2 (only the seed's torque input needs it)
    h2 = 1e-3

    def omega_at(tt):
        Rc, _ = attitude_at(tt)
        R1, _ = attitude_at(tt + h)
        R0, _ = attitude_at(tt - h)
        Wc = np.einsum("nji,njk->nik", Rc, (R1 - R0) / (2 * h))
        return np.stack([Wc[:, 2, 1] - Wc[:, 1, 2], Wc[:, 0, 2] - Wc[:, 2, 0], Wc[:, 1, 0] - Wc[:, 0, 1]], axis=1) * 0.5

    omega_dot = (omega_at(t + h2) - omega_at(t - h2)) / (2 * h2)
    f_body = np.einsum("nji,nj->ni", R, f_ned)
    return Truth(t, p, v, a, R, omega, omega_dot, f_body)


@dataclass
class SensorConfig:
    gyro_sigma: float = GYRO_SIGMA
    accel_sigma: float = ACCEL_SIGMA
    mag_sigma_t: float = 0.3e-6
    gyro_bias: tuple = (0.0, 0.0, 0.0)
    accel_bias: tuple = (0.0, 0.0, 0.0)
    baro_sigma_pa: float = 6.0
    baro_temp_sigma_k: float = 0.5
    baro_offset_pa: float = 0.0
    gnss_h_sigma: float = 2.0
    gnss_v_sigma: float = 3.0
    gnss_vel_sigma: float = 0.1
    baro_every: int = 10
    gnss_every: int = 10


def sensor_stream(truth: Truth, seed: int, config: SensorConfig = SensorConfig(), frame: LocalFrame | None = None):
    """List of (k, ImuSample, BaroSample | None, GnssSample | None) per truth sample k."""
    rng = np.random.default_rng(seed)
    frame = frame or LocalFrame.seed()
    n = len(truth.t_s)
    c = config
    gyro = truth.omega_body + np.array(c.gyro_bias) + c.gyro_sigma * rng.standard_normal((n, 3))
    accel = truth.f_body + np.array(c.accel_bias) + c.accel_sigma * rng.standard_normal((n, 3))
    mag = np.einsum("nji,j->ni", truth.R, MAG_NED) + c.mag_sigma_t * rng.standard_normal((n, 3))
    baro_noise = rng.standard_normal((n, 2))
    gnss_noise = rng.standard_normal((n, 6))
    out = []
    for k in range(n):
        t_us = k * IMU_DT_US
        imu = ImuSample(t_us, tuple(gyro[k].tolist()), tuple(accel[k].tolist()), tuple(mag[k].tolist()), 298.15)
        baro = gnss = None
        z = float(truth.p_ned[k, 2])
        if k % c.baro_every == 0:
            baro = BaroSample(t_us, atmosphere.pressure_pa(z) + c.baro_offset_pa + c.baro_sigma_pa * baro_noise[k, 0],
                              atmosphere.temperature_k(z) + c.baro_temp_sigma_k * baro_noise[k, 1])
        if k % c.gnss_every == 0:
            pn = truth.p_ned[k] + np.array([c.gnss_h_sigma, c.gnss_h_sigma, c.gnss_v_sigma]) * gnss_noise[k, :3]
            lat, lon, alt = frame.to_geodetic(*pn.tolist())
            vel = truth.v_ned[k] + c.gnss_vel_sigma * gnss_noise[k, 3:]
            gnss = GnssSample(t_us, lat, lon, alt, tuple(vel.tolist()), 3, 12, c.gnss_h_sigma, c.gnss_v_sigma,
                              c.gnss_vel_sigma, 1.0, 1.5)
        out.append((k, imu, baro, gnss))
    return out


def run_filter(filt, truth: Truth, stream, control: bool = False, on_step=None, mutate=None):
    """Feed a stream to a filter (IMU first in each tick, then baro, GNSS and, if asked, the
    wrench flying the truth); on_step(k, filt) after each tick. mutate(k, imu, baro, gnss) may
    return changed samples (None drops one) to inject faults."""
    for k, imu, baro, gnss in stream:
        if mutate is not None:
            imu, baro, gnss = mutate(k, imu, baro, gnss)
        if imu is not None:
            filt.on_imu(imu)
        if baro is not None:
            filt.on_baro(baro)
        if gnss is not None:
            filt.on_gnss(gnss)
        if control:  # held over the next interval, as the simulator's zero-order hold
            filt.on_control(k * IMU_DT_US, truth.control(k))
        if on_step is not None:
            on_step(k, filt)
    return filt


def seed_score(est_p: np.ndarray, true_p: np.ndarray) -> float:
    """mean|eX| + mean|eY| + mean|eZ| (SEED.md)."""
    return float(np.abs(est_p - true_p).mean(axis=0).sum())


def shifted(gnss: GnssSample, d_ned, frame: LocalFrame | None = None) -> GnssSample:
    """The same fix moved by d_ned (m) in the local frame."""
    frame = frame or LocalFrame.seed()
    n, e, d = frame.to_ned(gnss.lat_deg, gnss.lon_deg, gnss.alt_m)
    lat, lon, alt = frame.to_geodetic(n + d_ned[0], e + d_ned[1], d + d_ned[2])
    return gnss._replace(lat_deg=lat, lon_deg=lon, alt_m=alt)
