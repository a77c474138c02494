"""Reference trajectories (flight/trajectory.py): the seed's Box and Hover, cubic segments."""
from __future__ import annotations

import numpy as np
import pytest

from flight.trajectory import (
    CubicSegments,
    box_trajectory,
    box_waypoints_ned,
    hover_trajectory,
    make_scenario,
)

BOX = box_trajectory()


def p_v_a(traj, t):
    ref = traj.sample(t)
    return np.array(ref.p_ned), np.array(ref.v_ned), np.array(ref.a_ned)


def test_box_waypoints_are_the_seed_waypoints_in_ned():
    want = [(0, 0, -10), (0, 100, -10), (100, 100, -10), (100, 100, -100),
            (100, 0, -100), (0, 0, -100), (0, 0, -10)]
    np.testing.assert_array_equal(box_waypoints_ned(), want)
    np.testing.assert_allclose(np.diff(BOX.times_s), 200.0 / 6.0, rtol=1e-12)
    assert BOX.times_s[0] == 0.0 and BOX.t_end_s == 200.0


def test_box_passes_every_waypoint_at_rest():
    for t, wp in zip(BOX.times_s, box_waypoints_ned()):
        p, v, _ = p_v_a(BOX, t)
        np.testing.assert_allclose(p, wp, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)


def test_position_and_velocity_are_continuous_at_segment_joins():
    eps = 1e-7
    for t in BOX.times_s[1:-1]:
        p0, v0, a0 = p_v_a(BOX, t - eps)
        p1, v1, a1 = p_v_a(BOX, t + eps)
        assert np.max(np.abs(p1 - p0)) < 1e-9, f"position jumps at t = {t}"
        assert np.max(np.abs(v1 - v0)) < 1e-6, f"velocity jumps at t = {t}"
        # acceleration does jump there (cubic segments): the check above is not vacuous
        assert np.max(np.abs(a1 - a0)) > 0.5


def test_box_peak_speed_is_4_5_m_s():
    t = np.linspace(0.0, 200.0, 200001)
    speed = np.array([np.linalg.norm(BOX.sample(ti).v_ned) for ti in t])
    assert speed.max() == pytest.approx(4.5, abs=1e-6)
    assert BOX.peak_speed_m_s() == pytest.approx(4.5, rel=1e-12)
    # reached at the middle of each 100 m segment; the two 90 m climbs/descents peak at 4.05 m/s
    mid = 0.5 * (BOX.times_s[:-1] + BOX.times_s[1:])
    peaks = [np.linalg.norm(BOX.sample(tm).v_ned) for tm in mid]
    np.testing.assert_allclose(peaks, [4.5, 4.5, 4.05, 4.5, 4.5, 4.05], rtol=1e-12)


@pytest.mark.parametrize("traj", (BOX, CubicSegments.from_speed_limit(
    [(0, 0, -5), (3, 4, -5), (3, 4, -20), (-7, 1, -12)], speed_max_m_s=2.0, t_start_s=3.0)), ids=("box", "guided"))
def test_velocity_and_acceleration_are_derivatives(traj):
    rng = np.random.default_rng(1)
    h = 1e-4
    joins = np.asarray(traj.times_s)
    for t in rng.uniform(joins[0], joins[-1], 200):
        if np.min(np.abs(joins - t)) < 10 * h:
            continue
        p_m, v_m, _ = p_v_a(traj, t - h)
        p_p, v_p, _ = p_v_a(traj, t + h)
        _, v, a = p_v_a(traj, t)
        np.testing.assert_allclose((p_p - p_m) / (2 * h), v, atol=1e-6)
        np.testing.assert_allclose((v_p - v_m) / (2 * h), a, atol=1e-6)


def test_holds_before_the_first_and_after_the_last_waypoint():
    traj = CubicSegments([(1, 2, -3), (4, 5, -6)], [10.0, 20.0], yaw_rad=0.5)
    for t, want in ((-5.0, (1, 2, -3)), (10.0, (1, 2, -3)), (20.0, (4, 5, -6)), (1e6, (4, 5, -6))):
        ref = traj.sample(t)
        assert ref.p_ned == pytest.approx(want)
        assert ref.v_ned == (0.0, 0.0, 0.0) and ref.a_ned == (0.0, 0.0, 0.0)
        assert ref.yaw_rad == 0.5


