"""Shared fixtures: free UDP ports and processes that are always reaped."""
import itertools
import os
import signal
import socket
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def pytest_configure(config):
    """Compile the kernels (or find them in the cache) once, here, before pytest-xdist starts its
    workers: on a fresh install two workers would otherwise each compile them at once, and the
    first flight of each would spend that half minute inside a test's time-outs."""
    if hasattr(config, "workerinput"):
        return  # a worker: the controller has done it
    from quadmodel.jit import ensure_compiled
    ensure_compiled()


# A test's port is chosen here and bound by a child process seconds later. Linux hands out the
# ports of bind(0) from ip_local_port_range (32768-60999 by default), so with pytest-xdist the
# other worker's bind(0) could take it in between: each worker (and a run without xdist) chooses
# from a range of its own below that one instead, from a start of its own (and below the range
# `quadsitl fly` draws its stack's ports from, 15000-31999).
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")  # gw0, gw1, ...; "" without xdist
_SLOT = int(_WORKER[2:]) + 1 if _WORKER[:2] == "gw" and _WORKER[2:].isdigit() else 0
_PORTS = range(10_000 + 1000 * _SLOT, 11_000 + 1000 * _SLOT) if _SLOT <= 4 else None
_NEXT_PORT = itertools.count(os.getpid() % 1000)


def free_udp_port() -> int:
    if _PORTS is not None:
        for _ in range(len(_PORTS)):
            port = _PORTS[next(_NEXT_PORT) % len(_PORTS)]
            if port_is_free(port):
                return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


class Processes:
    """Start Python modules as child processes; every one is killed and reaped at teardown."""

    def __init__(self):
        self.children = []

    def start(self, *args, **kwargs) -> subprocess.Popen:
        options = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        options.update(kwargs)  # e.g. stdout to a log file for a long, chatty child
        proc = subprocess.Popen([sys.executable, *args], cwd=REPO, **options)
        self.children.append(proc)
        return proc

    def stop_all(self):
        for proc in self.children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
            proc.communicate(timeout=10)


@pytest.fixture
def processes():
    procs = Processes()
    yield procs
    procs.stop_all()


@pytest.fixture
def vehicle_stack(tmp_path):
    """`quadsitl run --lockstep --seed 1` on free ports; telemetry to `gcs_port` (listen there) and
    to `clock` (a SimClock: the vehicle's simulated time, for waits in simulated seconds)."""
    from vehicle_client import RunStack, SimClock
    clock_port = free_udp_port()
    stack = RunStack(tmp_path, "--out", f"127.0.0.1:{clock_port}")
    stack.clock = SimClock(clock_port)
    yield stack
    stack.clock.close()
    stack.stop()


@pytest.fixture(autouse=True)
def _no_kept_lqr_designs(monkeypatch):
    """The tests design every lossy-link LQR law they fly (the user's cache folder would make
    them test the file a run before left there); the processes they start use the cache."""
    import flight.lqr_tracking as lt
    monkeypatch.setattr(lt, "_design_folder", lambda: None)


@pytest.fixture(autouse=True)
def _declared_filter_parameters_live_for_one_test():
    """The parameters a filter declares (`params.declare_filter`) join the process's table: a test
    that flies a filter of the user's must not leave them to the next test."""
    from mavlink_bridge import params
    before = dict(params._DECLARED)
    yield
    params._DECLARED.clear()
    params._DECLARED.update(before)
