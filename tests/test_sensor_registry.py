"""A sensor is one registration per layer: a rangefinder (DISTANCE_SENSOR) added end to end from here.

The rangefinder below is the example of docs/sensors.md: its type (quadmodel.samples), its model
(sitl.sensors), its codec (mavlink_bridge.wire) and a filter's `on_range` handler, each declared
once; the simulator's node, the estimator's core and replay then carry it with no change. The
built-in sensors are untouched by it (their samples and bytes are the same with it and without).
"""
from __future__ import annotations

import math
import socket
from dataclasses import dataclass
from typing import NamedTuple

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from estimator.ins_ekf import InsEkf
from mavlink_bridge import wire
from mavlink_bridge.codec import Codec, split_frames
from mavlink_bridge.tlog import TlogWriter
from quadmodel import samples
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
from runtime.estimator_node import EstimatorCore, EstimatorNode
from runtime.replay import replay, sensor_types
from runtime.sim_node import SimNode
from sitl import sensors
from sitl.plant import PlantState
from sitl.simulation import SimConfig, Simulation

HOVER = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
DISTANCE_ID = mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR
CM_PER_M = 100.0


# --- the rangefinder, one declaration per layer ------------------------------------------------------
class RangeSample(NamedTuple):
    time_us: int
    distance_m: float  # along body +z to flat ground (z_ned = 0); NaN: nothing within range
    min_distance_m: float
    max_distance_m: float


@dataclass(frozen=True)
class RangefinderConfig:
    rate_hz: float = 20.0
    noise_m: float = 0.02  # 1 sigma, white
    min_distance_m: float = 0.2
    max_distance_m: float = 40.0


class Rangefinder:
    """Distance along body +z (down when level) to flat ground at z_ned = 0: height / (cos roll
    cos pitch), plus noise; NaN outside [min, max] or when body +z does not point at the ground."""

    def __init__(self, config: RangefinderConfig, sim: Simulation) -> None:
        self.config = config
        self._rng = sim.rng("range")

    def sample(self, time_us: int, x) -> RangeSample:
        c = self.config
        noise = c.noise_m * self._rng.standard_normal()  # drawn every sample, in range or not
        down = math.cos(x[0]) * math.cos(x[1])  # body +z's component along NED down
        d = -x[11] / down + noise if down > 1e-6 else math.nan
        if not c.min_distance_m <= d <= c.max_distance_m:
            d = math.nan
        return RangeSample(time_us, d, c.min_distance_m, c.max_distance_m)


def distance_sensor(s: RangeSample) -> mavlink.MAVLink_distance_sensor_message:
    """DISTANCE_SENSOR: cm, downward; a sample out of range as max + 1 cm with signal quality 1 (invalid)."""
    lo, hi = int(round(s.min_distance_m * CM_PER_M)), int(round(s.max_distance_m * CM_PER_M))
    valid = s.distance_m == s.distance_m
    cm = wire.clamp_int(s.distance_m * CM_PER_M, 0, wire.UINT16_MAX - 1) if valid else hi + 1
    return mavlink.MAVLink_distance_sensor_message(
        s.time_us // 1000, lo, hi, cm, mavlink.MAV_DISTANCE_SENSOR_LASER, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270,
        255, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], 0 if valid else 1)


def range_sample(msg) -> RangeSample:
    lo, hi, cm = msg.min_distance, msg.max_distance, msg.current_distance
    return RangeSample(int(msg.time_boot_ms) * 1000, cm / CM_PER_M if lo <= cm <= hi else math.nan,
                       lo / CM_PER_M, hi / CM_PER_M)


class RangeInsEkf(InsEkf):
    """The ins filter, keeping every rangefinder sample it is handed."""

    def __init__(self, **options) -> None:
        super().__init__(**options)
        self.ranges: list = []

    def on_range(self, sample) -> bool:
        self.ranges.append(sample)
        return True


def register_rangefinder(config=RangefinderConfig()) -> None:
    samples.register_sensor("range", RangeSample, "on_range")
    sensors.register_model("range", config, Rangefinder)
    wire.register_codec("range", mavlink.MAVLink_distance_sensor_message, distance_sensor, range_sample)


