"""The navigator's references against independent checks: finite differences of its own
position and velocity, the limits it promises, continuity when a new target arrives mid-motion,
and the closed-form stopping distance."""
import math

import numpy as np
import pytest

from autopilot.navigator import Limits, Navigator, segment_duration, stopping_point

LIM = Limits(speed_h_m_s=5.0, speed_up_m_s=2.5, speed_dn_m_s=1.5, accel_m_s2=2.5, min_segment_s=1.0)


def _samples(nav, t0, t1, dt=0.001):
    ts = np.arange(t0, t1, dt)
    refs = [nav.sample(float(t)) for t in ts]
    return ts, np.array([r.p_ned for r in refs]), np.array([r.v_ned for r in refs]), np.array([r.a_ned for r in refs])


@pytest.mark.parametrize("target", [(100.0, 0.0, -10.0), (0.0, 0.0, -50.0), (3.0, -4.0, 20.0), (0.2, 0.0, 0.0)])
def test_go_to_from_rest_ends_on_target_within_limits(target):
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, 0.0))
    T = nav.go_to(0.0, target)
    assert T == pytest.approx(segment_duration((0.0, 0.0, 0.0), target, LIM))
    ts, p, v, a = _samples(nav, 0.0, T + 1.0)
    assert np.allclose(p[-1], target, atol=1e-12) and np.allclose(v[0], 0.0) and np.allclose(v[-1], 0.0)
    assert nav.arrived(T) and not nav.arrived(0.99 * T)
    v_h = np.hypot(v[:, 0], v[:, 1])
    assert v_h.max() <= LIM.speed_h_m_s * (1 + 1e-9)
    assert (-v[:, 2]).max() <= LIM.speed_up_m_s * (1 + 1e-9) and v[:, 2].max() <= LIM.speed_dn_m_s * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= LIM.accel_m_s2 * (1 + 1e-9)


def test_go_to_velocity_and_acceleration_are_derivatives_of_position():
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0))
    nav.go_to(0.0, (40.0, 0.0, -10.0))
    T = nav.go_to(4.0, (40.0, 30.0, -20.0))  # a new target while moving: v0 != 0
    ts, p, v, a = _samples(nav, 4.001, 20.0)
    dt = ts[1] - ts[0]
    # Away from the segment's end, where the acceleration steps to zero (cubic, as the seed's).
    smooth = (np.abs(ts - (4.0 + T)) > 2.5 * dt)[1:-1]
    assert np.allclose(np.gradient(p, dt, axis=0)[1:-1][smooth], v[1:-1][smooth], atol=1e-6)
    assert np.allclose(np.gradient(v, dt, axis=0)[1:-1][smooth], a[1:-1][smooth], atol=1e-5)


def test_new_target_mid_motion_keeps_position_and_velocity_continuous():
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0))
    nav.go_to(0.0, (100.0, 0.0, -10.0))
    before = nav.sample(7.0)
    assert before.v_ned[0] > 1.0
    nav.go_to(7.0, (0.0, 50.0, -10.0))
    after = nav.sample(7.0)
    assert np.allclose(before.p_ned, after.p_ned, atol=1e-12)
    assert np.allclose(before.v_ned, after.v_ned, atol=1e-12)


def test_velocity_mode_slews_at_the_acceleration_limit_and_integrates():
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0))
    nav.sample(5.0)  # rest at the reset point
    nav.velocity(5.0, (0.0, 4.0, 0.0))
    dt = 0.01
    t, refs = 5.0, []
    for _ in range(400):
        t += dt
        refs.append(nav.sample(t))
    vy = np.array([r.v_ned[1] for r in refs])
    y = np.array([r.p_ned[1] for r in refs])
    # 4 m/s at 2.5 m/s^2 takes 1.6 s; then constant
    assert vy[int(1.0 / dt) - 1] == pytest.approx(2.5, abs=1e-9)
    assert vy[-1] == pytest.approx(4.0, abs=1e-12)
    # position: 0.5 a t1^2 over the ramp, then v t (trapezoid integration is exact for these)
    t_total = 400 * dt
    t_ramp = 4.0 / 2.5
    expected = 0.5 * 2.5 * t_ramp ** 2 + 4.0 * (t_total - t_ramp)
    assert y[-1] == pytest.approx(expected, abs=0.02)


def test_descend_sinks_at_the_rate_over_a_fixed_point():
    nav = Navigator(LIM)
    nav.reset(0.0, (3.0, 4.0, -10.0))
    nav.sample(6.0)
    nav.descend(6.0, 0.5)
    t, ref = 6.0, None
    for _ in range(1000):
        t += 0.01
        ref = nav.sample(t)
    assert ref.v_ned[2] == pytest.approx(0.5, abs=1e-12)
    assert ref.p_ned[:2] == pytest.approx((3.0, 4.0), abs=1e-9)
    # 0.5 m/s reached after 0.2 s at 2.5 m/s^2: z = -10 + 0.5 * (10 - 0.2) + 0.5 * 2.5 * 0.2^2
    assert ref.p_ned[2] == pytest.approx(-10.0 + 0.5 * 9.8 + 0.05, abs=1e-3)


