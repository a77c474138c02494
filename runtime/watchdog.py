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
import threading
import time

STALL_S = 10.0  # wall seconds one sample may take (the built-in filters take 50 us)


class FilterStalled(Exception):
    """Raised inside a filter that has not returned for `limit_s` (the watchdog's subclass sets it)."""

    limit_s = STALL_S

    def __str__(self) -> str:
        return f"no answer to one sample in {self.limit_s:g} s of wall time: stuck where this traceback ends"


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
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _watch(self) -> None:
        since, call = None, -1  # when the call now running was first seen running, and its number
        while not self._stop.wait(min(0.5, self.limit_s / 4)):
            now, n = time.monotonic(), self.node.received
            if self.node.answered == n:
                since = None  # idle, or between calls
            elif since is None or n != call:
                since, call = now, n
            elif now - since >= self.limit_s:
                self.fired += 1
                ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self._thread_id),
                                                           ctypes.py_object(self._exception))
                since = None  # once per stuck call
