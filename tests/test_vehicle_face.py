"""The vehicle's MAVLink face without sockets: real pymavlink frames in (packed and parsed, as
they travel), the replies checked field by field."""
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge.vehicle import VehicleFace
from mavlink_bridge.vehicle_setpoints import mask_parts

M = mavlink


class Client:
    """Packs messages as a ground station (255/190) and parses them back, as the link does."""

    def __init__(self):
        self.mav = M.MAVLink(None, 255, 190)
        self.parser = M.MAVLink(None, 0, 0)

    def frame(self, msg):
        return self.parser.parse_buffer(msg.pack(self.mav))[0]


@pytest.fixture
def face():
    return VehicleFace()


def test_a_retransmitted_command_is_answered_again_but_acted_on_once(face):
    c = Client()
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 3.0, -1, 0, 0, 0, 0)
    first = face.handle_gcs(c.frame(cmd), 0, 10.0)
    again = face.handle_gcs(c.frame(cmd), 0, 10.4)
    assert [m.result for m in first] == [M.MAV_RESULT_ACCEPTED] == [m.result for m in again]
    assert face.counts["commands"] == 1
    later = face.handle_gcs(c.frame(cmd), 0, 11.6)  # over a second later: a new command
    assert later[0].result == M.MAV_RESULT_ACCEPTED and face.counts["commands"] == 2
    assert (first[0].target_system, first[0].target_component) == (255, 190)


def test_commands_for_other_vehicles_or_components_are_ignored(face):
    c = Client()
    assert face.handle_gcs(c.frame(M.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 0, 0.0) == []
    assert face.handle_gcs(c.frame(M.MAVLink_command_long_message(1, 50, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 0, 0.0) == []
    acks = face.handle_gcs(c.frame(M.MAVLink_command_long_message(1, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)), 0, 0.0)
    assert acks[0].result == M.MAV_RESULT_FAILED  # component 0 is everyone: answered (no estimate yet)


@pytest.mark.parametrize("mask, frame, ok", [
    (0x0DF8, M.MAV_FRAME_LOCAL_NED, True),        # position
    (0x09F8, M.MAV_FRAME_LOCAL_NED, True),        # position + yaw (MAVSDK)
    (0x0DC7, M.MAV_FRAME_LOCAL_NED, True),        # velocity
    (0x0DC0, M.MAV_FRAME_BODY_NED, True),         # position + velocity: followed
    (0x0C00, M.MAV_FRAME_LOCAL_NED, True),        # position + velocity + acceleration: followed
    (0x0C38, M.MAV_FRAME_LOCAL_NED, False),       # position + acceleration without velocity
    (0x0E00, M.MAV_FRAME_LOCAL_NED, False),       # position + velocity + acceleration as a force
    (0xFFF8, M.MAV_FRAME_LOCAL_OFFSET_NED, True),  # QGC's altitude change
    (0x0DFA, M.MAV_FRAME_LOCAL_NED, False),       # x and z but not y
    (0x0E3F, M.MAV_FRAME_LOCAL_NED, False),       # acceleration only
    (0x0FFF, M.MAV_FRAME_LOCAL_NED, False),       # nothing
    (0x0DF8, M.MAV_FRAME_GLOBAL, False),          # not a local frame
])
def test_type_masks(face, mask, frame, ok):
    parts = mask_parts(mask)
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                     M.MAV_FRAME_BODY_OFFSET_NED):
        c = Client()
        msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0)
        replies = face.handle_gcs(c.frame(msg), 0, 0.0)
        assert replies[0].command == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        assert replies[0].result == M.MAV_RESULT_DENIED and "frame" in replies[1].text
        return
    assert isinstance(parts, tuple) == ok, parts


def test_set_mode_message_is_acknowledged_with_its_message_id(face):
    c = Client()
    replies = face.handle_gcs(c.frame(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9)), 0, 0.0)
    assert (replies[0].command, replies[0].result) == (M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_ACCEPTED)
    assert face.autopilot.mode == 9 and face.heartbeat().custom_mode == 9
    replies = face.handle_gcs(c.frame(M.MAVLink_set_mode_message(1, 0, 4)), 0, 0.0)
    assert replies[0].result == M.MAV_RESULT_DENIED


