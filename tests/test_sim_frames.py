"""The simulator's 10 Hz frames made without message objects (codec.pack_payload, the payloads and
fields of mavlink_bridge.wire) and its truth read once (Simulation.truth): the bytes and values
of the encoders and of the reading they replaced, written out here as they were, for random
inputs and their edges (NaN, inf, -0.0, values that clamp)."""
import math
import random
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import codec, wire
from quadmodel.params import hover_rotor_speed
from quadmodel.rotation import euler_to_dcm_rows, euler_to_quat
from quadmodel.samples import BaroSample, GnssSample
from sitl.plant import hovering
from sitl.simulation import SimConfig, Simulation

GPS, HSQ, SP = (mavlink.MAVLink_gps_raw_int_message, mavlink.MAVLink_hil_state_quaternion_message,
                mavlink.MAVLink_scaled_pressure_message)
EDGES = (0.0, -0.0, 0.5, -0.5, 1.5, 2.5, -2.5, math.nan, -math.nan, math.inf, -math.inf, 1e-300, 1e300, -1e300,
         32767.4, 32767.5, 32767.6, -32768.5, -32768.6, 65534.5, 4294967295.4, 4294967295.6)


# --- the encoders as they were written before their payloads and fields --------------------------
def old_clamp_int(value, lo, hi):
    if not math.isfinite(value):
        return hi
    return max(lo, min(hi, int(round(value))))


def old_gps_raw_int(s):
    vn, ve = s.v_ned_m_s[0], s.v_ned_m_s[1]
    speed = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    alt_mm = int(round(s.alt_m * 1000.0))
    c = old_clamp_int
    return GPS(s.time_us, s.fix_type, wire.deg_e7(s.lat_deg), wire.deg_e7(s.lon_deg), alt_mm,
               c(s.hdop * 100.0, 0, 65534), c(s.vdop * 100.0, 0, 65534), c(speed * 100.0, 0, 65534), cog_cdeg,
               s.satellites, alt_mm, c(s.eph_m * 1000.0, 0, 2 ** 32 - 1), c(s.epv_m * 1000.0, 0, 2 ** 32 - 1),
               c(s.speed_acc_m_s * 1000.0, 0, 2 ** 32 - 1), 0, 0)


def old_hil_state_quaternion(time_us, x, v_ned, f, lat_deg, lon_deg, alt_m):
    q = euler_to_quat(x[0], x[1], x[2])
    c, g0 = old_clamp_int, wire.G0
    return HSQ(time_us, list(q), x[3], x[4], x[5], wire.deg_e7(lat_deg), wire.deg_e7(lon_deg),
               int(round(alt_m * 1000.0)), c(v_ned[0] * 100.0, -32768, 32767), c(v_ned[1] * 100.0, -32768, 32767),
               c(v_ned[2] * 100.0, -32768, 32767), 0, 0, c(f[0] / g0 * 1000.0, -32768, 32767),
               c(f[1] / g0 * 1000.0, -32768, 32767), c(f[2] / g0 * 1000.0, -32768, 32767))


def old_scaled_pressure(s):
    return SP(s.time_us // 1000, s.pressure_pa / 100.0, 0.0,
              old_clamp_int((s.temperature_k - 273.15) * 100.0, -32768, 32767), 0)


def _value(rng, scale):
    return rng.choice(EDGES) if rng.random() < 0.3 else rng.uniform(-scale, scale)


def _same(a, b) -> bool:
    """Equal values of the same type (NaN equal to NaN)."""
    return type(a) is type(b) and (a == b or (a != a and b != b))


def _frames(msg, payload_or_fields, packer, signed=False):
    """(the old message packed by pack_next, the new path's bytes) from the same sequence number."""
    theirs, ours = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 25)
    if signed:
        for mav in (ours, theirs):
            mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(range(32)), True, 7
    theirs.seq = ours.seq = 250
    want = codec.pack_next(msg, theirs)
    got = packer(type(msg), payload_or_fields, ours)
    assert ours.seq == theirs.seq == 251
    return want, got


# --- clamp_int --------------------------------------------------------------------------------------
def test_clamp_int_gives_the_clamp_of_the_rounded_value():
    rng = random.Random(1)
    values = list(EDGES) + [rng.uniform(-1e5, 1e5) for _ in range(3000)] + [np.float64(v) for v in EDGES]
    values += [rng.randrange(-70000, 70000) for _ in range(300)] + [True, False]
    for lo, hi in ((0, 65534), (-32768, 32767), (0, 2 ** 32 - 1), (-1, 32767), (0, 100), (5, 5)):
        for v in values + [lo, hi, lo - 0.5, hi + 0.5, lo + 0.5, hi - 0.5, lo - 1e-9, hi + 1e-9]:
            assert _same(wire.clamp_int(v, lo, hi), old_clamp_int(v, lo, hi)), (v, lo, hi)
        for v in (10 ** 400, -10 ** 400):  # ints beyond a float: refused as they were (telemetry counts them)
            with pytest.raises(OverflowError):
                old_clamp_int(v, lo, hi)
            with pytest.raises(OverflowError):
                wire.clamp_int(v, lo, hi)


