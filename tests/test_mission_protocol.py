"""Mission protocol, driven with real pymavlink frames (packed and parsed) and explicit sim time."""
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.mission import ITEM_FIELDS, MissionItem, MissionProtocol, items_to_fly

QGC = (255, 190)
MAVSDK = (245, 190)
S = 1_000_000  # us per second
LAT0, LON0 = 59.2816353, 18.1076279  # seed origin


def wire(msg, src=QGC):
    sender = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    parsed = mavlink.MAVLink(None).parse_buffer(bytearray(msg.pack(sender)))
    assert len(parsed) == 1
    return parsed[0]


def out(replies):
    return [wire(r, src=(1, 1)) for r in replies]


def types(replies):
    return [m.get_type() for m in replies]


def item(seq, frame=6, command=16, lat=LAT0, lon=LON0, alt=10.0, p4=float("nan"), mission_type=0):
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, 0.0, 2.0, 0.0, p4,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), alt, mission_type)


def qgc_mission():
    """QGC style: item 0 home (GLOBAL, MSL), take-off, two waypoints (NaN yaw), RTL."""
    return [item(0, frame=0, lat=LAT0, lon=LON0, alt=48.0, p4=0.0),
            item(1, frame=3, command=22, alt=10.0),
            item(2, lat=LAT0 + 1e-3, alt=20.0),
            item(3, lat=LAT0 + 1e-3, lon=LON0 + 2e-3, alt=20.0),
            item(4, frame=2, command=20, lat=0.0, lon=0.0, alt=0.0, p4=0.0)]


def same(a, b):
    """Field-wise equality with NaN == NaN (verbatim storage of NaN yaw)."""
    for f in ITEM_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def count(n, mission_type=0):
    return wire(mavlink.MAVLink_mission_count_message(1, 1, n, mission_type))


def upload(proto, items, t=0, src=QGC):
    replies = out(proto.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0), src), t))
    for it in items:
        assert types(replies) == ["MISSION_REQUEST_INT"], replies
        assert replies[0].seq == it.seq and (replies[0].target_system, replies[0].target_component) == src
        replies = out(proto.handle(wire(it, src), t))
    return replies


def test_upload_then_download_is_verbatim():
    proto = MissionProtocol()
    sent = qgc_mission()
    final = upload(proto, sent)
    assert types(final) == ["MISSION_ACK"] and final[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert (final[0].target_system, final[0].target_component) == QGC and not proto.upload_in_progress

    c = out(proto.handle(wire(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 0))
    assert types(c) == ["MISSION_COUNT"] and c[0].count == 5 and c[0].target_system == 255
    got = []
    for seq in range(c[0].count):
        r = out(proto.handle(wire(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0)), 0))
        assert types(r) == ["MISSION_ITEM_INT"]
        got.append(r[0])
    for s, g in zip(sent, got):
        assert same(s, g), f"item {s.seq}: sent {s}, got back {g}"
    assert math.isnan(got[2].param4)
    assert out(proto.handle(wire(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0)), 0)) == []
    # An old client asking with MISSION_REQUEST gets MISSION_ITEM in degrees.
    r = out(proto.handle(wire(mavlink.MAVLink_mission_request_message(1, 1, 3, 0)), 0))
    assert types(r) == ["MISSION_ITEM"] and r[0].x == pytest.approx(LAT0 + 1e-3, abs=1e-6)
    # Beyond the end: refused, not crashed.
    r = out(proto.handle(wire(mavlink.MAVLink_mission_request_int_message(1, 1, 5, 0)), 0))
    assert types(r) == ["MISSION_ACK"] and r[0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_item_zero_home_rule():
    proto = MissionProtocol()
    upload(proto, qgc_mission())
    plan = proto.flight_plan()
    assert plan.home is not None and plan.home.seq == 0 and [i.seq for i in plan.items] == [1, 2, 3, 4]
    mavsdk = [MissionItem.from_msg(wire(item(0, frame=6, alt=10.0), MAVSDK)),
              MissionItem.from_msg(wire(item(1, frame=6, alt=15.0), MAVSDK))]
    plan = items_to_fly(mavsdk)
    assert plan.home is None and [i.seq for i in plan.items] == [0, 1]


def test_mission_item_float_is_accepted_and_converted():
    proto = MissionProtocol()
    out(proto.handle(count(1), 0))
    f = mavlink.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, float("nan"), LAT0, LON0, 12.0, 0)
    r = out(proto.handle(wire(f), 0))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert proto.items[0].x == int(round(LAT0 * 1e7)) and proto.items[0].y == int(round(LON0 * 1e7))


