"""The estimator as a process on real UDP sockets, and replay of the tlogs it and others leave."""
import json
import math
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import REPO, free_udp_port, port_is_free
from mavlink_bridge import wire
from runtime.replay import replay
from mavlink_bridge.tlog import TlogWriter
from quadmodel.geodesy import LocalFrame
from quadmodel.samples import ImuSample
from stack import Stack

import estimator



def read_jsonl(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def fly_and_stop(processes, tmp_path, estimator_name, seconds=15.0, sim_args=()):
    stack = Stack(processes, tmp_path, estimator=estimator_name, sim_args=sim_args)
    flight = stack.fly("hover", seconds=seconds)
    outs = stack.stop()
    return stack, flight, outs


@pytest.mark.parametrize("name", ["ins", "seed"])
def test_replay_of_own_lockstep_flight_reproduces_the_live_estimates(processes, tmp_path, name):
    stack, flight, _ = fly_and_stop(processes, tmp_path, name)
    live = read_jsonl(stack.live_record)
    replay_path = str(tmp_path / "replay.jsonl")
    result = replay(stack.tlog_path, lambda origin, foreign: estimator.make(name, origin=origin), name,
                    record_path=replay_path)
    lines = read_jsonl(replay_path)
    again = {r["t_us"]: r for r in lines[1:]}
    assert lines[0]["time_base"].startswith("the messages' own time fields") and lines[0]["mode"] == "imu"
    assert result.clock == "message" and result.reference.startswith("truth")
    assert all(len(r["origin"]) == 3 for r in lines[1:])
    worst = 0.0
    flown = [r for r in live if r["t_us"] < 15_000_000]  # the datagram after the last command may be unlogged
    assert len(flown) == 1500
    for r in flown:
        other = again[r["t_us"]]
        for key in ("p_ned", "v_ned", "euler"):
            worst = max(worst, float(np.max(np.abs(np.subtract(r[key], other[key])))))
    assert worst < 1e-9, f"want replay == live to 1e-9, got {worst:.3g}"


def test_estimator_process_tracks_truth_in_a_hover(processes, tmp_path):
    stack, flight, _ = fly_and_stop(processes, tmp_path, "ins", seconds=20.0)
    frame = LocalFrame.seed()
    truth = {t: frame.to_ned(lat * 1e-7, lon * 1e-7, alt / 1000.0) for t, lat, lon, alt in flight["truth"]}
    est = flight["estimate"]
    errors = [np.linalg.norm(np.array(row[1:]) - truth[int(row[0])]) for row in est if int(row[0]) in truth]
    assert len(errors) >= 150
    assert est[-1][3] < -8.0  # it did climb to the 10 m hover, flying on its own estimate
    assert np.sqrt(np.mean(np.square(errors[50:]))) < 1.0
    # what the estimator sent, at its rates (20 s of sim time)
    from pymavlink import mavutil
    counts = {}
    log = mavutil.mavlink_connection(stack.tlog_path)
    while (m := log.recv_match()) is not None:
        if m.get_srcComponent() == 26:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    log.close()
    assert 1990 <= counts["LOCAL_POSITION_NED"] == counts["ATTITUDE"] <= 2001
    assert 199 <= counts["ODOMETRY"] == counts["ESTIMATOR_STATUS"] <= 201
    assert 20 <= counts["HEARTBEAT"] <= 21 and counts["GPS_GLOBAL_ORIGIN"] == counts["HEARTBEAT"]


def test_a_restarted_estimator_picks_up_the_flight(processes, tmp_path):
    # given a hover flown on the estimate, when the estimator is killed at 20 s and started again
    stack = Stack(processes, tmp_path, estimator="ins")
    second = str(tmp_path / "second.jsonl")
    flight = stack.fly("hover", seconds=40.0,
                       on_tick=lambda k: stack.restart_estimator(second) if k == 2000 else None)
    (_, _), (_, est_err) = stack.stop()
    assert "started during the run; no ground calibration of the barometer" in est_err
    # then the flight went on, on the new estimator's output from the next measurements: tick
    # 2001's, or 2002's when the killed one answered 2001 before the kill landed (the command
    # for tick 2000 goes out before the restart, so on a loaded machine the simulator may fly it
    # and the old estimator answer the next tick first)
    after = read_jsonl(second)
    assert after[0]["t_us"] in (2001 * 10_000, 2002 * 10_000) and len(after) >= 1990
    frame = LocalFrame.seed()
    truth = {t: frame.to_ned(lat * 1e-7, lon * 1e-7, alt / 1000.0) for t, lat, lon, alt in flight["truth"]}
    late = [r for r in after if r["t_us"] >= 30_000_000 and r["t_us"] in truth]
    errors = [np.abs(np.subtract(r["p_ned"], truth[r["t_us"]])) for r in late]
    assert len(errors) >= 90
    worst = np.max(errors, axis=0)
    assert worst[0] < 2.0 and worst[1] < 2.0 and worst[2] < 1.0, f"want < 2, 2, 1 m from 10 s after the restart, got {worst}"
    assert abs(truth[late[-1]["t_us"]][2] + 10.0) < 1.0  # still hovering at 10 m


def test_estimator_never_reads_truth(processes, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, _, _ = fly_and_stop(processes, tmp_path / "a", "ins", 5.0)
    b, _, _ = fly_and_stop(processes, tmp_path / "b", "ins", 5.0, sim_args=("--truth-rate", "0"))
    with_truth, without = read_jsonl(a.live_record), read_jsonl(b.live_record)
    n = min(len(with_truth), len(without))  # the last tick or two may still be in flight at the stop
    assert n >= 490 and with_truth[:n] == without[:n]


def test_bad_input_is_dropped_and_counted(processes, tmp_path):
    port = free_udp_port()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(30.0)  # its hello comes once it has loaded its kernels: seconds on a loaded machine
    proc = processes.start("-m", "estimator", "--port", str(port), "--sim", "127.0.0.1:%d" % sink.getsockname()[1])
    sink.recvfrom(65535)  # its hello: it is listening
    mav = mavlink.MAVLink(None, 1, 25)
    est = ("127.0.0.1", port)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a vehicle: it gets the estimates
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5.0)
    listener.sendto(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav), est)
    good = ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.82), (15.1e-6, 1.6e-6, 49.7e-6), 298.0)
    for k in range(50):
        s = good._replace(time_us=k * 10_000)
        if k % 5 == 1:
            s = s._replace(accel_body_m_s2=(math.nan, 0.0, -9.82))
        if k % 5 == 2:
            s = s._replace(gyro_body_rad_s=(1e6, 0.0, 0.0))
        sink.sendto(wire.highres_imu(s).pack(mav), est)
        sink.sendto(b"\xfd\x09garbage-that-is-not-mavlink", est)
    sink.sendto(wire.highres_imu(good._replace(time_us=50 * 10_000)).pack(mav), est)
    parser = mavlink.MAVLink(None, 0, 0)
    last = None
    while last != 500:  # the estimate of the last sample: everything before it has been handled
        for m in parser.parse_buffer(listener.recvfrom(65535)[0]) or []:
            if m.get_type() == "LOCAL_POSITION_NED":
                last = m.time_boot_ms
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    summary = err.strip().splitlines()[-1]
    assert "'imu': (51, 20)" in summary, summary  # 20 of 51 samples had NaN or out-of-range fields
    assert " 0 malformed" not in summary
    assert port_is_free(port)
    sink.close()
    listener.close()


