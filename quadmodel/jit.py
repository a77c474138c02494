"""numba for the project's per-tick numerics, configured in one place.

`njit` is `numba.njit` with `cache=True` and nothing else: no fastmath, so every kernel keeps
IEEE arithmetic in the order it is written and a run is the same run every time; numba's default
Python error model, so a kernel raises where the Python it stands for raised.

Compilation happens once per install, not once per process: numba caches each kernel's machine
code next to its source (`__pycache__`, an editable install or a writable site-packages) or, when
the package directory is not writable, in the user's own cache (`~/.cache/numba`, or
`NUMBA_CACHE_DIR`); the cache follows the source's content. The first process that compiles says
so in one line on stderr. `NUMBA_DISABLE_JIT=1` runs every kernel as the plain Python it is
(slowly), which is how the tests check the compiled code against it.
"""
from __future__ import annotations

import sys
import time

import numba
from numba.core import event

JIT_ENABLED = not numba.config.DISABLE_JIT


class _CompileNotice(event.Listener):
    """Says once per process that numba compiles (it fires only on a cache miss)."""

    def __init__(self) -> None:
        self.said = False
        self.started = None

    def on_start(self, ev) -> None:
        if not self.said:
            self.said = True
            self.started = time.monotonic()
            print("quadsitl: compiling the numerics with numba, once per install (15-20 s; later runs load it from the cache)",
                  file=sys.stderr, flush=True)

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