def test_missing_item_is_re_requested_after_timeout_then_given_up():
    proto = MissionProtocol()
    items = qgc_mission()
    out(proto.handle(count(5), 0))
    out(proto.handle(wire(items[0]), 100))  # vehicle now asks for 1; that frame is "lost"
    assert proto.poll(500_000) == []  # not yet: 0.5 s
    r = out(proto.poll(100 + S))
    assert types(r) == ["MISSION_REQUEST_INT"] and r[0].seq == 1 and r[0].target_system == 255
    assert proto.poll(100 + S + 10) == []  # one re-request per interval, not one per poll
    r = out(proto.poll(100 + 2 * S))
    assert r[0].seq == 1
    # The transfer still completes after the re-requests.
    for it in items[1:]:
        r = out(proto.handle(wire(it), 3 * S))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED and len(proto.items) == 5
    # A silent client is given up on, and the old mission is kept.
    out(proto.handle(count(3), 10 * S))
    r = []
    t = 10 * S
    while not r or r[-1].get_type() != "MISSION_ACK":
        t += S // 2
        r = out(proto.poll(t))
        assert t < 30 * S, "upload never timed out"
    assert r[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED and t - 10 * S == 8 * S
    assert not proto.upload_in_progress and len(proto.items) == 5


def test_a_jump_of_the_clock_is_not_silence_of_the_client():
    """A real-time simulator may have run for seconds when the vehicle sees its first tick: an
    upload begun on the vehicle's clock at 0 must not time out at that first tick, but 8 s of
    silence after it."""
    proto = MissionProtocol()
    items = qgc_mission()
    out(proto.handle(count(5), 0))
    out(proto.handle(wire(items[0]), 0))
    assert proto.poll(9 * S) == []  # the first tick, 9 s in: neither a re-request nor a time-out
    assert types(out(proto.poll(10 * S))) == ["MISSION_REQUEST_INT"]  # 1 s after it
    t = 10 * S
    while proto.upload_in_progress and t < 30 * S:
        t += S // 100
        r = out(proto.poll(t))
    assert r[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED and t == 17 * S
    # Without the jump (the same times, polled every tick) it times out at 8 s.
    proto = MissionProtocol()
    out(proto.handle(count(5), 0))
    t = 0
    while proto.upload_in_progress:
        t += S // 100
        proto.poll(t)
    assert t == 8 * S


def test_a_poll_without_an_upload_is_the_clock_followed():
    """poll() without an upload only sets the clock: the state _follow_clock leaves, over steps,
    jumps and a clock going back, and an upload begun after them times out as ever."""
    polled, followed = MissionProtocol(), MissionProtocol()
    for t in (0, S // 100, S // 50, 9 * S, 9 * S + S // 100, 2 * S, 2 * S):
        assert polled.poll(t) == []
        followed._follow_clock(t)
        assert vars(polled) == vars(followed)
    out(polled.handle(count(5), 2 * S))
    t = 2 * S
    while polled.upload_in_progress:
        t += S // 100
        polled.poll(t)
    assert t == 10 * S


def test_out_of_order_item_is_refused_and_the_expected_one_re_requested():
    proto = MissionProtocol()
    items = qgc_mission()
    out(proto.handle(count(5), 0))
    out(proto.handle(wire(items[0]), 0))
    r = out(proto.handle(wire(items[3]), 0))  # 3 instead of 1
    assert types(r) == ["MISSION_ACK", "MISSION_REQUEST_INT"]
    assert r[0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE and r[1].seq == 1
    r = out(proto.handle(wire(items[0]), 0))  # a repeat of the stored item: just ask again
    assert types(r) == ["MISSION_REQUEST_INT"] and r[0].seq == 1
    for it in items[1:]:
        r = out(proto.handle(wire(it), 0))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert [i.seq for i in proto.items] == [0, 1, 2, 3, 4] and same(proto.items[3], items[3])


def test_new_count_restarts_the_transfer():
    proto = MissionProtocol()
    items = qgc_mission()
    out(proto.handle(count(5), 0))
    out(proto.handle(wire(items[0]), 0))
    out(proto.handle(wire(items[1]), 0))
    r = out(proto.handle(count(2), 0))
    assert types(r) == ["MISSION_REQUEST_INT"] and r[0].seq == 0
    out(proto.handle(wire(items[0]), 0))
    r = out(proto.handle(wire(items[1]), 0))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED and len(proto.items) == 2
    # Another client cannot hijack a live transfer.
    out(proto.handle(count(5), S))
    r = out(proto.handle(wire(mavlink.MAVLink_mission_count_message(1, 1, 3, 0), MAVSDK), S))
    assert r[0].type == mavlink.MAV_MISSION_DENIED and (r[0].target_system, r[0].target_component) == MAVSDK


def test_ten_thousand_items_are_refused_at_once():
    proto = MissionProtocol()
    r = out(proto.handle(count(10_000), 0))
    assert types(r) == ["MISSION_ACK"] and r[0].type == mavlink.MAV_MISSION_NO_SPACE
    assert not proto.upload_in_progress and proto.poll(100 * S) == []
    assert types(upload(proto, [item(i) for i in range(1000)])) == ["MISSION_ACK"]  # the limit itself fits
    assert len(proto.items) == 1000


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_uploads_refused_downloads_empty(mission_type):
    proto = MissionProtocol()
    r = out(proto.handle(count(4, mission_type), 0))
    assert types(r) == ["MISSION_ACK"] and r[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    assert r[0].mission_type == mission_type and not proto.upload_in_progress
    r = out(proto.handle(wire(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type)), 0))
    assert types(r) == ["MISSION_COUNT"] and r[0].count == 0 and r[0].mission_type == mission_type


@pytest.mark.parametrize("bad, result", [
    (dict(frame=1), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),  # LOCAL_NED
    (dict(frame=4), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(lat=91.0), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (dict(lon=-181.0), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
    (dict(alt=float("nan")), mavlink.MAV_MISSION_INVALID_PARAM7)])
def test_bad_item_refuses_upload_and_keeps_old_mission(bad, result):
    proto = MissionProtocol()
    upload(proto, qgc_mission())
    out(proto.handle(count(2), 0))
    out(proto.handle(wire(item(0)), 0))
    r = out(proto.handle(wire(item(1, **bad)), 0))
    assert types(r) == ["MISSION_ACK"] and r[0].type == result
    assert not proto.upload_in_progress and len(proto.items) == 5


@pytest.mark.parametrize("frame", [0, 2, 3, 5, 6, 10])
def test_accepted_frames(frame):
    proto = MissionProtocol()
    assert upload(proto, [item(0, frame=frame)])[0].type == mavlink.MAV_MISSION_ACCEPTED


def test_clear_all_and_set_current():
    proto = MissionProtocol()
    changes = []
    proto.on_mission_changed(lambda items: changes.append(len(items)))
    upload(proto, qgc_mission())
    r = out(proto.handle(wire(mavlink.MAVLink_mission_set_current_message(1, 1, 3)), 0))
    assert types(r) == ["MISSION_CURRENT"] and r[0].seq == 3 and r[0].total == 4 and proto.current == 3
    cmd = wire(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0,
                                                    2, 0, 0, 0, 0, 0, 0))
    r = out(proto.command_set_current(cmd))
    assert r[0].result == mavlink.MAV_RESULT_ACCEPTED and r[0].target_system == 255 and r[1].seq == 2
    cmd = wire(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0,
                                                    9, 0, 0, 0, 0, 0, 0))
    assert out(proto.command_set_current(cmd))[0].result == mavlink.MAV_RESULT_DENIED and proto.current == 2
    r = out(proto.handle(wire(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)), 0))
    assert types(r) == ["MISSION_ACK"] and r[0].type == mavlink.MAV_MISSION_ACCEPTED and r[0].target_system == 255
    assert proto.items == () and changes == [5, 0]
    r = out(proto.handle(wire(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 0))
    assert r[0].count == 0
    assert proto.mission_current().total == 0xFFFF


def test_lost_final_ack_and_foreign_items():
    proto = MissionProtocol()
    items = qgc_mission()
    upload(proto, items)
    # The client did not see our ACK and resends the last item: ACK again, mission unchanged.
    r = out(proto.handle(wire(items[-1]), S))
    assert types(r) == ["MISSION_ACK"] and r[0].type == mavlink.MAV_MISSION_ACCEPTED and len(proto.items) == 5
    # An item from a client that is not uploading is denied and does not touch the transfer.
    out(proto.handle(count(2), 2 * S))
    r = out(proto.handle(wire(item(0), MAVSDK), 2 * S))
    assert r[0].type == mavlink.MAV_MISSION_DENIED and r[0].target_system == MAVSDK[0]
    assert proto.upload_in_progress
    # An empty upload clears (mission protocol spec).
    r = out(proto.handle(count(0), 3 * S))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED and proto.items == () and not proto.upload_in_progress


def test_mavlink1_client_uploads_with_mission_item():
    """A MAVLink 1 frame has no mission_type extension: it parses as 0 (MISSION) and is served."""
    from pymavlink.dialects.v10 import ardupilotmega as v1
    sender, rx = v1.MAVLink(None, srcSystem=255, srcComponent=230), mavlink.MAVLink(None)

    def w(msg):
        return rx.parse_buffer(bytearray(msg.pack(sender)))[0]

    proto = MissionProtocol()
    r = out(proto.handle(w(v1.MAVLink_mission_count_message(1, 1, 1)), 0))
    assert types(r) == ["MISSION_REQUEST_INT"] and (r[0].target_system, r[0].target_component) == (255, 230)
    r = out(proto.handle(w(v1.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, LAT0, LON0, 10)), 0))
    assert r[0].type == mavlink.MAV_MISSION_ACCEPTED and proto.items[0].x == int(round(LAT0 * 1e7))
