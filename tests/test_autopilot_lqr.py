"""The seed's LQR tracking the full reference (CTRL_TYPE 0) flown by the autopilot in closed loop
with the simulator, with the vehicle's one-tick delay and the simulator's 20 ms motors: steady
disturbances leave no steady error (the integrals), and every kind of GUIDED target is flown."""
import math

import numpy as np
import pytest

from autopilot import Mode, Settings
from flight.lqr import LqrSettings
from sitl.faults import Injection
from sitl.simulation import SimConfig, Simulation
from test_autopilot_core import Loop

LQR = Settings(controller="lqr")


def hold_error(loop, target, settle_s: float, measure_s: float):
    """Mean position error (NED, m) against target over measure_s after settle_s."""
    end = loop.t_s + settle_s
    while loop.t_s < end:
        loop.tick()
    errs = []
    end = loop.t_s + measure_s
    while loop.t_s < end:
        loop.tick()
        errs.append(np.array(loop.sim.truth().x[9:12]) - target)
    return np.mean(errs, axis=0)


@pytest.mark.parametrize("case", ["wind 3 m/s", "rotor 2 at 70 %"])
def test_a_steady_disturbance_leaves_no_steady_position_error(case):
    """A 3 m/s wind (0.9 N of drag) or a rotor giving 70 % of its thrust (a torque and a force
    trim): within 0.1 m once the integrals have taken it up; the seed's own law (CTRL_TYPE 2,
    no integrals) is left metres off by the wind."""
    config = SimConfig(wind_ned_m_s=(3.0, 0.0, 0.0)) if case.startswith("wind") else SimConfig()
    faults = () if case.startswith("wind") else (Injection("rotor", (2, 0.7), 20.0),)
    offsets = {}
    for controller in ("lqr", "seed"):
        loop = Loop(seed=4, settings=Settings(controller=controller), delay_ticks=1,
                    sim=Simulation(config, seed=4, faults=faults))
        _climb(loop)
        target = np.array(loop.ap.navigator.target_ned)
        offsets[controller] = hold_error(loop, target, 40.0, 10.0)
        assert loop.ap.flying and not loop.ap.failsafes
    assert np.linalg.norm(offsets["lqr"]) < 0.1, offsets
    if case.startswith("wind"):
        assert np.linalg.norm(offsets["seed"][:2]) > 0.5, offsets  # what the integrals take up


def _climb(loop):
    """GUIDED take-off to 10 m, on until 9 m (in the wind, or on the seed's law, the climb lags)."""
    ap = loop.ap
    loop.run_until(lambda: ap.home_ned is not None, 5.0, "home set")
    assert ap.set_mode(Mode.GUIDED).ok and ap.arm().ok and ap.takeoff(10.0).ok
    loop.run_until(lambda: -loop.sim.truth().x[11] > 9.0, 60.0, "climbed")


def test_the_disturbance_estimate_halves_the_gusts_position_error():
    """Holding 10 m in the seed's gusts, flying on truth: the accelerometer's estimate of the
    external force, fed forward (LQR_DIST_HZ, 8 Hz), against none (0 Hz: the feedback and the
    integrals alone). 20 s each, the same gusts."""
    rms = {}
    for hz in (0.0, LqrSettings().disturbance_hz):
        loop = Loop(seed=5, settings=LQR, delay_ticks=1)
        assert loop.ap.apply_settings(LQR, lqr=LqrSettings(disturbance_hz=hz)).ok
        _climb(loop)
        target = np.array(loop.ap.navigator.target_ned)
        _run(loop, 10.0)
        errs = []
        for _ in range(2000):
            loop.tick()
            errs.append(np.array(loop.sim.truth().x[9:12]) - target)
        rms[hz] = math.sqrt(np.mean(np.sum(np.square(errs), axis=1)))
    assert rms[8.0] < 0.5 * rms[0.0], rms


