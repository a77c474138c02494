"""A filter that never returns is the user's bug too: the watchdog turns it into an exception.

`StallWatchdog(node)` watches, from a thread of its own, the thread that feeds an `EstimatorNode`
(the node counts the calls of `receive` begun and ended). When one call has run for `limit_s` of
wall time, it raises `FilterStalled` in that thread (CPython's PyThreadState_SetAsyncExc:
delivered at the next Python bytecode). The node then handles it as any exception of its filter: the traceback (which ends where the filter
was stuck) is logged once, one STATUSTEXT says "estimator failed", no estimate is given again,
and the vehicle's EKF failsafe lands. Over UDP the vehicle has been deciding without estimates
meanwhile (a silent estimator); in process the flight stood still until then.

A filter stuck in compiled code (a numba loop, a C extension) gets the exception only when it
returns to Python, as Ctrl-C does.
"""
from __future__ import annotations

import ctypes
import os
import threading
import time

# CPU seconds of the feeding thread that one sample may take (the built-in filters take 50 us; a
# user's filter may compile numba functions at its first call). QUADSITL_STALL_S overrides it; 0:
# no watchdog.
STALL_S = float(os.environ.get("QUADSITL_STALL_S", "30"))


class FilterStalled(Exception):
    """Raised inside a filter that has not returned for `limit_s` (the watchdog's subclass sets it)."""

    limit_s = STALL_S

    def __str__(self) -> str:
        return f"no answer to one sample in {self.limit_s:g} s of CPU time: stuck where this traceback ends"


class StallWatchdog:
    """Raises FilterStalled in the calling thread when one node.receive() runs longer than limit_s."""

    def __init__(self, node, limit_s: float | None = None) -> None:
        self.node = node
        self.limit_s = float(STALL_S if limit_s is None else limit_s)
        self.fired = 0
        self._thread_id = threading.get_ident()
        self._exception = type("FilterStalled", (FilterStalled,), {"limit_s": self.limit_s})
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="filter-watchdog", daemon=True)

    def __enter__(self) -> "StallWatchdog":
        if self.limit_s > 0:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def _clock(self):
        """The watched thread's CPU time (a filter at a debugger's prompt or paused uses none); the
        wall clock where the platform has no per-thread clock."""
        try:
            clock = time.pthread_getcpuclockid(self._thread_id)
        except (AttributeError, OSError):
            return time.monotonic
        return lambda: time.clock_gettime(clock)

    def _watch(self) -> None:
        now = self._clock()
        since, call = None, -1  # the CPU time when the call now running was first seen, and its number
        while not self._stop.wait(min(0.5, self.limit_s / 4)):
            n = self.node.received
            if self.node.answered == n:
                since = None  # idle, or between calls
            elif since is None or n != call:
                since, call = now(), n
            elif now() - since >= self.limit_s:
                self.fired += 1
                raise_in = ctypes.pythonapi.PyThreadState_SetAsyncExc
                raise_in(ctypes.c_ulong(self._thread_id), ctypes.py_object(self._exception))
                if self.node.answered >= call:  # it returned meanwhile: take the exception back
                    raise_in(ctypes.c_ulong(self._thread_id), None)
                since = now()  # again after another limit_s, if it is still stuck (in compiled code)
