"""A MAVLink 2 endpoint on one UDP socket: framing by pymavlink, datagrams by us.

pymavlink's `mavutil.mavudp` replies only to the last sender and sends one frame per datagram.
The lockstep links need fan-out to several peers (estimator and vehicle both read the sensors)
and several frames in one datagram (one wake-up per tick instead of three, see
../shared/PERFORMANCE.md), so this class owns the socket and uses pymavlink's `MAVLink` object
for packing and parsing only. Each datagram is parsed on its own: a truncated frame cannot
swallow the start of the next datagram.
"""
from __future__ import annotations

import logging
import select
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import wire
from .signals import STOP

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port), with a clear error for anything else."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    try:
        port_n = int(port)
    except ValueError:
        raise ValueError(f"port must be an integer in 1..65535, got {port!r} in {text!r}") from None
    if not 0 < port_n < 65536:
        raise ValueError(f"port must be in 1..65535, got {port_n} in {text!r}")
    return host, port_n


@dataclass
class LinkStats:
    bad_frames: int = 0  # bad CRC, unknown message id, bad prefix, truncated frame
    bad_frame_kinds: dict = field(default_factory=dict)


class MavLink2Udp:
    """Bound UDP socket + pymavlink codec. Peers are the fixed `outs` plus whoever sends to us."""

    def __init__(self, bind: tuple[str, int] | None, outs=(), source_system: int = 1, source_component: int = 1,
                 max_peers: int = 16, learn_peers: bool = True, peer_timeout_s: float = 10.0,
                 fast_types=()) -> None:
        if bind is not None and not 0 <= bind[1] <= 65535:
            raise ValueError(f"port must be in 0..65535, got {bind[1]}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind if bind is not None else ("127.0.0.1", 0))
        except OSError as err:
            self.sock.close()
            raise OSError(f"cannot bind UDP {bind[0]}:{bind[1]}: {err.strerror}") from None
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.address = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, source_system, source_component)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self.peers: list[tuple[str, int]] = [tuple(o) for o in outs]
        self._fixed = set(self.peers)  # --out addresses: never expire
        self._heard: dict[tuple[str, int], float] = {}  # learned peer -> wall time last heard
        self.max_peers = max_peers
        self.learn_peers = learn_peers
        self.peer_timeout_s = peer_timeout_s
        self.skip_ids: frozenset = frozenset()  # message ids `receive` does not decode (see parse)
        # Message classes decoded by wire.FrameDecoder (struct, CRC checked) into light records
        # instead of pymavlink messages: for the per-tick traffic of the lockstep links.
        self._decoder = wire.FrameDecoder(fast_types) if fast_types else None
        self.stats = LinkStats()

    # --- sending ----------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        """Frame one message with our system/component ids and the next sequence number."""
        return wire.pack_next(msg, self.mav)

    def send(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        """Send one datagram (one or more packed frames) to one address or to every peer."""
        for addr in ((to,) if to is not None else self.peers):
            try:
                self.sock.sendto(data, addr)
            except OSError as err:  # e.g. ECONNREFUSED from an earlier send to a closed port
                log.debug("send to %s:%s failed: %s", addr[0], addr[1], err)

    # --- receiving --------------------------------------------------------------------------
    def receive(self, timeout_s: float | None) -> tuple[list, tuple[str, int]] | None:
        """Wait up to timeout_s (None: forever, 0: poll) for one datagram; return its messages and sender.

        Returns None at once when SIGINT/SIGTERM arrives (see signals.py); raises Shutdown then.
        """
        STOP.check()
        ready, _, _ = select.select((self.sock, STOP.wake_fd), (), (),
                                    None if timeout_s is None else max(0.0, timeout_s))
        if STOP.wake_fd in ready:
            STOP.drain()
            STOP.check()
        if self.sock not in ready:
            return None
        try:
            data, addr = self.sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as err:  # ICMP port unreachable reported on the next recv
            log.debug("recv failed: %s", err)
            return None
        msgs = self.parse(data, self.skip_ids)
        if msgs and self.learn_peers and addr not in self._fixed:
            self._learn(addr)
        return msgs, addr

    def _learn(self, addr) -> None:
        now = time.monotonic()
        known = addr in self._heard
        self._heard[addr] = now
        if known:
            return
        for old, heard in list(self._heard.items()):  # forget peers silent for peer_timeout_s
            if now - heard > self.peer_timeout_s:
                del self._heard[old]
                self.peers.remove(old)
                log.info("peer %s:%s silent for %.0f s: forgotten", old[0], old[1], now - heard)
        if len(self.peers) >= self.max_peers:
            del self._heard[addr]
            log.warning("already %d peers: ignoring %s:%s", len(self.peers), addr[0], addr[1])
            return
        self.peers.append(addr)
        log.info("new peer %s:%s", addr[0], addr[1])

    def parse(self, data: bytes, skip_ids: frozenset = frozenset()) -> list:
        """Valid messages of one datagram (records for `fast_types`, pymavlink messages otherwise);
        bad frames are counted, never raised."""
        if self._decoder is not None:
            return self._decoder.parse(data, skip_ids, self._parse_pymavlink)
        return self._parse_pymavlink(data, skip_ids)

    def _parse_pymavlink(self, data: bytes, skip_ids: frozenset = frozenset()) -> list:
        """Valid messages of one datagram; bad frames are counted, never raised.

        skip_ids: message ids the caller has no use for. Their frames are cut out by reading
        only the header's length and id, and so are not decoded (a HIL_ACTUATOR_CONTROLS costs
        8 us to decode). Frames are otherwise left to pymavlink, CRC checks included.
        """
        if skip_ids:
            data = _without(data, skip_ids)
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        out = []
        try:
            msgs = p.parse_buffer(data) or []
        except Exception as err:  # pymavlink raises on some malformed input even when robust
            self._bad(f"parser error: {err}")
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._bad(getattr(m, "reason", "bad data"))
            else:
                out.append(m)
        if len(p.buf) - p.buf_index > 0:
            self._bad("truncated frame")
        return out

    def _bad(self, reason: str) -> None:
        kinds = self.stats.bad_frame_kinds
        key = reason.split(" ")[0] if reason else "bad"
        kinds[key] = kinds.get(key, 0) + 1
        self.stats.bad_frames += 1

    def close(self) -> None:
        self.sock.close()


def _without(data: bytes, skip_ids: frozenset) -> bytes:
    """data minus the MAVLink frames whose message id is in skip_ids. MAVLink 2 header: marker
    0xFD, payload length, incompat flags (bit 0: signed, 13 more bytes), ..., id in bytes 7-9;
    MAVLink 1: marker 0xFE, length, ..., id in byte 5. Anything else ends the walk: the rest is
    left to pymavlink's robust parser."""
    i, n, kept = 0, len(data), []
    while i < n:
        marker = data[i]
        if marker == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif marker == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
            msgid = data[i + 5]
        else:
            kept.append(data[i:])
            break
        if msgid not in skip_ids:
            kept.append(data[i:i + size])
        i += size
    return b"".join(kept)