def unregister_rangefinder() -> None:
    for registry, remove in ((wire.CODECS, wire.unregister_codec), (sensors.MODELS, sensors.unregister_model),
                             (samples.SENSORS, samples.unregister_sensor)):
        if "range" in registry:
            remove("range")


@pytest.fixture
def rangefinder():
    before = (list(samples.SENSORS), list(sensors.MODELS), list(wire.CODECS))
    register_rangefinder()
    try:
        yield
    finally:
        unregister_rangefinder()
    assert (list(samples.SENSORS), list(sensors.MODELS), list(wire.CODECS)) == before


# --- flying it ----------------------------------------------------------------------------------------
def tilted_hover(z_ned_m=-10.0, roll_rad=0.3, pitch_rad=-0.2) -> PlantState:
    """In the air and tilted, rotors at hover speed: the slant distance differs from the height."""
    x = [roll_rad, pitch_rad, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, z_ned_m]
    return PlantState(x=x, omega_rotor_rad_s=[hover_rotor_speed()] * 4, landed=False)


def fly(ticks=200, seed=4, make_filter=None, transport=None):
    """(datagrams, truth x per tick, the estimator node) of a tilted hover through SimNode ->
    bytes -> EstimatorNode; transport(bytes) -> bytes moves each datagram (default: as it is)."""
    sim = Simulation(SimConfig(), seed=seed, initial=tilted_hover())
    node = SimNode(sim)
    est = EstimatorNode(make_filter or (lambda **kw: RangeInsEkf(**kw)), mid_run_start_us=None)
    datagrams, truth = [], []
    for _ in range(ticks):
        data = node.publish()
        truth.append(sim.truth().x)  # the state the tick's samples were taken of
        datagrams.append(data)
        est.receive(data if transport is None else transport(data))
        sim.step([HOVER] * 4)
    return datagrams, truth, est


def messages(datagrams, msg_id):
    parser = Codec()
    return [m for d in datagrams for m in parser.parse(d) if m.get_msgId() == msg_id]


