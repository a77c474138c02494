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

from . import kernels
from .interface import ControlInput

_new_tuple = tuple.__new__


class Allocation(NamedTuple):
    commands: tuple[float, float, float, float]  # motor commands in [0, 1]
    omega_sq: tuple[float, float, float, float]  # rotor speeds squared (rad^2/s^2)
    achieved: ControlInput  # wrench of omega_sq (N, N m)
    saturated: bool  # the request did not fit and was reduced by the priority rule


class Mixer:
    """Inverse mixer with saturation handling for one vehicle. The per-tick arithmetic is
    `flight.kernels.allocate` (compiled; the rules are the module docstring's)."""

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
        k = kernels
        p = np.zeros(k.N_MIXER_PARAMS)  # the kernel's parameters (flight.kernels, by index)
        p[k.W_MAX], p[k.COLLECTIVE], p[k.YAW_HEADROOM_SQ] = self._w_max, self._collective, self._yaw_headroom_sq
        p[k.YAW_ABS_MAX], p[k.INV_OMEGA_MAX] = self._yaw_abs_max, self._inv_omega_max
        p[k.ROLL:k.ROLL + 4], p[k.PITCH:k.PITCH + 4], p[k.YAW:k.YAW + 4] = self._roll, self._pitch, self._yaw
        p[k.MIX:k.MIX + 16] = np.array(self._m, dtype=float).reshape(-1)
        self._params = p
        self._pairs_up = np.array(self._yaw_pairs_up, dtype=float).reshape(-1, 3)
        self._pairs_down = np.array(self._yaw_pairs_down, dtype=float).reshape(-1, 3)
        self._out = np.empty(13)

    def allocate(self, f_t: float, tau_x: float, tau_y: float, tau_z: float) -> Allocation:
        """Motor commands for thrust f_t (N) and body torques tau (N m).

        Raises ValueError for a NaN or infinite request: there is no safe command to make of it,
        and the caller (who knows whether the estimate diverged) must decide what to do.
        """
        if not (math.isfinite(f_t) and math.isfinite(tau_x) and math.isfinite(tau_y) and math.isfinite(tau_z)):
            raise ValueError(f"non-finite control request u = {(f_t, tau_x, tau_y, tau_z)}; want finite N and N m")
        out = self._out
        kernels.allocate(float(f_t), float(tau_x), float(tau_y), float(tau_z), self._params, self._pairs_up,
                         self._pairs_down, out)
        return self.allocation(out)

    @property
    def kernel_arrays(self) -> tuple:
        """(parameters, yaw pairs up, yaw pairs down): the arrays `flight.kernels.allocate` takes
        for this mixer, for a compiled caller that allocates within its own kernel (read only)."""
        return self._params, self._pairs_up, self._pairs_down

    @staticmethod
    def allocation(out) -> Allocation:
        """The Allocation of `flight.kernels.allocate`'s output array out (13,)."""
        v = out.tolist()
        # the two namedtuples made by tuple.__new__ itself, as their classes' __new__ (a Python
        # function each, 0.1 us a call, and this is every tick's) would make them
        return _new_tuple(Allocation, ((v[0], v[1], v[2], v[3]), (v[4], v[5], v[6], v[7]),
                                       _new_tuple(ControlInput, (v[8], v[9], v[10], v[11])), v[12] != 0.0))
