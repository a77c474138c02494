"""Replay of the logs users have: telemetry-rate tlogs (a real ArduCopter flight, and this
project's own flights written as a ground station records an ArduPilot vehicle), scored against
the recording autopilot's estimate and against truth."""
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import REPO
from mavlink_bridge.tlog import TlogReader, TlogWriter
from quadsitl.fly import FlySpec, fly_in_process
from quadsitl.telemetry_log import write_telemetry_log
from runtime.replay import ReplayError, replay

FIXTURE = f"{REPO}/tests/fixtures/arducopter-2013-omaha-auto.tlog"  # a real flight, tests/fixtures/README.md


def read_jsonl(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f]


@pytest.fixture(scope="module")
def box_tlog(tmp_path_factory):
    """The seed's Box flown in process (seed 1), its 100 Hz tlog with the simulator's truth."""
    path = str(tmp_path_factory.mktemp("box") / "box.tlog")
    res = fly_in_process(FlySpec("box", "ins", seed=1), tlog_path=path)
    assert res["outcome"] == "COMPLETED"
    return path


def test_the_omaha_fixture_meets_the_issue_numbers(tmp_path):
    """1.3 Hz IMU and GNSS, 5.5 Hz ATTITUDE: the telemetry mode, scored over the flight against
    the autopilot's estimate (issue 12's targets), the whole log beside it."""
    out, rec = tmp_path / "result.json", tmp_path / "estimates.jsonl"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "replay", FIXTURE, "--json", str(out), "--record", str(rec)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert r["mode"] == "telemetry" and r["estimator"] == "telemetry" and r["clock"] == "log"
    assert re.match(r"RAW_IMU from 1/1 at 1\.\d Hz, too slow to predict with", r["mode_reason"])  # median interval 0.6 s
    assert r["reference"] == "autopilot estimate (GLOBAL_POSITION_INT, ATTITUDE)"
    assert r["sensor_counts"] == {"RAW_IMU": 662, "GPS_RAW_INT": 650, "SCALED_PRESSURE": 662, "ATTITUDE": 2743}
    assert r["modes"] == ["STABILIZE", "LOITER", "AUTO"]
    start, end = r["flight_s"]
    assert 138 < start < 150 and 455 < end < 473  # armed at 137.9 s, disarmed at 472.3 s of the log
    assert r["horizontal_rmse_m"] <= 2.5 and r["vertical_rmse_m"] <= 2.0, proc.stdout
    att = r["attitude_rmse_deg"]
    assert att["roll"] <= 2.0 and att["pitch"] <= 2.0 and att["yaw"] <= 5.0
    assert math.isfinite(r["nees_mean"]) and r["nees_samples"] > 1000
    assert r["whole_log"]["compared"] > r["compared"] > 1000
    assert any("not truth" in n for n in r["notes"]) and any("circular" in n for n in r["notes"])
    assert "not truth" in proc.stdout and "circular" in proc.stdout and "mode telemetry" in proc.stdout
    o = r["origin"]
    assert (round(o["lat_deg"], 4), round(o["lon_deg"], 4), round(o["alt_m"], 1)) == (41.1857, -96.0105, 304.7)
    lines = read_jsonl(rec)
    assert "boot time" in lines[0]["time_base"] and lines[0]["time_base"] == r["time_base"]
    assert len(lines) - 1 == r["estimates"] and all(ln["origin"] == lines[1]["origin"] for ln in lines[1:])
    assert [ln["t_us"] for ln in lines[1:]] == sorted(ln["t_us"] for ln in lines[1:])


