"""A flight read back from its tlog for scoring (`FlightData.from_tlog_components`, which skips,
decodes by struct and routes frames by their headers) is the flight every message of the tlog
gives when each is added to it (`FlightData.from_messages`, the plain reading)."""
from __future__ import annotations

import dataclasses
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.codec import Codec
from mavlink_bridge.tlog import TlogWriter
from quadsitl.flightdata import FlightData, read_tlog
from quadsitl.fly import FlySpec, _fly_in_process


def test_the_scoring_read_back_is_the_plain_reading_of_every_message(tmp_path):
    # given a Box flown on ins with two seed filters beside it (components 27 and 28) ...
    specs = [FlySpec("box", "seed", 0, 25.0, (("SEED_QT_GPS", v),), fly_on="ins").with_items() for v in (10.0, 1000.0)]
    tlog = tmp_path / "flight.tlog"
    _, failed = _fly_in_process(specs, tlog_path=str(tlog))
    assert not failed
    # ... and, appended, frames the struct path must leave to the codec or read as the codec does:
    # an estimate with a bad CRC (dropped), estimates whose trailing zero bytes MAVLink 2 trimmed
    # (restored), a command with its payload trimmed, a ground station's estimate and command
    # under a scored component's number (not read), a beside filter's STATUSTEXT (every flight's),
    # and a MAVLink 1 estimate and a signed one (the codec's)
    est, gcs = Codec(1, 27), Codec(255, 27)
    good = est.pack(mavlink.MAVLink_local_position_ned_message(30_000, 1.0, 2.0, 3.0, 0.5, 0.0, 0.0))
    bad = bytearray(est.pack(mavlink.MAVLink_local_position_ned_message(30_010, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0)))
    bad[12] ^= 0x40
    v1 = mavlink.MAVLink(None, 1, 28)
    signed = mavlink.MAVLink(None, 1, 28)
    signed.signing.secret_key, signed.signing.sign_outgoing, signed.signing.link_id = bytes(32), True, 1
    signed.signing.timestamp = 1
    extra = [good, bytes(bad), est.pack(mavlink.MAVLink_attitude_message(30_000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),
             Codec(1, 1).pack(mavlink.MAVLink_hil_actuator_controls_message(29_990_000, [0.0] * 16, 0, 0)),
             gcs.pack(mavlink.MAVLink_local_position_ned_message(30_020, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0)),
             gcs.pack(mavlink.MAVLink_hil_actuator_controls_message(29_980_000, [1.0] * 16, 0, 0)),
             Codec(1, 28).pack(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_CRITICAL, b"estimator failed: x")),
             mavlink.MAVLink_local_position_ned_message(30_030, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0).pack(v1, force_mavlink1=True),
             mavlink.MAVLink_local_position_ned_message(30_040, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0).pack(signed)]
    assert len(good) < 12 + 28 and extra[-1][2] & 1 and extra[-2][0] == 0xFE  # trimmed, signed, MAVLink 1
    with open(tlog, "ab") as f:
        TlogWriter(f).write_frames(extra, 0)
    # when it is read back for scoring, then each filter's flight is the plain reading's
    fast = FlightData.from_tlog_components(str(tlog), (27, 28))
    everything = read_tlog(str(tlog))  # the messages a score reads (not the raw sensors, not telemetry no score needs)
    for flight, component in zip(fast, (27, 28)):
        plain = FlightData.from_messages(everything, component)
        assert dataclasses.asdict(flight) == dataclasses.asdict(plain), component
        assert len(flight.estimate) > 2000 and len(flight.motors) > 2000 and flight.origin is not None
    assert fast[0].estimate[30_000_000] == ((1.0, 2.0, 3.0), (0.5, 0.0, 0.0)) and 30_010_000 not in fast[0].estimate
    assert fast[0].attitude[30_000_000] == (struct.unpack("<f", struct.pack("<f", 0.1))[0], 0.0, 0.0)  # float32
    assert fast[0].motors[29_990_000] == ((0.0,) * 4, False) and 29_980_000 not in fast[0].motors
    assert 30_020_000 not in fast[0].estimate  # the ground station's
    assert fast[1].estimate[30_030_000][0] == (5.0, 5.0, 5.0) and fast[1].estimate[30_040_000][0] == (6.0, 6.0, 6.0)
    assert fast[0].texts[-1] == fast[1].texts[-1] == (-1, 28, mavlink.MAV_SEVERITY_CRITICAL, "estimator failed: x")
    assert fast[0].estimate != fast[1].estimate  # two filters, each in its own flight


