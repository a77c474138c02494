"""Telemetry logs in the QGroundControl / MAVProxy tlog format: the project's one writer and one reader.

A record is an 8-byte big-endian timestamp (microseconds since the UNIX epoch, wall clock)
followed by one MAVLink frame, exactly as pymavlink's `mavlogfile` reads them. Every record is
flushed to the operating system when written, so a killed process loses at most the record it
was writing.

`TlogReader` reads such logs back, ours and anyone else's (MAVLink 1 and 2, signed frames): a
damaged stretch is skipped to the next frame marker and counted, a record cut short at the end
(the writer was killed) is left out. It yields frames; `messages()` decodes them with a
`mavlink_bridge.codec.Codec` (pymavlink's parser, or the codec's struct paths for the hot types).
"""
from __future__ import annotations

import struct
import time

from .codec import Codec, frame_length

_TIMESTAMP = struct.Struct(">Q")


class TlogWriter:
    """Records frames to `target`: a path (created, or truncated) or a binary file object."""

    def __init__(self, target) -> None:
        if isinstance(target, (str, bytes)) or hasattr(target, "__fspath__"):
            self.path = str(target)
            self._f = open(target, "wb", buffering=0)  # unbuffered: each write() reaches the OS at once
            self._owned = True
        else:
            self.path = None
            self._f = target
            self._owned = False
        self.records = 0

    def write_frames(self, frames, t_us: int | None = None) -> None:
        """Write frames (bytes of one MAVLink frame each) stamped with t_us (default: now)."""
        if not frames:
            return
        stamp = _TIMESTAMP.pack(int(time.time() * 1e6) if t_us is None else int(t_us))
        self._f.write(b"".join(stamp + bytes(f) for f in frames))
        self.records += len(frames)

    def write_datagram(self, data: bytes, t_us: int | None = None) -> None:
        """Write the frames of one datagram, one record each (a malformed tail as one record).
        As write_frames(split_frames(data)), in one pass; `TlogBuffer` gives the same records
        (kept in step with `mavlink_bridge.kernels`)."""
        if not data:
            return
        stamp = _TIMESTAMP.pack(int(time.time() * 1e6) if t_us is None else int(t_us))
        parts, i, n = [], 0, len(data)
        while i < n:
            size = frame_length(data, i)
            if size == 0 or i + size > n:
                size = n - i
            parts.append(stamp)
            parts.append(data[i:i + size])
            i += size
        self._f.write(b"".join(parts))
        self.records += len(parts) // 2

    def write_messages(self, msgs, t_us: int | None = None) -> None:
        """Write parsed pymavlink messages (their original frame bytes)."""
        self.write_frames([m.get_msgbuf() for m in msgs], t_us)

    def close(self) -> None:
        if self._owned:
            self._f.close()

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TlogBuffer:
    """A tlog recorded in memory: what an in-process flight records, every datagram of it.

    `write_datagram` keeps each datagram whole with its stamp, and `getvalue()` gives the bytes
    a `TlogWriter` on a `io.BytesIO` would hold by then (one record per frame, a malformed tail
    as one record), split in one compiled pass (`mavlink_bridge.kernels`) instead of one
    Python pass per datagram as it comes: a Box in process flies about 4 % faster, the split
    counted. It takes datagrams only (no `write_frames`), and `records` counts those split so
    far, at `getvalue()`."""

    def __init__(self) -> None:
        self._datagrams: list[bytes] = []
        self._stamps: list[int] = []
        self._value = b""  # the records of the datagrams split so far
        self.records = 0

    def write_datagram(self, data: bytes, t_us: int | None = None) -> None:
        """Keep one datagram, stamped t_us (default: now, microseconds of wall time)."""
        if not data:
            return
        stamp = int(time.time() * 1e6) if t_us is None else int(t_us)
        if not 0 <= stamp < 1 << 64:
            _TIMESTAMP.pack(stamp)  # raises struct.error, as TlogWriter does for it
        self._datagrams.append(bytes(data))
        self._stamps.append(stamp)

    def getvalue(self) -> bytes:
        """The tlog's bytes, every datagram kept so far split into its records."""
        if self._datagrams:
            import numpy as np

            from .kernels import count_records, split_records
            data = np.frombuffer(b"".join(self._datagrams), dtype=np.uint8)
            ends = np.cumsum([len(d) for d in self._datagrams], dtype=np.int64)
            stamps = np.array(self._stamps, dtype=np.uint64).view(np.int64)  # the bits, for the kernel
            n = count_records(data, ends)
            out = np.empty(len(data) + 8 * n, dtype=np.uint8)
            split_records(data, ends, stamps, out)
            self._value += out.tobytes()
            self.records += n
            self._datagrams, self._stamps = [], []
        return self._value

    def close(self) -> None:
        pass


class TlogReader:
    """The records of a tlog (a path, or its bytes), in order.

    bad counts the bytes skipped where no record was (a damaged log); truncated is True when the
    last record was cut short."""

    def __init__(self, source) -> None:
        if isinstance(source, (bytes, bytearray, memoryview)):
            self.data = bytes(source)
        else:
            with open(source, "rb") as f:
                self.data = f.read()
        self.bad = 0
        self.truncated = False

    def records(self):
        """(t_us, frame) per record: the record's wall stamp and its MAVLink frame's bytes."""
        data, n, i = self.data, len(self.data), 0
        self.bad, self.truncated = 0, False
        unpack = _TIMESTAMP.unpack_from
        while i + 8 < n:
            size = frame_length(data, i + 8)
            if size == 0:  # not a record here: look for the next frame marker
                i += 1
                self.bad += 1
                continue
            if i + 8 + size > n:  # a record cut short (the run was killed while writing it)
                self.truncated = True
                return
            yield unpack(data, i)[0], data[i + 8:i + 8 + size]
            i += 8 + size

    def messages(self, codec: Codec | None = None, skip_ids: frozenset = frozenset()):
        """(t_us, message) of every frame the codec (default: pymavlink's parser) decodes; frames it
        cannot decode (unknown id, bad CRC) are counted in codec.stats and left out."""
        codec = codec or Codec(0, 0)
        for t_us, frame in self.records():
            for m in codec.parse(frame, skip_ids):
                yield t_us, m