@pytest.mark.parametrize("rate_hz, truth, horizontal_m, tilt_deg", [
    (10.0, "simstate", 0.8, 0.6),
    (4.0, "sim_state", 0.8, 0.8),
    (1.5, "simstate", 1.3, 1.6),
])
def test_our_flight_at_telemetry_rates_against_truth(box_tlog, tmp_path, rate_hz, truth, horizontal_m, tilt_deg):
    """The Box written as a ground station records an ArduPilot vehicle (GPS_RAW_INT on UNIX time,
    radio latency in the stamps, SITL's truth): the telemetry filter against the simulator's truth."""
    path = str(tmp_path / "telemetry.tlog")
    write_telemetry_log(box_tlog, path, rate_hz=rate_hz, truth=truth)
    r = replay(path)
    assert r.mode == "telemetry" and r.reference.startswith(f"truth ({truth.upper()}")
    assert r.sensor_counts["GPS_RAW_INT"] > 200 * min(rate_hz, 5.0)  # on UNIX time, mapped to the boot clock
    assert r.scored_over.startswith("the flight") and r.modes == ["AUTO"]
    assert r.horizontal_rmse_m <= horizontal_m and r.vertical_rmse_m <= 1.0, r.table()
    att = r.attitude_rmse_deg
    assert att["roll"] <= tilt_deg and att["pitch"] <= tilt_deg and att["yaw"] <= 1.0, r.table()
    # against truth the NEES means something: the filter's covariance is honest or cautious, not optimistic
    assert 0.5 <= r.nees_mean <= 4.0, r.table()
    assert not any("circular" in n for n in r.notes)  # ATTITUDE is an input, but the attitude score is against truth


def test_one_imu_of_three_never_interleaved(box_tlog, tmp_path):
    path = str(tmp_path / "three_imus.tlog")
    write_telemetry_log(box_tlog, path, rate_hz=10.0, imus=3)
    first = replay(path, record_path=str(tmp_path / "1.jsonl"))
    second = replay(path, imu=2, record_path=str(tmp_path / "2.jsonl"))
    assert first.imu.startswith("RAW_IMU from 1/1 (IMU 1 of 3") and second.imu.startswith("SCALED_IMU2 from 1/1 (IMU 2 of 3")
    assert "SCALED_IMU2" not in first.sensor_counts and "SCALED_IMU3" not in first.sensor_counts
    assert "RAW_IMU" not in second.sensor_counts and second.sensor_counts["SCALED_IMU2"] == first.sensor_counts["RAW_IMU"]
    a, b = read_jsonl(tmp_path / "1.jsonl")[1:], read_jsonl(tmp_path / "2.jsonl")[1:]
    assert len(a) == len(b)
    # IMU 2's gyro reads 0.02 rad/s more in z: its yaw between attitude samples differs
    assert max(abs(x["euler"][2] - y["euler"][2]) for x, y in zip(a, b)) > 1e-4
    with pytest.raises(ReplayError, match=r"no IMU 4; it has 1 \(RAW_IMU from 1/1\), 2 \(SCALED_IMU2 from 1/1\), 3 "):
        replay(path, imu=4)


def test_a_reboot_starts_a_new_filter_on_one_log_time_axis(box_tlog, tmp_path):
    """Two boots in one log (the boot clock starts again): two filters, estimates on one axis."""
    one = str(tmp_path / "one.tlog")
    write_telemetry_log(box_tlog, one, rate_hz=4.0)
    records = list(TlogReader(one).records())
    last = records[-1][0]
    both = str(tmp_path / "both.tlog")
    with TlogWriter(both) as w:
        for t, frame in records:
            w.write_frames([frame], t_us=t)
        for t, frame in records:  # the same flight again, 60 s after the first ended
            w.write_frames([frame], t_us=t - records[0][0] + last + 60_000_000)
    single, double = replay(one), replay(both)
    assert single.filter_restarts == 0 and double.filter_restarts == 1
    assert "2 boot clocks, each a new filter" in double.time_base
    # the few messages without a boot time that come before the new boot's first timed one go to
    # the old filter (nothing in them says which boot they belong to)
    assert 2 * single.estimates - 10 <= double.estimates <= 2 * single.estimates
    assert double.duration_s > 2 * single.duration_s + 50
    assert abs(double.horizontal_rmse_m - single.horizontal_rmse_m) < 0.01


def test_the_report_draws_the_replay_against_its_reference(tmp_path):
    out = tmp_path / "figures"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "replay", FIXTURE, "--report", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for stem in ("plan", "position_error", "attitude_error"):
        assert (out / f"{stem}.png").stat().st_size > 20_000
    from quadsitl.report import replay_figures
    series = {}
    result = replay(FIXTURE, series_out=series)
    fig = replay_figures(series, result)["position_error"]
    band = next(line for line in fig.axes[0].get_lines() if line.get_gid() == "+3sigma")
    assert np.allclose(band.get_ydata(), series["sigma3_m"][:, 0])
    assert "reference (not truth)" in fig.get_suptitle()


