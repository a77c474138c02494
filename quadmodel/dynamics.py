"""The report's 12-state rigid-body model with the corrected kinematics (SEED.md errata 1-2).

State x = [phi, theta, psi, p, q, r, u, v, w, X, Y, Z]: Z-Y-X Euler angles (rad), body rates
omega_body (rad/s), body velocity v_body (m/s, FRD), NED position (m).
Input: total thrust f_t (N, along -z body), torques tau_body (N m), and any other body-frame
force (N) such as gusts. Optionally the report's quadratic drag, eq. (10): -C |v_air| v_air in
body axes, with v_air the body velocity relative to a steady NED wind.

The model is written once, as `derivative`: a compiled kernel (numba, quadmodel.jit) over a
constants array, which the simulator's RK4 (sitl.kernels) calls four times per step. Its plain
Python (`derivative.py_func`) is what `make_derivative` returns for everyone else, and what
estimator/derive_seed_jacobian.py evaluates on sympy symbols.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .jit import njit
from .params import SEED_VEHICLE, SEED_WORLD, Vehicle, World

STATE_NAMES = ("phi", "theta", "psi", "p", "q", "r", "u", "v", "w", "X", "Y", "Z")
N_STATES = 12
# The constants array `c` of `derivative`: inertia (kg m^2), 1/m (1/kg), g (m/s^2), the drag
# coefficient C (kg/m) and the steady wind (m/s NED).
IXX, IYY, IZZ, INV_M, GRAVITY, DRAG, WIND_N, WIND_E, WIND_D = range(9)


def model_constants(vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD, drag_coeff: float = 0.0,
                    wind_ned_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The constants array of `derivative` for a vehicle, a world, a drag coefficient and a wind."""
    ixx, iyy, izz = vehicle.inertia_kgm2
    wn, we, wd = (float(w) for w in wind_ned_m_s)
    return np.array([ixx, iyy, izz, 1.0 / vehicle.mass_kg, world.gravity_m_s2, float(drag_coeff), wn, we, wd])


@njit
def derivative(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body, c, out):
    """dx/dt into out (12 entries) for state x, thrust f_t, torques tau and a body force."""
    ixx, iyy, izz, inv_m, g, c_drag = c[0], c[1], c[2], c[3], c[4], c[5]
    phi, th, psi, p, q, r, u, v, w = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    sph, cph = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(th), math.cos(th)
    sps, cps = math.sin(psi), math.cos(psi)
    qs_rc = q * sph + r * cph
    # R_ned_body written out (not rotation.euler_to_dcm_rows): this runs 4 times per RK4 step
    r11, r12, r13 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
    r21, r22, r23 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
    r31, r32, r33 = -sth, sph * cth, cph * cth
    if c_drag != 0.0:
        # air-relative body velocity: v_body - R_ned_body^T wind_ned
        wn, we, wd = c[6], c[7], c[8]
        ua = u - (r11 * wn + r21 * we + r31 * wd)
        va = v - (r12 * wn + r22 * we + r32 * wd)
        wa = w - (r13 * wn + r23 * we + r33 * wd)
        k = -c_drag * math.sqrt(ua * ua + va * va + wa * wa)
        fx_body += k * ua
        fy_body += k * va
        fz_body += k * wa
    out[0] = p + qs_rc * sth / cth
    out[1] = q * cph - r * sph
    out[2] = qs_rc / cth
    out[3] = (tau_x + (iyy - izz) * q * r) / ixx
    out[4] = (tau_y + (izz - ixx) * p * r) / iyy
    out[5] = (tau_z + (ixx - iyy) * p * q) / izz
    out[6] = r * v - q * w + r31 * g + fx_body * inv_m
    out[7] = p * w - r * u + r32 * g + fy_body * inv_m
    out[8] = q * u - p * v + r33 * g + (fz_body - f_t) * inv_m
    out[9] = r11 * u + r12 * v + r13 * w
    out[10] = r21 * u + r22 * v + r23 * w
    out[11] = r31 * u + r32 * v + r33 * w


_derivative_py = getattr(derivative, "py_func", derivative)  # the plain Python (also with NUMBA_DISABLE_JIT=1)


@lru_cache(maxsize=64)
def make_derivative(vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD, drag_coeff: float = 0.0,
                    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """f(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body) -> dx/dt (tuple of 12): the model
    for one vehicle, world, drag and wind, in plain Python (its entries may be sympy expressions)."""
    ixx, iyy, izz = vehicle.inertia_kgm2
    c = (ixx, iyy, izz, 1.0 / vehicle.mass_kg, world.gravity_m_s2, float(drag_coeff),
         *(float(w) for w in wind_ned_m_s))

    def f(x, f_t, tau_x, tau_y, tau_z, fx_body=0.0, fy_body=0.0, fz_body=0.0):
        out = [0.0] * N_STATES
        _derivative_py(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body, c, out)
        return tuple(out)

    return f


def rigid_body_derivative(x, f_t: float, tau_x: float, tau_y: float, tau_z: float,
                          fx_body: float = 0.0, fy_body: float = 0.0, fz_body: float = 0.0,
                          vehicle: Vehicle = SEED_VEHICLE, world: World = SEED_WORLD) -> tuple:
    """dx/dt (tuple of 12 floats) of the drag-free 12-state model (the seed EKF's model)."""
    return make_derivative(vehicle, world)(x, f_t, tau_x, tau_y, tau_z, fx_body, fy_body, fz_body)