def check_against_truth(ranges, truth, noise_m=RangefinderConfig.noise_m):
    tick_us = 10_000
    assert [r.time_us for r in ranges] == [k * 50_000 for k in range(len(ranges))]  # 20 Hz from t = 0
    errors, slant_minus_height = [], []
    for r in ranges:
        x = truth[r.time_us // tick_us]
        height = -x[11]
        slant = height / (math.cos(x[0]) * math.cos(x[1]))
        errors.append(r.distance_m - slant)
        slant_minus_height.append(slant - height)
    bound = 5 * noise_m + 0.005  # 5 sigma and the wire's 1 cm resolution
    worst = max(abs(e) for e in errors)
    assert worst < bound, f"want |distance - height / (cos roll cos pitch)| < {bound} m, got {worst:.4f} m"
    mean = sum(errors) / len(errors)
    assert abs(mean) < 4 * noise_m / math.sqrt(len(errors)) + 0.005, f"want no bias, got {mean:.4f} m"
    # the tilt is large enough that a model giving the height would fail the bound above
    assert min(slant_minus_height) > 3 * bound


def test_a_rangefinder_flies_end_to_end_through_the_nodes(rangefinder):
    datagrams, truth, est = fly()
    wire_msgs = messages(datagrams, DISTANCE_ID)
    assert len(wire_msgs) == 40  # 20 Hz over 2 s
    assert {(m.orientation, m.min_distance, m.max_distance) for m in wire_msgs} == {
        (mavlink.MAV_SENSOR_ROTATION_PITCH_270, 20, 4000)}
    ranges = est.filter.ranges
    assert len(ranges) == 40 and all(isinstance(r, RangeSample) for r in ranges)
    assert ranges == [range_sample(m) for m in wire_msgs]
    check_against_truth(ranges, truth)
    assert est.core.imu_steps == 200


def test_a_rangefinder_over_a_real_udp_socket(rangefinder):
    """The same flight with each datagram sent through localhost UDP between two sockets."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        b.bind(("127.0.0.1", 0))
        b.settimeout(5.0)
        a.connect(b.getsockname())

        def udp(data: bytes) -> bytes:
            a.send(data)
            return b.recv(65535)

        datagrams, truth, est = fly(ticks=100, transport=udp)
    finally:
        a.close()
        b.close()
    assert len(est.filter.ranges) == 20
    check_against_truth(est.filter.ranges, truth)


def test_the_codec_round_trips_in_si(rangefinder):
    codec, parser = Codec(1, 1), Codec()
    for d in (0.2, 0.25, 1.234, 9.999, 39.99, 40.0):
        s = RangeSample(1_230_000, d, 0.2, 40.0)
        (m,) = parser.parse(codec.pack(distance_sensor(s)))
        back = range_sample(m)
        assert back.time_us == s.time_us and back[2:] == s[2:]
        assert abs(back.distance_m - d) <= 0.005, f"want {d} m to 1 cm, got {back.distance_m}"
        assert m.current_distance == round(d * 100) and m.signal_quality == 0
    (m,) = parser.parse(codec.pack(distance_sensor(RangeSample(0, math.nan, 0.2, 40.0))))
    assert m.current_distance == 4001 and m.signal_quality == 1
    assert math.isnan(range_sample(m).distance_m)


def test_out_of_range_is_nan_on_both_sides_of_the_wire(rangefinder):
    sim = Simulation(SimConfig(), seed=1)  # on the ground: 0 m, under the 0.2 m minimum
    node = SimNode(sim)
    core = EstimatorCore(lambda **kw: RangeInsEkf(**kw))
    for m in messages([node.publish()], DISTANCE_ID):
        assert m.current_distance == 4001
        core.feed(m)
    (r,) = core.filter.ranges
    assert math.isnan(r.distance_m) and r.time_us == 0


def test_the_built_in_sensors_are_untouched_by_it():
    """IMU, baro and GNSS samples (and so their frames) are the same with a rangefinder and
    without: it draws from a stream of its own."""
    plain, _, plain_est = fly(ticks=100, make_filter=lambda **kw: InsEkf(**kw))
    register_rangefinder()
    try:
        with_range, _, est = fly(ticks=100, make_filter=lambda **kw: InsEkf(**kw))  # no on_range: ignored
    finally:
        unregister_rangefinder()
    assert len(messages(with_range, DISTANCE_ID)) == 20 and not messages(plain, DISTANCE_ID)
    for mid in (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE,
                mavlink.MAVLINK_MSG_ID_GPS_RAW_INT):
        a, b = messages(plain, mid), messages(with_range, mid)
        assert len(a) == len(b) > 0
        assert [m.to_dict() for m in a] == [m.to_dict() for m in b]
    assert est.filter.estimate().position_ned == pytest.approx(plain_est.filter.estimate().position_ned, abs=0)


def test_removing_a_registration_removes_the_sensor(rangefinder):
    with_range, _, _ = fly(ticks=20)
    assert len(messages(with_range, DISTANCE_ID)) == 4
    # the simulator's model gone: no samples, no messages, the bytes of a run that never had it
    sensors.unregister_model("range")
    without_model, _, est = fly(ticks=20)
    assert not messages(without_model, DISTANCE_ID) and est.filter.ranges == []
    unregister_rangefinder()
    never, _, _ = fly(ticks=20, make_filter=lambda **kw: InsEkf(**kw))
    assert without_model == never
    # a model without a codec: the simulator's node says which sensor cannot travel
    register_rangefinder()
    wire.unregister_codec("range")
    with pytest.raises(ValueError, match="'range' has no wire codec"):
        SimNode(Simulation(SimConfig()))
    # the estimator's side gone: the messages arrive and nobody is handed them
    wire.register_codec("range", mavlink.MAVLink_distance_sensor_message, distance_sensor, range_sample)
    datagrams, _, _ = fly(ticks=20)
    wire.unregister_codec("range")
    core = EstimatorCore(lambda **kw: RangeInsEkf(**kw))
    for m in Codec().parse(b"".join(datagrams)):
        core.feed(m)
    assert core.filter.ranges == [] and core.imu_steps == 20


def test_replay_feeds_a_registered_sensor(rangefinder, tmp_path):
    datagrams, truth, _ = fly(ticks=100)
    path = tmp_path / "range.tlog"
    with TlogWriter(str(path)) as w:
        for k, d in enumerate(datagrams):
            w.write_frames(split_frames(d), t_us=k * 10_000)
    assert "DISTANCE_SENSOR" in sensor_types()
    made = []

    def make(origin, foreign, **kw):
        made.append(RangeInsEkf(origin=origin, **kw))
        return made[-1]

    result = replay(str(path), make)
    assert result.sensor_counts["DISTANCE_SENSOR"] == 20
    check_against_truth(made[-1].ranges, truth)


# --- bad input --------------------------------------------------------------------------------------
def test_registering_a_sensor_twice_is_refused(rangefinder):
    with pytest.raises(ValueError, match="sensor 'range' is registered already"):
        samples.register_sensor("range", RangeSample, "on_range")
    with pytest.raises(ValueError, match="sensor 'range' has a simulator model already"):
        sensors.register_model("range", RangefinderConfig(), Rangefinder)
    with pytest.raises(ValueError, match="sensor 'range' has a codec already"):
        wire.register_codec("range", mavlink.MAVLink_distance_sensor_message, distance_sensor, range_sample)
    with pytest.raises(ValueError, match="sensor 'imu' is registered already"):
        samples.register_sensor("imu", RangeSample, "on_imu")


def test_a_rate_that_does_not_divide_the_tick_is_refused():
    samples.register_sensor("range", RangeSample, "on_range")
    try:
        with pytest.raises(ValueError, match=r"sensor 'range' rate must divide the 100 Hz tick rate exactly, got 30"):
            sensors.register_model("range", RangefinderConfig(rate_hz=30.0), Rangefinder)
        with pytest.raises(ValueError, match="rate_hz"):
            sensors.register_model("range", object(), Rangefinder)
        sensors.register_model("range", RangefinderConfig(), Rangefinder)
        with pytest.raises(ValueError, match=r"range rate must divide the 100 Hz tick rate exactly, got 40"):
            Simulation(SimConfig(sensors={"range": RangefinderConfig(rate_hz=40.0)}))
    finally:
        unregister_rangefinder()


def test_a_codec_or_model_for_an_unknown_sensor_is_refused():
    with pytest.raises(ValueError, match=r"unknown sensor 'range': expected one of \['imu', 'baro', 'gnss'"):
        wire.register_codec("range", mavlink.MAVLink_distance_sensor_message, distance_sensor, range_sample)
    with pytest.raises(ValueError, match="unknown sensor 'range'"):
        sensors.register_model("range", RangefinderConfig(), Rangefinder)
    with pytest.raises(ValueError, match=r"SimConfig.sensors names \['range'\]"):
        Simulation(SimConfig(sensors={"range": RangefinderConfig()}))
    assert "range" not in wire.CODECS and "range" not in sensors.MODELS


def test_malformed_declarations_are_refused(rangefinder):
    with pytest.raises(ValueError, match="first field is time_us"):
        samples.register_sensor("sonar", tuple, "on_sonar")
    with pytest.raises(ValueError, match="starting with 'on_'"):
        samples.register_sensor("sonar", RangeSample, "sonar")
    with pytest.raises(ValueError, match="taken by the sensor frame"):
        samples.register_sensor("names", RangeSample, "on_names")
    samples.register_sensor("sonar", RangeSample, "on_sonar")
    try:
        with pytest.raises(ValueError, match="DISTANCE_SENSOR carries sensor 'range' already"):
            wire.register_codec("sonar", mavlink.MAVLink_distance_sensor_message, distance_sensor, range_sample)
        # fields (framing without the message object) only for a type whose fields go on the wire as declared
        with pytest.raises(ValueError, match="declared order without arrays or strings; got .* for OBSTACLE_DISTANCE"):
            wire.register_codec("sonar", mavlink.MAVLink_obstacle_distance_message, distance_sensor, range_sample,
                                fields=lambda s: ())
        assert "sonar" not in wire.CODECS
    finally:
        samples.unregister_sensor("sonar")
