"""Shared fixtures: free UDP ports and processes that are always reaped."""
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


def free_udp_port() -> int:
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
def _declared_filter_parameters_live_for_one_test():
    """The parameters a filter declares (`params.declare_filter`) join the process's table: a test
    that flies a filter of the user's must not leave them to the next test."""
    from mavlink_bridge import params
    before = dict(params._DECLARED)
    yield
    params._DECLARED.clear()
    params._DECLARED.update(before)