def test_a_clock_jump_neither_hangs_nor_blinds_the_estimator(processes):
    port = free_udp_port()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(30.0)  # its hello comes once it has loaded its kernels: seconds on a loaded machine
    proc = processes.start("-m", "estimator", "--port", str(port), "--sim", "127.0.0.1:%d" % sink.getsockname()[1])
    sink.recvfrom(65535)
    mav = mavlink.MAVLink(None, 1, 25)
    est = ("127.0.0.1", port)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5.0)
    listener.sendto(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav), est)
    s = ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.82), (15.1e-6, 1.6e-6, 49.7e-6), 298.0)
    for t in [k * 10_000 for k in range(10)] + [10**15, 110_000]:  # an hour-sized jump, then back
        sink.sendto(wire.highres_imu(s._replace(time_us=t)).pack(mav), est)
    parser = mavlink.MAVLink(None, 0, 0)
    seen = set()
    while 110 not in seen:  # answered after the jump and after the jump back, within the timeout
        for m in parser.parse_buffer(listener.recvfrom(65535)[0]) or []:
            if m.get_type() == "LOCAL_POSITION_NED":
                seen.add(m.time_boot_ms)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and err.count("IMU clock jumped") == 2, err
    sink.close()
    listener.close()


def _estimator_between_sockets(processes, *args, timeout_s: float, env=None):
    """`python -m estimator` between two test sockets: `sim` (it says hello there and takes its
    sensors from there) and `vehicle` (named with --vehicle). Returns (proc, port, sim, vehicle)
    once its hello has come."""
    port = free_udp_port()
    sim, vehicle = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for sock in (sim, vehicle):
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(timeout_s)
    proc = processes.start("-m", "estimator", *args, "--port", str(port),
                           "--sim", "127.0.0.1:%d" % sim.getsockname()[1],
                           "--vehicle", "127.0.0.1:%d" % vehicle.getsockname()[1], env=env)
    sim.recvfrom(65535)  # its hello: it is up
    return proc, port, sim, vehicle


