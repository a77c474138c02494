"""Clean stop on SIGINT and SIGTERM without raising from inside arbitrary code.

The handlers only record the signal; Python's wake-up fd makes a waiting `select` return at
once, and the process loops check `stop.requested` at points where stopping is safe. (Raising
from a handler can leave a lock held, for instance inside `logging`, and then the clean-up
deadlocks.)
"""
from __future__ import annotations

import signal
import socket
import sys


class Shutdown(Exception):
    """Raised by a process loop, at a safe point, once a stop was requested."""


class StopRequest:
    def __init__(self) -> None:
        self.requested: str | None = None
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)

    @property
    def wake_fd(self) -> socket.socket:
        """Readable as soon as a signal arrived: add it to a select."""
        return self._r

    def install(self) -> None:
        signal.set_wakeup_fd(self._w.fileno(), warn_on_full_buffer=False)
        signal.signal(signal.SIGINT, self._handler)
        signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum, frame) -> None:
        self.requested = signal.Signals(signum).name

    def check(self) -> None:
        if self.requested is not None:
            raise Shutdown(self.requested)

    def drain(self) -> None:
        try:
            while self._r.recv(64):
                pass
        except (BlockingIOError, InterruptedError):
            pass


STOP = StopRequest()


def serve(server, start_text: str | None = None) -> None:
    """A process's main loop: install the handlers, print start_text (to stderr, when given),
    run `server.run()` until a signal asks it to stop, and close the server whatever happens."""
    STOP.install()
    if start_text:
        print(start_text, file=sys.stderr, flush=True)
    try:
        server.run()
    except Shutdown:
        pass
    finally:
        server.close()
