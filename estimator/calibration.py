"""Ground calibration of the barometric formula's P_b and T_b by recursive least squares.

The report (section 2.2) measures height with the barometric formula about "an assumed reference
temperature T_b and reference pressure P_b", estimated "during a calibration phase using
recursive least squares at the site". Here, while the vehicle stands on the ground at the known
NED height `ground_z_m` (0: the origin), each baro sample is one regression row:

    P_k = P_b * phi_k + noise,  phi_k = pressure_pa(ground_z_m) / p_base_pa  (1 when z = h_b = 0)
    T_k = T_b + noise                       (the sensor's temperature at the site)

The calibration ends `duration_s` after its first sample, or as soon as the filter reports
motion (take-off), or when `finish()` is called; later samples do not change it. While it runs,
`world` holds the running estimate, so that the filters can already fuse pressure on the ground.
"""
from __future__ import annotations

import dataclasses
import math

from quadmodel import atmosphere
from quadmodel.params import World


class ScalarRls:
    """Recursive least squares for one parameter theta in y = phi * theta + e.

    `p` is the parameter's covariance in units of the noise variance (so that
    var(theta) = p * sigma_e^2); it starts large (an uninformative prior).
    """

    def __init__(self, theta0: float = 0.0, p0: float = 1e12, forgetting: float = 1.0) -> None:
        self.theta = float(theta0)
        self.p = float(p0)
        self.forgetting = float(forgetting)
        self.count = 0

    def update(self, y: float, phi: float = 1.0) -> float:
        lam = self.forgetting
        k = self.p * phi / (lam + phi * self.p * phi)
        self.theta += k * (y - phi * self.theta)
        self.p = (self.p - k * phi * self.p) / lam
        self.count += 1
        return self.theta


class GroundBaroCalibration:
    """P_b (Pa) and T_b (K) of the barometric formula from samples taken on the ground."""

    def __init__(self, world: World, duration_s: float = 10.0, ground_z_m: float = 0.0,
                 enabled: bool = True) -> None:
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"baro_calibration_s must be finite and >= 0, got {duration_s}")
        self.world = world  # nominal until the first sample, then the running (finally the calibrated) one
        self._nominal = world
        self.duration_us = int(round(duration_s * 1e6))
        self.ground_z_m = float(ground_z_m)
        self.enabled = bool(enabled)
        self.done = not self.enabled
        self.end_reason = None if self.enabled else "disabled"
        self._p = ScalarRls()
        self._t = ScalarRls()
        self._start_us: int | None = None

    @property
    def samples(self) -> int:
        return self._p.count

    def add(self, time_us: int, pressure_pa: float, temperature_k: float | None) -> None:
        """Use one ground sample (ignored once the calibration is done; temperature may be None)."""
        if self.done:
            return
        if self._start_us is None:
            self._start_us = time_us
        elif time_us - self._start_us >= self.duration_us:
            self.finish("duration")
            return
        if temperature_k is not None:
            self._t.update(temperature_k)
        t_b = self._t.theta if self._t.count else self._nominal.baro.t_base_k
        trial = self._with(self._nominal.baro.p_base_pa, t_b)
        phi = atmosphere.pressure_pa(self.ground_z_m, trial) / trial.baro.p_base_pa
        self.world = self._with(self._p.update(pressure_pa, phi), t_b)
        if self.duration_us == 0:
            self.finish("duration")

    def finish(self, reason: str = "requested") -> None:
        if self.done:
            return
        self.done = True
        self.end_reason = reason

    def pressure_std_pa(self, pressure_noise_pa: float) -> float:
        """Standard deviation of the calibrated P_b for a given per-sample pressure noise."""
        if self._p.count == 0:
            return math.inf
        return pressure_noise_pa * math.sqrt(self._p.p)

    def _with(self, p_base_pa: float, t_base_k: float) -> World:
        baro = dataclasses.replace(self._nominal.baro, p_base_pa=float(p_base_pa), t_base_k=float(t_base_k))
        return dataclasses.replace(self._nominal, baro=baro)