def _longer(frame: bytes, crc_extra: int) -> bytes:
    """A MAVLink 2 frame with one byte more payload than its type has (a newer dialect's
    extension), its CRC right: left to the codec, which reads it."""
    from pymavlink.generator.mavcrc import x25crc
    payload = frame[10:-2] + bytes(28 - (len(frame) - 12)) + b"\x01"
    body = bytes((0xFD, len(payload))) + frame[2:10] + payload
    crc = x25crc(body[1:])
    crc.accumulate(bytes((crc_extra,)))
    return body + crc.crc.to_bytes(2, "little")


def _order_tlog() -> bytes:
    """Records whose order decides a flight's dicts: estimates and commands the compiled reading
    reads itself, and between them frames of the same types and keys that it leaves to the
    codec (a longer payload, MAVLink 1, a bad CRC), garbage between records, a record cut short."""
    import io
    est, v1 = Codec(1, 27), mavlink.MAVLink(None, 1, 27)
    lpn = mavlink.MAVLink_local_position_ned_message
    att = mavlink.MAVLink_attitude_message
    hac = mavlink.MAVLink_hil_actuator_controls_message
    frames = [est.pack(lpn(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
              _longer(est.pack(lpn(1000, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)), lpn.crc_extra),  # the same key, later: wins
              est.pack(lpn(1010, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
              lpn(1010, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v1, force_mavlink1=True),  # MAVLink 1, later: wins
              lpn(1020, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v1, force_mavlink1=True),
              est.pack(lpn(1020, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # the direct one later: wins
              est.pack(lpn(1005, 7.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # a key out of order: its place in the dict
              lpn(995, 8.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v1, force_mavlink1=True),
              est.pack(att(1020, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)),
              _longer(est.pack(att(1020, 0.7, 0.0, 0.0, 0.0, 0.0, 0.0)), att.crc_extra),
              Codec(1, 1).pack(hac(1_030_000, [0.25] * 16, 128, 0)),
              Codec(1, 26).pack(hac(1_030_000, [0.75] * 16, 128, 0)),  # an estimator's command: the codec's, later
              Codec(1, 1).pack(hac(1_040_000, [0.5] * 16, 0, 0))]
    bad = bytearray(est.pack(lpn(1040, 9.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    bad[14] ^= 0x10
    frames.append(bytes(bad))
    buf = io.BytesIO()
    TlogWriter(buf).write_frames(frames[:8], 1)
    buf.write(b"\x00garbage\x01")  # no record here: skipped byte by byte
    TlogWriter(buf).write_frames(frames[8:], 2)
    buf.write(b"\x00" * 8 + est.pack(lpn(1050, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0))[:20])  # cut short
    return buf.getvalue()


def test_the_compiled_reading_keeps_the_order_of_every_dict():
    from quadsitl import flightdata
    data = _order_tlog()
    compiled = [FlightData(estimator_component=c) for c in (27, 26)]
    plain = [FlightData(estimator_component=c) for c in (27, 26)]
    assert flightdata._read_compiled(data, compiled)
    flightdata._read_records(data, plain, {f.estimator_component: f for f in plain})
    for a, b in zip(compiled, plain):
        assert dataclasses.asdict(a) == dataclasses.asdict(b)
        for name in ("estimate", "attitude", "motors"):  # in the same order too
            assert list(getattr(a, name).items()) == list(getattr(b, name).items()), name
    flight = compiled[0]
    assert [(t, v[0][0]) for t, v in flight.estimate.items()] == [
        (1_000_000, 2.0), (1_010_000, 4.0), (1_020_000, 6.0), (1_005_000, 7.0), (995_000, 8.0)]
    assert flight.attitude[1_020_000][0] == struct.unpack("<f", struct.pack("<f", 0.7))[0]
    assert flight.motors == {1_030_000: ((0.75,) * 4, True), 1_040_000: ((0.5,) * 4, False)}


def test_a_command_beyond_int64_is_read_by_python():
    from quadsitl import flightdata
    frame = bytearray(Codec(1, 1).pack(mavlink.MAVLink_hil_actuator_controls_message(1 << 63, [0.5] * 16, 128, 0)))
    import io
    buf = io.BytesIO()
    TlogWriter(buf).write_frames([bytes(frame)], 1)
    assert not flightdata._read_compiled(buf.getvalue(), [FlightData()])
    assert FlightData.from_tlog(buf.getvalue()).motors == {1 << 63: ((0.5,) * 4, True)}
