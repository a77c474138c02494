"""The seed filter's attitude "sensor": a complementary filter of gyro, accelerometer and magnetometer.

The report's BNO055 delivered roll, pitch and yaw computed on-chip; our IMU gives raw gyro,
specific force and magnetic field, so this module plays the chip's part (Mahony et al. 2008,
explicit complementary filter on the quaternion):

- the gyro (minus an estimated bias) is integrated: smooth and precise over seconds, but drifts;
- tilt is corrected towards the direction of the measured specific force, which is "down" only
  when the vehicle is not accelerating. A quadcopter's accelerometer sees thrust plus drag, so in
  accelerated flight this pulls the tilt wrong by about |a|/g (0.06 rad at the Box's 0.55 m/s^2);
  the crossover time 1/kp sets how much of that gets through versus how much gyro drift stays;
- heading is corrected towards the tilt-compensated magnetometer heading (with the reference
  field's declination), about the NED vertical only, so the magnetometer never touches tilt.

Why this rather than tilt from the accelerometer and heading from the magnetometer per sample:
per-sample tilt carries every vibration and acceleration at once and per-sample heading has
0.3 uT / 15 uT = 20 mrad of noise, while the seed fuses this "sensor" at 100 Hz as independent
1-degree noise. The complementary filter's output is smooth and its error slowly varying, which
is closer to what the on-chip fusion of the report delivered.

Defaults: kp = 0.5 1/s (2 s crossover), ki = 0.02 1/s^2 (gyro bias, clamped to 0.1 rad/s).
"""
from __future__ import annotations

import math

import numpy as np

from quadmodel.jit import njit
from quadmodel.rotation import euler_to_quat, quat_step, quat_to_euler, wrap_pi

from .quaternion import heading_from_mag, quat_normalize, tilt_from_accel

# quadmodel.rotation's, compiled for reference_step
quat_step_kernel, quat_to_euler_kernel, wrap_pi_kernel = njit(quat_step), njit(quat_to_euler), njit(wrap_pi)


@njit
def reference_step(q, bias, dt, gyro, accel, mag, use_mag, g, decl, kp, ki, bias_limit):
    """`ComplementaryAttitude.update` (compiled; quadmodel.jit): the attitude q and the gyro bias
    advanced by dt (s) with one IMU sample (mag read when use_mag), and the new attitude's Euler
    angles. Returns (q, bias, euler) as 10 floats."""
    qw, qx, qy, qz = q
    b0, b1, b2 = bias
    # third row of R_ned_body: the NED down axis in body coordinates
    r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
    ex = ey = ez = 0.0
    ax, ay, az = accel
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if 0.5 * g < an < 1.5 * g:
        # measured "up" (the specific force's direction) x predicted "up" (-r2): rotates towards it
        k = -1.0 / an
        ex, ey, ez = k * (ay * r22 - az * r21), k * (az * r20 - ax * r22), k * (ax * r21 - ay * r20)
    if use_mag:
        mx, my, mz = mag
        # heading error about the NED vertical, from the field rotated into NED by the estimate
        hn = (1.0 - 2.0 * (qy * qy + qz * qz)) * mx + 2.0 * (qx * qy - qw * qz) * my + 2.0 * (qx * qz + qw * qy) * mz
        he = 2.0 * (qx * qy + qw * qz) * mx + (1.0 - 2.0 * (qx * qx + qz * qz)) * my + 2.0 * (qy * qz - qw * qx) * mz
        if hn != 0.0 or he != 0.0:
            e_psi = decl - math.atan2(he, hn)
            if not -math.pi <= e_psi < math.pi:
                e_psi = wrap_pi_kernel(e_psi)
            ex += e_psi * r20
            ey += e_psi * r21
            ez += e_psi * r22
    if ki > 0.0:
        kdt = ki * dt
        b0 -= kdt * ex
        b1 -= kdt * ey
        b2 -= kdt * ez
        lim = bias_limit
        if not (-lim <= b0 <= lim and -lim <= b1 <= lim and -lim <= b2 <= lim):
            b0, b1, b2 = min(lim, max(-lim, b0)), min(lim, max(-lim, b1)), min(lim, max(-lim, b2))
    # q <- q * exp(w dt / 2) to second order, then normalised (|w dt| < 0.05 rad here)
    q_new = quat_step_kernel(q, 0.5 * dt * (gyro[0] - b0 + kp * ex), 0.5 * dt * (gyro[1] - b1 + kp * ey),
                             0.5 * dt * (gyro[2] - b2 + kp * ez))
    phi, theta, psi = quat_to_euler_kernel(q_new)
    return (q_new[0], q_new[1], q_new[2], q_new[3], b0, b1, b2, phi, theta, psi)


