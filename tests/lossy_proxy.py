"""UDP proxies that lose, duplicate, delay and so reorder datagrams, for the link tests.

One proxy stands for one link: it listens on its own port and forwards what each client sends
it to the server's address from a socket of that client's own (as a NAT does: the server sees
one peer per client, as without the proxy), and what the server sends to that socket back to
the client. Each datagram is dropped with probability `loss`, sent twice with probability
`duplicate`, and held for a uniform delay in [0, max_delay_s] (datagrams overtake each other:
reordering). A seeded random stream per link makes the decisions; the timing is the wall
clock's, as on a real link.

The proxies of a stack run in a process of their own (`ProxyProcess`, which starts this file as
a script), one select loop for all of its links: thousands of datagrams a second through Python
threads in the test's own process would contend for its interpreter lock with the ground
station's threads, and their stalls are bursts of loss on every link at once.

  python tests/lossy_proxy.py --loss 0.2,0,0.2,0.2 --seed 10 HOST:PORT [HOST:PORT ...]

prints one JSON line with the listening ports (in the order of the servers), runs until SIGTERM
or SIGINT, then prints one JSON line with each link's counts.
"""
from __future__ import annotations

import argparse
import heapq
import json
import random
import select
import signal
import socket
import subprocess
import sys
import time


class LossyLink:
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

    def schedule(self, queue: list, order: int, sock, data: bytes, to) -> int:
        rng = self.rng
        if rng.random() < self.loss:
            self.counts["dropped"] += 1
            return order
        copies = 2 if rng.random() < self.duplicate else 1
        self.counts["duplicated"] += copies - 1
        for _ in range(copies):
            order += 1
            heapq.heappush(queue, (time.monotonic() + rng.uniform(0.0, self.max_delay_s), order, self, sock, data, to))
        return order

    def receive(self, sock, queue: list, order: int) -> int:
        try:
            data, addr = sock.recvfrom(65536)
        except OSError:
            return order
        if sock is self.sock:  # from a client: on to the server, from its own socket
            up = self.upstream.get(addr)
            if up is None:
                up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                up.bind(("127.0.0.1", 0))
                self.upstream[addr], self.clients[up] = up, addr
            return self.schedule(queue, order, up, data, self.server)
        return self.schedule(queue, order, self.sock, data, self.clients[sock])  # back to its client

    def close(self) -> None:
        for sock in (self.sock, *self.clients):
            sock.close()


class Stop(Exception):
    pass


def serve(links: list[LossyLink]) -> None:
    """Forward until SIGTERM or SIGINT."""
    def stop(signum, frame):
        raise Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    owner: dict = {}
    queue: list = []  # (due wall time, order, link, socket, datagram, to)
    order = 0
    try:
        while True:
            now = time.monotonic()
            while queue and queue[0][0] <= now:
                _, _, link, sock, data, to = heapq.heappop(queue)
                try:
                    sock.sendto(data, to)
                    link.counts["forwarded"] += 1
                except OSError:
                    pass
            for link in links:
                owner[link.sock] = link
                for up in link.clients:
                    owner[up] = link
            timeout = max(0.0, queue[0][0] - now) if queue else 0.05
            ready, _, _ = select.select(list(owner), (), (), min(timeout, 0.05))
            for sock in ready:
                order = owner[sock].receive(sock, queue, order)
    except Stop:
        pass


class ProxyProcess:
    """The lossy links of one stack, in a child process started with `processes` (the tests'
    fixture: killed at teardown in any case). `ports[i]` stands for `servers[i]`; `counts()`
    stops the proxies and returns each link's counts."""

    def __init__(self, processes, servers, losses, seed: int, duplicate: float = 0.02,
                 max_delay_s: float = 0.002) -> None:
        self.proc = processes.start(
            __file__, "--loss", ",".join(f"{x:g}" for x in losses), "--seed", str(seed), "--duplicate",
            str(duplicate), "--max-delay", str(max_delay_s), *(f"{h}:{p}" for h, p in servers),
            stdout=subprocess.PIPE, stderr=None)
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the proxy process exited at start (status {self.proc.wait(5)})")
        self.ports = json.loads(line)["ports"]
        self._counts = None

    def counts(self) -> list[dict]:
        if self._counts is None:
            self.proc.send_signal(signal.SIGTERM)
            out, _ = self.proc.communicate(timeout=10)
            self._counts = json.loads(out.splitlines()[-1])["counts"]
        return self._counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("servers", nargs="+", metavar="HOST:PORT")
    ap.add_argument("--loss", default="0.2", help="loss probability, one for all or one per server (comma-separated)")
    ap.add_argument("--duplicate", type=float, default=0.02)
    ap.add_argument("--max-delay", type=float, default=0.002, metavar="S")
    ap.add_argument("--seed", type=int, default=0, help="link i draws from random.Random(seed + i)")
    args = ap.parse_args()
    losses = [float(x) for x in args.loss.split(",")]
    if len(losses) == 1:
        losses *= len(args.servers)
    if len(losses) != len(args.servers) or not all(0.0 <= x <= 1.0 for x in losses):
        ap.error(f"--loss needs 1 or {len(args.servers)} probabilities in [0, 1], got {args.loss!r}")
    servers = [(s.rsplit(":", 1)[0], int(s.rsplit(":", 1)[1])) for s in args.servers]
    links = [LossyLink(srv, loss, args.duplicate, args.max_delay, args.seed + i)
             for i, (srv, loss) in enumerate(zip(servers, losses))]
    print(json.dumps({"ports": [link.port for link in links]}), flush=True)
    try:
        serve(links)
    finally:
        print(json.dumps({"counts": [link.counts for link in links]}), flush=True)
        for link in links:
            link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
