"""The report's 12-state rigid-body model with the corrected kinematics (SEED.md errata 1-2).

State x = [phi, theta, psi, p, q, r, u, v, w, X, Y, Z]: Z-Y-X Euler angles (rad), body rates
omega_body (rad/s), body velocity v_body (m/s, FRD), NED position (m).
Input: total thrust f_t (N, along -z body), torques tau_body (N m), and any other body-frame
force (N) such as gusts. Optionally the report's quadratic drag, eq. (10): -C |v_air| v_air in
body axes, with v_air the body velocity relative to a steady NED wind.

Written with floats and `math` rather than numpy: for 12 states a numpy derivative costs ten
times more, and this function runs four times per integration step.
"""
from __future__ import annotations

import math
from functools import lru_cache

from .params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

STATE_NAMES = ("phi", "theta", "psi", "p", "q", "r", "u", "v", "w", "X", "Y", "Z")
N_STATES = 12


@lru_cache(maxsize=64)
def make_derivative(vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD, drag_coeff: float = 0.0,
                    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """f(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body) -> dx/dt (tuple of 12 floats).

    The vehicle's constants are bound once here so that the returned function does no lookups.
    """
    ixx, iyy, izz = vehicle.inertia_kgm2
    inv_m = 1.0 / vehicle.mass_kg
    g = world.gravity_m_s2
    c_drag = float(drag_coeff)
    wn, we, wd = (float(w) for w in wind_ned_m_s)
    sin, cos, sqrt = math.sin, math.cos, math.sqrt

    def derivative(x, f_t, tau_x, tau_y, tau_z, fx_body=0.0, fy_body=0.0, fz_body=0.0):
        phi, th, psi, p, q, r, u, v, w = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
        sph, cph = sin(phi), cos(phi)
        sth, cth = sin(th), cos(th)
        sps, cps = sin(psi), cos(psi)
        qs_rc = q * sph + r * cph
        # R_ned_body written out (not rotation.euler_to_dcm_rows): this runs 4 times per RK4 step
        r11, r12, r13 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
        r21, r22, r23 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
        r31, r32, r33 = -sth, sph * cth, cph * cth
        if c_drag != 0.0:
            # air-relative body velocity: v_body - R_ned_body^T wind_ned
            ua = u - (r11 * wn + r21 * we + r31 * wd)
            va = v - (r12 * wn + r22 * we + r32 * wd)
            wa = w - (r13 * wn + r23 * we + r33 * wd)
            k = -c_drag * sqrt(ua * ua + va * va + wa * wa)
            fx_body += k * ua
            fy_body += k * va
            fz_body += k * wa
        return (
            p + qs_rc * sth / cth,
            q * cph - r * sph,
            qs_rc / cth,
            (tau_x + (iyy - izz) * q * r) / ixx,
            (tau_y + (izz - ixx) * p * r) / iyy,
            (tau_z + (ixx - iyy) * p * q) / izz,
            r * v - q * w + r31 * g + fx_body * inv_m,
            p * w - r * u + r32 * g + fy_body * inv_m,
            q * u - p * v + r33 * g + (fz_body - f_t) * inv_m,
            r11 * u + r12 * v + r13 * w,
            r21 * u + r22 * v + r23 * w,
            r31 * u + r32 * v + r33 * w,
        )

    return derivative


def rigid_body_derivative(x, f_t: float, tau_x: float, tau_y: float, tau_z: float,
                          fx_body: float = 0.0, fy_body: float = 0.0, fz_body: float = 0.0,
                          vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD) -> tuple:
    """dx/dt (tuple of 12 floats) of the drag-free 12-state model (the seed EKF's model)."""
    return make_derivative(vehicle, world)(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body)

