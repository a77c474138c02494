"""Band-limited gust force of the report (eq. 10's delta, repository `gen_wind_model.m`).

White noise of variance 0.1 N^2 per body axis per 100 Hz tick (Simulink band-limited white noise,
power 0.001 at Ts = 0.01 s) through a 2nd-order Butterworth low-pass with a 10 Hz cut-off,
updated once per tick and held over it. `strength` scales the force (1 = the seed's).
"""
from __future__ import annotations

import math

import numpy as np

from .kernels import butter2_lowpass, iir2_filter

SEED_GUST_VARIANCE_N2 = 0.1
SEED_GUST_CUTOFF_HZ = 10.0

_BLOCK = 4096  # noise drawn in blocks: one numpy call per 4096 ticks instead of one per tick


class Gust:
    """Three independent filtered-noise channels, one per body axis."""

    def __init__(self, rng: np.random.Generator, tick_s: float = 0.01, strength: float = 1.0,
                 variance_n2: float = SEED_GUST_VARIANCE_N2, cutoff_hz: float = SEED_GUST_CUTOFF_HZ) -> None:
        fs = 1.0 / tick_s
        if not 0.0 < cutoff_hz < 0.5 * fs:
            raise ValueError(f"gust cut-off must be in (0, {0.5 * fs}) Hz at a {fs:g} Hz tick, got {cutoff_hz}")
        if not (math.isfinite(strength) and strength >= 0.0):
            raise ValueError(f"gust strength must be a finite number >= 0, got {strength}")
        self._b, self._a = butter2_lowpass(cutoff_hz, fs)
        self._rng = rng
        self.sigma_n = math.sqrt(variance_n2)
        self.strength = float(strength)
        # Filter state per axis, carried from block to block (starts at rest).
        self._zi = np.zeros((3, 2))
        self._block: list = []
        self._raw = None  # the current block before scaling (numpy, ticks x 3), for set_strength
        self._i = 0
        self.force_body_n = (0.0, 0.0, 0.0)

    def next(self) -> tuple[float, float, float]:
        """Advance one tick; returns the body gust force (N, FRD) to hold over it."""
        if self._i >= len(self._block):
            # One block of white noise, filtered in one call: per tick only an index remains.
            white = self._rng.standard_normal((3, _BLOCK)) * self.sigma_n
            out = np.empty_like(white)
            iir2_filter(self._b, self._a, white, self._zi, out)  # scipy.signal.lfilter's arithmetic
            self._raw = out.T
            self._block = [tuple(row) for row in (self._raw * self.strength).tolist()]
            self._i = 0
        self.force_body_n = self._block[self._i]
        self._i += 1
        return self.force_body_n

    def set_strength(self, strength: float) -> None:
        """Scale the gusts of the following ticks (1 = the seed's); the noise sequence is unchanged."""
        if not (math.isfinite(strength) and strength >= 0.0):
            raise ValueError(f"gust strength must be a finite number >= 0, got {strength}")
        self.strength = float(strength)
        if self._raw is not None:
            # the same product as a block drawn at this strength, so a run is the same whenever it was set
            self._block = [tuple(row) for row in (self._raw * self.strength).tolist()]