@pytest.mark.parametrize("content, words", [
    ("attitude only", "needs a GNSS position (GPS_RAW_INT) and an attitude (ATTITUDE), and the log has no GPS_RAW_INT"),
    ("imu 5", "no IMU 5"),
    ("jumping clock", "the autopilot's time fields jump: 49 of its 50 boot times are out of line"),
])
def test_a_log_without_what_replay_needs_gets_one_sentence(tmp_path, content, words):
    path = tmp_path / "log.tlog"
    mav = mavlink.MAVLink(None, 1, 1)
    rng = np.random.default_rng(3)
    with TlogWriter(str(path)) as w:
        for k in range(50):
            boot_ms = int(rng.integers(0, 10**9)) if content == "jumping clock" else k * 200
            msgs = [mavlink.MAVLink_attitude_message(boot_ms, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0)]
            if content == "jumping clock":
                msgs.append(mavlink.MAVLink_gps_raw_int_message(boot_ms * 1000, 3, 473977420, 85455940, 488000,
                                                                100, 150, 0, 0, 10))
            if content == "imu 5":
                msgs.append(mavlink.MAVLink_raw_imu_message(k * 200_000, 0, 0, -1000, 0, 0, 0, 200, 0, 400, 0, 2500))
            w.write_frames([m.pack(mav) for m in msgs], t_us=1_700_000_000_000_000 + k * 200_000)
    args = ["--imu", "5"] if content == "imu 5" else []
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "replay", str(path), *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert words in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def _telemetry_frames(path, extra=None, gpi_zero_first=0, nan_attitude_at=None, wild_boot_at=None):
    """A 40 s hand-made telemetry log of a vehicle (system 1, component 1) climbing to 20 m and
    flying north at 2 m/s: HEARTBEAT armed, ATTITUDE and GLOBAL_POSITION_INT at 5 Hz,
    GPS_RAW_INT at 5 Hz; extra(k, t_ms) -> more (message, system, component) tuples."""
    from quadmodel.geodesy import LocalFrame
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    mavs = {}
    with TlogWriter(str(path)) as w:
        for k in range(200):
            t_ms = 10_000 + k * 200
            north, down = 2.0 * max(0.0, k / 5 - 10), -min(20.0, k / 5.0)
            lat, lon, alt = frame.to_geodetic(north, 0.0, down)
            boot = t_ms if k != wild_boot_at else t_ms + 10_000_000  # one stamp 10,000 s ahead
            roll = math.nan if k == nan_attitude_at else 0.01
            msgs = [(mavlink.MAVLink_attitude_message(boot, roll, 0.02, 0.3, 0.0, 0.0, 0.0), 1, 1),
                    (mavlink.MAVLink_gps_raw_int_message(t_ms * 1000, 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                         100, 150, 200 if k > 50 else 0, 0, 10), 1, 1)]
            if k % 5 == 0:
                msgs.append((mavlink.MAVLink_heartbeat_message(2, 3, 128 | 1, 3, 4, 3), 1, 1))
            if k >= gpi_zero_first:
                msgs.append((mavlink.MAVLink_global_position_int_message(t_ms, int(lat * 1e7), int(lon * 1e7),
                                                                         int(alt * 1000), 0, 0, 0, 0, 0), 1, 1))
            else:
                msgs.append((mavlink.MAVLink_global_position_int_message(t_ms, 0, 0, 0, 0, 0, 0, 0, 0), 1, 1))
            msgs += list(extra(k, t_ms)) if extra else []
            frames = []
            for m, sysid, comp in msgs:
                mav = mavs.setdefault((sysid, comp), mavlink.MAVLink(None, sysid, comp))
                frames.append(m.pack(mav))
            w.write_frames(frames, t_us=1_700_000_000_000_000 + t_ms * 1000 + 50_000)
    return frame


def test_only_the_vehicles_own_messages_are_fused(tmp_path):
    """A companion (component 154) sending its own ATTITUDE and ODOMETRY on its own clock: neither
    its attitude nor its time fields reach the filter."""
    def companion(k, t_ms):
        yield mavlink.MAVLink_attitude_message(t_ms + 777_000_000, 0.5, -0.5, 2.0, 0, 0, 0), 1, 154
        yield mavlink.MAVLink_odometry_message(k * 123_456_789, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                               [math.nan] * 21, [math.nan] * 21), 1, 154
    alone, crowded = tmp_path / "alone.tlog", tmp_path / "crowded.tlog"
    _telemetry_frames(alone)
    _telemetry_frames(crowded, extra=companion)
    a, b = replay(str(alone)), replay(str(crowded))
    assert b.filter_restarts == 0 and b.sensor_counts["ATTITUDE"] == a.sensor_counts["ATTITUDE"] == 200
    assert b.attitude_rmse_deg == a.attitude_rmse_deg and b.horizontal_rmse_m == a.horizontal_rmse_m