# --- the encoders' messages and the simulator's frames of them ----------------------------------------
def _gnss_samples(rng, n):
    for k in range(n):
        yield GnssSample(rng.randrange(0, 2 ** 40), _value(rng, 90.0) if k % 7 else 59.35,
                         _value(rng, 180.0), _value(rng, 1e4), (_value(rng, 400.0), _value(rng, 400.0), math.nan),
                         rng.choice((0, 3)), rng.randrange(256), _value(rng, 5e6), _value(rng, 5e6),
                         _value(rng, 5e6), _value(rng, 700.0), _value(rng, 700.0))


def test_gps_raw_int_from_its_payload_is_the_encoders_message_and_frame():
    """wire.gps_raw_int (now made from its payload) has the old encoder's fields, and the payload
    framed by pack_payload its bytes, on an unsigned and a signed link; a value struct refuses
    (a latitude beyond int32) refused by both."""
    rng = random.Random(2)
    done = 0
    for s in _gnss_samples(rng, 3000):
        try:
            old = old_gps_raw_int(s)
            want_bytes = old.pack(mavlink.MAVLink(None, 1, 25))
        except (ValueError, OverflowError, struct.error) as err:  # NaN or inf latitude, or beyond int32
            with pytest.raises(type(err)):
                codec.pack_payload(GPS, wire.gps_raw_int_payload(s), mavlink.MAVLink(None, 1, 25))
            continue
        new = wire.gps_raw_int(s)
        assert all(_same(getattr(new, n), getattr(old, n)) for n in GPS.fieldnames), s
        assert want_bytes
        for signed in (False, True):
            want, got = _frames(old, wire.gps_raw_int_payload(s), codec.pack_payload, signed)
            assert got == want, s
        done += 1
    assert done > 1000


def test_hil_state_quaternion_from_its_payload_is_the_encoders_message_and_frame():
    rng = random.Random(3)
    done = 0
    for k in range(3000):
        x = [_value(rng, 4.0) for _ in range(12)]
        args = (rng.randrange(0, 2 ** 40), x, [_value(rng, 400.0) for _ in range(3)],
                [_value(rng, 400.0) for _ in range(3)], _value(rng, 90.0), _value(rng, 180.0), _value(rng, 1e4))
        try:
            old = old_hil_state_quaternion(*args)
            old.pack(mavlink.MAVLink(None, 1, 25))
        except (ValueError, OverflowError, struct.error) as err:
            with pytest.raises(type(err)):
                codec.pack_payload(HSQ, wire.hil_state_quaternion_payload(*args), mavlink.MAVLink(None, 1, 25))
            continue
        new = wire.hil_state_quaternion(*args)
        assert all(_same(getattr(new, n), getattr(old, n)) for n in HSQ.fieldnames if n != "attitude_quaternion")
        assert type(new.attitude_quaternion) is list and all(
            _same(a, b) for a, b in zip(new.attitude_quaternion, old.attitude_quaternion))
        for signed in (False, True):
            want, got = _frames(old, wire.hil_state_quaternion_payload(*args), codec.pack_payload, signed)
            assert got == want, args
        done += 1
    assert done > 1000


def test_scaled_pressure_from_its_fields_is_the_encoders_frame():
    rng = random.Random(4)
    for k in range(2000):
        s = BaroSample(rng.randrange(0, 2 ** 40), _value(rng, 2e5), _value(rng, 1e4))
        try:
            old = old_scaled_pressure(s)
            old.pack(mavlink.MAVLink(None, 1, 25))
        except (OverflowError, struct.error):  # a pressure beyond float32
            continue
        new = wire.scaled_pressure(s)
        assert all(_same(getattr(new, n), getattr(old, n)) for n in SP.fieldnames)
        for signed in (False, True):
            want, got = _frames(old, wire.scaled_pressure_fields(s), codec.pack_fields, signed)
            assert got == want, s