def _imu_frame(k: int, mav) -> bytes:
    """HIGHRES_IMU of tick k (10 ms apart), at rest."""
    s = ImuSample(k * 10_000, (0.0, 0.0, 0.0), (0.0, 0.0, -9.82), (15.1e-6, 1.6e-6, 49.7e-6), 298.0)
    return wire.highres_imu(s).pack(mav)


def test_a_named_vehicle_gets_the_first_estimate_without_saying_hello(processes):
    """`--vehicle` (what `quadsitl run` passes): the estimate of the very first IMU sample reaches
    the vehicle although the vehicle never wrote to the estimator. Without it the first estimates
    went to nobody until the vehicle's hello arrived, and a lockstep flight whose vehicle started
    before the estimator's socket was bound missed its first second of estimates."""
    proc, port, sink, vehicle = _estimator_between_sockets(processes, timeout_s=10.0)
    sink.sendto(_imu_frame(0, mavlink.MAVLink(None, 1, 25)), ("127.0.0.1", port))
    msgs = mavlink.MAVLink(None, 0, 0).parse_buffer(vehicle.recvfrom(65535)[0]) or []
    assert [m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED"] == [0]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    sink.close()
    vehicle.close()


STUCK_AT_THE_THIRD_SAMPLE = '''
import sys
sys.path.insert(0, {examples!r})
from my_filter import MyFilter


class Stuck(MyFilter):
    def _imu(self, t, gyro, accel, mag):
        while t >= 20_000:
            pass
        super()._imu(t, gyro, accel, mag)
'''


def test_the_estimator_process_stops_a_stuck_filter_says_so_and_goes_on(processes, tmp_path):
    """Over UDP, a filter that never returns (the third IMU sample): the process's watchdog raises
    inside it after QUADSITL_STALL_S of CPU time, the vehicle gets one STATUSTEXT saying so and no
    estimate from then on, the traceback (ending on the stuck line) is in the log, and SIGTERM
    still stops the process cleanly."""
    import os
    path = tmp_path / "stuck.py"
    path.write_text(STUCK_AT_THE_THIRD_SAMPLE.format(examples=f"{REPO}/examples"))
    proc, port, sink, vehicle = _estimator_between_sockets(processes, "--estimator", f"{path}:Stuck", timeout_s=30.0,
                                                           env={**os.environ, "QUADSITL_STALL_S": "1"})
    mav = mavlink.MAVLink(None, 1, 25)
    parser = mavlink.MAVLink(None, 0, 0)
    got = []
    for k in range(5):
        sink.sendto(_imu_frame(k, mav), ("127.0.0.1", port))
        if k <= 2:  # the third's answer is the STATUSTEXT, once the watchdog stopped the stuck call
            got += parser.parse_buffer(vehicle.recvfrom(65535)[0]) or []
    estimates = [m.time_boot_ms for m in got if m.get_type() == "LOCAL_POSITION_NED"]
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert estimates == [0, 10] and texts == ["estimator failed: FilterStalled: no answer to one "], (estimates, texts)
    vehicle.settimeout(1.0)
    with pytest.raises(socket.timeout):  # no estimate again (the fourth and fifth samples)
        vehicle.recvfrom(65535)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "FilterStalled: no answer to one sample in 1 s of CPU time" in err and "while t >= 20_000" in err, err
    sink.close()
    vehicle.close()


@pytest.mark.parametrize("content, words", [
    (None, "no such file"),
    (b"this is not a tlog at all" * 100, "no MAVLink message in it"),
    ("heartbeats", "and the log has no GPS_RAW_INT and no ATTITUDE"),
])
def test_an_unusable_log_gets_one_sentence(tmp_path, content, words):
    path = tmp_path / "bad.tlog"
    if content == "heartbeats":
        with TlogWriter(str(path)) as w:
            mav = mavlink.MAVLink(None, 1, 1)
            for k in range(10):
                w.write_frames([mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav)], t_us=k * 10**6)
    elif content is not None:
        path.write_bytes(content)
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "replay", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert words in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def synthetic_log(path, seconds=20.0, imu_every=1, gaps=(), scaled=False, jump_back_at=None, reference=True):
    """A tlog made from the simulator's samples, in the shape other autopilots' logs have."""
    from sitl.simulation import SimConfig, Simulation
    from quadmodel.params import hover_rotor_speed
    from sitl.plant import hovering
    sim = Simulation(SimConfig(), seed=9, initial=hovering(-10.0, hover_rotor_speed()))
    c = hover_rotor_speed() / 1389.35
    mav = mavlink.MAVLink(None, 1, 1)
    mav1 = mavlink.MAVLink(None, 1, 1)
    offset_us = 0
    with TlogWriter(str(path)) as w:
        for k in range(int(seconds * 100)):
            f = sim.sample()
            t = f.time_us + offset_us
            if jump_back_at is not None and k == jump_back_at:
                offset_us = -f.time_us  # the clock starts again from 0 (a restarted autopilot)
            frames = []
            skip = any(a <= t / 1e6 < b for a, b in gaps)
            if k % imu_every == 0 and not skip:
                s = f.imu
                if scaled:  # SCALED_IMU2 in its units: mG, mrad/s, mgauss
                    frames.append(mavlink.MAVLink_scaled_imu2_message(
                        t // 1000, *(int(round(a / 9.80665 * 1000)) for a in s.accel_body_m_s2),
                        *(int(round(g * 1000)) for g in s.gyro_body_rad_s),
                        *(int(round(m_ * 1e7)) for m_ in s.mag_body_t), 2500).pack(mav))
                else:
                    frames.append(wire.highres_imu(s._replace(time_us=t)).pack(mav1))
            if f.gnss and not skip:
                frames.append(wire.gps_raw_int(f.gnss._replace(time_us=t)).pack(mav))
            if f.baro and not skip:
                frames.append(wire.scaled_pressure(f.baro._replace(time_us=t)).pack(mav))
            if reference and f.gnss:
                x = sim.truth().x
                lat, lon, alt = sim.frame.to_geodetic(*x[9:12])
                frames.append(mavlink.MAVLink_global_position_int_message(
                    t // 1000, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(-x[11] * 1000), 0, 0, 0, 0).pack(mav))
            frames.append(b"\xfd\x04\x00\x00\x07\x01\x01\x39\x30\x00\x01\x02\x03\x04\xaa\xbb")  # unknown id 12345
            w.write_frames(frames, t_us=1_700_000_000_000_000 + k * 10_000)
            sim.step([c] * 4)


def test_replay_of_a_gapped_scaled_imu_log_without_highres_imu(tmp_path):
    path = tmp_path / "scaled.tlog"
    synthetic_log(path, seconds=30.0, imu_every=2, gaps=((10.0, 12.5),), scaled=True)
    result = replay(str(path), lambda origin, foreign: estimator.make("ins", origin=origin, learn_mag_field=foreign))
    assert result.clock == "tlog" and result.sensor_counts["SCALED_IMU2"] > 1000
    assert result.reference == "autopilot estimate (GLOBAL_POSITION_INT)"
    assert result.horizontal_rmse_m < 2.0 and result.vertical_rmse_m < 2.0, result.table()


def test_replay_survives_a_clock_that_starts_again(tmp_path):
    path = tmp_path / "restart.tlog"
    synthetic_log(path, seconds=20.0, jump_back_at=1000)
    result = replay(str(path), lambda origin, foreign: estimator.make("ins", origin=origin))
    assert result.filter_restarts == 1
    assert result.estimates >= 1990


def test_replay_without_a_reference_says_so(tmp_path):
    path = tmp_path / "noref.tlog"
    synthetic_log(path, seconds=5.0, reference=False)
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "replay", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "no error to report: the log has none of HIL_STATE_QUATERNION, SIM_STATE, SIMSTATE, GLOBAL_POSITION_INT" in proc.stdout
    assert "nan" not in proc.stdout


def test_estimator_reads_its_noises_from_the_vehicles_parameter_file(tmp_path):
    """`--params FILE`: the ins filter is built with the file's EKF_* values (SI), so a changed
    EKF_GPS_H_NOISE reaches the filter the next time the estimator starts."""
    import estimator as est_pkg
    from estimator.__main__ import main as est_main
    from mavlink_bridge.params import ParameterStore
    path = tmp_path / "vehicle.parm"
    store = ParameterStore(path=path)
    assert store.set("EKF_GPS_H_NOISE", 4.5).ok and store.set("EKF_ACC_NOISE", 0.01).ok
    made = {}
    real_make = est_pkg.make

    def spy(name, **kw):
        made.update(kw)
        return real_make(name, **kw)

    import runtime.estimator_process as process
    real_loop = process.main_loop
    try:
        est_pkg.make = spy
        process.main_loop = lambda node, config, quiet=False: 0
        assert est_main(["--params", str(path), "--port", "0", "--quiet"]) == 0
    finally:
        est_pkg.make, process.main_loop = real_make, real_loop
    assert made["gnss_hpos_noise_m"] == 4.5 and made["accel_noise_density"] == pytest.approx(0.01)
