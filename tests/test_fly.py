"""quadsitl fly and quadsitl sweep: a mission flown end to end over UDP, its tlog, its numbers, and
the in-process path of the sweep giving the same numbers."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import REPO
from vehicle_client import Gcs, RunStack
from mavlink_bridge.tlog import TlogReader
from quadsitl.flightdata import FlightData, read_tlog
from quadsitl.fly import RESULT_KEYS, FlySpec, fly_in_process

# Everything but the wall clock must be equal between two runs of one flight.
WALL_KEYS = {"wall_s", "realtime_factor", "tlog", "report"}


def _quadsitl(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "quadsitl", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def _fly(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    proc = _quadsitl("fly", *args, "--json", str(out), "--tlog", str(tmp_path / f"{name}.tlog"))
    assert out.exists(), proc.stderr
    return proc, json.loads(out.read_text())


def _numbers(res: dict) -> dict:
    return {k: v for k, v in res.items() if k not in WALL_KEYS}


@pytest.fixture(scope="module")
def short_hover(tmp_path_factory):
    """A 30 s Hover over UDP with a parameter set: take-off and 15 s of the scenario."""
    tmp = tmp_path_factory.mktemp("fly")
    return tmp, *_fly(tmp, "a", "hover", "--duration", "30", "--seed", "2", "--set", "EKF_BARO_NOISE=3")


def test_a_flight_cut_short_says_so_and_still_scores_what_it_flew(short_hover):
    _, proc, res = short_hover
    assert proc.returncode == 1 and res["outcome"] == "TIMEOUT"
    assert set(RESULT_KEYS) <= set(res)
    assert res["sim_duration_s"] == pytest.approx(30.0, abs=0.11)
    assert 5.0 < res["scored_from_s"] < 12.0 and res["scored_to_s"] <= 30.0  # after take-off
    assert 0.05 < res["position_rmse_m"] < 1.0 and res["settings"] == {"EKF_BARO_NOISE": 3.0}
    assert "t =" in proc.stderr and "flying" in proc.stderr  # progress while it flew
    assert "outcome" in proc.stdout and "TIMEOUT" in proc.stdout  # the table


def test_the_same_seed_flies_the_same_numbers_and_another_seed_does_not(short_hover, tmp_path):
    _, _, first = short_hover
    _, again = _fly(tmp_path, "b", "hover", "--duration", "30", "--seed", "2", "--set", "EKF_BARO_NOISE=3")
    assert _numbers(again) == _numbers(first)
    _, other = _fly(tmp_path, "c", "hover", "--duration", "30", "--seed", "3", "--set", "EKF_BARO_NOISE=3")
    assert other["position_rmse_m"] != first["position_rmse_m"]


def test_the_in_process_path_gives_the_numbers_of_the_udp_flight(short_hover):
    _, _, udp = short_hover
    spec = FlySpec("hover", "ins", 2, 30.0, (("EKF_BARO_NOISE", 3.0),))
    assert _numbers(fly_in_process(spec)) == _numbers(udp)
    default = fly_in_process(FlySpec("hover", "ins", 2, 30.0))
    assert default["nees_mean"] != udp["nees_mean"]  # the setting reached the estimator process


def _streams(path) -> dict:
    """The frames of a tlog by who sent them: the simulator (25), the estimator (26), the ground
    station (255), the vehicle's commands to the simulator (forwarded in the simulator's
    datagrams) and its telemetry (1), each in record order."""
    out = {}
    for _, f in TlogReader(str(path)).records():
        sysid, comp = (f[5], f[6]) if f[0] == 0xFD else (f[3], f[4])
        msgid = f[7] | f[8] << 8 | f[9] << 16 if f[0] == 0xFD else f[5]
        if (sysid, comp) == (1, 1):
            name = "commands" if msgid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS else "telemetry"
        else:
            name = {25: "simulator", 26: "estimator", 190: "ground station"}[comp]
        out.setdefault(name, []).append(bytes(f))
    return out


def test_the_same_flight_over_udp_and_in_memory_is_the_same_bytes(short_hover, tmp_path):
    """The one runtime: three processes over UDP and the same nodes in one process make the same
    frames, byte for byte, from every source; the vehicle's telemetry differs only in what the
    wall clock writes (SYSTEM_TIME's UNIX time, and the heartbeats a vehicle sends while it
    waits for the simulator, which shift its sequence numbers)."""
    tmp, _, _ = short_hover
    udp = _streams(tmp / "a.tlog")
    fly_in_process(FlySpec("hover", "ins", 2, 30.0, (("EKF_BARO_NOISE", 3.0),)), str(tmp_path / "m.tlog"))
    mem = _streams(tmp_path / "m.tlog")
    assert set(udp) == set(mem) == {"simulator", "estimator", "ground station", "commands", "telemetry"}
    for name in ("simulator", "estimator", "ground station", "commands"):
        a, b = udp[name], mem[name]
        n = min(len(a), len(b))
        assert n > 300 and a[:n] == b[:n], name  # over UDP the simulator may fly a tick or two more
        assert abs(len(a) - len(b)) <= 10, (name, len(a), len(b))
    parser = mavlink.MAVLink(None, 0, 0)

    def values(frames):
        out = []
        for f in frames:
            m = parser.parse_buffer(f)[0]
            d = m.to_dict()
            d.pop("time_unix_usec", None)
            out.append(d)
        return out

    a, b = values(udp["telemetry"]), values(mem["telemetry"])
    start = a.index(b[0])  # the heartbeats before the clock started
    assert start <= 5 and all(d["mavpackettype"] == "HEARTBEAT" for d in a[:start])
    n = min(len(a) - start, len(b))
    assert n > 1000 and a[start:start + n] == b[:n]


def test_the_tlog_holds_every_source_and_parses_with_pymavlink(short_hover):
    tmp, _, _ = short_hover
    path = str(tmp / "a.tlog")
    conn = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    seen, count = set(), 0
    while (m := conn.recv_match()) is not None:
        count += 1
        seen.add((m.get_srcComponent(), m.get_type()))
    conn.close()
    assert count == len(read_tlog(path, skip=frozenset()))  # every record is one frame pymavlink reads
    for source in ((25, "HIL_STATE_QUATERNION"), (25, "HIGHRES_IMU"), (1, "HIL_ACTUATOR_CONTROLS"),
                   (26, "ODOMETRY"), (26, "LOCAL_POSITION_NED"), (1, "POSITION_TARGET_LOCAL_NED"),
                   (1, "MISSION_CURRENT"), (190, "MISSION_ITEM_INT"), (190, "TIMESYNC")):
        assert source in seen, source
    data = FlightData.from_tlog(path)
    assert len(data.truth) == pytest.approx(300, abs=5)  # 10 Hz for 30 s


def test_the_box_completes_within_the_targets_over_udp(tmp_path):
    proc, res = _fly(tmp_path, "box", "box", "--seed", "0")
    assert proc.returncode == 0 and res["outcome"] == "COMPLETED", proc.stderr[-2000:]
    assert res["scored_to_s"] - res["scored_from_s"] == pytest.approx(200.0, abs=2.0)  # the seed's 6 segments
    assert res["seed_score_m"] <= 0.5 and res["tracking_rmse_m"] <= 1.0 and res["saturated_ticks"] == 0
    assert 1.0 < res["nees_mean"] < 6.0 and res["attitude_rmse_deg"] < 2.0


def test_the_hover_completes_within_its_target():
    res = fly_in_process(FlySpec("hover", "ins", 0))
    assert res["outcome"] == "COMPLETED"
    assert res["scored_to_s"] - res["scored_from_s"] == pytest.approx(200.0, abs=1.5)
    assert res["seed_score_m"] <= 0.35


def test_bad_arguments_are_refused_with_the_reason(tmp_path):
    bad_file = tmp_path / "bad.waypoints"
    bad_file.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t91.5\t0\t0\t1\n")
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n")
    for args, fragment in ((["hover", "--set", "NOPE=1"], "NOPE: no such parameter"),
                           (["hover", "--set", "SEED_QT_GPS=-1"], "SEED_QT_GPS=-1"),
                           (["hover", "--duration", "0"], "--duration"),
                           ([str(tmp_path / "missing.waypoints")], "missing.waypoints"),
                           ([str(bad_file)], "bad.waypoints"),
                           ([str(empty)], "empty.waypoints: the mission has no items"),
                           (["hover", "--seed", "-1"], "--seed must be >= 0"),
                           (["hover", "--fault", "rotor=5,0.5"], "rotor"),
                           (["hover", "--json", str(tmp_path / "no" / "r.json")], "no folder")):
        proc = _quadsitl("fly", *args, timeout=60)
        assert proc.returncode == 2 and fragment in proc.stderr, (args, proc.stderr)


def test_a_sweep_run_is_the_fly_run_and_dask_gives_the_local_numbers(short_hover, tmp_path):
    """Every run of `quadsitl sweep` is the run of `quadsitl fly` with its settings and seed, on
    local workers and on a Dask cluster alike."""
    distributed = pytest.importorskip("distributed")
    _, _, udp = short_hover
    args = ["hover", "--set", "EKF_BARO_NOISE=3,20", "--seeds", "1", "--duration", "30", "--plot", ""]
    local = _quadsitl("sweep", *args, "--seed-offset", "2", "--workers", "2", "--json", str(tmp_path / "l.json"))
    assert local.returncode == 0, local.stderr
    runs = json.loads((tmp_path / "l.json").read_text())["runs"]
    assert len(runs) == 2 and _numbers(runs[0]) == _numbers(udp)
    assert runs[1]["settings"] == {"EKF_BARO_NOISE": 20.0} and runs[1]["position_rmse_m"] != udp["position_rmse_m"]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = _quadsitl("sweep", *args, "--seed-offset", "2", "--scheduler", cluster.scheduler_address,
                           "--json", str(tmp_path / "d.json"))
    assert remote.returncode == 0, remote.stderr
    dask_runs = json.loads((tmp_path / "d.json").read_text())["runs"]
    assert [_numbers(r) for r in dask_runs] == [_numbers(r) for r in runs]
    assert "2/2 runs" in local.stderr and "EKF_BARO_NOISE" in local.stdout


def test_a_filter_run_beside_the_flown_one_is_scored_and_leaves_the_flight_alone(short_hover, tmp_path):
    """--fly-on ins --estimator seed: the vehicle flies on ins as before (the same flight, value for
    value), the seed filter runs beside it in the estimator process and is what gets scored."""
    _, _, ins = short_hover
    args = ("hover", "--duration", "30", "--seed", "2", "--set", "EKF_BARO_NOISE=3", "--estimator", "seed")
    _, beside = _fly(tmp_path, "beside", *args, "--fly-on", "ins")
    assert beside["flown_on"] == "ins" and beside["estimator"] == "seed" and beside["scored_component"] == 27
    assert beside["tracking_rmse_m"] == ins["tracking_rmse_m"] and beside["saturated_ticks"] == ins["saturated_ticks"]
    assert beside["position_rmse_m"] != ins["position_rmse_m"]
    spec = FlySpec("hover", "seed", 2, 30.0, (("EKF_BARO_NOISE", 3.0),), fly_on="ins")
    assert _numbers(fly_in_process(spec)) == _numbers(beside)


def test_the_attitude_error_is_the_angle_scipy_finds_between_the_two_rotations():
    from scipy.spatial.transform import Rotation
    from quadsitl.flightdata import attitude_error_rad
    rng = np.random.default_rng(4)
    truth = Rotation.random(50, random_state=5)
    euler = rng.uniform(-1.0, 1.0, (50, 3)) * (1.2, 0.7, 3.0)  # roll, pitch, yaw (rad)
    estimate = Rotation.from_euler("ZYX", euler[:, ::-1])  # yaw, pitch, roll about the moving axes
    q_wxyz = np.roll(truth.as_quat(), 1, axis=1)  # scipy is scalar-last
    assert np.allclose(attitude_error_rad(q_wxyz, euler), (truth.inv() * estimate).magnitude(), atol=1e-12)


def test_a_flight_that_never_reached_its_scenario_has_no_numbers():
    res = fly_in_process(FlySpec("hover", "ins", 0, 3.0))  # still on the ground when it ends
    assert res["outcome"] == "TIMEOUT" and res["scored_from_s"] is None and not res["scored_complete"]
    assert res["position_rmse_m"] is None and res["seed_score_m"] is None and res["nees_mean"] is None


def test_the_nees_leaves_out_covariances_that_are_not_positive_definite():
    from quadsitl.flightdata import position_nees
    e = np.array([[1.0, 0.0, 0.0]] * 3)
    cov = np.array([np.eye(3), np.full((3, 3), np.nan), np.diag([1.0, 1.0, -1.0])])
    series = {"odo_p": e, "truth_p": np.zeros((3, 3)), "cov_p": cov}
    assert position_nees(series).tolist() == [1.0]


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except OSError:
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_fly_leaves_no_process_behind(tmp_path):
    """SIGKILL gives `quadsitl fly` no chance to stop its stack: the stack stops itself."""
    fly = subprocess.Popen([sys.executable, "-m", "quadsitl", "fly", "box", "--quiet", "--tlog", str(tmp_path / "k.tlog")],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 30
        stack = []
        while time.monotonic() < end and len(stack) < 4:  # run and its three children
            run = _children(fly.pid)
            stack = run + (_children(run[0]) if run else [])
            time.sleep(0.2)
        assert len(stack) == 4, stack
        time.sleep(1.0)  # flying
    finally:
        fly.kill()
        fly.wait()
    end = time.monotonic() + 15
    while time.monotonic() < end and any(_alive(p) for p in stack):
        time.sleep(0.2)
    assert not any(_alive(p) for p in stack)


def test_a_fault_flies_the_same_over_udp_and_in_process_and_is_in_the_tlog(tmp_path):
    """fly --fault: a 50 m GNSS glitch during the Hover's scenario; the two paths agree, the
    simulator's announcements are in the tlog, and the filter rejected the glitch."""
    proc, udp = _fly(tmp_path, "glitch", "hover", "--duration", "25", "--fault", "gps_glitch=50,0,0@14+4")
    assert udp["faults"] == ["gps_glitch=50,0,0@14+4"] and udp["max_position_error_m"] < 2.0
    texts = [t for _, comp, _, t in FlightData.from_tlog(str(tmp_path / "glitch.tlog")).texts if comp == 25]
    assert any("FAULT gps_glitch on" in t for t in texts) and any("FAULT gps_glitch off" in t for t in texts)
    spec = FlySpec("hover", duration_s=25.0, faults=("gps_glitch=50,0,0@14+4",))
    assert _numbers(fly_in_process(spec)) == _numbers(udp)


