"""A UDP proxy that loses, duplicates, delays and so reorders datagrams, for the link tests.

One proxy stands for one link: it listens on its own port and forwards what each client sends
it to the server's address from a socket of that client's own (as a NAT does: the server sees
one peer per client, as without the proxy), and what the server sends to that socket back to
the client. Each datagram
is dropped with probability `loss`, sent twice with probability `duplicate`, and held for a
uniform delay in [0, max_delay_s] (datagrams overtake each other: reordering). A seeded random
stream makes the decisions; the timing is the wall clock's, as on a real link.
"""
from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time


class LossyProxy:
    def __init__(self, server: tuple[str, int], loss: float = 0.2, duplicate: float = 0.02,
                 max_delay_s: float = 0.002, seed: int = 0) -> None:
        self.server = server
        self.loss, self.duplicate, self.max_delay_s = loss, duplicate, max_delay_s
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.upstream: dict = {}  # client address -> the socket that speaks for it to the server
        self.clients: dict = {}  # that socket -> the client address
        self.counts = {"forwarded": 0, "dropped": 0, "duplicated": 0}
        self._queue: list = []  # (due wall time, order, socket, datagram, to)
        self._order = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _schedule(self, sock, data: bytes, to) -> None:
        rng = self.rng
        if rng.random() < self.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if rng.random() < self.duplicate else 1
        self.counts["duplicated"] += copies - 1
        for _ in range(copies):
            self._order += 1
            due = time.monotonic() + rng.uniform(0.0, self.max_delay_s)
            heapq.heappush(self._queue, (due, self._order, sock, data, to))

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, to = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, to)
                    self.counts["forwarded"] += 1
                except OSError:
                    pass
            timeout = max(0.0, self._queue[0][0] - now) if self._queue else 0.05
            ready, _, _ = select.select((self.sock, *self.clients), (), (), min(timeout, 0.05))
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65536)
                except OSError:
                    continue
                if sock is self.sock:  # from a client: on to the server, from its own socket
                    up = self.upstream.get(addr)
                    if up is None:
                        up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        up.bind(("127.0.0.1", 0))
                        self.upstream[addr], self.clients[up] = up, addr
                    self._schedule(up, data, self.server)
                else:  # from the server: back to the client this socket speaks for
                    self._schedule(self.sock, data, self.clients[sock])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for sock in (self.sock, *self.clients):
            sock.close()
