"""numba for the project's per-tick numerics, configured in one place.

`njit` is `numba.njit` with `cache=True` and nothing else: no fastmath, so every kernel keeps
IEEE arithmetic in the order it is written and a run is the same run every time. Compiled code
checks neither array bounds nor math domains (math.sqrt(-1) is NaN there, a ValueError in
Python): the Python faces of the kernels check their arguments' shapes, and a state that
diverges is caught by the finite-value checks around them either way.

Compilation happens once per install, not once per process: the machine code is cached in the
user's cache folder (`$XDG_CACHE_HOME` or `~/.cache`, under quadsitl/), in a folder named by a
hash of every module that holds kernels and of numba's version. numba itself checks only the
source of the function it loads, not that of the kernels it calls (an edited
`quadmodel.dynamics.derivative` would leave the plant flying the old model); the hash makes any
edit of any kernel module a fresh cache. A `NUMBA_CACHE_DIR` the user set is used as it is.
The first process that compiles says so in one line on stderr. `NUMBA_DISABLE_JIT=1` runs every
kernel as the plain Python it is (slowly), which is how the tests check the compiled code.
"""
from __future__ import annotations

import os
import sys
import time

import numba
from numba.core import event

from . import user_cache

JIT_ENABLED = not numba.config.DISABLE_JIT
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Every module with kernels, or whose functions kernels call: their sources key the cache.
KERNEL_MODULES = ("quadmodel/jit.py", "quadmodel/dynamics.py", "sitl/kernels.py", "estimator/kernels.py",
                  "estimator/quaternion.py", "estimator/ins_ekf.py", "estimator/_seed_jacobian.py",
                  "estimator/seed_ekf.py", "estimator/attitude_reference.py", "flight/kernels.py",
                  "quadmodel/rotation.py", "mavlink_bridge/kernels.py", "runtime/kernels.py",
                  "autopilot/kernels.py", "quadmodel/geodesy.py")


if JIT_ENABLED and not os.environ.get("NUMBA_CACHE_DIR"):
    _SOURCES = user_cache.sources_hash(numba.__version__, [os.path.join(ROOT, rel) for rel in KERNEL_MODULES])
    CACHE_DIR = user_cache.folder(f"numba-{_SOURCES}") if _SOURCES else None  # None leaves numba's own choice
    if CACHE_DIR is not None:
        numba.config.CACHE_DIR = CACHE_DIR  # read by numba when a decorator makes a cache, below
else:
    CACHE_DIR = os.environ.get("NUMBA_CACHE_DIR") or None


class _CompileNotice(event.Listener):
    """Says once per process that numba compiles (it fires only on a cache miss)."""

    def __init__(self) -> None:
        self.said = False
        self.started = None

    def on_start(self, ev) -> None:
        if not self.said:
            self.said = True
            self.started = time.monotonic()
            print("quadsitl: compiling the numerics with numba, once per install (up to half a minute; later runs "
                  "load them from the cache)...", file=sys.stderr, flush=True)

    def on_end(self, ev) -> None:
        pass


NOTICE = _CompileNotice()
event.register("numba:compile", NOTICE)


def njit(fn=None, **options):
    """numba.njit(cache=True): as a bare decorator or with numba options (no fastmath)."""
    if options.get("fastmath"):
        raise ValueError("no fastmath: the kernels must stay IEEE and deterministic")
    if fn is None:
        return lambda f: numba.njit(f, cache=True, **options)
    return numba.njit(fn, cache=True, **options)


def warm_up(parts=("sim", "estimator", "vehicle"), filters=("ins", "seed")) -> None:
    """Compile (or load from the cache) the kernels of these processes now, on throwaway inputs:
    a process calls this before it joins a lockstep clock, so that its first tick is not 15 s
    late, and `quadsitl run` and `quadsitl fly` before they start the processes. filters: the
    estimator's (a process loads only those it runs)."""
    from .geodesy import LocalFrame  # every process converts positions
    frame = LocalFrame.seed()
    frame.to_ned(*frame.to_geodetic(1.0, 2.0, -3.0))
    if "sim" in parts:
        from sitl.plant import Plant, hovering
        plant = Plant(state=hovering(-10.0, 900.0))
        plant.specific_force_body((0.1, 0.0, 0.0))
        plant.step([900.0] * 4, (0.1, 0.0, 0.0))
        import numpy as np
        from sitl.gust import Gust
        from sitl.sensors import Imu, ImuConfig
        Gust(np.random.default_rng(0)).next()
        imu = Imu(ImuConfig(), np.random.default_rng(0), np.random.default_rng(1))
        imu.reading(0, plant.arrays, (0.1, 0.0, 0.0))
        imu.sample(0, [0.0] * 12, (0.0, 0.0, -9.8))
    if "vehicle" in parts:
        from flight import LqrTrackingController, Mixer, Reference, TrackingController
        ctl = TrackingController()
        ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        u = ctl.control([0.0] * 11 + [-10.0], ref)
        LqrTrackingController().control([0.0] * 11 + [-10.0], ref)
        LqrTrackingController().control_and_mix([0.0] * 11 + [-10.0], ref, Mixer())
        import numpy as np
        from flight import kernels
        segment = np.zeros(kernels.N_SEGMENT)
        segment[kernels.SEG_T] = 1.0
        LqrTrackingController().control_and_mix_segment(0.5, segment, np.zeros(kernels.N_ESTIMATE), Mixer())
        ctl.attitude_control([0.0] * 12, 0.0, 0.0, 0.0, 9.8)
        Mixer().allocate(*u)
        from autopilot.fallback import FallbackEstimator
        from quadmodel.samples import ImuSample
        fallback = FallbackEstimator()
        for t in (10_000, 20_000):  # the first sample aligns, the second steps
            fallback.on_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8), (1.5e-5, 1.6e-6, 4.9e-5), 298.0))
    if "estimator" in parts:
        import estimator
        from quadmodel.samples import BaroSample, GnssSample, ImuSample
        for name in filters:
            if name not in estimator.FILTERS:
                continue  # a filter of the user's: plain Python, or compiled by its own means
            f = estimator.make(name)
            for k in range(3):
                t = 10_000 * (k + 1)
                f.on_control(t, (9.8, 0.0, 0.0, 0.0))
                f.on_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8), (1.5e-5, 1.6e-6, 4.9e-5), 298.0))
            f.on_baro(BaroSample(t, 101000.0, 288.0))
            f.on_gnss(GnssSample(t, 59.35, 18.07, 30.0, (0.0, 0.0, float("nan")), 3, 12, 2.0, 3.0, 0.1, 1.0, 1.5))


def ensure_compiled() -> None:
    """warm_up() of every process's kernels, unless this set of kernel sources has been compiled
    into the cache already (a marker in the cache folder says so): for `quadsitl run` and
    `quadsitl fly`, before they start the processes, so that a first run compiles once, here."""
    marker = os.path.join(CACHE_DIR, "compiled") if CACHE_DIR else None
    if not JIT_ENABLED or (marker and os.path.exists(marker)):
        return
    warm_up()
    if marker:
        try:
            with open(marker, "w", encoding="utf-8") as f:
                f.write(f"numba {numba.__version__}\n")
        except OSError:
            pass