def test_the_disturbance_estimate_is_the_gust_low_passed_and_the_landing_does_not_chatter():
    """Against the simulator's own gust force, turned to NED and low-passed with the estimate's
    gain: within 0.02 N in each axis, and a tick early or late is several times further (the
    accelerometer's sample and the motors' modelled thrust are of the same tick). Then a LAND:
    the ground's push held out of the estimate, the relaxed LQR's landed flag comes on once and
    the vehicle disarms (zeroing the estimate on the ground stepped the thrust back up at every
    touchdown sign: the flag chattered 149 times)."""
    loop = Loop(seed=5, settings=LQR, delay_ticks=1)
    _climb(loop)
    _run(loop, 10.0)
    ctl = loop.ap.pilot.controller
    gain = 1.0 - math.exp(-2.0 * math.pi * LqrSettings().disturbance_hz * 0.01)
    low_passed, est, lp = [], [], np.zeros(3)
    for _ in range(1500):
        x = loop.sim.truth().x
        cf, sf, ct, st, cp, sp = (math.cos(x[0]), math.sin(x[0]), math.cos(x[1]), math.sin(x[1]),
                                  math.cos(x[2]), math.sin(x[2]))
        R = np.array([[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
                      [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
                      [-st, sf * ct, cf * ct]])
        gust_ned = R @ np.array(loop.sim.gust_body)  # the force of the tick about to be flown
        loop.tick()
        lp = lp + gain * (gust_ned - lp)
        low_passed.append(lp)
        est.append(ctl.disturbance_ned)
    d, g = np.array(est)[5:-5], np.array(low_passed)
    aligned = np.sqrt(np.mean((d - g[5:-5]) ** 2, axis=0))
    assert np.all(aligned < 0.02), aligned
    for shift in (-1, 1):
        off = np.sqrt(np.mean((d - g[5 + shift:len(g) - 5 + shift]) ** 2, axis=0))
        assert np.all(off > 3.0 * aligned), (shift, off, aligned)
    assert loop.ap.set_mode(Mode.LAND).ok
    flags = []
    while loop.ap.flying and loop.t_s < 120.0:
        loop.tick()
        flags.append(ctl.landed)
    assert not loop.ap.flying, "still flying after the LAND"
    assert sum(1 for a, b in zip(flags, flags[1:]) if a != b) <= 3


@pytest.fixture
def airborne():
    loop = Loop(seed=6, settings=LQR, delay_ticks=1)
    loop.take_off(10.0)
    return loop


def _run(loop, seconds):
    end = loop.t_s + seconds
    while loop.t_s < end:
        loop.tick()


def test_a_position_target_is_reached(airborne):
    loop, ap = airborne, airborne.ap
    assert ap.guided_position((15.0, -8.0, -14.0)).ok
    loop.run_until(lambda: math.dist(loop.sim.truth().x[9:12], (15.0, -8.0, -14.0)) < 0.2, 40.0, "at the target")


def test_a_position_target_with_a_yaw_turns_the_vehicle(airborne):
    loop, ap = airborne, airborne.ap
    assert ap.guided_position((0.0, 0.0, -10.0), math.radians(90.0)).ok
    _run(loop, 15.0)
    assert math.degrees(abs(math.remainder(loop.sim.truth().x[2] - math.pi / 2, 2 * math.pi))) < 2.0


def test_a_velocity_target_is_flown_at_its_velocity(airborne):
    """Streamed at 2 Hz, as a script renews it within GUID_TIMEOUT: flown at that velocity."""
    loop, ap = airborne, airborne.ap
    speeds = []
    for k in range(12):
        assert ap.guided_velocity((2.0, 1.0, -0.5)).ok
        _run(loop, 0.5)
        if k >= 8:  # past the acceleration
            speeds.append(loop.sim.truth().v_ned_m_s)
    assert np.max(np.linalg.norm(np.array(speeds) - (2.0, 1.0, -0.5), axis=1)) < 0.1, speeds


def test_a_velocity_target_with_a_yaw_rate_turns_at_that_rate(airborne):
    loop, ap = airborne, airborne.ap
    yaws = []
    for _ in range(4):  # renewed within GUID_TIMEOUT, as a script streaming it would
        assert ap.guided_velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=0.5).ok
        for _ in range(100):
            loop.tick()
            yaws.append(loop.sim.truth().x[2])
    rate = (np.unwrap(yaws)[-1] - np.unwrap(yaws)[-101]) / 1.0  # the last second
    assert rate == pytest.approx(0.5, rel=0.1)


@pytest.mark.parametrize("with_acceleration", [False, True])
def test_a_streamed_moving_target_is_followed(airborne, with_acceleration):
    """Position + velocity (and acceleration) targets along a circle of 8 m at 2 m/s, streamed at
    10 Hz as a companion computer would: followed within 0.3 m once on it."""
    loop, ap = airborne, airborne.ap
    r, w = 8.0, 0.25
    centre = np.array(loop.sim.truth().x[9:12]) - np.array([r, 0.0, 0.0])
    errs = []
    t0 = loop.t_s
    while loop.t_s < t0 + 30.0:
        tt = loop.t_s - t0
        c, s = math.cos(w * tt), math.sin(w * tt)
        p = centre + np.array([r * c, r * s, 0.0])
        v = (-r * w * s, r * w * c, 0.0)
        a = (-r * w * w * c, -r * w * w * s, 0.0) if with_acceleration else (0.0, 0.0, 0.0)
        assert ap.guided_follow(tuple(p), v, a).ok
        for _ in range(10):
            loop.tick()
        if tt > 10.0:
            errs.append(math.dist(loop.sim.truth().x[9:12], p))
    assert max(errs) < 0.3, max(errs)
