"""Closed loop without the simulator: controller -> mixer clamp -> rigid body with the report's drag.

RK4 at 100 Hz (one step per tick), zero-order hold on the control, feedback from the true
state, ideal motors: the wrench the clamped rotor speeds produce is applied directly. Drag is
the report's eq. (10) without its noise: -C |v_body| v_body in body axes, C = 0.1 N s^2/m^2.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadmodel.dynamics import rigid_body_derivative
import dataclasses

from quadmodel.params import SEED_VEHICLE
from flight import LqrSettings, LqrTrackingController, Mixer, SeedLqrController, TrackingController
from flight.trajectory import hover_trajectory, make_scenario

DT = 0.01
DRAG = SEED_VEHICLE.drag_coeff
# this loop's: no delay between the state read and the command acting, ideal motors
IDEAL_LOOP = LqrSettings(delay_ticks=0, vehicle=dataclasses.replace(SEED_VEHICLE, motor_time_constant_s=0.0))


def make_controller(name):
    """The seed's LQR as designed (no delay, no motors), the tracking controller, and the seed's
    LQR tracking the full reference designed for this loop."""
    return {"seed": SeedLqrController, "tracking": TrackingController,
            "lqr": lambda: LqrTrackingController(IDEAL_LOOP)}[name]()


def derivative(x, u):
    ub, vb, wb = x[6], x[7], x[8]
    k = -DRAG * math.sqrt(ub * ub + vb * vb + wb * wb)
    return rigid_body_derivative(x, *u, k * ub, k * vb, k * wb)


def rk4(x, u, h):
    k1 = derivative(x, u)
    k2 = derivative([a + 0.5 * h * b for a, b in zip(x, k1)], u)
    k3 = derivative([a + 0.5 * h * b for a, b in zip(x, k2)], u)
    k4 = derivative([a + h * b for a, b in zip(x, k3)], u)
    return [a + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def fly(controller, trajectory, p0_ned, t_end_s):
    """Returns times (N,), true states (N, 12), reference positions (N, 3), saturated ticks."""
    mixer = Mixer()
    x = [0.0] * 9 + [float(c) for c in p0_ned]
    n = int(round(t_end_s / DT))
    times, states, refs, saturated = [], [], [], 0
    for k in range(n + 1):
        t = k * DT
        ref = trajectory.sample(t)
        times.append(t)
        states.append(x)
        refs.append(ref.p_ned)
        alloc = mixer.allocate(*controller.control(x, ref))
        saturated += alloc.saturated
        x = rk4(x, alloc.achieved, DT)
    return np.array(times), np.array(states), np.array(refs), saturated


def position_error(states, refs):
    return np.linalg.norm(states[:, 9:12] - refs, axis=1)


@pytest.mark.parametrize("name", ("seed", "tracking", "lqr"))
def test_holds_hover_from_a_1_m_offset(name):
    t, x, ref, saturated = fly(make_controller(name), hover_trajectory(), (1.0, -1.0, -9.0), 40.0)
    err = position_error(x, ref)
    assert err[0] == pytest.approx(math.sqrt(3.0))
    # the LQR's integrals stiffen it: a 1.7 m step asks for more than the rotors in its first tick
    assert saturated <= (1 if name == "lqr" else 0)
    tilt = np.degrees(np.max(np.abs(x[:, :2])))
    assert tilt < 15.0, f"want tilt below 15 deg on the way back, got {tilt:.1f}"
    at_20 = err[t >= 20.0].max()
    last_10 = err[t >= 30.0].max()
    assert at_20 < 0.1, f"{name}: want |error| < 0.1 m after 20 s, got {at_20:.3f} m"
    assert last_10 < 0.01, f"{name}: want |error| < 0.01 m over the last 10 s, got {last_10:.4f} m"
    assert np.max(np.abs(x[t >= 30.0, 3:9])) < 0.01  # at rest, not orbiting


def test_seed_gains_as_designed_in_continuous_time_cannot_hover_at_100_hz():
    """generate360LQR.m's gains sampled at 10 ms chatter between rotor limits and lose height."""
    ctl = SeedLqrController(LqrSettings(design="continuous"))
    t, x, ref, saturated = fly(ctl, hover_trajectory(), (0.0, 0.0, -9.0), 10.0)
    assert saturated > 0.5 * len(t), f"want the rotors saturated most of the time, got {saturated} of {len(t)} ticks"
    assert x[-1, 11] > -8.0, f"want the vehicle sinking below 8 m, got Z = {x[-1, 11]:.2f}"


@pytest.fixture(scope="module")
def box_flights():
    sc = make_scenario("box")  # take-off from the origin, then the seed's 200 s Box
    out = {}
    for name in ("seed", "tracking", "lqr"):
        t, x, ref, saturated = fly(make_controller(name), sc.trajectory, sc.initial_p_ned, sc.t_end_s)
        scored = (t >= sc.t_start_s) & (t <= sc.t_end_s)
        e = x[scored, 9:12] - ref[scored]
        out[name] = {
            "rmse_m": float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))),
            "seed_score_m": float(np.sum(np.mean(np.abs(e), axis=0))),
            "max_m": float(np.max(np.linalg.norm(e, axis=1))),
            "saturated": saturated,
        }
    return out


def test_tracking_flies_the_box_far_closer_than_the_seed_lqr(box_flights):
    seed, tracking = box_flights["seed"], box_flights["tracking"]
    print(f"\nBox RMSE: seed {seed['rmse_m']:.3f} m, tracking {tracking['rmse_m']:.4f} m "
          f"(seed score {seed['seed_score_m']:.3f} / {tracking['seed_score_m']:.4f} m)")
    assert tracking["rmse_m"] < 0.05, f"want tracking RMSE < 0.05 m, got {tracking['rmse_m']:.4f} m"
    assert seed["rmse_m"] > 20.0 * tracking["rmse_m"], (
        f"want the seed LQR at least 20x worse, got {seed['rmse_m']:.3f} vs {tracking['rmse_m']:.4f} m")
    assert tracking["max_m"] < 0.2
    assert tracking["saturated"] == 0


def test_seed_lqr_flies_the_box_with_the_lag_the_report_describes(box_flights):
    seed = box_flights["seed"]
    # position-only reference, no feed-forward: metres of lag at 4.5 m/s, but it stays on course
    assert 2.0 < seed["rmse_m"] < 15.0, f"want a seed Box RMSE of a few metres, got {seed['rmse_m']:.3f} m"
    assert seed["saturated"] == 0


def test_the_seed_lqr_tracking_the_full_reference_flies_the_box_on_it(box_flights):
    """Its feed-forward is the model's inverse (flight.lqr_tracking.flat_state): in this loop, whose
    model it is, the error left is the answer to the reference's acceleration steps at the
    waypoints (up to 1.08 m/s^2; the attitude cannot step), centimetres where the seed's law lags
    metres; twice the tracking controller's, whose position loop is stiffer than the seed's
    weights make the LQR's."""
    lqr, seed = box_flights["lqr"], box_flights["seed"]
    print(f"\nBox RMSE: seed LQR tracking the full reference {lqr['rmse_m']:.4f} m (max {lqr['max_m']:.4f} m)")
    assert lqr["rmse_m"] < 0.03 and lqr["max_m"] < 0.15, lqr
    assert lqr["saturated"] == 0
    assert seed["rmse_m"] > 100.0 * lqr["rmse_m"]