def test_out_of_range_and_nan_command_parameters_are_refused_with_a_reason(face):
    c = Client()
    nan = float("nan")
    for cmd, params, fragment in (
            (M.MAV_CMD_COMPONENT_ARM_DISARM, (7, 0, 0, 0, 0, 0, 0), "want 1 (arm) or 0"),
            (M.MAV_CMD_DO_SET_MODE, (nan, 4, 0, 0, 0, 0, 0), "custom-mode flag"),
            (M.MAV_CMD_SET_MESSAGE_INTERVAL, (30, 5, 0, 0, 0, 0, 0), "want -1, 0, 1e3-1e8"),
            (M.MAV_CMD_DO_REPOSITION, (-1, 0, 0, nan, 95.0, 10.0, 20.0), "lat/lon"),
            (M.MAV_CMD_CONDITION_YAW, (720, 0, 1, 0, 0, 0, 0), "[-360, 360]")):
        replies = face.handle_gcs(c.frame(M.MAVLink_command_long_message(1, 1, cmd, 0, *params)), 0, 0.0)
        assert replies[0].result == M.MAV_RESULT_DENIED, cmd
        assert fragment in replies[1].text and len(replies[1].text) <= 50, (cmd, replies[1].text)


def test_rc_override_and_manual_control_map_to_the_same_sticks(face):
    """RC_CHANNELS_OVERRIDE as ArduCopter reads it (RC1 roll, RC2 pitch with low = forward, RC3
    throttle, RC4 yaw; 0 and 65535 release) and MANUAL_CONTROL (x forward, y right, z 0..1000,
    r clockwise) give the autopilot the same normalised sticks."""
    c = Client()
    m = face.autopilot.manual
    face.handle_gcs(c.frame(M.MAVLink_rc_channels_override_message(1, 1, 1750, 1250, 1600, 1400, *[0] * 14)), 0, 0.0)
    rc = (m.roll, m.pitch, m.throttle, m.yaw)
    assert rc == pytest.approx((0.5, 0.5, 0.6, -0.2))
    face.handle_gcs(c.frame(M.MAVLink_manual_control_message(1, 500, 500, 600, -200, 0)), 0, 0.0)
    assert (m.roll, m.pitch, m.throttle, m.yaw) == pytest.approx(rc)
    # MAVProxy's `rc 3 1800`: channel 3 only, the others 0 (released: neutral) ...
    face.handle_gcs(c.frame(M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 1800, 0, *[0] * 14)), 5, 0.0)
    assert (m.roll, m.pitch, m.throttle, m.yaw, m.t_us) == pytest.approx((0.0, 0.0, 0.8, 0.0, 5))
    # ... or 65535 (unchanged): the throttle moves, the rest stays as it was
    face.handle_gcs(c.frame(M.MAVLink_rc_channels_override_message(1, 1, 1750, *[65535] * 17)), 6, 0.0)
    face.handle_gcs(c.frame(M.MAVLink_rc_channels_override_message(1, 1, 65535, 65535, 1500, *[65535] * 15)), 7, 0.0)
    assert (m.roll, m.pitch, m.throttle, m.yaw, m.t_us) == pytest.approx((0.5, 0.0, 0.5, 0.0, 7))
    before = (m.roll, m.pitch, m.throttle, m.yaw, m.t_us)
    face.handle_gcs(c.frame(M.MAVLink_rc_channels_override_message(1, 1, *[65535] * 18)), 9, 0.0)
    assert (m.roll, m.pitch, m.throttle, m.yaw, m.t_us) == before  # nothing overridden: no stick input
    replies = face.handle_gcs(c.frame(M.MAVLink_manual_control_message(1, 5000, 0, 0, 0, 0)), 0, 0.0)
    assert "out of range" in replies[0].text


def test_a_repeat_after_another_order_is_a_new_command_and_refusals_are_not_remembered(face):
    c = Client()
    speed = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 3.0, -1, 0, 0, 0, 0)
    face.handle_gcs(c.frame(speed), 0, 1.0)
    face.handle_gcs(c.frame(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9)), 0, 1.1)
    face.handle_gcs(c.frame(speed), 0, 1.2)
    assert face.counts["commands"] == 2
    arm = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    for k in range(2):
        assert face.handle_gcs(c.frame(arm), 0, 2.0 + 0.1 * k)[0].result == M.MAV_RESULT_FAILED
    assert face.counts["commands"] == 4


def test_a_positioned_mission_item_without_a_position_is_refused_at_upload(face):
    c = Client()
    face.handle_gcs(c.frame(M.MAVLink_mission_count_message(1, 1, 1, 0)), 0, 0.0)
    item = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                              0, 0, 10, 0)
    replies = face.handle_gcs(c.frame(item), 0, 0.0)
    assert replies[0].get_type() == "MISSION_ACK" and replies[0].type == M.MAV_MISSION_UNSUPPORTED_FRAME


