"""Attitude conventions used everywhere in quadsitl.

- Euler angles Z-Y-X (yaw psi, pitch theta, roll phi), R_ned_body = R_z(psi) R_y(theta) R_x(phi)
  maps body-FRD vectors into NED.
- Quaternions are Hamilton, **scalar first** [w, x, y, z], and rotate body -> NED like R_ned_body.
"""
from __future__ import annotations

import math

import numpy as np


def euler_to_dcm_rows(phi: float, theta: float, psi: float) -> tuple:
    """R_ned_body as a flat tuple (r11, r12, r13, r21, ..., r33) of floats: for hot paths."""
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    sps, cps = math.sin(psi), math.cos(psi)
    return (cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps,
            cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps,
            -sth, sph * cth, cph * cth)


def euler_to_dcm(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_ned_body (3x3) from roll, pitch, yaw (rad)."""
    return np.array(euler_to_dcm_rows(phi, theta, psi)).reshape(3, 3)


def dcm_to_euler(R_ned_body: np.ndarray) -> tuple[float, float, float]:
    """(phi, theta, psi) in rad from R_ned_body; psi in (-pi, pi]."""
    phi = math.atan2(R_ned_body[2, 1], R_ned_body[2, 2])
    theta = -math.asin(max(-1.0, min(1.0, R_ned_body[2, 0])))
    psi = math.atan2(R_ned_body[1, 0], R_ned_body[0, 0])
    return phi, theta, psi


def euler_to_quat(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """Scalar-first quaternion [w, x, y, z] of the Z-Y-X rotation (body -> NED)."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_dcm(q) -> np.ndarray:
    """R_ned_body from a unit scalar-first quaternion."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_to_euler(q) -> tuple[float, float, float]:
    """(phi, theta, psi) in rad from a unit scalar-first quaternion."""
    w, x, y, z = q
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def quat_step(q, hx: float, hy: float, hz: float) -> tuple[float, float, float, float]:
    """q (scalar first, body -> NED) turned by the body rotation vector 2 h: q * (1 - |h|^2 / 2,
    h), normalised. Second order in |h|; h = omega dt / 2 for an attitude filter's step."""
    qw, qx, qy, qz = q
    dw = 1.0 - 0.5 * (hx * hx + hy * hy + hz * hz)
    w = qw * dw - qx * hx - qy * hy - qz * hz
    x = qw * hx + qx * dw + qy * hz - qz * hy
    y = qw * hy - qx * hz + qy * dw + qz * hx
    z = qw * hz + qx * hy - qy * hx + qz * dw
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * n, x * n, y * n, z * n)
