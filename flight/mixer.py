"""Control allocation: u = [f_t, tau_x, tau_y, tau_z] -> four motor commands in [0, 1].

Rotor speeds squared come from the inverse of the vehicle's mixer (`quadmodel` Vehicle.mixer,
rotor order 1 front-left, 2 front-right, 3 rear-right, 4 rear-left). A motor command c maps to
a commanded rotor speed Omega_cmd = c * Omega_max (linear in rotor speed, as PX4's simulator
plugins map actuator outputs), so c_i = sqrt(Omega_i^2) / Omega_max.

Priority when a request does not fit in 0 <= Omega_i^2 <= Omega_max^2 (PX4-like desaturation):

1. roll/pitch torque first: if the roll/pitch differential alone spans more than the whole
   range, it is scaled down (direction kept) until it spans exactly [0, Omega_max^2];
2. thrust second: the collective is kept if roll/pitch fit around it, otherwise shifted by the
   least amount that makes them fit (up at the low end, down at the high end);
3. yaw last: the yaw differential is scaled by the largest factor in [0, 1] that keeps every
   rotor in range. Yaw never moves the collective.

Any change to the request sets `saturated`; `achieved` is the wrench the clamped rotor speeds
really produce (M @ Omega^2), for logging and for simulations that apply u directly.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quadmodel.params import SEED_VEHICLE, Vehicle

from .interface import ControlInput


class Allocation(NamedTuple):
    commands: tuple[float, float, float, float]  # motor commands in [0, 1]
    omega_sq: tuple[float, float, float, float]  # rotor speeds squared (rad^2/s^2)
    achieved: ControlInput  # wrench of omega_sq (N, N m)
    saturated: bool  # the request did not fit and was reduced by the priority rule


class Mixer:
    """Inverse mixer with saturation handling for one vehicle (plain floats: runs every tick)."""

    def __init__(self, vehicle: Vehicle = SEED_VEHICLE) -> None:
        M = vehicle.mixer
        Minv = np.linalg.inv(M)
        if not np.allclose(Minv[:, 0], Minv[0, 0], rtol=1e-12, atol=0.0):
            raise ValueError(f"mixer thrust column of the inverse must be equal for all rotors, got {Minv[:, 0]}")
        self.vehicle = vehicle
        self.omega_max_rad_s = vehicle.rotor_speed_max_rad_s
        self._w_max = vehicle.rotor_speed_max_rad_s ** 2
        self._inv_omega_max = 1.0 / vehicle.rotor_speed_max_rad_s
        self._m = [tuple(row) for row in M.tolist()]
        self._collective = float(Minv[0, 0])  # Omega_i^2 per N of thrust, same for every rotor
        self._roll = tuple(Minv[:, 1].tolist())
        self._pitch = tuple(Minv[:, 2].tolist())
        self._yaw = tuple(Minv[:, 3].tolist())

    def allocate(self, f_t: float, tau_x: float, tau_y: float, tau_z: float) -> Allocation:
        """Motor commands for thrust f_t (N) and body torques tau (N m).

        Raises ValueError for a NaN or infinite request: there is no safe command to make of it,
        and the caller (who knows whether the estimate diverged) must decide what to do.
        """
        if not (math.isfinite(f_t) and math.isfinite(tau_x) and math.isfinite(tau_y) and math.isfinite(tau_z)):
            raise ValueError(f"non-finite control request u = {(f_t, tau_x, tau_y, tau_z)}; want finite N and N m")
        w_max = self._w_max
        cc = self._collective * f_t
        rx, ry, yz = self._roll, self._pitch, self._yaw
        r = [rx[i] * tau_x + ry[i] * tau_y for i in range(4)]
        y = [yz[i] * tau_z for i in range(4)]
        w = [cc + r[i] + y[i] for i in range(4)]
        saturated = min(w) < 0.0 or max(w) > w_max
        if saturated:
            r_lo, r_hi = min(r), max(r)
            if r_hi - r_lo > w_max:
                scale = w_max / (r_hi - r_lo)
                r = [v * scale for v in r]
                r_lo, r_hi = r_lo * scale, r_hi * scale
            cc = min(max(cc, -r_lo), w_max - r_hi)
            s = 1.0
            for i in range(4):
                base = cc + r[i]
                if y[i] > 0.0:
                    s = min(s, (w_max - base) / y[i])
                elif y[i] < 0.0:
                    s = min(s, base / -y[i])
            s = max(s, 0.0)
            w = [min(max(cc + r[i] + s * y[i], 0.0), w_max) for i in range(4)]
        m = self._m
        achieved = ControlInput(*(m[j][0] * w[0] + m[j][1] * w[1] + m[j][2] * w[2] + m[j][3] * w[3] for j in range(4)))
        k = self._inv_omega_max
        commands = (math.sqrt(w[0]) * k, math.sqrt(w[1]) * k, math.sqrt(w[2]) * k, math.sqrt(w[3]) * k)
        return Allocation(commands, tuple(w), achieved, saturated)
