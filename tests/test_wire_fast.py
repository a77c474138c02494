"""The codec's fast paths (codec.pack_position_attitude, codec.pack_hil_actuator_controls,
codec.FrameDecoder, a Codec with fast types, EstimatorCore.datagram) give pymavlink's bytes and
pymavlink's fields, and leave everything unusual to pymavlink."""
import math
import random
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import estimator
from mavlink_bridge import codec, wire
from mavlink_bridge.codec import Codec
from runtime.estimator_node import SENSOR_MESSAGES, EstimatorCore
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
from sitl.plant import hovering
from sitl.simulation import SimConfig, Simulation

HSQ, HAC = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
SKIPS = {"ins": frozenset({HSQ, HAC}), "seed": frozenset({HSQ}), "none": frozenset()}


def pymavlink_frames(mav, time_us, values) -> bytes:
    """What pymavlink's MAVLink.send puts on the wire for the two messages: each packed with
    mav.seq, which then advances."""
    out = wire.local_position_ned(time_us, values[0:3], values[3:6]).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    out += wire.attitude(time_us, values[6:9], values[13:16]).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return out


def both(mav, time_us, values):
    """(fast path, pymavlink path) from the same starting sequence number; mav ends advanced."""
    seq = mav.seq
    fast = codec.pack_position_attitude(mav, time_us, values)
    after = mav.seq
    mav.seq = seq
    slow = pymavlink_frames(mav, time_us, values)
    assert mav.seq == after
    return fast, slow


def random_values(rng) -> list:
    return [rng.uniform(-50.0, 50.0) for _ in range(16)]


# ---- packing --------------------------------------------------------------------------------------
def test_position_attitude_frames_are_pymavlinks_bytes():
    """Given random estimates, sequence numbers and ids, when packed by the fast path and by
    pymavlink, then the bytes are the same, and pymavlink's parser decodes them (CRC extra right)."""
    rng = random.Random(1)
    parser = mavlink.MAVLink(None, 0, 0)
    for k in range(500):
        sysid, compid = rng.randrange(256), rng.randrange(256)
        mav = mavlink.MAVLink(None, sysid, compid)
        mav.seq = rng.randrange(256)
        t = rng.randrange(0, 2 ** 45)  # past the uint32 wrap of time_boot_ms
        v = random_values(rng)
        seq = mav.seq
        got, want = both(mav, t, v)
        assert got == want, f"estimate {k}: bytes differ from pymavlink's"
        assert mav.seq == (seq + 2) % 256  # advanced past both frames
        msgs = parser.parse_buffer(got)
        assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED", "ATTITUDE"]
        assert (msgs[0].get_seq(), msgs[0].get_srcSystem(), msgs[0].get_srcComponent()) == (seq, sysid, compid)
        assert msgs[1].get_seq() == (seq + 1) % 256


@pytest.mark.parametrize("zeros", [(5,), (15,), (5, 15), (3, 4, 5), (13, 14, 15), (5, 14, 15)])
def test_trailing_zero_fields_are_trimmed_as_pymavlink_trims_them(zeros):
    """MAVLink 2 drops a payload's trailing zero bytes: a zero vz (the last field of
    LOCAL_POSITION_NED) or yawspeed (of ATTITUDE) makes a shorter frame, as pymavlink makes it."""
    mav = mavlink.MAVLink(None, 1, 26)
    v = random_values(random.Random(2))
    for i in zeros:
        v[i] = 0.0
    got, want = both(mav, 1_230_000, v)
    assert got == want
    assert len(got) < 2 * (12 + 28)


def test_an_all_zero_estimate_at_time_zero_is_trimmed_to_one_byte_a_frame():
    mav = mavlink.MAVLink(None, 1, 26)
    got, want = both(mav, 0, [0.0] * 16)
    assert got == want and len(got) == 2 * (12 + 1)


def test_an_estimate_of_ints_and_numpy_scalars_packs_as_one_of_floats():
    """A filter of the user's may give its values as ints or numpy scalars: the same frames."""
    import numpy as np
    v = random_values(random.Random(3))
    mixed = [int(x) if i % 3 == 0 else np.float32(x) if i % 3 == 1 else np.float64(x) for i, x in enumerate(v)]
    got, want = both(mavlink.MAVLink(None, 1, 26), 2_000_000, mixed)
    assert got == want