def test_the_simulations_own_samples_frame_as_the_encoders_frames():
    """The sensors' codecs as the simulator's node uses them (payload, fields) over a flight's
    samples give the old encoders' bytes; so does its truth's payload."""
    sim = Simulation(SimConfig(), seed=5, initial=hovering(-10.0, hover_rotor_speed()))
    checked = 0
    for k in range(300):
        frame = sim.sample()
        if frame.gnss is not None:
            for old, new, packer in ((old_gps_raw_int(frame.gnss), wire.codec_of("gnss").payload(frame.gnss),
                                      codec.pack_payload),
                                     (old_scaled_pressure(frame.baro), wire.codec_of("baro").fields(frame.baro),
                                      codec.pack_fields)):
                want, got = _frames(old, new, packer)
                assert got == want
            t = sim.truth()
            lat, lon, alt = sim.frame.to_geodetic(t.x[9], t.x[10], t.x[11])
            args = (t.time_us, t.x, t.v_ned_m_s, t.specific_force_body_m_s2, lat, lon, alt)
            want, got = _frames(old_hil_state_quaternion(*args), wire.hil_state_quaternion_payload(*args),
                                codec.pack_payload)
            assert got == want
            checked += 1
        sim.step([0.6, 0.62, 0.6, 0.62])
    assert checked == 30


# --- pack_payload ----------------------------------------------------------------------------------
def test_every_message_type_without_strings_frames_from_its_payload():
    """pack_payload of a message's payload (its fields in the wire's order, arrays in line) gives
    pack_next's bytes of the message, for every type without strings, unsigned and signed."""
    from test_wire_fast import _random_fields  # this folder's
    rng = random.Random(5)
    types = [c for c in mavlink.mavlink_map.values() if not any(t.startswith("char") for t in c.fieldtypes)]
    for msg_class in types:
        for k in range(4):
            fields = _random_fields(msg_class, rng, zeros=k == 0)
            msg = msg_class(*fields)
            payload = []
            for name, n in zip(msg_class.ordered_fieldnames, msg_class.lengths):
                v = getattr(msg, name)
                payload += list(v[:n]) if n > 1 else [v]
            for signed in (False, True):
                want, got = _frames(msg, tuple(payload), codec.pack_payload, signed)
                assert got == want, (msg_class.msgname, signed)


def test_pack_payload_refuses_strings_and_wrong_lengths_keeping_the_sequence_number():
    mav = mavlink.MAVLink(None, 1, 1)
    with pytest.raises(ValueError, match="STATUSTEXT"):
        codec.pack_payload(mavlink.MAVLink_statustext_message, (4, b"x", 0, 0), mav)
    with pytest.raises(ValueError, match="the 19 values .* got 16"):
        codec.pack_payload(HSQ, (0,) * 16, mav)
    with pytest.raises(struct.error):
        codec.pack_payload(GPS, (-1,) + (0,) * 15, mav)
    assert mav.seq == 0
    assert codec.Codec(1, 25).pack_payload(GPS, (0,) * 16) == codec.pack_next(GPS(*(0,) * 16),
                                                                               mavlink.MAVLink(None, 1, 25))


def test_a_codecs_payload_must_be_callable_for_a_message_without_strings():
    wire.unregister_codec("gnss")
    try:
        with pytest.raises(ValueError, match="payload must be callable"):
            wire.register_codec("gnss", GPS, wire.gps_raw_int, wire.gnss_sample, payload=1)
        with pytest.raises(ValueError, match="payload must be callable, .* for STATUSTEXT"):
            wire.register_codec("gnss", mavlink.MAVLink_statustext_message, wire.gps_raw_int, wire.gnss_sample,
                                payload=wire.gps_raw_int_payload)
        assert "gnss" not in wire.CODECS
    finally:
        wire.register_codec("gnss", GPS, wire.gps_raw_int, wire.gnss_sample, payload=wire.gps_raw_int_payload)
    assert list(wire.CODECS) == ["imu", "baro", "gnss"]


# --- the truth, read once ----------------------------------------------------------------------------
def old_truth(sim):
    st = sim.plant.state
    x = sim.plant.x.tolist()
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_to_dcm_rows(x[0], x[1], x[2])
    u, v, w = x[6], x[7], x[8]
    v_ned = (r11 * u + r12 * v + r13 * w, r21 * u + r22 * v + r23 * w, r31 * u + r32 * v + r33 * w)
    return (sim.time_us, tuple(st.x), v_ned, sim.plant.specific_force_body(sim.gust_body),
            tuple(st.omega_rotor_rad_s), st.landed)


def test_the_truth_and_v_ned_are_those_of_the_plants_state():
    sim = Simulation(SimConfig(), seed=6)
    for k in range(400):
        t = sim.truth()
        want = old_truth(sim)
        assert type(t).__name__ == "Truth" and t.x == want[1] and t == want
        assert all(type(a) is float for part in t[1:5] for a in part) and type(t.landed) is type(want[5])
        assert sim.v_ned() == want[2]
        sim.step([0.7, 0.72, 0.7, 0.72] if k < 300 else [0.0] * 4)