def test_speed_limit_sets_segment_durations():
    wp = [(0, 0, -10), (30, 40, -10), (30, 40, -10), (30, 40, -16)]
    traj = CubicSegments.from_speed_limit(wp, speed_max_m_s=5.0, t_start_s=2.0, min_segment_s=0.5)
    # 50 m at 5 m/s -> 15 s; the repeated waypoint is a 0.5 s hold; 6 m -> 1.8 s
    np.testing.assert_allclose(np.diff(traj.times_s), [15.0, 0.5, 1.8], rtol=1e-12)
    assert traj.times_s[0] == 2.0
    t = np.linspace(traj.times_s[0], traj.t_end_s, 50001)
    speed = np.array([np.linalg.norm(traj.sample(ti).v_ned) for ti in t])
    assert speed.max() <= 5.0 + 1e-9
    assert speed.max() == pytest.approx(5.0, abs=1e-4)


def test_acceleration_limit_lengthens_short_segments():
    traj = CubicSegments.from_speed_limit([(0, 0, 0), (0, 0, -6)], speed_max_m_s=10.0, accel_max_m_s2=1.0)
    assert traj.t_end_s == pytest.approx(6.0)  # sqrt(6 d / a_max) beats 1.5 d / v_max = 0.9 s
    t = np.linspace(0.0, traj.t_end_s, 10001)[1:-1]
    accel = np.array([np.linalg.norm(traj.sample(ti).a_ned) for ti in t])
    assert accel.max() <= 1.0 + 1e-9
    assert accel.max() == pytest.approx(1.0, abs=1e-3)


def test_hover_holds_10_m_above_the_origin():
    hover = hover_trajectory()
    for t in (0.0, 17.3, 1e4):
        ref = hover.sample(t)
        assert ref.p_ned == (0.0, 0.0, -10.0) and ref.v_ned == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("name", ("box", "hover"))
def test_scenarios_take_off_from_the_origin_then_fly_the_seed_scenario(name):
    sc = make_scenario(name, duration_s=200.0, takeoff_s=10.0)
    assert sc.initial_p_ned == (0.0, 0.0, 0.0)
    assert sc.trajectory.sample(0.0).p_ned == (0.0, 0.0, 0.0)
    assert (sc.t_start_s, sc.t_end_s) == (10.0, 210.0)
    start = sc.trajectory.sample(sc.t_start_s)
    assert start.p_ned == pytest.approx((0.0, 0.0, -10.0)) and start.v_ned == pytest.approx((0.0, 0.0, 0.0))
    climb = sc.trajectory.sample(5.0)
    assert climb.v_ned == pytest.approx((0.0, 0.0, -1.5))  # peak climb rate 1.5 * 10 m / 10 s
    if name == "box":
        # after take-off it is the seed's Box, shifted by the take-off time
        for t in (1.0, 33.0, 123.4, 199.0):
            got, want = sc.trajectory.sample(10.0 + t), BOX.sample(t)
            np.testing.assert_allclose(np.array(got[:3]), np.array(want[:3]), atol=1e-9)


def test_scenario_without_takeoff_starts_in_the_air_like_the_seed():
    sc = make_scenario("box", takeoff_s=0.0)
    assert sc.initial_p_ned == (0.0, 0.0, -10.0)
    assert (sc.t_start_s, sc.t_end_s) == (0.0, 200.0)
    np.testing.assert_array_equal(sc.trajectory.times_s, BOX.times_s)


@pytest.mark.parametrize("args", (
    ([(0, 0, 0), (1, 1, 1)], [0.0, 0.0]),
    ([(0, 0, 0), (1, 1, 1)], [0.0]),
    ([(0, 0)], [0.0]),
    ([(0, 0, float("nan"))], [0.0]),
))
def test_invalid_waypoints_are_refused(args):
    with pytest.raises(ValueError):
        CubicSegments(*args)


def test_unknown_scenario_is_refused():
    with pytest.raises(ValueError, match="box"):
        make_scenario("figure8")