def test_special_floats_pack_as_pymavlink_packs_them():
    mav = mavlink.MAVLink(None, 1, 26)
    for special in (math.nan, -math.nan, math.inf, -math.inf, -0.0, 1e-45, 1e-40, 3.4e38, 3.40282356e38):
        v = [special] * 16
        fast, slow = both(mav, 10_000, v)
        assert fast == slow, special
    with pytest.raises(OverflowError):  # beyond float32: both refuse
        pymavlink_frames(mav, 10_000, [1e39] * 16)
    for i in (0, 5, 8, 15):  # in either frame: refused whole, the sequence number where it was
        v = [0.5] * 16
        v[i] = 3.4028235677973366e38  # halfway to 2^128, which float32 rounds to
        seq = mav.seq
        with pytest.raises(OverflowError):
            codec.pack_position_attitude(mav, 10_000, v)
        assert mav.seq == seq


def test_ids_beyond_a_byte_and_a_float_time_are_refused_as_struct_refuses_them():
    """A system or component id beyond 255 (a link made with one), a time that is not an integer:
    struct.error, from the compiled writers' callers as from pymavlink, the sequence number kept."""
    for sysid, compid in ((300, 1), (1, 256), (-1, 1)):
        mav = mavlink.MAVLink(None, sysid, compid)
        with pytest.raises(struct.error):
            codec.pack_position_attitude(mav, 10_000, [0.5] * 16)
        with pytest.raises(struct.error):
            codec.pack_hil_actuator_controls(mav, 10_000, (0.5,) * 4)
        with pytest.raises(struct.error):
            wire.hil_actuator_controls(10_000, (0.5,) * 4, True).pack(mavlink.MAVLink(None, sysid, compid))
        assert mav.seq == 0
    mav = mavlink.MAVLink(None, 1, 1)
    with pytest.raises(struct.error):
        codec.pack_hil_actuator_controls(mav, 10_000.0, (0.5,) * 4)
    assert mav.seq == 0


def test_a_signed_link_is_left_to_pymavlink():
    def signing(mav):
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 3
        mav.signing.timestamp = 123456
        return mav

    a, b = signing(mavlink.MAVLink(None, 1, 26)), signing(mavlink.MAVLink(None, 1, 26))
    v = random_values(random.Random(3))
    for _ in range(3):  # the signature's timestamp advances alike
        assert codec.pack_position_attitude(a, 20_000, v) == pymavlink_frames(b, 20_000, v)


# ---- decoding -------------------------------------------------------------------------------------
def sim_datagrams(n_ticks: int) -> list:
    """Datagrams as the simulator sends them: the applied command, HIGHRES_IMU, at 10 Hz
    SCALED_PRESSURE and GPS_RAW_INT, at 5 Hz the truth, at 1 Hz a heartbeat."""
    sim = Simulation(SimConfig(), seed=4, initial=hovering(-10.0, hover_rotor_speed()))
    mav = mavlink.MAVLink(None, 1, 1)
    vehicle = mavlink.MAVLink(None, 1, 1)
    c = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
    out = []
    for k in range(n_ticks):
        frame = sim.sample()
        commands = [c + 0.01 * math.sin(0.1 * k + i) for i in range(4)]
        parts = [wire.hil_actuator_controls(frame.time_us, commands).pack(vehicle) if k else b""]
        parts.append(wire.highres_imu(frame.imu).pack(mav))
        if frame.baro is not None:
            parts.append(wire.scaled_pressure(frame.baro).pack(mav))
        if frame.gnss is not None:
            parts.append(wire.gps_raw_int(frame.gnss).pack(mav))
        if k % 20 == 0:
            t = sim.truth()
            parts.append(wire.hil_state_quaternion(t.time_us, t.x, t.v_ned_m_s, t.specific_force_body_m_s2,
                                                   47.0, 8.0, 400.0).pack(mav))
        if k % 100 == 0:
            parts.append(mavlink.MAVLink_heartbeat_message(2, 8, 0, 0, 4, 3).pack(mav))
        mav.seq = vehicle.seq = (k * 7) % 256  # the parser must not care, the fields must carry it
        out.append(b"".join(parts))
        sim.step(commands)
    return out


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def assert_same_messages(fast, reference):
    assert [m.get_type() for m in fast] == [m.get_type() for m in reference]
    for f, r in zip(fast, reference):
        if isinstance(f, mavlink.MAVLink_message):  # a frame the fast path left to pymavlink
            assert f == r and f.get_msgbuf() == r.get_msgbuf()
            continue
        for name in r.get_fieldnames():
            assert same(getattr(f, name), getattr(r, name)), (r.get_type(), name, getattr(f, name), getattr(r, name))
        for getter in ("get_msgId", "get_seq", "get_srcSystem", "get_srcComponent"):
            assert getattr(f, getter)() == getattr(r, getter)(), (r.get_type(), getter)


