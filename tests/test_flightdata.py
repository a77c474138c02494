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
