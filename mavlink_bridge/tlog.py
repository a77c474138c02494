"""Telemetry logs in the QGroundControl / MAVProxy tlog format, flushed as written.

A record is an 8-byte big-endian timestamp (microseconds since the UNIX epoch, wall clock)
followed by one MAVLink frame, exactly as pymavlink's `mavlogfile` reads them. Every record is
flushed to the operating system when written, so a killed process loses at most the record it
was writing.
"""
from __future__ import annotations

import struct
import time

_TIMESTAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str) -> None:
        self.path = path
        self._f = open(path, "wb", buffering=0)  # unbuffered: each write() reaches the OS at once
        self.records = 0

    def write_frames(self, frames, t_us: int | None = None) -> None:
        """Write frames (bytes of one MAVLink frame each) stamped with t_us (default: now)."""
        stamp = _TIMESTAMP.pack(int(time.time() * 1e6) if t_us is None else int(t_us))
        self._f.write(b"".join(stamp + bytes(f) for f in frames))
        self.records += len(frames)

    def write_messages(self, msgs, t_us: int | None = None) -> None:
        """Write parsed pymavlink messages (their original frame bytes)."""
        self.write_frames([m.get_msgbuf() for m in msgs], t_us)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