@pytest.fixture(scope="module")
def datagrams():
    return sim_datagrams(400)


@pytest.fixture
def links():
    """The estimator's codec (struct paths for the sensors) and a plain one (pymavlink only)."""
    return Codec(fast_types=SENSOR_MESSAGES), Codec()


@pytest.mark.parametrize("skip", sorted(SKIPS))
def test_decoded_sensor_frames_carry_pymavlinks_fields(datagrams, links, skip):
    fast, reference = links
    decoded = 0
    for d in datagrams:
        got = fast.parse(d, SKIPS[skip])
        assert_same_messages(got, reference.parse(d, SKIPS[skip]))
        decoded += sum(1 for m in got if not isinstance(m, mavlink.MAVLink_message))
    assert decoded >= len(datagrams), "the fast path decoded nothing: the test tests pymavlink against itself"
    assert fast.stats.bad_frames == reference.stats.bad_frames == 0


def test_every_sensor_type_is_decoded_trimmed_and_full_length():
    """HIGHRES_IMU's last field (id) is 0 in the simulator's frames, so they are trimmed; with id 1
    the payload is full length; GPS_RAW_INT has reordered fields, HIL_ACTUATOR_CONTROLS an array."""
    mav = mavlink.MAVLink(None, 1, 1)
    imu = wire.highres_imu(sim_imu_sample())
    msgs = [imu, mavlink.MAVLink_highres_imu_message(*[getattr(imu, n) for n in imu.get_fieldnames()][:-1], 1),
            mavlink.MAVLink_scaled_pressure_message(1000, 1013.25, 0.01, 2150, -7),
            mavlink.MAVLink_gps_raw_int_message(10**12, 3, 471234567, 81234567, 400123, 120, 180, 250, 9000, 12,
                                                400500, 2000, 3000, 100, 5, 36000),
            wire.hil_actuator_controls(123_000, [0.1, 0.2, 0.3, 0.4])]
    frames = [m.pack(mav) for m in msgs]
    assert len(frames[0]) < len(frames[1]), "want one trimmed and one full-length HIGHRES_IMU"
    data = b"".join(frames)
    fast, reference = Codec(fast_types=SENSOR_MESSAGES), Codec()
    got = fast.parse(data)
    assert not any(isinstance(m, mavlink.MAVLink_message) for m in got)
    assert_same_messages(got, reference.parse(data))


def sim_imu_sample():
    sim = Simulation(SimConfig(), seed=5, initial=hovering(-10.0, hover_rotor_speed()))
    return sim.sample().imu


def corrupted(datagrams) -> list:
    """Datagrams with what a wire can do to them, and frames the fast path does not take."""
    d = bytearray(datagrams[10])
    imu_at = d.index(bytes([0xFD, 62]))  # HIGHRES_IMU, trimmed to 62 bytes
    assert d[imu_at + 7] == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
    signer = mavlink.MAVLink(None, 1, 1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    signed = wire.highres_imu(sim_imu_sample()).pack(signer)
    mav1 = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mavlink.MAVLink(None, 1, 1), force_mavlink1=True)
    unknown = bytearray(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mavlink.MAVLink(None, 1, 1)))
    unknown[7:10] = (60000).to_bytes(3, "little")  # an id nobody knows (CRC now bad too)
    longer = bytearray(d[imu_at:imu_at + 12 + 62])  # an extension: 4 payload bytes more, CRC made right
    longer[1] += 4
    payload = bytes(longer[10:-2]) + b"\x01\x02\x03\x04"
    crc = mavlink.x25crc(bytes(longer[1:10]) + payload + bytes([mavlink.MAVLink_highres_imu_message.crc_extra])).crc
    longer = bytes(longer[:10]) + payload + crc.to_bytes(2, "little")
    cases = []
    # a flipped byte in the payload, the CRC, the length, the incompat flags, the id
    for offset in (imu_at + 20, imu_at + 12 + 62 - 1, imu_at + 1, imu_at + 2, imu_at + 7):
        bad = bytearray(d)
        bad[offset] ^= 0x5A
        cases.append(bytes(bad))
    cases += [bytes(d[:-5]), b"\x00junk" + bytes(d), bytes(d) + b"\xfd\x03", signed + bytes(d), mav1 + bytes(d),
              bytes(d) + mav1 + bytes(d), bytes(unknown) + bytes(d), longer + bytes(d), b"", b"\xfd"]
    return cases