class ComplementaryAttitude:
    """Attitude q (scalar-first, body -> NED) and gyro bias (rad/s) from IMU samples."""

    def __init__(self, mag_ned, gravity_m_s2: float, kp: float = 0.5, ki: float = 0.02,
                 bias_limit_rad_s: float = 0.1) -> None:
        for name, v in (("attitude_ref_kp", kp), ("attitude_ref_ki", ki), ("bias_limit_rad_s", bias_limit_rad_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        self.mag_ned = tuple(float(m) for m in mag_ned)
        self._g = float(gravity_m_s2)
        self.kp, self.ki, self.bias_limit = float(kp), float(ki), float(bias_limit_rad_s)
        h = math.hypot(self.mag_ned[0], self.mag_ned[1])
        self._decl = math.atan2(self.mag_ned[1], self.mag_ned[0]) if h > 0.0 else 0.0
        self.q = (1.0, 0.0, 0.0, 0.0)
        self._euler = None
        self.bias = [0.0, 0.0, 0.0]
        self.initialised = False

    def reset(self, accel, mag) -> None:
        """Align from one sample: tilt from the specific force (at rest), yaw from the magnetometer."""
        phi, theta = tilt_from_accel(*accel)
        psi = heading_from_mag(phi, theta, *mag, self.mag_ned) if mag is not None else 0.0
        self.q = quat_normalize(euler_to_quat(phi, theta, psi))
        self._euler = None
        self.bias = [0.0, 0.0, 0.0]
        self.initialised = True

    def update(self, dt: float, gyro, accel, mag) -> None:
        """Advance by dt (s) with one IMU sample (mag may be None): `reference_step`."""
        b = self.bias
        qw, qx, qy, qz, b0, b1, b2, phi, theta, psi = reference_step(
            self.q, (b[0], b[1], b[2]), dt, _floats(gyro), _floats(accel),
            (0.0, 0.0, 0.0) if mag is None else _floats(mag), mag is not None, self._g, self._decl, self.kp, self.ki,
            self.bias_limit)
        self.q = (qw, qx, qy, qz)
        self.bias = [b0, b1, b2]
        self._euler = (phi, theta, psi)

    def step_constants(self):
        """reference_step's constants after the sample's (g, declination, kp, ki, bias limit), as
        an array, for a compiled caller that makes the step itself (`keep_step`)."""
        return np.array((self._g, self._decl, self.kp, self.ki, self.bias_limit))

    def keep_step(self, q, bias, euler) -> None:
        """The state after one step a compiled caller made with `reference_step` (what update keeps)."""
        self.q = q
        self.bias = list(bias)
        self._euler = euler

    def euler(self) -> tuple[float, float, float]:
        """(phi, theta, psi) (rad) of the current attitude."""
        if self._euler is None:
            self._euler = quat_to_euler(self.q)
        return self._euler

    def rates(self, gyro) -> tuple[float, float, float]:
        """Bias-corrected body rates (rad/s)."""
        b = self.bias
        return (gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2])


def _floats(v) -> tuple:
    """v as a tuple of 3 floats, the one type reference_step is compiled for (a sample's
    vectors are such tuples already)."""
    return v if type(v) is tuple else tuple(float(c) for c in v)
