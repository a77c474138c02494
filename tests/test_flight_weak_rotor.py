"""A weak rotor (thrust and drag torque both scaled, as `--fault rotor=I,F` and ArduPilot's
SIM_ENGINE_MUL do): the rate integrators learn the torque trim, the mixer's yaw headroom keeps
yaw when a rotor sits at its limit.

Why it matters (numbers of the seed vehicle): with rotor 2 at 70 %, roll and pitch are held
only with rotor 2 at 1/0.7 of the others' Omega^2; in the controller's model (nominal rotors)
that is a steady yaw request of +0.014 N m. A proportional yaw-rate loop can give at most
I_zz K_r r_max = 0.0011 * 10 * 1 = 0.011 N m while holding heading, so before the integrators the
vehicle turned for good from the fault on, and each time rotor 2 reached full speed (the climb)
the strict yaw-last rule took yaw to zero and the spin ran away to the gyro's range.

Closed loops here are the ideal ones of test_flight_closed_loop.py (RK4 at 100 Hz, true-state
feedback, the wrench of the clamped rotor speeds), with rotor I's column of the mixer scaled.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadmodel.dynamics import rigid_body_derivative
from quadmodel.params import SEED_VEHICLE
from flight import Mixer, TrackingController, TrackingSettings, make_scenario

DT = 0.01
M = SEED_VEHICLE.mixer
W_MAX = SEED_VEHICLE.rotor_speed_max_rad_s ** 2
YAW_PER_NM = float(np.abs(np.linalg.inv(M)[:, 3]).max())  # Omega^2 differential per N m of yaw
NO_RATE_INTEGRATORS = TrackingSettings(rate_int_gain_rp=0.0, rate_int_gain_yaw=0.0)


def _rk4(x, u, h):
    def f(x):
        ub, vb, wb = x[6], x[7], x[8]
        k = -SEED_VEHICLE.drag_coeff * math.sqrt(ub * ub + vb * vb + wb * wb)
        return rigid_body_derivative(x, *u, k * ub, k * vb, k * wb)
    k1 = f(x)
    k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)])
    k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)])
    k4 = f([a + h * b for a, b in zip(x, k3)])
    return [a + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def fly_box_with_weak_rotor(controller, mixer, rotor: int, factor: float, t_fault_s: float, t_end_s: float = 220.0):
    """Take-off and the seed's Box; from t_fault_s rotor `rotor` (1-4) gives `factor` of its thrust
    and drag torque. Returns times (N,), true states (N, 12), reference positions (N, 3)."""
    sc = make_scenario("box")
    x = [0.0] * 9 + [float(c) for c in sc.initial_p_ned]
    gain = np.ones(4)
    times, states, refs = [], [], []
    for k in range(int(round(t_end_s / DT)) + 1):
        t = k * DT
        if t >= t_fault_s:
            gain[rotor - 1] = factor
        ref = sc.trajectory.sample(t)
        alloc = mixer.allocate(*controller.control(x, ref))
        times.append(t)
        states.append(x)
        refs.append(ref.p_ned)
        x = _rk4(x, (M @ (gain * np.array(alloc.omega_sq))).tolist(), DT)
    return np.array(times), np.array(states), np.array(refs)


def _after(t, x, t_from_s):
    keep = t >= t_from_s
    yaw_rate = np.abs(x[keep, 5]).max()
    heading_deg = np.degrees(np.abs((x[keep, 2] + math.pi) % (2.0 * math.pi) - math.pi)).max()
    return yaw_rate, heading_deg


# ---- mixer -----------------------------------------------------------------------------------
def _weak_rotor_2_trim(w0_fraction: float, tau_z: float | None = None):
    """The request that holds roll and pitch with rotor 2 at 70 %: Omega^2 = w0 (1, 1/0.7, 1, 1)."""
    w0 = w0_fraction * W_MAX
    u = M @ np.array([w0, w0 / 0.7, w0, w0])
    return (u[0], u[1], u[2], u[3] if tau_z is None else tau_z)


def test_a_rotor_at_its_limit_no_longer_takes_yaw_to_zero():
    """Given rotor 2 pushed to the top by roll/pitch alone (a weak rotor in a climb), when the
    controller asks for the yaw that holds heading, then the old yaw-last rule gives none and the
    headroom rule gives all of it, the collective lowered by exactly that yaw differential."""
    u = _weak_rotor_2_trim(0.8)
    assert 0.0 < u[3] * YAW_PER_NM < 0.2 * W_MAX  # within the headroom: 0.086 Omega_max^2
    strict = Mixer(yaw_headroom=0.0).allocate(*u)
    new = Mixer().allocate(*u)
    assert strict.saturated and new.saturated
    assert strict.achieved.tau_z == pytest.approx(0.0, abs=1e-9 * abs(u[3]))  # the old rule: no yaw at all
    assert new.achieved.tau_z == pytest.approx(u[3], rel=1e-9)
    for out in (strict, new):  # roll and pitch first in both
        assert out.achieved.tau_x == pytest.approx(u[1], rel=1e-9)
        assert out.achieved.tau_y == pytest.approx(u[2], rel=1e-9)
        assert max(out.omega_sq) == pytest.approx(W_MAX, rel=1e-12)  # rotor 2 at full speed
        assert min(out.omega_sq) > 0.0
    drop = 4.0 * SEED_VEHICLE.lift_coeff * u[3] * YAW_PER_NM
    assert new.achieved.f_t == pytest.approx(strict.achieved.f_t - drop, rel=1e-9)


def test_yaw_beyond_the_headroom_gets_the_headroom():
    u = _weak_rotor_2_trim(0.8, tau_z=0.2)  # 0.2 N m: four times the headroom's 0.052 N m
    out = Mixer().allocate(*u)
    assert out.achieved.tau_z == pytest.approx(0.2 * W_MAX / YAW_PER_NM, rel=1e-9)
    assert out.achieved.tau_x == pytest.approx(u[1], rel=1e-9)
    assert out.achieved.tau_y == pytest.approx(u[2], rel=1e-9)
    np.testing.assert_array_less(-1e-9, out.omega_sq)
    np.testing.assert_array_less(np.array(out.omega_sq), W_MAX * (1 + 1e-12))


def test_the_headroom_changes_only_yaw_and_thrust_and_never_gives_less_yaw():
    """Over random requests, against the strict rule: the same roll and pitch, at least as much
    yaw (same sign), and the thrust differs only where more yaw was given."""
    rng = np.random.default_rng(3)
    strict, new = Mixer(yaw_headroom=0.0), Mixer()
    changed = 0
    for _ in range(3000):
        u = (rng.uniform(0.0, 20.0), *rng.normal(0.0, [0.4, 0.4, 0.05]))
        a, b = strict.allocate(*u), new.allocate(*u)
        assert b.achieved.tau_x == pytest.approx(a.achieved.tau_x, rel=1e-9, abs=1e-12)
        assert b.achieved.tau_y == pytest.approx(a.achieved.tau_y, rel=1e-9, abs=1e-12)
        assert b.achieved.tau_z * u[3] >= a.achieved.tau_z * u[3] - 1e-15
        assert abs(b.achieved.tau_z) <= abs(u[3]) * (1 + 1e-9)
        if b.achieved.f_t != pytest.approx(a.achieved.f_t, rel=1e-12):
            changed += 1
            assert abs(b.achieved.tau_z) > abs(a.achieved.tau_z)
        assert all(0.0 <= c <= 1.0 for c in b.commands)
    assert changed > 100  # the rule did act on a good share of these


@pytest.mark.parametrize("bad", (-0.1, 1.5, float("nan")))
def test_yaw_headroom_outside_0_1_is_refused(bad):
    with pytest.raises(ValueError, match="yaw_headroom"):
        Mixer(yaw_headroom=bad)


# ---- rate integrators ------------------------------------------------------------------------
def test_rate_integrators_learn_a_constant_torque_and_hold_at_low_thrust():
    """A constant yaw rate error charges the yaw integrator at its gain, up to its limit; with
    the thrust below half the weight (on the ground) it holds; reset() empties it."""
    s = TrackingSettings()
    ctl = TrackingController(s)
    x = [0.0] * 5 + [-0.1] + [0.0] * 5 + [-10.0]  # turning at -0.1 rad/s, heading 0 wanted
    weight = SEED_VEHICLE.mass_kg * 9.80665
    ctl.attitude_control(x, 0.0, 0.0, 0.0, weight)
    assert ctl.rate_int_rad_s2[2] == pytest.approx(s.rate_int_gain_yaw * s.sample_time_s * 0.1, rel=1e-12)
    for _ in range(20000):
        ctl.attitude_control(x, 0.0, 0.0, 0.0, weight)
    assert ctl.rate_int_rad_s2[2] == pytest.approx(s.rate_int_limit_yaw_rad_s2, rel=1e-12)
    ctl.reset()
    for _ in range(100):
        ctl.attitude_control(x, 0.0, 0.0, 0.0, 0.4 * weight)
    assert ctl.rate_int_rad_s2 == (0.0, 0.0, 0.0)


def test_box_with_rotor_2_at_70_percent_keeps_heading_and_track():
    t, x, ref = fly_box_with_weak_rotor(TrackingController(), Mixer(), 2, 0.7, 60.0)
    yaw_rate, heading = _after(t, x, 65.0)
    err = np.linalg.norm(x[:, 9:12] - ref, axis=1)[t >= 10.0]
    assert yaw_rate < 0.2, f"want |r| < 0.2 rad/s after the fault's first 5 s, got {yaw_rate:.2f} rad/s"
    assert heading < 5.0, f"want the heading within 5 deg, got {heading:.1f} deg"
    rmse = math.sqrt(np.mean(err ** 2))
    assert rmse < 0.2, f"want tracking RMSE < 0.2 m, got {rmse:.3f} m"


def test_without_rate_integrators_the_same_fault_loses_heading():
    """The cause, kept as a test: the proportional rate loop cannot hold the 0.014 N m yaw trim."""
    t, x, _ = fly_box_with_weak_rotor(TrackingController(NO_RATE_INTEGRATORS), Mixer(), 2, 0.7, 60.0, 100.0)
    _, heading = _after(t, x, 65.0)
    turning = np.mean(x[(t >= 65.0) & (t < 75.0), 5])  # hover before the climb: a steady turn
    assert heading > 90.0, f"want the heading lost, got at most {heading:.1f} deg off"
    assert turning < -0.2, f"want a steady negative turn, got a mean {turning:.2f} rad/s"


def test_rotor_2_at_55_percent_keeps_heading_only_with_the_yaw_headroom():
    """At 55 % the Box's climb needs more than the weak rotor can give with yaw held (4 x 0.55 x
    4.53 N = 9.97 N against about 10.7 N): rotor 2 sits at full speed. With the headroom the
    climb lags but heading holds; with the strict yaw-last rule the vehicle spins up."""
    t, x, ref = fly_box_with_weak_rotor(TrackingController(), Mixer(), 2, 0.55, 60.0)
    yaw_rate, heading = _after(t, x, 65.0)
    assert yaw_rate < 1.0 and heading < 15.0, f"want heading held, got |r| {yaw_rate:.2f} rad/s, {heading:.1f} deg"
    t, x, _ = fly_box_with_weak_rotor(TrackingController(), Mixer(yaw_headroom=0.0), 2, 0.55, 60.0, 110.0)
    yaw_rate, _ = _after(t, x, 65.0)
    assert yaw_rate > 10.0, f"want the strict rule to lose yaw in the climb, got at most {yaw_rate:.2f} rad/s"


# ---- end to end ------------------------------------------------------------------------------
def test_the_box_completes_with_rotor_2_at_70_percent(tmp_path):
    """The whole stack in one process (simulator, ins filter, vehicle, ground station): the
    flight of `quadsitl fly box --fault rotor=2,0.7@60`."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink
    from quadsitl.flightdata import SIM_COMPONENT, read_tlog
    from quadsitl.fly import FlySpec, fly_in_process

    path = tmp_path / "f.tlog"
    res = fly_in_process(FlySpec("box", "ins", 0, faults=("rotor=2,0.7@60",)), str(path))
    msgs = read_tlog(str(path))
    texts = [m.text for m in msgs if m.get_msgId() == mavlink.MAVLINK_MSG_ID_STATUSTEXT]
    assert any("FAULT rotor on 2,0.7" in s for s in texts), "want the fault injected"
    assert res["outcome"] == "COMPLETED", f"want COMPLETED, got {res['outcome']}"
    assert res["tracking_rmse_m"] < 0.5, f"want tracking RMSE < 0.5 m, got {res['tracking_rmse_m']:.3f} m"
    rates = [abs(m.yawspeed) for m in msgs if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
             and m.get_srcComponent() == SIM_COMPONENT and m.time_usec >= 65_000_000]
    assert max(rates) < 0.5, f"want |r| < 0.5 rad/s after the fault's first 5 s, got {max(rates):.2f} rad/s"