@pytest.mark.parametrize("skip", sorted(SKIPS))
def test_unusual_frames_go_to_pymavlink_and_are_counted_alike(datagrams, links, skip):
    fast, reference = links
    for i, d in enumerate(corrupted(datagrams)):
        assert_same_messages(fast.parse(d, SKIPS[skip]), reference.parse(d, SKIPS[skip]))
        assert fast.stats.bad_frames == reference.stats.bad_frames, f"case {i}"
        assert fast.stats.bad_frame_kinds == reference.stats.bad_frame_kinds, f"case {i}"
    assert reference.stats.bad_frames >= 5, "the corrupted cases were not corrupt"


def test_the_decoder_refuses_types_it_cannot_decode_like_decode():
    with pytest.raises(ValueError, match="string"):
        codec.FrameDecoder([mavlink.MAVLink_statustext_message])


# ---- the estimator's datagram ---------------------------------------------------------------------
def ins_with_an_estimate_of_its_own(**options):
    """An InsEkf that overrides estimate(): the node makes its Estimate for the slower outputs."""
    class OwnEstimate(type(estimator.make("ins"))):
        def estimate(self):
            return super().estimate()
    return OwnEstimate(**options)


FILTERS = {"ins": lambda **o: estimator.make("ins", **o), "seed": lambda **o: estimator.make("seed", **o),
           "ins, its own estimate()": ins_with_an_estimate_of_its_own}


@pytest.mark.parametrize("name", list(FILTERS))
def test_estimator_datagram_is_the_packed_outputs_and_the_estimates_do_not_change(datagrams, name):
    """Given the same sensor datagrams, when one core is fed through the estimator's codec and
    another through pymavlink's parser, then their filters agree to the last bit, and the datagram made
    from the state's floats is the bytes of the output messages packed by pymavlink, at every
    rate (100 Hz, the 10 Hz covariances and status, made from the filter's output_summary or
    from its own estimate, the 1 Hz origin and heartbeat)."""
    fast_link, ref_link = Codec(1, 26, fast_types=SENSOR_MESSAGES), Codec(1, 26)
    fast, ref = EstimatorCore(FILTERS[name]), EstimatorCore(FILTERS[name])
    skips = SKIPS[name.split(",")[0]]
    assert (fast.filter.output_summary() is None) == (name != "ins" and name != "seed")
    steps = 0
    for d in datagrams:
        due_f = due_r = False
        for m in fast_link.parse(d, skips):
            due_f |= fast.feed(m)
        for m in ref_link.parse(d, skips):
            due_r |= ref.feed(m)
        assert due_f == due_r
        if not due_f:
            continue
        steps += 1
        est = ref.filter.estimate()
        seq = ref_link.mav.seq
        want = b"".join(ref_link.pack(m) for m in ref.outputs(est))
        assert fast.datagram(fast_link) == want, f"step {steps}"
        ref_link.mav.seq = seq  # the same numbers again
        assert ref.datagram(ref_link, est) == want, f"step {steps}, estimate given"
        assert fast.filter.estimate_values() == est.values
        assert (fast.filter.P == ref.filter.P).all()
    assert steps == len(datagrams) and ref.imu_steps > 100


def test_sensor_messages_are_what_the_filters_read():
    assert {c.msgname for c in SENSOR_MESSAGES} == {"HIGHRES_IMU", "SCALED_PRESSURE", "GPS_RAW_INT",
                                                     "HIL_ACTUATOR_CONTROLS"}


EDGE_FLOATS = (0.0, -0.0, 1.0, math.nan, -math.nan, math.inf, -math.inf, 1e-40, -1e-45, 3.4028235e38, 3.40282356e38,
               1.0000000596046448, 0.1, -2.5)  # NaNs, denormals, float32 rounding (to its largest, too)


