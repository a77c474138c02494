"""The tracking controller (flight/tracking.py) piece by piece; closed loop is in test_flight_closed_loop."""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadmodel.dynamics import rigid_body_derivative
from quadmodel.params import SEED_VEHICLE, SEED_WORLD
from quadmodel.rotation import euler_to_dcm
from flight import CONTROLLERS, LqrTrackingController, SeedLqrController, TrackingController, TrackingSettings, make_controller
from flight.trajectory import Reference, make_scenario

M, G, C = SEED_VEHICLE.mass_kg, SEED_WORLD.gravity_m_s2, SEED_VEHICLE.drag_coeff


def state(phi=0.0, theta=0.0, psi=0.0, v_body=(0.0, 0.0, 0.0), p_ned=(0.0, 0.0, -10.0), omega=(0.0, 0.0, 0.0)):
    return [phi, theta, psi, *omega, *v_body, *p_ned]


def test_at_rest_on_the_reference_it_commands_hover_thrust():
    ctl = TrackingController()
    ref = Reference((1.0, 2.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.3)
    u = ctl.control(state(psi=0.3, p_ned=(1.0, 2.0, -10.0)), ref)
    assert u == pytest.approx((M * G, 0.0, 0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize("yaw_deg", (0.0, 60.0, -150.0))
def test_feed_forward_reproduces_the_reference_acceleration_with_drag(yaw_deg):
    """On the reference, at the attitude it asks for, the model (with the report's drag) accelerates
    exactly as the reference does."""
    psi = math.radians(yaw_deg)
    v_ned, a_ned = (3.0, -2.5, -1.0), (0.8, 0.4, -0.6)
    ref = Reference((5.0, 6.0, -20.0), v_ned, a_ned, psi)
    ctl = TrackingController()
    level_v_body = euler_to_dcm(0.0, 0.0, psi).T @ np.array(v_ned)
    ctl.control(state(psi=psi, v_body=tuple(level_v_body), p_ned=ref.p_ned), ref)
    phi, theta, psi_ref = ctl.attitude_ref_rad
    assert psi_ref == psi
    R = euler_to_dcm(phi, theta, psi)
    v_body = R.T @ np.array(v_ned)
    x = state(phi, theta, psi, tuple(v_body), ref.p_ned)
    ctl.reset()
    u = ctl.control(x, ref)
    speed = np.linalg.norm(v_body)
    drag = -C * speed * v_body
    dx = rigid_body_derivative(x, *u, *drag)
    a_model = R @ np.array(dx[6:9])  # omega = 0: a_ned = R v_body_dot
    np.testing.assert_allclose(a_model, a_ned, atol=1e-9)
    np.testing.assert_allclose(u[1:], 0.0, atol=1e-9)  # already at the attitude it wants
    # without the drag feed-forward the same check misses by the drag deceleration
    ctl_nd = TrackingController(TrackingSettings(drag_coeff=0.0))
    u_nd = ctl_nd.control(x, ref)
    a_nd = R @ np.array(rigid_body_derivative(x, *u_nd, *drag)[6:9])
    assert np.linalg.norm(a_nd - a_ned) > 0.25 * C * speed ** 2 / M


def test_tilt_reference_points_the_thrust_where_acceleration_is_wanted():
    ctl = TrackingController()
    here = (0.0, 0.0, -10.0)

    def attitude(a_ned, yaw):
        ctl.reset()
        ctl.control(state(psi=yaw, p_ned=here), Reference(here, (0.0, 0.0, 0.0), a_ned, yaw))
        return ctl.attitude_ref_rad

    phi, theta, _ = attitude((1.0, 0.0, 0.0), 0.0)  # north, nose north: pitch nose down
    assert theta < -0.05 and phi == pytest.approx(0.0, abs=1e-12)
    assert math.tan(-theta) == pytest.approx(1.0 / G, rel=1e-12)
    phi, theta, _ = attitude((0.0, 1.0, 0.0), 0.0)  # east: roll right
    assert phi > 0.05 and theta == pytest.approx(0.0, abs=1e-12)
    phi, theta, _ = attitude((1.0, 0.0, 0.0), math.pi / 2)  # north with the nose east: roll left
    assert phi < -0.05 and theta == pytest.approx(0.0, abs=1e-12)


def test_tilt_is_limited():
    s = TrackingSettings()
    ctl = TrackingController(s)
    here = (0.0, 0.0, -10.0)
    ctl.control(state(p_ned=here), Reference(here, (0.0, 0.0, 0.0), (30.0, 40.0, 0.0), 0.0))
    phi, theta, _ = ctl.attitude_ref_rad
    tilt = math.acos(math.cos(phi) * math.cos(theta))
    assert tilt == pytest.approx(s.tilt_max_rad, rel=1e-12)


def test_integrators_are_bounded():
    s = TrackingSettings()
    ctl = TrackingController(s)
    ref = Reference((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    x = state(p_ned=(-50.0, 0.0, 0.0))  # a huge, constant error for 100 s
    for _ in range(10000):
        ctl.control(x, ref)
    a_int = s.int_gain_xy * ctl._int_x
    assert a_int == pytest.approx(s.int_limit_m_s2, rel=1e-12)
    ctl.reset()
    assert ctl._int_x == 0.0


def test_yaw_error_is_wrapped():
    ctl = TrackingController()
    here = (0.0, 0.0, -10.0)
    u = ctl.control(state(psi=math.radians(179.0), p_ned=here),
                    Reference(here, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.radians(-179.0)))
    # 2 degrees short: a small positive yaw torque, not a 358 degree turn the other way
    s = TrackingSettings()
    want = SEED_VEHICLE.inertia_kgm2[2] * s.rate_gain_yaw * s.attitude_gain_yaw * math.radians(2.0)
    assert u.tau_z == pytest.approx(want, rel=1e-9)


def test_state_may_be_a_list_tuple_or_array():
    ref = make_scenario("box").trajectory.sample(55.0)
    x = state(0.02, -0.03, 0.1, (1.0, 2.0, -0.5), (3.0, 40.0, -12.0), (0.1, -0.1, 0.02))
    for ctl in (TrackingController(), SeedLqrController()):
        outs = []
        for v in (x, tuple(x), np.array(x)):
            ctl.reset()
            outs.append(ctl.control(v, ref))
        assert outs[0] == outs[1] == pytest.approx(outs[2], rel=1e-15)


@pytest.mark.parametrize("kwargs, name", (
    ({"pos_gain_xy": -1.0}, "pos_gain_xy"),
    ({"tilt_max_rad": 2.0}, "tilt_max_rad"),
    ({"sample_time_s": 0.0}, "sample_time_s"),
))
def test_out_of_range_settings_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        TrackingSettings(**kwargs)


def test_make_controller_names():
    assert CONTROLLERS == ("lqr", "tracking", "seed")  # by CTRL_TYPE
    assert isinstance(make_controller("lqr"), LqrTrackingController) and make_controller("lqr").track
    assert isinstance(make_controller("seed"), LqrTrackingController) and not make_controller("seed").track
    assert isinstance(make_controller("tracking"), TrackingController)
    with pytest.raises(ValueError, match="tracking"):
        make_controller("pid")
    with pytest.raises(TypeError):
        make_controller("seed", TrackingSettings())