def test_controller_parameters_that_give_no_controller_are_refused_before_they_are_stored(face):
    c = Client()

    def param_set(name, value):
        return face.handle_gcs(c.frame(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9)), 0, 0.0)

    assert param_set("CTRL_TYPE", 2)[0].param_value == 2  # the seed's law: no integrals
    # Without a position weight the integrator-free LQR has no stabilising solution: refused,
    # the old value echoed with the reason, nothing stored.
    replies = param_set("LQR_Q_Z", 0.0)
    assert replies[0].param_value == 120.0 and "LQR_Q_Z=0 gives no controller" in replies[1].text
    assert face.store.get("LQR_Q_Z") == 120.0
    assert param_set("LQR_Q_W", 0.0)[0].param_value == 0.0  # a velocity weight of 0 is fine
    q = face.autopilot.lqr_settings.state_weight
    stored = tuple(face.store.si(f"LQR_Q_{k}") for k in ("PHI", "THETA", "PSI", "P", "Q", "R", "U", "V", "W", "X",
                                                          "Y", "Z"))
    assert q == stored  # what is stored is what flies


def test_only_a_ground_stations_heartbeat_feeds_the_gcs_failsafe_which_is_off_by_default(face):
    """ArduCopter's FS_GCS_ENABLE default (0), and its judge of the link: HEARTBEATs from a ground
    station, not commands, setpoints or a companion computer's heartbeat."""
    c = Client()
    assert face.store.get("FS_GCS_ENABLE") == 0 and not face.autopilot.settings.gcs_failsafe
    for msg in (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 3.0, -1, 0, 0, 0, 0),
                M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9),
                M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 1, 2, -3,
                                                                 0, 0, 0, 0, 0, 0, 0, 0),
                M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                            M.MAV_STATE_ACTIVE, 3)):
        face.handle_gcs(c.frame(msg), 5, 1.0)
        assert face.autopilot.gcs_heard is None, msg.get_type()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
    assert face.handle_gcs(c.frame(hb), 7, 2.0) == [] and face.autopilot.gcs_heard == (7, 2.0)


def test_every_imu_sample_reaches_the_autopilot_for_the_lqrs_disturbance_estimate(face):
    """Without a fallback too: the LQR reads the accelerometer's sample of the tick it decides."""
    from mavlink_bridge import wire
    from quadmodel.samples import ImuSample
    assert face.autopilot.fallback is None
    c = Client()
    sample = ImuSample(1_230_000, (0.01, 0.02, 0.03), (0.5, -0.25, -9.75), (2e-5, 0.0, 4e-5), 300.0)
    face.on_sim([c.frame(wire.highres_imu(sample))])
    ap = face.autopilot
    assert ap.accel_time_us == 1_230_000
    assert ap.accel_body_m_s2 == pytest.approx((0.5, -0.25, -9.75), abs=1e-6)


def test_an_estimate_is_the_same_in_one_datagram_split_in_two_or_out_of_order():
    """LOCAL_POSITION_NED and ATTITUDE of one time make the autopilot's estimate however they
    come: in one datagram (the estimator's, read straight), in two, ATTITUDE first, or after a
    half of an older estimate that never got its other half (dropped then)."""
    from mavlink_bridge import wire
    c = Client()
    est = []

    class Halves(dict):  # the bookkeeping of halves, counted
        used = 0

        def setdefault(self, *args):
            Halves.used += 1
            return super().setdefault(*args)

    def run(batches):
        face = VehicleFace()
        face.autopilot.on_estimate = est.append
        face._pending_estimate = Halves()
        for batch in batches:
            face.on_estimator(batch)
        return face

    lpn = c.frame(wire.local_position_ned(2_000_000, (1.0, -2.0, -10.5), (0.25, -0.5, 0.125)))
    att = c.frame(wire.attitude(2_000_000, (0.01, -0.02, 1.5), (0.1, 0.2, -0.3)))
    old_att = c.frame(wire.attitude(1_990_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    for batches in ([[lpn, att]], [[lpn], [att]], [[att], [lpn]], [[att, lpn]], [[old_att], [lpn, att]]):
        Halves.used = 0
        face = run(batches)
        assert not face._pending_estimate
        assert (Halves.used == 0) == (batches == [[lpn, att]])  # read straight only when whole, in order, alone
    assert len(est) == 5 and all(e == est[0] for e in est)
    assert est[0].time_us == 2_000_000 and est[0].p_ned == (1.0, -2.0, -10.5) and est[0].euler[2] == att.yaw