def test_actuator_command_frames_are_pymavlinks_bytes():
    """The vehicle's per-tick HIL_ACTUATOR_CONTROLS: the compiled writer
    (`kernels.hil_actuator_controls_frame`) and `pack_next` make pymavlink's frame, armed or
    not (disarmed goes through pack_next: its last byte, mode 0, is trimmed), with the next
    sequence number each time: NaN, inf, -0.0, denormals, float32 rounding, times up to 2^64 - 1,
    other system ids, and other numbers of controls among them."""
    rng = random.Random(7)
    parser = mavlink.MAVLink(None, 0, 0)
    for k in range(600):
        sysid, compid = (1, 1) if k % 3 else (rng.randrange(256), rng.randrange(256))
        mav, ref = mavlink.MAVLink(None, sysid, compid), mavlink.MAVLink(None, sysid, compid)
        mav.seq = ref.seq = rng.randrange(256)
        t = rng.randrange(0, 2 ** 40) if k % 4 else rng.choice((0, 2 ** 63 - 1, 2 ** 63, 2 ** 64 - 1))
        commands = [rng.uniform(0.0, 1.0) if k % 2 else rng.choice(EDGE_FLOATS) for _ in range(4 if k % 9 else 6)]
        armed = k % 5 != 0
        got = codec.pack_hil_actuator_controls(mav, t, commands, armed)
        want = wire.hil_actuator_controls(t, commands, armed).pack(ref)
        assert got == want, f"command {k}: {t} {commands}"
        assert mav.seq == (ref.seq + 1) % 256
        m = parser.parse_buffer(got)[0]
        assert m.time_usec == t and repr(m.controls[:4]) == repr(list(struct.unpack("<4f", struct.pack("<4f", *commands[:4]))))


def test_an_actuator_command_beyond_float32_is_refused_as_struct_refuses_it():
    """A finite control beyond float32's range: OverflowError, as pymavlink's struct packing
    raises, with the sequence number where it was."""
    mav = mavlink.MAVLink(None, 1, 1)
    with pytest.raises(OverflowError):
        wire.hil_actuator_controls(0, [1e39, 0.0, 0.0, 0.0], True).pack(mavlink.MAVLink(None, 1, 1))
    for big in (1e39, -3.5e38, 3.4028235677973366e38):  # the last: halfway to 2^128, rounded to it
        with pytest.raises(OverflowError):
            codec.pack_hil_actuator_controls(mav, 10_000, [0.5, big, 0.5, 0.5], True)
        assert mav.seq == 0


def _random_fields(msg_class, rng, zeros: bool) -> list:
    """Values for msg_class's constructor: each field in its type's range, zero at random (so
    that trailing zeros get trimmed), arrays as lists."""
    def one(t):
        if zeros or rng.random() < 0.25:
            return 0.0 if t.startswith(("float", "double")) else 0
        if t.startswith("float"):
            return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
        if t.startswith("double"):
            return rng.uniform(-1e9, 1e9)
        bits = int("".join(c for c in t if c.isdigit()))
        return rng.randrange(0, 2 ** bits) if t.startswith("u") else rng.randrange(-2 ** (bits - 1), 2 ** (bits - 1))

    out = []
    for name, t in zip(msg_class.fieldnames, msg_class.fieldtypes):
        n = msg_class.array_lengths[msg_class.ordered_fieldnames.index(name)]
        out.append([one(t) for _ in range(n)] if n else one(t))
    return out


def test_every_message_type_without_strings_is_framed_as_pymavlink_frames_it():
    """The codec frames unsigned MAVLink 2 messages from their fields (no pymavlink pack): for
    every message type of the dialect without string fields, random fields, all-zero fields and
    random sequence numbers and ids give pymavlink's bytes, with the next sequence number; so does
    codec.pack_fields (without the message object: the simulator's HIGHRES_IMU) for every type
    it takes."""
    rng = random.Random(11)
    types = [c for c in mavlink.mavlink_map.values() if not any(t.startswith("char") for t in c.fieldtypes)]
    assert len(types) > 200
    plain = [c for c in types if wire.plain_fields(c)]
    assert mavlink.MAVLink_highres_imu_message in plain and len(plain) > 50
    for msg_class in types:
        for k in range(8):
            fields = _random_fields(msg_class, rng, zeros=k == 0)
            sysid, compid, seq = rng.randrange(256), rng.randrange(256), rng.randrange(256)
            ours, theirs = mavlink.MAVLink(None, sysid, compid), mavlink.MAVLink(None, sysid, compid)
            ours.seq = theirs.seq = seq
            want = msg_class(*fields).pack(theirs)
            assert codec.pack_next(msg_class(*fields), ours) == want, msg_class.msgname
            assert ours.seq == (seq + 1) % 256
            if msg_class in plain:
                ours.seq = seq
                assert codec.pack_fields(msg_class, tuple(fields), ours) == want, msg_class.msgname
                assert ours.seq == (seq + 1) % 256


