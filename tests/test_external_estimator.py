"""An estimator process of the user's in the loop (`--estimator external`): the example process
(examples/estimator_process.py: pymavlink and numpy, none of the package) flies the Box in lockstep
and a GUIDED take-off in real time over the wire contract of docs/external-estimator.md; a process
that dies is named; a filter that stalls, or gives NaN, is the user's bug, named and landed."""
import json
import os
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from conftest import REPO, free_udp_port, port_is_free
from quadsitl.fly import FlySpec, fly_in_process
from vehicle_client import Gcs

PROCESS = f"{sys.executable} {REPO}/examples/estimator_process.py"


def _fly(tmp_path, *args, timeout=300):
    out = tmp_path / "res.json"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "fly", *args, "--quiet", "--json", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=timeout)
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_the_example_process_imports_nothing_of_the_package():
    """It stands for a process in another language: pymavlink, numpy and the standard library."""
    text = open(f"{REPO}/examples/estimator_process.py").read()
    imports = {line.split()[1].split(".")[0] for line in text.splitlines() if line.startswith(("import ", "from "))}
    assert imports <= {"__future__", "math", "os", "signal", "socket", "sys", "time", "numpy", "pymavlink"}, imports


def test_the_example_process_flies_the_box_in_lockstep_and_is_scored_like_ins(tmp_path):
    proc, res = _fly(tmp_path, "box", "--estimator", "external", "--estimator-command", PROCESS,
                     "--tlog", str(tmp_path / "box.tlog"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert res["outcome"] == "COMPLETED" and res["estimator"] == "external" and res["scored_complete"]
    # its own filter, judged against truth: a plain Mahony + linear Kalman filter (seed 0: 0.32 m)
    assert res["position_rmse_m"] < 0.6 and res["attitude_rmse_deg"] < 2.5, res
    assert res["nees_samples"] > 1500 and 0.5 < res["nees_mean"] < 6.0, res  # from its ODOMETRY
    assert res["tracking_rmse_m"] < 0.6, res  # the vehicle flew on that estimate


def test_a_sweep_flies_the_example_process_in_its_workers(tmp_path):
    """Each run of the sweep starts its own stack and process on free ports (over UDP)."""
    out = tmp_path / "sweep.json"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "sweep", "hover", "--estimator", "external",
                           "--estimator-command", PROCESS, "--seeds", "2", "--duration", "25", "--json", str(out),
                           "--plot", str(tmp_path / "sweep.png"), "--quiet"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr  # TIMEOUT: cut short at 25 s by design
    runs = json.loads(out.read_text())["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all(r["estimator"] == "external" for r in runs), runs
    assert all(r["position_rmse_m"] < 0.8 and r["nees_samples"] > 100 for r in runs), runs
    assert runs[0]["position_rmse_m"] != runs[1]["position_rmse_m"]  # two flights, not one twice


@pytest.mark.realtime
def test_the_example_process_flies_in_real_time(tmp_path):
    """`quadsitl run --speed 4 --estimator external --estimator-command ...`: a ground station arms
    and takes off in GUIDED on the external estimate; Ctrl-C stops all of it, ports freed."""
    ports = [free_udp_port() for _ in range(5)]
    log = open(tmp_path / "run.log", "w")
    run = subprocess.Popen([sys.executable, "-m", "quadsitl", "run", "--speed", "4", "--estimator", "external",
                            "--estimator-command", PROCESS, "--sim-port", str(ports[0]),
                            "--estimator-port", str(ports[1]), "--vehicle-port", str(ports[2]),
                            "--gcs-port", str(ports[3]), "--out", f"127.0.0.1:{ports[4]}"],
                           cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    gcs = Gcs(ports[4])
    try:
        gcs.heartbeat(timeout=60)
        # GUIDED, then ARM, each once the external estimate allows it (a GNSS-aided position, home set)
        gcs.command_until_accepted(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, timeout=90)
        gcs.command_until_accepted(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=90)
        gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        gcs.wait_altitude(above_m=4.0, timeout=60)
    finally:
        gcs.close()
        run.send_signal(2)  # SIGINT
        rc = run.wait(timeout=20)
        log.close()
    text = (tmp_path / "run.log").read_text()
    assert rc == 0, text
    assert "estimator_process: on udp" in text  # the child was started, with its addresses
    deadline = time.monotonic() + 5
    while not all(port_is_free(p) for p in ports[:4]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(port_is_free(p) for p in ports[:4])


@pytest.mark.parametrize("args, words", [
    (["fly", "hover", "--estimator", "external"], "needs --estimator-command CMD"),
    (["fly", "hover", "--estimator", "external", "--estimator-command", PROCESS, "--in-process"], "flies over UDP"),
    (["fly", "hover", "--estimator-command", PROCESS], "--estimator-command needs --estimator external"),
    (["fly", "hover", "--estimator", "external", "--estimator-command", PROCESS, "--fly-on", "ins"], "no --fly-on"),
    (["fly", "hover", "--estimator", "external", "--estimator-command", "  "], "--estimator-command is empty"),
    (["fly", "hover", "--estimator", "external", "--estimator-command", "'mine"], "No closing quotation"),
    (["fly", "hover", "--estimator", "external", "--estimator-command", "./no_such_program --x"],
     "'./no_such_program' is not a program here"),
    (["sweep", "hover", "--estimator", "external"], "needs --estimator-command CMD"),
    (["run", "--estimator-command", "x"], "--estimator-command needs --estimator external"),
    (["run", "--estimator", "external", "--estimator-command", " "], "--estimator-command is empty"),
    (["run", "--estimator", "external", "--also-estimator", "seed", "--monitor", "127.0.0.1:9"], "does not start"),
])
def test_wrong_uses_are_refused_before_anything_starts(args, words):
    proc = subprocess.run([sys.executable, "-m", "quadsitl", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and words in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.realtime  # timed against the stack's 15 s of silence, on the wall clock
@pytest.mark.parametrize("verbose", [(), ("--verbose",)])
def test_a_process_that_dies_is_named_with_its_last_words(tmp_path, verbose):
    """Also with --verbose, where the stack's log is echoed as it comes (it went to the terminal
    alone before, and the death was named after the 15 s of silence, without its last words)."""
    from quadmodel.jit import ensure_compiled
    ensure_compiled()  # what a fly compiles first (on a fresh machine) is not what is timed here
    dying = f"{sys.executable} -c \"import sys; print('mine: no calibration file'); sys.exit(3)\""  # on stdout
    t0 = time.monotonic()
    proc, res = _fly(tmp_path, "hover", "--estimator", "external", "--estimator-command", dying, *verbose)
    assert proc.returncode == 1 and res["outcome"] == "ESTIMATOR_FAILED", proc.stdout + proc.stderr
    assert "mine: no calibration file" in res["estimator_error"] and "status 3" in res["estimator_error"]
    assert "mine: no calibration file" in proc.stdout  # under the table
    assert time.monotonic() - t0 < 14  # named at once, not after the stack's 15 s silence
    assert ("quadsitl run: the estimator exited" in proc.stderr) == bool(verbose)  # echoed with --verbose


def test_a_process_that_goes_silent_in_flight_is_named_and_landed(tmp_path):
    """The process stays alive but stops answering 20 s in: the vehicle decides on without
    estimates, its EKF failsafe lands, and fly ends there with ESTIMATOR_FAILED saying why."""
    proc, res = _fly(tmp_path, "hover", "--estimator", "external", "--estimator-command",
                     f"{sys.executable} {REPO}/tests/silent_estimator.py", "--tlog", str(tmp_path / "s.tlog"))
    assert proc.returncode == 1 and res["outcome"] == "ESTIMATOR_FAILED", proc.stdout + proc.stderr
    assert "the estimator went silent in flight" in res["estimator_error"] and "EKF failsafe: estimator silent" in \
        res["estimator_error"]
    assert 20.0 < res["sim_duration_s"] < 25.0, res  # the failsafe took over, and the flight ended there


STUCK = '''
import sys
sys.path.insert(0, {examples!r})
from my_filter import MyFilter


class Stuck(MyFilter):
    """MyFilter that never returns from a GNSS update 20 s into the flight."""

    def _gnss(self, t, p_ned, v_ned, accuracy):
        while t > 20_000_000:
            pass
        return super()._gnss(t, p_ned, v_ned, accuracy)


class Nan(MyFilter):
    """MyFilter whose state turns NaN 20 s into the flight."""

    def _gnss(self, t, p_ned, v_ned, accuracy):
        super()._gnss(t, p_ned, v_ned, accuracy)
        if t > 20_000_000:
            self.x = self.x * float("nan")
'''


def test_a_filter_that_stalls_is_stopped_by_the_watchdog_named_and_landed(tmp_path, monkeypatch):
    import runtime.watchdog
    monkeypatch.setattr(runtime.watchdog, "STALL_S", 2.0)
    path = tmp_path / "stuck.py"
    path.write_text(STUCK.format(examples=f"{REPO}/examples"))
    res = fly_in_process(FlySpec("hover", f"{path}:Stuck", seed=1))
    assert res["outcome"] == "ESTIMATOR_FAILED", res["outcome"]
    assert "no answer to one sample in 2 s of CPU time" in res["estimator_error"]
    assert f'File "{path}"' in res["estimator_error"] and "while t > 20_000_000" in res["estimator_error"]
    assert 20.0 < res["sim_duration_s"] < 25.0  # the failsafe took over, and the flight ended there


def test_a_filter_that_gives_nan_is_named_and_landed(tmp_path):
    path = tmp_path / "nan.py"
    path.write_text(STUCK.format(examples=f"{REPO}/examples"))
    res = fly_in_process(FlySpec("hover", f"{path}:Nan", seed=1))
    assert res["outcome"] == "ESTIMATOR_FAILED", res["outcome"]
    assert "FloatingPointError: Nan gave a non-finite estimate at t = 20.1" in res["estimator_error"]
    assert "position (nan, nan, nan)" in res["estimator_error"]
    assert 20.0 < res["sim_duration_s"] < 25.0


def test_a_flight_without_covariance_says_why_it_has_no_nees(tmp_path):
    """A flight's tlog without its estimator's ODOMETRY (an external estimator that sends none):
    the NEES is null and the result says why, in the table too."""
    import numpy as np

    from quadsitl.flightdata import FlightData, _no_nees_reason, read_tlog, score
    from quadsitl.fly import format_table
    tlog = str(tmp_path / "h.tlog")
    fly_in_process(FlySpec("hover", "ins", 0, 25.0), tlog_path=tlog)
    res = score(FlightData.from_messages([m for m in read_tlog(tlog) if m.get_type() != "ODOMETRY"]))
    assert res["position_rmse_m"] is not None and res["nees_mean"] is None and res["nees_samples"] == 0
    assert "sent no ODOMETRY" in res["nees_note"] and "sent no ODOMETRY" in format_table(res)
    assert "nees_note" not in score(FlightData.from_tlog(tlog))  # with it, a NEES and no note
    n = 3
    none = {"odo_p": np.full((n, 3), np.nan), "cov_p": np.full((n, 3, 3), np.nan)}
    assert "sent no ODOMETRY" in _no_nees_reason(none)
    unknown = {"odo_p": np.zeros((n, 3)), "cov_p": np.full((n, 3, 3), np.nan)}
    assert "never finite and positive definite" in _no_nees_reason(unknown)


def test_the_child_gets_its_addresses_in_its_environment_and_its_arguments():
    from quadsitl.run import external_command, external_environment
    env = external_environment(1000, 1001, ["127.0.0.1:1002", "127.0.0.1:1003"])
    assert env == {"QUADSITL_SIM_ADDR": "127.0.0.1:1000", "QUADSITL_ESTIMATOR_ADDR": "127.0.0.1:1001",
                   "QUADSITL_ESTIMATE_TO": "127.0.0.1:1002,127.0.0.1:1003"}
    assert external_command("./mine --bind {bind} --sim={sim} 'two words'", env) == [
        "./mine", "--bind", "127.0.0.1:1001", "--sim=127.0.0.1:1000", "two words"]
    assert os.environ.get("QUADSITL_SIM_ADDR") is None  # ours is not touched: the child's only
