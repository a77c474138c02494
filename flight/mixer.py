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
3. yaw last, with a headroom: the yaw differential is scaled by the largest factor in [0, 1]
   that keeps every rotor in range at that collective; but a yaw differential of up to
   `yaw_headroom` (default 0.2 Omega_max^2 on every rotor: 0.052 N m on the seed vehicle) is
   kept as far as it fits beside roll/pitch anywhere in the range, the collective then moved
   by the least amount from the request that makes roll, pitch and that yaw fit. This is
   ArduPilot's MOT_YAW_HEADROOM (20 % of the range by default; PX4's mixer instead lets yaw take
   15 % beyond the top and then lowers thrust). Without it, a rotor at its limit (a weak rotor
   at full speed, a climb at full thrust) takes yaw to zero however small the yaw request, and
   the vehicle spins up.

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

    def __init__(self, vehicle: Vehicle = SEED_VEHICLE, yaw_headroom: float = 0.2) -> None:
        """yaw_headroom: the yaw differential (fraction of Omega_max^2, 0..1) that rule 3 keeps by
        moving the collective; 0 is the strict yaw-last rule."""
        if not (isinstance(yaw_headroom, (int, float)) and 0.0 <= yaw_headroom <= 1.0):
            raise ValueError(f"Mixer yaw_headroom = {yaw_headroom!r} is outside [0, 1] (fraction of Omega_max^2)")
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
        self.yaw_headroom = float(yaw_headroom)
        self._yaw_headroom_sq = self.yaw_headroom * self._w_max  # rad^2/s^2
        self._yaw_abs_max = float(np.abs(Minv[:, 3]).max())  # rad^2/s^2 per N m of yaw, largest rotor
        yz = self._yaw
        # rotor pairs (i, j, 1 / (yz_i - yz_j)) whose yaw differential grows apart for +/- tau_z
        self._yaw_pairs_up = tuple((i, j, 1.0 / (yz[i] - yz[j])) for i in range(4) for j in range(4) if yz[i] > yz[j])
        self._yaw_pairs_down = tuple((i, j, 1.0 / (yz[i] - yz[j])) for i in range(4) for j in range(4) if yz[i] < yz[j])

    def allocate(self, f_t: float, tau_x: float, tau_y: float, tau_z: float) -> Allocation:
        """Motor commands for thrust f_t (N) and body torques tau (N m).

        Raises ValueError for a NaN or infinite request: there is no safe command to make of it,
        and the caller (who knows whether the estimate diverged) must decide what to do.
        """
        if not (math.isfinite(f_t) and math.isfinite(tau_x) and math.isfinite(tau_y) and math.isfinite(tau_z)):
            raise ValueError(f"non-finite control request u = {(f_t, tau_x, tau_y, tau_z)}; want finite N and N m")
        w_max = self._w_max
        cc = cc_request = self._collective * f_t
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
            if s < 1.0:
                a = self._yaw_abs_max * abs(tau_z)  # the request's yaw differential on its largest rotor
                share = 1.0 if a <= self._yaw_headroom_sq else self._yaw_headroom_sq / a
                if s < share:
                    s, cc = self._yaw_headroom(cc_request, r, y, tau_z, share)
            w = [min(max(cc + r[i] + s * y[i], 0.0), w_max) for i in range(4)]
        m = self._m
        achieved = ControlInput(*(m[j][0] * w[0] + m[j][1] * w[1] + m[j][2] * w[2] + m[j][3] * w[3] for j in range(4)))
        k = self._inv_omega_max
        commands = (math.sqrt(w[0]) * k, math.sqrt(w[1]) * k, math.sqrt(w[2]) * k, math.sqrt(w[3]) * k)
        return Allocation(commands, tuple(w), achieved, saturated)

    def _yaw_headroom(self, cc_request: float, r: list, y: list, tau_z: float, s: float) -> tuple[float, float]:
        """Rule 3's exception: yaw scaled by up to s (the headroom's share), the collective moved
        by the least amount from the request to make room for it. Returns (yaw scale, collective)."""
        w_max = self._w_max
        # the largest scale whose roll/pitch/yaw differential still spans no more than the range:
        # r_i - r_j + s (y_i - y_j) <= w_max for every pair whose yaw difference is positive
        inv_tau_z = 1.0 / tau_z
        for i, j, inv_dyz in (self._yaw_pairs_up if tau_z > 0.0 else self._yaw_pairs_down):
            s_ij = (w_max - r[i] + r[j]) * inv_dyz * inv_tau_z
            if s_ij < s:
                s = s_ij
        if s < 0.0:
            s = 0.0
        v0, v1, v2, v3 = r[0] + s * y[0], r[1] + s * y[1], r[2] + s * y[2], r[3] + s * y[3]
        return s, min(max(cc_request, -min(v0, v1, v2, v3)), w_max - max(v0, v1, v2, v3))
