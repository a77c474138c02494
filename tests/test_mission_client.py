"""The ground station of `quadsitl fly` reads only what `mission_client.READS` lists: the links
leave every other message of the vehicle undecoded, so a message type it starts to read must be
added there (this test fails until it is)."""
import copy

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadsitl.mission_client import READS, TARGET, MissionFlight


class _Unread:
    """A message of one type with no fields at all: reading one raises."""

    def __init__(self, msg_class, component: int) -> None:
        self._class, self._component = msg_class, component

    def get_type(self) -> str:
        return self._class.msgname

    def get_msgId(self) -> int:
        return self._class.id

    def get_srcSystem(self) -> int:
        return TARGET[0]

    def get_srcComponent(self) -> int:
        return self._component


def _from_vehicle(msg):
    msg.pack(mavlink.MAVLink(None, *TARGET))  # its header: sent by the vehicle
    return msg


def _script():
    from quadsitl.fly import FlySpec
    return MissionFlight(FlySpec("box").with_items().items, 60.0)


def test_the_script_reads_no_message_outside_reads():
    """Every message type but READS, from the vehicle (the script ignores other senders' but
    STATUSTEXT, which READS has), leaves the script as it was and reads no field."""
    script = _script()
    script.observe(_from_vehicle(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, 3, 0, 4, 3, 3)))
    before = copy.deepcopy(vars(script))
    unread = [c for c in mavlink.mavlink_map.values() if c.id not in READS]
    assert len(unread) > 200
    for msg_class in unread:
        script.observe(_Unread(msg_class, TARGET[1]))
    assert vars(script) == before


def test_reads_are_read():
    """Each of READS but the sync's TIMESYNC and the requests' replies changes what the script knows."""
    script = _script()
    before = copy.deepcopy(vars(script))
    script.observe(_from_vehicle(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, 3,
                                                                   mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 3, 3, 3)))
    assert script.armed and script.mode == 3
    script.observe(_from_vehicle(mavlink.MAVLink_sys_status_message(0, 0, mavlink.MAV_SYS_STATUS_PREARM_CHECK, 0, 0,
                                                                    0, 0, 0, 0, 0, 0, 0, 0)))
    assert script.ready_to_arm
    script.observe(_from_vehicle(mavlink.MAVLink_mission_current_message(2, 0, 5)))
    assert script.current_seq == 2 and script.mission_complete
    script.observe(_from_vehicle(mavlink.MAVLink_statustext_message(4, b"hello")))
    assert script.texts[-1] == "hello" and vars(script) != before


def test_the_requests_wait_for_nothing_outside_reads():
    """A script flown through its setup, upload, mode and arming by a link that accepts everything:
    every reply it waits for (each request's match) is of a type READS lists, since the links
    leave the others undecoded: matched against every other type of the dialect, no match is
    true or reads a field."""
    unread = [_Unread(c, TARGET[1]) for c in mavlink.mavlink_map.values() if c.id not in READS]
    matches = []

    class AcceptingLink:
        def send(self, msg):
            pass

        def request(self, msg, match):
            matches.append(match)
            assert not any(match(m) for m in unread)
            if msg.get_type() == "MISSION_COUNT":
                return _from_vehicle(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED))
            return _from_vehicle(mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_ACCEPTED))

    script = _script()
    script.ready_to_arm = True
    link = AcceptingLink()
    for t_s in (0.0, 6.0):
        assert not script.on_sync(t_s, link)
    assert script.phase == "flying" and len(matches) == 4  # the interval, the upload, the mode, the arming