def test_a_decoded_record_is_framed_as_the_message_it_was_decoded_from():
    """The vehicle relays the simulator's and the estimator's messages (HIGHRES_IMU, GPS_RAW_INT,
    SCALED_PRESSURE, ESTIMATOR_STATUS) as the codec's records of them: for every message type
    the decoder takes, with random fields and all-zero ones, pack_next of the record gives the
    bytes pymavlink gives for the message it parses from the same frame, on an unsigned link and
    on a signed one."""
    rng = random.Random(14)
    types = [c for c in mavlink.mavlink_map.values() if not any(t.startswith("char") for t in c.fieldtypes)]
    taken = 0
    for msg_class in types:
        if "frame" in msg_class.fieldnames:  # a field of that name: the decoder leaves it to pymavlink
            continue
        decoder = codec.FrameDecoder([msg_class])
        taken += 1
        for k in range(3):
            frame = msg_class(*_random_fields(msg_class, rng, zeros=k == 0)).pack(mavlink.MAVLink(None, 7, 9))
            (record,) = decoder.parse(frame, frozenset(), lambda chunk, skip: [])
            (message,) = mavlink.MAVLink(None, 0, 0).parse_buffer(frame)
            for signed in (False, True):
                ours, theirs = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
                ours.seq = theirs.seq = rng.randrange(256)
                if signed:
                    for mav in (ours, theirs):
                        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(32), True, 5
                want = message.pack(theirs)
                assert codec.pack_next(record, ours) == want, (msg_class.msgname, signed)
    assert taken > 200


def test_string_fields_and_signed_links_are_framed_by_pymavlink():
    text = mavlink.MAVLink_statustext_message(4, b"SIM: FAULT gps_loss on", 0, 0)
    ours, theirs = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 25)
    assert codec.pack_next(text, ours) == text.pack(theirs)
    for mav in (ours, theirs):
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(range(32)), True, 99
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3)
    theirs.seq = ours.seq
    assert codec.pack_next(hb, ours) == mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(theirs)


def test_arrays_given_as_bytes_or_tuples_are_framed_as_pymavlink_frames_them():
    """pymavlink indexes an array field's elements, so a uint8_t[8] may be given as bytes (the
    vehicle's AUTOPILOT_VERSION does) and a float[4] as a tuple."""
    for msg in (mavlink.MAVLink_autopilot_version_message(0xFF, 1, 2, 3, 4, b"abcdefgh", b"\0" * 8, b"12345678", 5, 6,
                                                          7, [9] * 18),
                mavlink.MAVLink_hil_state_quaternion_message(1, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8,
                                                             9, 10, 11)):
        ours, theirs = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
        assert codec.pack_next(msg, ours) == msg.pack(theirs), msg.get_type()


def test_a_signed_link_frames_from_fields_through_pymavlink():
    rng = random.Random(12)
    ours, theirs = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 25)
    for mav in (ours, theirs):
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(range(32)), True, 99
    fields = _random_fields(mavlink.MAVLink_highres_imu_message, rng, zeros=False)
    assert (codec.pack_fields(mavlink.MAVLink_highres_imu_message, tuple(fields), ours)
            == mavlink.MAVLink_highres_imu_message(*fields).pack(theirs))


def test_the_simulators_imu_frames_are_those_of_its_encoder():
    """wire.highres_imu_fields, framed by pack_fields, gives the bytes of wire.highres_imu's
    message: for the simulator's own samples, and for special floats (NaN, inf, -0.0)."""
    sim = Simulation(SimConfig(), seed=5, initial=hovering(-10.0, hover_rotor_speed()))
    samples = [sim.sample().imu for _ in range(50)]
    samples += [s._replace(gyro_body_rad_s=(math.nan, math.inf, -0.0), temperature_k=math.nan) for s in samples[:2]]
    ours, theirs = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 25)
    for s in samples:
        want = codec.pack_next(wire.highres_imu(s), theirs)
        assert codec.pack_fields(mavlink.MAVLink_highres_imu_message, wire.highres_imu_fields(s), ours) == want


