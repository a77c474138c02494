"""Plain-float quaternion and rotation helpers for the filters' hot paths.

Hamilton, scalar-first [w, x, y, z], rotating body -> NED like R_ned_body (quadmodel.rotation's
convention; its numpy versions are used off the hot path). Tuples of floats, not numpy: at 3 and
4 elements a numpy call costs more than the arithmetic. The ones the filters' kernels call are
compiled (quadmodel.jit) and work from Python too.
"""
from __future__ import annotations

import math

from quadmodel.jit import njit
from quadmodel.rotation import wrap_pi


@njit
def quat_mul(a, b) -> tuple[float, float, float, float]:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit
def quat_exp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector (rx, ry, rz) (rad)."""
    angle2 = rx * rx + ry * ry + rz * rz
    if angle2 < 1e-12:
        # Taylor series: exact to rounding below 1e-6 rad.
        s = 0.5 - angle2 / 48.0
        return (1.0 - angle2 / 8.0, s * rx, s * ry, s * rz)
    angle = math.sqrt(angle2)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * rx, s * ry, s * rz)


def quat_log(q) -> tuple[float, float, float]:
    """Rotation vector (rad) of a unit quaternion, angle in [0, pi]."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    vn = math.sqrt(x * x + y * y + z * z)
    if vn < 1e-12:
        k = 2.0 / w
    else:
        k = 2.0 * math.atan2(vn, w) / vn
    return (k * x, k * y, k * z)


@njit
def quat_normalize(q) -> tuple[float, float, float, float]:
    w, x, y, z = q
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n  # keep w >= 0: one of the two equal quaternions, so outputs compare directly
    return (w * n, x * n, y * n, z * n)


def quat_conj(q) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


@njit
def dcm_rows(q) -> tuple[float, float, float, float, float, float, float, float, float]:
    """R_ned_body of a unit quaternion, row-major as 9 floats."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


@njit
def left_jacobian(rx: float, ry: float, rz: float) -> tuple[float, ...]:
    """SO(3) left Jacobian J_l(phi) = I + a [phi]x + b [phi]x^2, row-major 9 floats.

    a = (1 - cos t) / t^2, b = (t - sin t) / t^3 with t = |phi|; series below 0.1 rad
    (truncation < 3e-11). exp(phi + d) = exp(J_l(phi) d) exp(phi) to first order in d.
    """
    t2 = rx * rx + ry * ry + rz * rz
    if t2 < 1e-2:
        a = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        b = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
    else:
        t = math.sqrt(t2)
        a = (1.0 - math.cos(t)) / t2
        b = (t - math.sin(t)) / (t2 * t)
    # [phi]x^2 = phi phi^T - t2 I
    return (1.0 + b * (rx * rx - t2), -a * rz + b * rx * ry, a * ry + b * rx * rz,
            a * rz + b * rx * ry, 1.0 + b * (ry * ry - t2), -a * rx + b * ry * rz,
            -a * ry + b * rx * rz, a * rx + b * ry * rz, 1.0 + b * (rz * rz - t2))


def tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """(phi, theta) (rad) of a vehicle at rest from its specific force (reads [0, 0, -g] level)."""
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


def heading_from_mag(phi: float, theta: float, mx: float, my: float, mz: float, mag_ned) -> float:
    """Yaw psi (rad) from the body magnetic field, tilt-compensated with roll/pitch, using the
    declination of the reference field `mag_ned` (NED)."""
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    # body -> yaw-only frame: R_y(theta) R_x(phi) m_body
    hx = cth * mx + sth * sph * my + sth * cph * mz
    hy = cph * my - sph * mz
    declination = math.atan2(mag_ned[1], mag_ned[0])
    return wrap_pi(declination - math.atan2(hy, hx))


@njit
def mat3_mul(r, j) -> tuple:
    """R @ J for two row-major 3x3 float tuples."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
    j0, j1, j2, j3, j4, j5, j6, j7, j8 = j
    return (r0 * j0 + r1 * j3 + r2 * j6, r0 * j1 + r1 * j4 + r2 * j7, r0 * j2 + r1 * j5 + r2 * j8,
            r3 * j0 + r4 * j3 + r5 * j6, r3 * j1 + r4 * j4 + r5 * j7, r3 * j2 + r4 * j5 + r5 * j8,
            r6 * j0 + r7 * j3 + r8 * j6, r6 * j1 + r7 * j4 + r8 * j7, r6 * j2 + r7 * j5 + r8 * j8)