def _tlog_records(path) -> tuple[int, int, int]:
    """(records, of which pymavlink parses, bytes left after the last whole record)."""
    frames = [f for _, f in TlogReader(str(path)).records()]
    n, whole = len(frames), sum(8 + len(f) for f in frames)
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    parsed = 0
    while (m := conn.recv_match()) is not None:
        parsed += m.get_type() != "BAD_DATA"
    conn.close()
    return n, parsed, path.stat().st_size - whole


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_the_tlogs_survive_a_stop_and_a_kill(tmp_path, sig):
    """fly's tlog and the vehicle's --tlog are flushed as written: after SIGTERM both are whole,
    after SIGKILL every record but possibly the one being written parses with pymavlink."""
    fly_tlog, veh_tlog = tmp_path / "fly.tlog", tmp_path / "vehicle.tlog"
    fly = subprocess.Popen([sys.executable, "-m", "quadsitl", "fly", "box", "--quiet", "--tlog", str(fly_tlog)],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stack = RunStack(tmp_path, "--tlog", str(veh_tlog))
    gcs = Gcs(stack.gcs_port)
    try:
        gcs.heartbeat()
        gcs.send_heartbeat()
        end = time.monotonic() + 30
        # until both have something to lose: fly's tlog grows at lockstep speed, the real-time
        # vehicle's at its telemetry rates after its start
        while time.monotonic() < end and (not fly_tlog.exists() or fly_tlog.stat().st_size < 200_000
                                          or not veh_tlog.exists() or veh_tlog.stat().st_size < 20_000):
            gcs.recv(timeout=0.2)
        fly.send_signal(sig)
        fly.wait(timeout=30)
        vehicle = stack.child("mavlink_bridge.vehicle_main")
        os.kill(vehicle, sig)
        time.sleep(0.5)
    finally:
        gcs.close()
        stack.stop()
        if fly.poll() is None:
            fly.kill()
            fly.wait()
    for path in (fly_tlog, veh_tlog):
        records, parsed, tail = _tlog_records(path)
        assert records > 50, (path, records)
        if sig == signal.SIGTERM:
            assert tail == 0 and parsed == records, (path, records, parsed, tail)
        else:
            assert parsed >= records - 1, (path, records, parsed, tail)