def test_highres_imu_frames_from_fields_are_pymavlinks_bytes_at_the_edges():
    """HIGHRES_IMU from its fields (pack_fields, the simulator's of every tick): NaN, inf,
    -0.0, denormals and float32 rounding in every float, fields_updated and id over their ranges
    (a zero id is trimmed), times up to 2^64 - 1 (beyond 2^63 - 1 by struct); what struct refuses
    (an integer out of range, a float time, a float beyond float32) refused as it refuses it,
    with the sequence number where it was."""
    import numpy as np
    rng = random.Random(13)
    msg_class = mavlink.MAVLink_highres_imu_message
    for k in range(600):
        t = rng.randrange(0, 2 ** 40) if k % 5 else rng.choice((0, 2 ** 63 - 1, 2 ** 63, 2 ** 64 - 1))
        floats = [rng.uniform(-50.0, 50.0) if rng.random() < 0.5 else rng.choice(EDGE_FLOATS) for _ in range(13)]
        ints = [rng.choice((0, 1, 0x1FFF, 0xFFFF, rng.randrange(0x10000))), rng.choice((0, 1, 255, rng.randrange(256)))]
        if k % 50 == 7:
            ints = [np.uint16(ints[0]), np.uint8(ints[1])]  # struct takes these too
        fields = (t, *floats, *ints)
        ours, theirs = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 25)
        ours.seq = theirs.seq = rng.randrange(256)
        want = msg_class(*fields).pack(theirs)
        assert codec.pack_fields(msg_class, fields, ours) == want, f"sample {k}: {fields}"
        assert ours.seq == (theirs.seq + 1) % 256
    good = (10_000, *[0.5] * 13, 0x1FFF, 0)
    for bad, error in (((2 ** 64,) + good[1:], struct.error), ((-1,) + good[1:], struct.error),
                       ((10_000.0,) + good[1:], struct.error), (good[:14] + (0x10000, 0), struct.error),
                       (good[:15] + (256,), struct.error), (good[:3] + (1e39,) + good[4:], OverflowError)):
        mav = mavlink.MAVLink(None, 1, 25)
        with pytest.raises(error):
            msg_class(*bad).pack(mavlink.MAVLink(None, 1, 25))
        with pytest.raises(error):
            codec.pack_fields(msg_class, bad, mav)
        assert mav.seq == 0


@pytest.mark.parametrize("msg_class", [mavlink.MAVLink_gps_raw_int_message,  # fields reordered on the wire
                                       mavlink.MAVLink_data16_message,  # in order, with an array
                                       mavlink.MAVLink_statustext_message])  # a string
def test_framing_from_fields_refuses_the_types_it_does_not_take(msg_class):
    """pack_fields takes only plain fields in declared order (the tuple is the wire's order then)."""
    with pytest.raises(ValueError, match=msg_class.msgname):
        codec.pack_fields(msg_class, (), mavlink.MAVLink(None, 1, 1))


def test_framing_from_fields_wants_every_field_and_keeps_the_sequence_number_when_refused():
    """HIGHRES_IMU without its extension field (id): the constructor would default it, pack_fields
    refuses the tuple, naming the count, and the link's sequence number does not move."""
    mav = mavlink.MAVLink(None, 1, 25)
    fields = wire.highres_imu_fields(Simulation(SimConfig(), seed=1).sample().imu)
    with pytest.raises(ValueError, match="all 16 fields .* got 15"):
        codec.pack_fields(mavlink.MAVLink_highres_imu_message, fields[:-1], mav)
    assert mav.seq == 0
    codec.pack_fields(mavlink.MAVLink_highres_imu_message, fields, mav)
    assert mav.seq == 1


