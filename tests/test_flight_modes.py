"""Flight modes as objects: the registry's contract, and adding a mode as autopilot/README.md
shows it (its code is taken from there), flown in closed loop with the simulator."""
import math
import pathlib
import re
import types

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot import Autopilot, Mode
from autopilot.flight_modes import REGISTRY, FlightMode
from autopilot.modes import LandedState
from mavlink_bridge.vehicle import VehicleFace
from test_autopilot_core import Loop

README = pathlib.Path(__file__).resolve().parent.parent / "autopilot" / "README.md"


def worked_example():
    """The Circle class of the README's "Adding a flight mode", as a module."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Adding a flight mode", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    module = types.ModuleType("circle")
    exec(compile(code, str(README), "exec"), module.__dict__)  # noqa: S102 - our own README
    return module


def test_the_registry_holds_the_built_in_modes_under_their_numbers_and_names():
    assert [(int(cls.number), cls.name) for cls in REGISTRY] == [(int(m), m.name) for m in Mode]
    for cls in REGISTRY:
        assert issubclass(cls, FlightMode)
    armable = {cls.name for cls in REGISTRY if cls.armable}
    assert armable == {"STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "LOITER"}  # ArduCopter refuses RTL, LAND, BRAKE
    assert {cls.name for cls in REGISTRY if cls.manual} == {"STABILIZE", "ALT_HOLD"}


def test_two_modes_with_one_number_are_refused_by_name():
    class Other(FlightMode):
        number, name = Mode.GUIDED, "OTHER"

    with pytest.raises(ValueError, match=r"OTHER .*number 4 is GUIDED's"):
        Autopilot(modes=REGISTRY + (Other,))


def test_the_readme_circle_mode_flies_a_circle_nose_to_the_centre():
    circle = worked_example()
    loop = Loop(seed=3, modes=REGISTRY + (circle.Circle,))
    ap = loop.ap
    loop.take_off(10.0)
    loop.run_until(lambda: math.hypot(*loop.sim.truth().v_ned_m_s[:2]) < 0.1, 10.0, "at rest")
    assert ap.set_mode(7).ok and ap.mode_name == "CIRCLE"
    centre = ap.flight_mode.centre_ne
    radius, rate = circle.RADIUS_M, circle.RATE_RAD_S
    x = loop.sim.truth().x
    assert math.hypot(x[9] - centre[0], x[10] - centre[1]) == pytest.approx(radius, abs=0.2)  # starts on it
    swept, last, worst_r, worst_h, worst_yaw = 0.0, None, 0.0, 0.0, 0.0
    start = loop.t_s
    while loop.t_s < start + 2 * math.pi / rate:  # one turn
        loop.tick()
        x = loop.sim.truth().x
        dn, de = x[9] - centre[0], x[10] - centre[1]
        bearing = math.atan2(de, dn)
        if last is not None:
            swept += math.remainder(bearing - last, 2 * math.pi)
        last = bearing
        if loop.t_s > start + 3.0:  # past the blend into the circle
            worst_r = max(worst_r, abs(math.hypot(dn, de) - radius))
            worst_h = max(worst_h, abs(-x[11] - 10.0))
            to_centre = math.atan2(-de, -dn)
            worst_yaw = max(worst_yaw, abs(math.remainder(x[2] - to_centre, 2 * math.pi)))
    assert math.degrees(swept) == pytest.approx(360.0, abs=15.0)  # one turn, clockwise seen from above
    assert worst_r < 0.3 and worst_h < 0.3, (worst_r, worst_h)
    # the heading lags the turning reference (20 deg/s) by under half a second; a mode that left
    # the yaw alone would be up to 180 degrees off
    assert math.degrees(worst_yaw) < 12.0
    assert ap.flying and ap.landed_state == LandedState.IN_AIR and not ap.failsafes
    assert ap.land().ok  # and out of it as from any mode
    loop.run_until(lambda: not ap.armed, 60.0, "landed")


def test_a_mode_not_registered_is_unknown_and_a_registered_one_reaches_the_mavlink_face():
    circle = worked_example()
    loop = Loop()
    assert loop.ap.set_mode(7).result == "UNSUPPORTED" and "CIRCLE" not in loop.ap.set_mode(7).reason

    gcs, parser = mavlink.MAVLink(None, 255, 190), mavlink.MAVLink(None, 0, 0)
    set_mode = parser.parse_buffer(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                                     7).pack(gcs))[0]
    plain = VehicleFace().handle_gcs(set_mode, 0, 0.0)
    with_circle = VehicleFace(autopilot=Autopilot(modes=REGISTRY + (circle.Circle,))).handle_gcs(set_mode, 0, 0.0)
    assert plain[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    # known now, and refused for what it declares: no position estimate on the bench
    assert with_circle[0].result == mavlink.MAV_RESULT_FAILED
    assert "CIRCLE needs a GPS position estimate" in with_circle[1].text