def test_a_single_wild_boot_time_does_not_split_the_log(tmp_path):
    path = tmp_path / "wild.tlog"
    _telemetry_frames(path, wild_boot_at=100)
    r = replay(str(path))
    assert r.filter_restarts == 0 and "1 boot clock" in r.time_base
    assert any("1 boot time out of line" in n for n in r.notes)
    assert r.flight_s[1] > 38.0  # scored to the end of the 40 s log, not cut at the wild stamp (at 20 s)


def test_unusable_reference_samples_are_left_out(tmp_path):
    """GLOBAL_POSITION_INT at 0, 0 before the autopilot has a position, and a NaN attitude: left
    out of the reference, so the scores are those of the log without them."""
    clean, dirty = tmp_path / "clean.tlog", tmp_path / "dirty.tlog"
    _telemetry_frames(clean)
    _telemetry_frames(dirty, gpi_zero_first=10, nan_attitude_at=60)
    a, b = replay(str(clean)), replay(str(dirty))
    assert b.whole_log["max_position_error_m"] < 5.0  # not the 5,000 km to 0 N 0 E
    assert set(b.attitude_rmse_deg) == {"roll", "pitch", "yaw"} and b.attitude_rmse_deg["yaw"] < 1.0
    assert abs(b.horizontal_rmse_m - a.horizontal_rmse_m) < 0.05


def test_a_later_boot_keeps_the_first_boots_origin(tmp_path):
    """Two flights in one log, the second 100 m north of the first: the second boot's filter keeps
    the first one's NED origin, so the positions of both are on one map."""
    one = tmp_path / "one.tlog"
    _telemetry_frames(one)
    records = list(TlogReader(str(one)).records())
    both = tmp_path / "both.tlog"
    from pymavlink.dialects.v20.ardupilotmega import MAVLink
    parser = MAVLink(None)
    mav = MAVLink(None, 1, 1)
    with TlogWriter(str(both)) as w:
        for t, frame in records:
            w.write_frames([frame], t_us=t)
        for t, frame in records:  # the same log, 0.001 deg (111 m) further north, 100 s later
            m = parser.parse_char(frame)
            if hasattr(m, "lat") and m.lat:
                m.lat += 10_000
            w.write_frames([m.pack(mav)], t_us=t - records[0][0] + records[-1][0] + 100_000_000)
    rec = tmp_path / "both.jsonl"
    r = replay(str(both), record_path=str(rec))
    assert r.filter_restarts == 1
    lines = read_jsonl(rec)[1:]
    assert len({tuple(ln["origin"]) for ln in lines}) == 1
    north = [ln["p_ned"][0] for ln in lines]
    assert north[-1] - north[len(north) // 2 - 1] > 100.0  # the second flight's end is north of the first's
    assert r.horizontal_rmse_m < 2.0


def test_a_conflicting_mode_and_estimator_are_refused():
    with pytest.raises(ReplayError, match="--mode telemetry runs the telemetry filter, not ins"):
        replay(FIXTURE, estimator_name="ins", mode="telemetry")
    with pytest.raises(ReplayError, match="--mode imu needs an IMU-driven filter"):
        replay(FIXTURE, estimator_name="telemetry", mode="imu")


def test_our_own_100_hz_log_replays_in_imu_mode_on_the_simulators_imu(box_tlog):
    """Our tlogs hold the simulator's 100 Hz HIGHRES_IMU and the vehicle's 10 Hz telemetry copies
    of it: two streams; auto picks the simulator's and the ins filter, as the live estimator ran."""
    r = replay(box_tlog)
    assert r.mode == "imu" and r.estimator == "ins" and r.clock == "message"
    assert r.imu.startswith("HIGHRES_IMU from 1/25 (IMU 1 of 2, 100.0 Hz)")
    assert r.reference == "truth (HIL_STATE_QUATERNION)" and r.horizontal_rmse_m < 0.3