def test_reset_brakes_to_the_closed_form_stopping_point():
    v = (4.0, -3.0, 0.0)
    p = stopping_point((0.0, 0.0, 0.0), v, 2.5)
    assert math.hypot(p[0], p[1]) == pytest.approx(5.0 ** 2 / (2 * 2.5))
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0), v)
    assert nav.sample(0.0).v_ned == pytest.approx(v)
    assert nav.sample(100.0).p_ned == pytest.approx((p[0], p[1], -10.0))


def _stream(t_s: float):
    """A moving target: a circle of 20 m radius at 0.25 rad/s (5 m/s), 10 m up."""
    w, r = 0.25, 20.0
    p = (r * math.cos(w * t_s), r * math.sin(w * t_s), -10.0)
    v = (-r * w * math.sin(w * t_s), r * w * math.cos(w * t_s), 0.0)
    a = (-r * w * w * math.cos(w * t_s), -r * w * w * math.sin(w * t_s), 0.0)
    return p, v, a


def test_follow_joins_a_streamed_target_smoothly_and_then_stays_on_it():
    """A ground station streams position, velocity and acceleration at 10 Hz, starting 20 m away:
    the reference joins the target within the acceleration limit (plus the target's own), its
    velocity is its position's derivative, and once joined it stays within millimetres."""
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0))
    t, errors, refs = 0.0, [], []
    while t < 30.0:
        nav.follow(t, *_stream(t))
        for k in range(100):  # sampled at 1 ms between updates
            s = t + k * 0.001
            ref = nav.sample(s)
            refs.append((s, ref))
            errors.append((s, float(np.linalg.norm(np.subtract(ref.p_ned, _stream(s)[0])))))
        t = round(t + 0.1, 9)
    ts = np.array([s for s, _ in refs])
    p = np.array([r.p_ned for _, r in refs])
    v = np.array([r.v_ned for _, r in refs])
    a = np.array([r.a_ned for _, r in refs])
    assert np.allclose(p[0], (0.0, 0.0, -10.0), atol=1e-9) and np.allclose(v[0], 0.0, atol=1e-9)
    assert np.allclose(np.gradient(p, ts, axis=0)[1:-1], v[1:-1], atol=2e-3)  # no jumps at the updates
    assert np.linalg.norm(a, axis=1).max() <= LIM.accel_m_s2 + 0.25 * 0.25 * 20.0 + 1e-6
    assert max(e for s, e in errors if s > 12.0) < 0.01


def test_follow_holds_a_target_beyond_the_limits_to_them():
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0))
    T = nav.follow(0.0, (0.0, 0.0, -10.0), (40.0, 0.0, 9.0), (20.0, 0.0, 0.0))
    ts, p, v, a = _samples(nav, T, T + 3.0)  # after the blend: the target alone
    # its speed held to the limit, plus at most 1 s of its acceleration (held to the limit too)
    assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.speed_h_m_s + LIM.accel_m_s2 * 1.0 + 1e-9
    assert v[:, 2].max() <= LIM.speed_dn_m_s + 1e-9 and np.linalg.norm(a, axis=1).max() <= LIM.accel_m_s2 + 1e-9
    assert np.allclose(a[ts > T + 1.0 + 0.01], 0.0)  # then its velocity, without acceleration


def test_the_compiled_reference_is_the_cubic_to_the_bit():
    """`flight.kernels.hermite_reference` samples the navigator's `segment` as `Navigator._cubic`
    does, bit for bit: go_to segments from rest and from moving references, follow's offset
    cubic, yaw set by every way there is, before the start, during, at and after the end."""
    from flight import kernels
    rng = np.random.default_rng(3)
    nav = Navigator(LIM)
    nav.reset(0.0, (0.0, 0.0, -10.0), (1.0, -2.0, 0.5), yaw_rad=0.3)
    ref = np.zeros(10)
    t, compared = 0.0, 0
    for k in range(40):
        target = tuple(rng.normal(0.0, 30.0, 3))
        if k % 5 == 4:
            T = nav.follow(t, target, tuple(rng.normal(0.0, 2.0, 3)), yaw_rad=float(rng.uniform(-4, 4)))
        else:
            T = nav.go_to(t, target, yaw_rad=float(rng.uniform(-4, 4)) if k % 2 else None)
        if k % 3 == 0:
            nav.set_yaw(float(rng.uniform(-7.0, 7.0)))
        for tk in (t - 0.5, t, *(t + T * f for f in rng.uniform(0.0, 1.0, 20)), t + T, t + T + 2.0):
            want = nav._cubic(float(tk))
            kernels.hermite_reference(nav.segment, float(tk), ref)
            got = ref.tolist()
            assert np.array(want.p_ned + want.v_ned + want.a_ned + (want.yaw_rad,)).tobytes() == np.array(got).tobytes()
            compared += 1
        t += float(rng.uniform(0.1, 1.2)) * T  # the next target before or after this one's end
    assert compared == 40 * 24
