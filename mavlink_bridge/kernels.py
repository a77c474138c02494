"""The tlog's compiled part: splitting datagrams kept whole into tlog records (numba).

`tlog.TlogBuffer` keeps each datagram of an in-process flight as it comes and splits them all
here at the end, in one pass: the records `TlogWriter.write_datagram` would have written one
datagram at a time (an 8-byte big-endian stamp, then one frame; a malformed tail of a datagram
as one record), for a fraction of the Python per datagram.
"""
from __future__ import annotations

from quadmodel.jit import njit


@njit
def _frame_size(data, i: int, end: int) -> int:
    """The size of the record that starts at data[i] in a datagram ending at end: its frame's
    length (MAVLink 2: 12 + payload, 13 more when signed; MAVLink 1: 8 + payload), or the rest of
    the datagram when no whole frame starts there (`codec.frame_length` and `write_datagram`)."""
    size = 0
    if end - i >= 8:
        marker = data[i]
        plen = int(data[i + 1])  # as an int: uint8 arithmetic would wrap when run as Python
        if marker == 0xFD:
            size = 12 + plen + (13 if data[i + 2] & 1 else 0)
        elif marker == 0xFE:
            size = 8 + plen
    if size == 0 or i + size > end:
        size = end - i
    return size


@njit
def count_records(data, ends) -> int:
    """How many records the datagrams make: data holds them one after another, datagram k
    ending at ends[k] (the first starts at 0)."""
    n, start = 0, 0
    for k in range(ends.shape[0]):
        end = ends[k]
        i = start
        while i < end:
            i += _frame_size(data, i, end)
            n += 1
        start = end
    return n


@njit
def split_records(data, ends, stamps, out) -> None:
    """The records of the datagrams into out (len(data) + 8 bytes per record, `count_records`):
    each frame of datagram k, in order, after the big-endian 8-byte stamps[k] (int64 holding
    the bits of the unsigned stamp: each byte is masked out of the shifted value)."""
    o, start = 0, 0
    for k in range(ends.shape[0]):
        end = ends[k]
        stamp = stamps[k]
        i = start
        while i < end:
            size = _frame_size(data, i, end)
            for b in range(8):
                out[o + b] = (stamp >> (56 - 8 * b)) & 0xFF
            o += 8
            out[o:o + size] = data[i:i + size]
            o += size
            i += size
        start = end
