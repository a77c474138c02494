"""Transports move datagrams; they neither frame nor parse (that is `mavlink_bridge.codec`).

- `UdpTransport`: one bound UDP socket, the processes' transport. Fan-out to fixed `outs` and to
  learned peers (whoever sent us a valid message: the simulator sends its sensors to whoever
  writes to it), peers silent for `peer_timeout_s` forgotten, at most `max_peers`.
- In memory: the in-process runner (`runtime.lockstep`) hands each node's datagrams to the next
  node as bytes, in the order the processes would receive them. There is no object for it: a
  datagram is passed, not queued.
- Tlogs: `mavlink_bridge.tlog` (`TlogWriter` records, `TlogReader` reads back).

pymavlink's `mavutil.mavudp` replies only to the last sender and sends one frame per datagram; the
simulator needs fan-out to several peers and several frames per datagram, hence this class.
Clients (your scripts, the tests) use `mavutil` as usual.
"""
from __future__ import annotations

import logging
import select
import socket
import time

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


class UdpTransport:
    """A bound UDP socket. Peers are whoever `heard()` says sent us messages, then the fixed `outs`
    (a datagram for every peer goes to them in that order)."""

    def __init__(self, bind: tuple[str, int] | None, outs=(), max_peers: int = 16, peer_timeout_s: float = 10.0,
                 blocking: bool = True) -> None:
        if bind is not None and not 0 <= bind[1] <= 65535:
            raise ValueError(f"port must be in 0..65535, got {bind[1]}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind if bind is not None else ("127.0.0.1", 0))
        except OSError as err:
            self.sock.close()
            raise OSError(f"cannot bind UDP {bind[0]}:{bind[1]}: {err.strerror}") from None
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setblocking(blocking)
        self.address = self.sock.getsockname()
        self.peers: list[tuple[str, int]] = [tuple(o) for o in outs]
        self.fixed = frozenset(self.peers)  # --out addresses: never expire
        self._heard: dict[tuple[str, int], float] = {}  # learned peer -> wall time last heard
        self.max_peers = max_peers
        self.peer_timeout_s = peer_timeout_s

    def send(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        """Send one datagram to one address or to every peer."""
        if not data:
            return
        for addr in ((to,) if to is not None else self.peers):
            try:
                self.sock.sendto(data, addr)
            except OSError as err:  # e.g. ECONNREFUSED from an earlier send to a closed port
                log.debug("send to %s:%s failed: %s", addr[0], addr[1], err)

    def receive(self, timeout_s: float | None) -> tuple[bytes, tuple[str, int]] | None:
        """Wait up to timeout_s (None: forever, 0: poll) for one datagram: (bytes, sender), or None.
        Raises `Shutdown` once SIGINT/SIGTERM arrived (see signals.py)."""
        STOP.check()
        ready, _, _ = select.select((self.sock, STOP.wake_fd), (), (),
                                    None if timeout_s is None else max(0.0, timeout_s))
        if STOP.wake_fd in ready:
            STOP.drain()
            STOP.check()
        if self.sock not in ready:
            return None
        return self.read()

    def read(self) -> tuple[bytes, tuple[str, int]] | None:
        """One datagram if one is waiting (the socket must be readable or non-blocking), else None."""
        try:
            return self.sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as err:  # ICMP port unreachable reported on the next recv
            log.debug("recv failed: %s", err)
            return None

    def heard(self, addr: tuple[str, int]) -> None:
        """addr sent us valid messages: it is (still) a peer, unless there are max_peers already."""
        if addr in self.fixed:
            return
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
        # before the --out addresses (loggers, monitors): in lockstep the peers that take part
        # are waiting for the datagram, and each sendto delays the next by its syscall
        self.peers.insert(len(self.peers) - sum(1 for p in self.peers if p in self.fixed), addr)
        log.info("new peer %s:%s", addr[0], addr[1])

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
