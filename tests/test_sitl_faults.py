"""The simulator's faults (sitl/faults.py), socket-free: each does what it says on the sensor or
plant output, timed injections start and end at the right tick, a schedule is deterministic; the
CLI parser and the SIM_* parameter protocol refuse bad input with a message and never crash."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import wire
from mavlink_bridge.codec import Codec
from mavlink_bridge.sim_params import SimParamProtocol
from runtime.sim_node import SimNode
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
from sitl.faults import FAULTS, SIM_PARAMS, Injection, fault_text, parse_injection
from sitl.plant import hovering
from sitl.simulation import SimConfig, Simulation

HOVER = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s


def fly(sim: Simulation, ticks: int, cmd=None) -> list:
    frames = []
    for _ in range(ticks):
        frames.append(sim.sample())
        sim.step(cmd or [HOVER] * 4)
    return frames


def hover_sim(faults=(), seed=3) -> Simulation:
    return Simulation(SimConfig(), seed=seed, initial=hovering(-10.0, hover_rotor_speed()), faults=faults)


def ned(sim: Simulation, g):
    return sim.frame.to_ned(g.lat_deg, g.lon_deg, g.alt_m)


def test_gps_glitch_moves_the_fix_by_exactly_the_offset_and_ends_on_time():
    ref, glitched = hover_sim(), hover_sim([Injection("gps_glitch", (50.0, -20.0, 5.0), 0.5, 0.3)])
    fa, fb = fly(ref, 120), fly(glitched, 120)
    for a, b in zip(fa, fb):
        assert a.imu == b.imu and a.baro == b.baro  # only the fix changes
        if a.gnss is None:
            continue
        d = [y - x for x, y in zip(ned(ref, a.gnss), ned(glitched, b.gnss))]
        expected = (50.0, -20.0, 5.0) if 500_000 <= a.time_us < 800_000 else (0.0, 0.0, 0.0)
        assert d == pytest.approx(expected, abs=1e-6), a.time_us
        assert a.gnss.v_ned_m_s == b.gnss.v_ned_m_s
    texts = [t for _, t in glitched.fault_changes]
    assert glitched.fault_changes[0][0] == 500_000 and glitched.fault_changes[1][0] == 800_000
    assert texts == ["SIM: FAULT gps_glitch on 50,-20,5", "SIM: FAULT gps_glitch off"]


def test_gps_loss_publishes_no_fix_for_its_duration_and_the_noise_resumes_unchanged():
    ref, lost = hover_sim(), hover_sim([parse_injection("gps_loss=1@0.3+0.5")])
    fa, fb = fly(ref, 120), fly(lost, 120)
    for a, b in zip(fa, fb):
        if 300_000 <= a.time_us < 800_000:
            assert b.gnss is None
        else:
            assert a.gnss == b.gnss  # before and after: the very same fixes
    assert [t for _, t in lost.fault_changes] == ["SIM: FAULT gps_loss on", "SIM: FAULT gps_loss off"]


def test_baro_offset_and_drift():
    ref = hover_sim()
    sim = hover_sim([Injection("baro_offset", (150.0,), 0.2, 0.2), Injection("baro_drift", (10.0,), 0.5, 0.0)])
    fa, fb = fly(ref, 100), fly(sim, 100)
    for a, b in zip(fa, fb):
        if a.baro is None:
            continue
        t, us = a.time_us * 1e-6, a.time_us
        expected = (150.0 if 200_000 <= us < 400_000 else 0.0) + (10.0 * (t - 0.5) if us >= 500_000 else 0.0)
        assert b.baro.pressure_pa - a.baro.pressure_pa == pytest.approx(expected, abs=1e-7), t


def test_imu_bias_steps_and_magnetometer_disturbance():
    ref = hover_sim()
    sim = hover_sim([Injection("accel_bias", (0.5, -0.2, 0.1), 0.1), Injection("gyro_bias", (0.01, 0.0, -0.02), 0.1),
                     Injection("mag", (20e-6, 0.0, -5e-6), 0.1, 0.1)])
    for a, b in zip(fly(ref, 30), fly(sim, 30)):
        on = a.time_us >= 100_000
        mag_on = 100_000 <= a.time_us < 200_000
        da = [y - x for x, y in zip(a.imu.accel_body_m_s2, b.imu.accel_body_m_s2)]
        dg = [y - x for x, y in zip(a.imu.gyro_body_rad_s, b.imu.gyro_body_rad_s)]
        dm = [y - x for x, y in zip(a.imu.mag_body_t, b.imu.mag_body_t)]
        assert da == pytest.approx((0.5, -0.2, 0.1) if on else (0, 0, 0), abs=1e-12)
        assert dg == pytest.approx((0.01, 0.0, -0.02) if on else (0, 0, 0), abs=1e-12)
        assert dm == pytest.approx((20e-6, 0.0, -5e-6) if mag_on else (0, 0, 0), abs=1e-15)
    # the plant is untouched by sensor faults
    assert ref.truth().x == sim.truth().x


def test_rotor_factor_scales_that_rotors_thrust():
    sim = hover_sim([Injection("rotor", (2, 0.5), 0.0)])
    omega = [1000.0, 1000.0, 1000.0, 1000.0]
    nominal = Simulation(SimConfig()).plant.wrench(omega)
    f_t = sim.plant.wrench(omega)[0]
    b = SEED_VEHICLE.lift_coeff
    assert f_t == pytest.approx(nominal[0] - 0.5 * b * 1e6, rel=1e-12)  # rotor 2 gives half of its b Omega^2
    only2 = sim.plant.wrench([0.0, 1000.0, 0.0, 0.0])
    assert only2[0] == pytest.approx(0.5 * b * 1e6, rel=1e-12)
    # failure at 0: no thrust from rotor 2 at all, and the vehicle rolls (rotor 2 is front-right)
    dead = hover_sim([Injection("rotor", (2, 0.0), 0.0)])
    assert dead.plant.wrench([0.0, 1000.0, 0.0, 0.0]) == (0.0, 0.0, 0.0, 0.0)
    ref = hover_sim()
    fly(ref, 20)
    fly(dead, 20)
    assert ref.truth().x[11] < dead.truth().x[11]  # it sinks
    assert abs(dead.truth().x[0]) > 1e-3  # and tilts
    # back to nominal when set off
    sim.set_fault("rotor", (0, 1.0))
    fly(sim, 1)
    assert sim.plant.rotor_factors == (1.0, 1.0, 1.0, 1.0)
    assert sim.plant.wrench(omega) == nominal


def test_gust_scale_applies_from_the_next_tick():
    a, b = hover_sim(), hover_sim()
    fly(a, 10)
    fly(b, 10)
    b.set_fault("gust", (3.0,))
    assert b.gust_body == a.gust_body  # not before the tick boundary
    a.step([HOVER] * 4)
    b.step([HOVER] * 4)
    assert b.gust_body == pytest.approx(tuple(3.0 * g for g in a.gust_body), rel=1e-12)
    assert b.fault_changes[-1][1] == "SIM: FAULT gust on 3"
    none = hover_sim([Injection("gust", (0.0,), 0.0)])
    fly(none, 5)
    assert none.gust_body == (0.0, 0.0, 0.0)


def test_a_live_change_applies_at_the_next_tick_boundary():
    sim = hover_sim()
    fly(sim, 9)
    sim.sample()
    sim.set_fault("gps_loss", (1,))  # between tick 9's sample and its step
    sim.step([HOVER] * 4)
    assert sim.fault_changes == [(100_000, "SIM: FAULT gps_loss on")]
    assert sim.sample().gnss is None  # tick 10 would carry a fix


def test_a_schedule_is_deterministic():
    sched = [parse_injection(t) for t in ("gps_loss=1@0.5+0.3", "gps_glitch=50,0,0@1+0.5", "rotor=2,0.7@0.2",
                                          "baro_drift=5@0.1", "gust=2@0.4+1", "accel_bias=0.1,0,0@0.3")]
    a, b = hover_sim(sched), hover_sim(list(reversed(sched)))
    assert fly(a, 200) == fly(b, 200)
    assert a.truth() == b.truth()
    c = hover_sim()
    assert fly(c, 200) != fly(hover_sim(sched), 200)


def test_faults_off_change_nothing():
    a, b = hover_sim(), hover_sim([Injection("gps_glitch", (0.0, 0.0, 0.0), 0.1)])  # set to its off value
    assert fly(a, 50) == fly(b, 50)
    assert b.fault_changes == []


@pytest.mark.parametrize("text, words", [
    ("gps_los=1", ["unknown fault", "gps_loss"]),
    ("rotor=5,0.5", ["rotor", "[0, 4]"]),
    ("rotor=2", ["rotor", "2 numbers"]),
    ("rotor=1.5,0.5", ["integer"]),
    ("gps_glitch=1,2@x", ["bad time", "@T+D"]),
    ("gps_loss=1@-3", ["bad time"]),
    ("gust=nan", ["gust", "[0, 100]"]),
    ("gps_loss", ["NAME=VALUE"]),
    ("gps_loss=1@5+inf", ["bad time"]),
])
def test_bad_injections_are_named(text, words):
    with pytest.raises(ValueError) as err:
        parse_injection(text)
    for w in words:
        assert w in str(err.value)


def test_parse_injection():
    assert parse_injection("gps_loss=1@60+10") == Injection("gps_loss", (1,), 60.0, 10.0)
    assert parse_injection("gps_glitch=50,0,0@80+5") == Injection("gps_glitch", (50.0, 0.0, 0.0), 80.0, 5.0)
    assert parse_injection("rotor=2,0.7@30") == Injection("rotor", (2, 0.7), 30.0, 0.0)
    assert parse_injection("gust=2") == Injection("gust", (2.0,), 0.0, 0.0)
    for name, spec in FAULTS.items():
        assert len(fault_text(name, spec.hi, False)) <= 50
        assert len(fault_text(name, spec.lo, False)) <= 50


def test_cli_refuses_bad_faults_with_exit_2(capsys):
    from sitl.__main__ import main
    assert main(["--fault", "rotor=7,0.5"]) == 2
    assert "rotor" in capsys.readouterr().err


# --- the parameter protocol -----------------------------------------------------------------------
def _set(name, value, comp=25):
    return mavlink.MAVLink_param_set_message(1, comp, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)


def _texts(replies):
    return [r.text for r in replies if r.get_type() == "STATUSTEXT"]


def test_param_protocol_lists_reads_and_sets():
    sim = hover_sim()
    proto = SimParamProtocol(sim)
    listed = proto.handle(mavlink.MAVLink_param_request_list_message(1, 25))
    assert [m.param_id for m in listed] == [p.name for p in SIM_PARAMS]
    assert all(m.param_count == len(SIM_PARAMS) for m in listed)
    values = {m.param_id: m.param_value for m in listed}
    assert values["SIM_ENGINE_MUL"] == 1.0 and values["SIM_WIND_TURB"] == 1.0 and values["SIM_GPS_DISABLE"] == 0
    # not for us: another component
    assert proto.handle(mavlink.MAVLink_param_request_list_message(1, 1)) == []
    r = proto.handle(_set("SIM_GPS_GLITCH_X", 50.0))
    assert [(m.param_id, m.param_value) for m in r] == [("SIM_GPS_GLITCH_X", 50.0)]
    proto.handle(_set("SIM_GPS_GLITCH_Y", -3.0))
    fly(sim, 1)
    assert sim.faults.values["gps_glitch"] == (50.0, -3.0, 0.0)
    assert sim.fault_changes[-1][1] == "SIM: FAULT gps_glitch on 50,-3,0"
    read = proto.handle(mavlink.MAVLink_param_request_read_message(1, 25, b"SIM_GPS_GLITCH_Y", -1))
    assert read[0].param_value == -3.0
    read = proto.handle(mavlink.MAVLink_param_request_read_message(1, 25, b"", 0))
    assert read[0].param_id == "SIM_GPS_DISABLE"
    assert proto.handle(mavlink.MAVLink_param_request_read_message(1, 25, b"", 999)) == []
    proto.handle(_set("SIM_ENGINE_FAIL", 3))
    proto.handle(_set("SIM_ENGINE_MUL", 0.0))
    fly(sim, 1)
    assert sim.plant.rotor_factors == (1.0, 1.0, 0.0, 1.0)


def test_param_protocol_refuses_bad_values_with_the_old_value_echoed():
    sim = hover_sim()
    proto = SimParamProtocol(sim)
    for name, value in (("SIM_ENGINE_MUL", 1.5), ("SIM_ENGINE_MUL", float("nan")), ("SIM_ENGINE_FAIL", 2.5),
                        ("SIM_WIND_TURB", -1.0), ("SIM_GPS_GLITCH_X", float("inf"))):
        r = proto.handle(_set(name, value))
        assert r[0].get_type() == "PARAM_VALUE" and r[0].param_id == name
        old = {"SIM_ENGINE_MUL": 1.0, "SIM_WIND_TURB": 1.0}.get(name, 0.0)
        assert r[0].param_value == old
        (text,) = _texts(r)
        assert name in text and len(text) <= 50 and "[" in text, text
    r = proto.handle(_set("SIM_NOPE", 1.0))
    assert [m.get_type() for m in r] == ["STATUSTEXT"] and "SIM_NOPE" in r[0].text
    fly(sim, 2)
    assert sim.fault_changes == [] and sim.faults.active == []


def _hover_command(codec: Codec, t_us: int) -> bytes:
    return codec.pack(wire.hil_actuator_controls(t_us, [HOVER] * 4))


def test_the_node_puts_fault_texts_into_the_tick_datagram_and_answers_the_sender():
    sim = hover_sim([Injection("gps_loss", (1,), 0.02, 0.02)])
    node = SimNode(sim, policy="newest")
    vehicle = Codec(1, 1)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    texts = []
    for _ in range(6):
        msgs = parser.parse_buffer(node.publish()) or []
        texts += [(sim.time_us, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
        assert node.receive(_hover_command(vehicle, sim.time_us)) == b""  # a command: no reply
        assert node.step()
    assert texts == [(20_000, "SIM: FAULT gps_loss on"), (40_000, "SIM: FAULT gps_loss off")]
    # hostile parameter messages never raise; the out-of-range one is answered with the old value and why
    replies = [parser.parse_buffer(node.receive(vehicle.pack(m))) or []
               for m in (_set("\xff\x00garbage", 1.0), _set("SIM_ENGINE_FAIL", 1e30),
                         mavlink.MAVLink_param_request_read_message(1, 25, b"\xff\xfe", -7))]
    refused = replies[1]
    assert refused[0].get_type() == "PARAM_VALUE" and refused[0].param_id == "SIM_ENGINE_FAIL"
    assert refused[0].param_value == 0 and "SIM_ENGINE_FAIL" in _texts(refused)[0]
    assert node.receive(b"\x00garbage") is None  # nothing valid: the sender is no peer
    assert math.isfinite(sim.truth().x[11])


def test_same_seed_and_schedule_give_the_same_datagrams():
    def datagrams(schedule):
        sim = hover_sim([parse_injection(t) for t in schedule])
        node = SimNode(sim, policy="newest")
        vehicle = Codec(1, 1)
        out = []
        for _ in range(300):
            out.append(node.publish())
            node.receive(_hover_command(vehicle, sim.time_us))
            node.step()
        return out

    sched = ("gps_loss=1@0.5+1", "gps_glitch=50,0,0@1.5+0.5", "rotor=2,0.9@0.7", "mag=1e-5,0,0@2")
    a, b = datagrams(sched), datagrams(sched)
    assert a == b
    assert a != datagrams(())