def test_a_lone_actuator_command_is_unpacked_to_its_records_fields():
    """codec.unpack_hil_actuator_controls, the simulator's receive of the vehicle's datagram of
    every tick: for whole, CRC-checked frames the fields of the decoder's record (time, the first
    four controls, mode: NaN and inf as they are); None for anything else, which goes to
    Codec.parse: a disarmed (trimmed) frame, a bad CRC, a signed frame, two frames, a cut one,
    another message."""
    rng = random.Random(8)
    decoder = Codec(1, 25, fast_types=(mavlink.MAVLink_hil_actuator_controls_message,))
    mav = mavlink.MAVLink(None, 1, 1)
    for k in range(200):
        t = rng.randrange(0, 2 ** 63)
        commands = [rng.uniform(-2.0, 2.0) for _ in range(4)]
        if k % 7 == 0:
            commands[k % 4] = (math.nan, math.inf, -math.inf, -0.0)[k % 4]
        frame = codec.pack_hil_actuator_controls(mav, t, commands)
        (record,) = decoder.parse(frame)
        got = codec.unpack_hil_actuator_controls(frame)
        assert got is not None
        assert repr(got) == repr((record.time_usec, record.controls[:4], record.mode)), k
        assert repr(wire.armed_commands(*got)) == repr(wire.motor_commands(record))
    disarmed = codec.pack_hil_actuator_controls(mav, 10_000, [0.5] * 4, armed=False)
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 1])
    signer = mavlink.MAVLink(None, 1, 1)
    signer.signing.secret_key, signer.signing.sign_outgoing, signer.signing.timestamp = bytes(range(32)), True, 5
    signed = wire.hil_actuator_controls(10_000, [0.5] * 4).pack(signer)
    other = codec.pack_next(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3), mav)
    for data in (disarmed, bad_crc, signed, frame + frame, frame[:-1], other + frame[:-len(other)], b""):
        assert codec.unpack_hil_actuator_controls(data) is None


_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _array_lengths(msg_class) -> list:
    """Each field's array length (0: a scalar), in the constructor's order (pymavlink's
    array_lengths are in the wire's)."""
    return [msg_class.array_lengths[o] for o in msg_class.orders]


def _random_message(msg_class, rng):
    values = []
    for kind, n in zip(msg_class.fieldtypes, _array_lengths(msg_class)):
        def one():
            if kind in ("float", "double"):
                return float(np.float32(rng.normal(0.0, 1e3))) if kind == "float" else float(rng.normal(0.0, 1e6))
            low, high = _INT_RANGES[kind]
            return int(rng.integers(low, high, endpoint=True, dtype=np.int64 if low < 0 else np.uint64))
        values.append([one() for _ in range(n)] if n else one())
    return msg_class(*values)


def test_every_message_type_without_text_decodes_as_pymavlink_decodes_it():
    """The struct decoder against pymavlink's for every message type of the dialect it can read
    (no text fields): fields in another order than the wire's, arrays, extensions, trimmed
    payloads (a message whose last fields are zero), each type 20 times with random values; a
    type with a field named frame (MISSION_ITEM's) cannot be a record."""
    rng = np.random.default_rng(8)
    classes = [c for c in mavlink.mavlink_map.values() if not any(t.startswith("char") for t in c.fieldtypes)
               and "frame" not in c.fieldnames]  # the record's own field: such a type stays pymavlink's
    assert len(classes) > 150
    fast, reference = Codec(fast_types=classes), Codec()
    mav = mavlink.MAVLink(None, 1, 1)
    kinds = {"reordered": 0, "arrays": 0, "trimmed": 0}
    for msg_class in classes:
        frames = []
        for k in range(20):
            msg = _random_message(msg_class, rng)
            if k % 4 == 3:  # zero the second half of the fields: MAVLink 2 trims what is zero at the payload's end
                for name, n in list(zip(msg_class.ordered_fieldnames,
                                        msg_class.array_lengths))[len(msg_class.fieldnames) // 2:]:
                    setattr(msg, name, [0] * n if n else 0)
            frames.append(msg.pack(mav))
            kinds["trimmed"] += frames[-1][1] < msg_class.unpacker.size
        got = fast.parse(b"".join(frames))
        assert not any(isinstance(m, mavlink.MAVLink_message) for m in got), msg_class.msgname
        assert_same_messages(got, reference.parse(b"".join(frames)))
        kinds["arrays"] += any(msg_class.array_lengths)
        kinds["reordered"] += list(msg_class.orders) != sorted(msg_class.orders)
    assert fast.stats.bad_frames == reference.stats.bad_frames == 0
    assert kinds["reordered"] > 50 and kinds["arrays"] > 10 and kinds["trimmed"] > 100, kinds
