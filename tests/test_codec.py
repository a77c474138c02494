"""Codec.parse: frames skipped by id are never decoded; everything else is pymavlink's; every packed
frame takes the next sequence number."""
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import wire
from mavlink_bridge.codec import Codec
from quadmodel.samples import ImuSample

IMU = ImuSample(10_000, (0.1, 0.2, 0.3), (0.0, 0.0, -9.8), (1e-5, 2e-6, 4e-5), 300.0)


def frames():
    mav2, mav1 = mavlink.MAVLink(None, 1, 25), mavlink.MAVLink(None, 1, 1)
    cmd = wire.hil_actuator_controls(0, [0.5] * 4).pack(mav2)
    imu = wire.highres_imu(IMU).pack(mav2)
    hb1 = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav1, force_mavlink1=True)
    return cmd, imu, hb1


def test_skipped_ids_are_cut_out_and_the_rest_parsed():
    link = Codec()
    cmd, imu, hb1 = frames()
    data = cmd + imu + hb1 + cmd
    assert [m.get_type() for m in link.parse(data)] == ["HIL_ACTUATOR_CONTROLS", "HIGHRES_IMU", "HEARTBEAT",
                                                         "HIL_ACTUATOR_CONTROLS"]
    skip = frozenset({mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
    kept = link.parse(data, skip)
    assert [m.get_type() for m in kept] == ["HIGHRES_IMU", "HEARTBEAT"]
    assert kept[0].time_usec == 10_000
    assert link.stats.bad_frames == 0
    # garbage ends the walk: the rest goes to pymavlink's robust parser, which still finds the IMU
    kept = link.parse(cmd + b"\x00junk" + imu, skip)
    assert [m.get_type() for m in kept] == ["HIGHRES_IMU"] and link.stats.bad_frames == 1
    # a frame cut short is reported as truncated, skipped id or not
    assert link.parse(imu[:20], skip) == [] and link.stats.bad_frames == 2


def test_each_packed_frame_takes_the_next_sequence_number():
    """Ground stations count packet loss from sequence gaps: every frame a codec packs gets the
    next number, wrapping at 256 (pymavlink's msg.pack alone does not advance it)."""
    codec = Codec(1, 1)
    parser = mavlink.MAVLink(None, 0, 0)
    seqs = []
    for _ in range(300):
        frame = codec.pack(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))
        seqs.append(parser.parse_buffer(frame)[0].get_seq())
    assert seqs == [k % 256 for k in range(300)]
