"""FallbackEstimator against the simulator's truth (given / when / then), fixed seeds.

The flights are the real simulator (`sitl.simulation.Simulation`: plant, drag, gusts, sensor
noise) flown by `flight.TrackingController` + `flight.Mixer` on the true state. The fallback gets
what the vehicle gets: every IMU and baro sample, and, while the "main estimator" is healthy, a
seed at 10 Hz (here the truth itself, with the IMU's true gyro bias, as a converged ins filter
would give it). Then the seeds stop and it runs 20 s on IMU and baro only.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.fallback import FallbackEstimator
from flight import Mixer, TrackingController, make_scenario
from quadmodel import atmosphere
from quadmodel.jit import JIT_ENABLED
from quadmodel.params import SEED_WORLD, hover_rotor_speed
from quadmodel.samples import BaroSample, ImuSample
from sitl.plant import PlantState
from sitl.sensors import BaroConfig, ImuConfig
from sitl.simulation import SimConfig, Simulation

DEG = math.pi / 180.0
SEEDED_S = 2.0  # seeds at 10 Hz before the main estimator goes silent
SILENT_S = 20.0
GYRO_BIAS = (0.004, -0.003, 0.005)  # rad/s, in the simulated IMU
BARO_OFFSET_PA = 50.0  # weather: the baro reads ~4 m low; the fallback must learn it at seeding


def wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def fly_box_window(box_duration_s: float, silent_from_s: float, seed: int):
    """Fly the Box (scenario clock, take-off 0: starting in the air) from silent_from_s - SEEDED_S,
    seeding the fallback from truth until silent_from_s, then SILENT_S of IMU + baro only.

    Returns (truth, fallback_states): arrays (N, 13) [12-state truth, vz_ned] and (N, 12), one
    row per tick of the silent window, taken after the tick's samples were fed.
    """
    sc = make_scenario("box", duration_s=box_duration_s, takeoff_s=0.0)
    t0 = silent_from_s - SEEDED_S
    ref = sc.trajectory.sample(t0)
    # start on the reference, level, at its velocity (yaw 0: body = NED); the controller takes up
    # the drag tilt within the first second, while the fallback is still being seeded
    start = PlantState(x=[0.0] * 6 + list(ref.v_ned) + list(ref.p_ned),
                       omega_rotor_rad_s=[hover_rotor_speed()] * 4, landed=False)
    cfg = SimConfig(imu=ImuConfig(gyro_bias_rad_s=GYRO_BIAS), baro=BaroConfig(pressure_offset_pa=BARO_OFFSET_PA))
    sim = Simulation(cfg, seed=seed, initial=start)
    ctl, mixer, fb = TrackingController(), Mixer(), FallbackEstimator()
    n_seeded = int(round(SEEDED_S * 100))
    truth, est = [], []
    for k in range(n_seeded + int(round(SILENT_S * 100))):
        frame = sim.sample()
        tr = sim.truth()
        fb.on_imu(frame.imu)
        if frame.baro is not None:
            fb.on_baro(frame.baro)
        if k < n_seeded and k % 10 == 0:
            x = tr.x
            fb.seed_from(frame.time_us, x[0:3], x[3:6], x[11], tr.v_ned_m_s[2],
                         gyro_bias_body_rad_s=tuple(sim.imu.gyro_bias_rad_s))
        if k >= n_seeded:
            truth.append((*tr.x, tr.v_ned_m_s[2]))
            est.append(fb.state())
        u = ctl.control(list(tr.x), sc.trajectory.sample(t0 + k * 0.01))
        assert sim.step(mixer.allocate(*u).commands) is None
    return np.array(truth), np.array(est), fb


# name: (Box duration s, silent from s, sim seed, least true tilt deg, least true |vz| m/s in the window).
# The seed's Box (200 s), 90-110 s: the end of the 90 m climb, the corner at 100 s where the
# vehicle stops climbing and sets off sideways, the first half of that leg. The Box flown in 140 s
# (peak speed 6.4 m/s, drag tilt 25 deg), 60-80 s: the same corner, at 70 s.
WINDOWS = {"seed Box 90-110 s": (200.0, 90.0, 1, 10.0, 3.0),
           "140 s Box 60-80 s": (140.0, 60.0, 2, 20.0, 5.0)}


@pytest.fixture(scope="module", params=list(WINDOWS))
def box_window(request):
    duration, silent_from, seed, min_tilt_deg, min_vz = WINDOWS[request.param]
    truth, est, fb = fly_box_window(duration, silent_from, seed)
    return request.param, truth, est, fb, min_tilt_deg, min_vz


def test_window_is_aggressive(box_window):
    name, truth, _, _, min_tilt_deg, min_vz = box_window
    tilt_deg = np.degrees(np.arccos(np.cos(truth[:, 0]) * np.cos(truth[:, 1])))
    assert tilt_deg.max() > min_tilt_deg, f"{name}: want tilt > {min_tilt_deg} deg, got {tilt_deg.max():.1f}"
    assert np.abs(truth[:, 12]).max() > min_vz, f"{name}: want |vz| > {min_vz} m/s, got {np.abs(truth[:, 12]).max():.2f}"


def test_attitude_after_20_s_without_seeds(box_window):
    name, truth, est, _, _, _ = box_window
    err = np.degrees(est[:, 0:3] - truth[:, 0:3])
    rms_roll, rms_pitch = np.sqrt(np.mean(err[:, 0:2] ** 2, axis=0))
    yaw = np.abs(wrap_deg(err[:, 2]))
    assert rms_roll < 2.0 and rms_pitch < 2.0, f"{name}: want roll/pitch RMS < 2 deg, got {rms_roll:.2f}, {rms_pitch:.2f}"
    assert yaw.max() < 5.0, f"{name}: want yaw error < 5 deg throughout, got {yaw.max():.2f} deg"
    rates = est[:, 3:6] - truth[:, 3:6]  # latest gyro minus the (seeded) bias: gyro noise only
    assert np.sqrt(np.mean(rates ** 2)) < 0.005, f"{name}: rates RMS {np.sqrt(np.mean(rates ** 2)):.4f} rad/s"


def test_vertical_channel_after_20_s_without_seeds(box_window):
    name, truth, est, fb, _, _ = box_window
    # w is the body velocity whose NED down component (with u = v = 0) is the estimated vz
    vz_est = est[:, 8] * np.cos(est[:, 0]) * np.cos(est[:, 1])
    vz_rms = float(np.sqrt(np.mean((vz_est - truth[:, 12]) ** 2)))
    z_err = np.abs(est[:, 11] - truth[:, 11]).max()
    assert vz_rms < 0.3, f"{name}: want vz RMS < 0.3 m/s, got {vz_rms:.3f}"
    assert z_err < 2.0, f"{name}: want |z error| < 2 m throughout, got {z_err:.2f} m"
    # the 50 Pa pressure offset was learned as a baro offset while seeded (z_baro = z + offset)
    offset_m = BARO_OFFSET_PA / atmosphere.dpressure_dz(float(truth[0, 11]))
    assert fb.baro_offset_m == pytest.approx(offset_m, abs=0.3)
    assert fb.vz_ned == pytest.approx(vz_est[-1])


def test_state_layout_says_what_is_unknown(box_window):
    _, _, est, _, _, _ = box_window
    assert np.all(est[:, 6:8] == 0.0)  # u, v: unknown, reported as 0
    assert np.all(np.isnan(est[:, 9:11]))  # X, Y: no horizontal position
    assert np.all(np.isfinite(est[:, [0, 1, 2, 3, 4, 5, 8, 11]]))


# --- static cases (on the ground, motors off) ------------------------------------------------
def ground_run(seconds: float, seed_euler_deg, sim_seed: int = 3, config: SimConfig = SimConfig(),
               seed_every: int | None = None, seed_until_s: float = 0.0, seed_delay_ticks: int = 0,
               seed_options=None, **options):
    """Feed a grounded simulator's IMU + baro to a fallback seeded once at t = 0 with the given
    Euler angles (the truth is level, yaw 0), and every `seed_every` ticks from truth until
    seed_until_s, the seed being the truth of `seed_delay_ticks` ticks before (an estimate that
    arrives late). Returns (fallback, Euler angles in deg every second, vz_ned every tick)."""
    sim = Simulation(config, seed=sim_seed)
    fb = FallbackEstimator(**options)
    euler, vz, truths = [], [], []
    for k in range(int(round(seconds * 100))):
        frame = sim.sample()
        truths = (truths + [(frame.time_us, sim.truth().x)])[-(seed_delay_ticks + 1):]
        fb.on_imu(frame.imu)
        if frame.baro is not None:
            fb.on_baro(frame.baro)
        if k == 0:
            fb.seed_from(frame.time_us, tuple(a * DEG for a in seed_euler_deg), (0.0, 0.0, 0.0), 0.0, 0.0,
                         **(seed_options or {}))
        elif seed_every and k % seed_every == 0 and k * 0.01 < seed_until_s:
            t_us, x = truths[0]
            assert fb.seed_from(t_us, x[0:3], x[3:6], x[11], 0.0)
        if k % 100 == 99:
            euler.append(np.degrees(fb.euler_rad))
        vz.append(fb.vz_ned_m_s)
        sim.step([0.0] * 4)
    return fb, np.array(euler), np.array(vz)


def test_static_converges_from_a_20_deg_tilt_error():
    # given a seed 20 deg off in tilt (roll 14, pitch -14.5) with the right yaw
    fb, euler, _ = ground_run(90.0, (14.0, -14.5, 0.0))
    tilt = np.hypot(euler[:, 0], euler[:, 1])
    # then the tilt converges at the accelerometer gain's rate (0.1 1/s) to the level truth
    assert tilt[0] > 15.0
    assert tilt[39] < 1.0, f"want tilt error < 1 deg after 40 s, got {tilt[39]:.2f}"
    assert tilt[-1] < 0.3, f"want tilt error < 0.3 deg after 90 s, got {tilt[-1]:.2f}"
    assert np.all(np.diff(tilt[:40]) < 0.0), "the tilt error should fall monotonically while large"
    # the tilt error pulled the heading through the field's 73 deg inclination; it comes back
    assert abs(euler[-1, 2]) < 3.0, f"want yaw error < 3 deg after 90 s, got {euler[-1, 2]:.2f}"
    assert fb.accel_weight > 0.95  # |f| = g at rest: the full tilt correction


def test_static_converges_from_a_30_deg_heading_error():
    fb, euler, _ = ground_run(90.0, (0.0, 0.0, 30.0))
    assert abs(euler[-1, 2]) < 2.0, f"want yaw error < 2 deg after 90 s, got {euler[-1, 2]:.2f}"
    assert np.abs(euler[:, 0:2]).max() < 0.3  # the heading correction never touches the tilt


def test_an_unseeded_accelerometer_bias_is_held_by_the_baro_and_a_seeded_one_removed():
    # given an accelerometer bias of 0.1 m/s^2 along body z (NED down, level)
    cfg = SimConfig(imu=ImuConfig(accel_bias_m_s2=(0.0, 0.0, 0.1)))
    # when the grounded vehicle's fallback runs 40 s on IMU + baro alone, nobody having told it
    fb, _, vz = ground_run(40.0, (0.0, 0.0, 0.0), sim_seed=8, config=cfg)
    # then the baro holds vz and z near the steady errors of the 2-state loop, 2 zeta b / omega and
    # b / omega^2 (omega ~ 0.56 rad/s): the accelerometer alone would be at 4 m/s and 80 m
    assert np.abs(vz).max() < 0.4, f"want |vz| < 0.4 m/s, got {np.abs(vz).max():.3f}"
    assert 0.15 < vz[-1000:].mean() < 0.35, f"want the steady vz error 0.25 m/s, got {vz[-1000:].mean():.3f}"
    assert abs(fb.z_ned_m) < 1.0
    # and when the seed brought the bias (as the ins filter estimates it), it is removed
    fb, _, vz = ground_run(40.0, (0.0, 0.0, 0.0), sim_seed=8, config=cfg,
                           seed_options={"accel_bias_body_m_s2": (0.0, 0.0, 0.1)})
    assert abs(vz[-1000:].mean()) < 0.03, f"want no steady vz error, got {vz[-1000:].mean():.3f}"


def test_vertical_covariance_reaches_the_riccati_solution():
    """Equivalence: the filter's (z, vz) covariance after many 10-step predict + baro update
    cycles equals the steady-state Kalman filter of the 0.1 s system from scipy's DARE."""
    from scipy.linalg import solve_discrete_are
    g = SEED_WORLD.gravity_m_s2
    fb = FallbackEstimator()
    p0 = atmosphere.pressure_pa(0.0)
    for k in range(3001):  # ends on a baro update
        t = k * 10_000
        fb.on_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -g), SEED_WORLD.mag_ned_t, 298.0))
        if k % 10 == 0:
            fb.on_baro(BaroSample(t, p0, 273.0))
    q, r, T = 0.05 ** 2, 0.5 ** 2, 0.1  # the defaults: accel_noise_m_s2_rthz, baro_noise_m; baro period
    F = np.array([[1.0, T], [0.0, 1.0]])
    Q = q * np.array([[T ** 3 / 3, T ** 2 / 2], [T ** 2 / 2, T]])  # exact for white acceleration
    H = np.array([[1.0, 0.0]])
    prior = solve_discrete_are(F.T, H.T, Q, np.array([[r]]))
    posterior = prior - prior @ H.T @ H @ prior / (H @ prior @ H.T + r)
    assert np.allclose(fb.covariance_z_vz, posterior, rtol=1e-9, atol=0.0), (fb.covariance_z_vz, posterior)


def test_the_optional_bias_integral_learns_an_unseeded_gyro_bias():
    bias = (0.005, -0.005, 0.005)
    fb, euler, _ = ground_run(150.0, (0.0, 0.0, 0.0), sim_seed=8, config=SimConfig(imu=ImuConfig(gyro_bias_rad_s=bias)),
                              gyro_bias_gain_1_s2=0.002)
    got = fb.gyro_bias_body_rad_s
    assert np.allclose(got, bias, rtol=0.2, atol=0.0), f"want gyro bias {bias} +- 20 %, got {got}"
    # without the integral the tilt would sit at b / accel_gain = 0.05 rad = 2.9 deg per axis
    assert np.hypot(euler[-1, 0], euler[-1, 1]) < 0.5


def test_imu_gaps_and_a_restarted_clock():
    g = SEED_WORLD.gravity_m_s2
    fb = FallbackEstimator()
    level = (0.0, 0.0, -g)
    spin = (0.0, 0.0, 1.0)  # 1 rad/s yaw rate
    fb.on_imu(ImuSample(5_000_000, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    fb.seed_from(5_000_000, (0.0, 0.0, 0.0), spin, -10.0, -1.0)
    # a 0.5 s gap: the rotation over it is unknown and not integrated; z coasts on vz
    assert fb.on_imu(ImuSample(5_500_000, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    assert fb.counts()["imu_gaps"] == 1
    assert fb.euler_rad[2] == pytest.approx(0.0, abs=1e-9)
    assert fb.z_ned_m == pytest.approx(-10.5, abs=1e-6)
    # 10 ms later: integrated again
    assert fb.on_imu(ImuSample(5_510_000, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    assert fb.euler_rad[2] == pytest.approx(0.01, rel=0.05)
    # a clock 5 s back (a restarted simulator) is a new clock, 0.5 s back is a late sample
    assert not fb.on_imu(ImuSample(5_010_000, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    assert fb.on_imu(ImuSample(0, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    assert fb.on_imu(ImuSample(10_000, spin, level, SEED_WORLD.mag_ned_t, 298.0))
    c = fb.counts()
    assert (c["imu_out_of_order"], c["clock_resets"], c["imu_used"]) == (1, 1, 5)
    assert fb.time_us == 10_000


def constant_imu_run(fb, seconds, accel_body, gyro=(0.0, 0.0, 0.0)):
    t0 = fb.time_us + 10_000
    for k in range(int(round(seconds * 100))):
        fb.on_imu(ImuSample(t0 + k * 10_000, gyro, accel_body, SEED_WORLD.mag_ned_t, 298.0))


@pytest.mark.parametrize("norm_g, weight", [(1.0, 1.0), (1.05, 0.5), (1.2, 0.0), (0.8, 0.0)])
def test_tilt_correction_fades_as_the_specific_force_departs_from_g(norm_g, weight):
    # given a level estimate, and an accelerometer reading norm_g * g at 20 deg from the body z
    # axis (for 1.2 g: a pull-up; 0.8 g: a drop), the gyro reading no rotation
    g = SEED_WORLD.gravity_m_s2
    a = norm_g * g
    fb = FallbackEstimator()
    fb.on_imu(ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, -g), SEED_WORLD.mag_ned_t, 298.0))
    fb.seed_from(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    constant_imu_run(fb, 1.0, (0.0, a * math.sin(20 * DEG), -a * math.cos(20 * DEG)))
    # then the roll error psi = phi - (-20 deg) follows d psi/dt = -w k sin(psi) (the cross
    # product's sine), k = 0.1 1/s: tan(psi/2) = tan(psi_0/2) exp(-w k t)
    assert fb.accel_weight == pytest.approx(weight, abs=1e-9)
    expected = -20.0 + 2.0 * math.degrees(math.atan(math.tan(10.0 * DEG) * math.exp(-weight * 0.1 * 1.0)))
    assert fb.euler_rad[0] / DEG == pytest.approx(expected, abs=0.01)


def test_self_aligns_without_any_seed():
    sim = Simulation(SimConfig(), seed=4)
    fb = FallbackEstimator()
    assert all(math.isnan(v) for v in fb.state()[0:3])
    for _ in range(20):
        frame = sim.sample()
        fb.on_imu(frame.imu)
        if frame.baro is not None:
            fb.on_baro(frame.baro)
        sim.step([0.0] * 4)
    phi, theta, psi = fb.euler_rad
    assert abs(phi) < 0.2 * DEG and abs(theta) < 0.2 * DEG and abs(psi) < 3.0 * DEG
    assert abs(fb.z_ned_m) < 2.0 and fb.counts()["seeds_used"] == 0


@pytest.mark.parametrize("late_ticks", [0, 3])
def test_learns_the_gyro_bias_from_the_seeds_rates(late_ticks):
    # given a gyro bias and a main estimator that seeds bias-corrected rates (here the truth),
    # its estimates arriving at once or 3 ticks late
    bias = (0.01, -0.01, 0.01)
    fb, euler, _ = ground_run(60.0, (0.0, 0.0, 0.0), sim_seed=5, config=SimConfig(imu=ImuConfig(gyro_bias_rad_s=bias)),
                              seed_every=10, seed_until_s=40.0, seed_delay_ticks=late_ticks)
    # when it has been seeded for 40 s (4 time constants), then the bias is known to 8 %: the
    # prior 0 still weighs exp(-4) = 1.8 %, and the low-passed gyro noise is 0.0024 rad/s x
    # sqrt(0.1 s / 2 / 10 s) = 1.7e-4 rad/s (1.7 %) per axis, 3 sigma 5 %
    got = fb.gyro_bias_body_rad_s
    assert np.allclose(got, bias, rtol=0.08, atol=0.0), f"want gyro bias {bias} +- 8 %, got {got}"
    # and the 20 s that follow without seeds keep the yaw within 0.5 deg
    assert np.abs(wrap_deg(euler[40:, 2])).max() < 0.5


# --- inputs it must ignore -------------------------------------------------------------------
def clean_stream(n_ticks: int = 300, seed: int = 6):
    sim = Simulation(SimConfig(), seed=seed)
    out = []
    for _ in range(n_ticks):
        frame = sim.sample()
        out.append((frame.imu, frame.baro))
        sim.step([0.0] * 4)
    return out


def feed(fb, stream, inject=None):
    for k, (imu, baro) in enumerate(stream):
        if k == 0:
            fb.seed_from(imu.time_us, (0.01, -0.02, 0.03), (0.0, 0.0, 0.0), -0.2, 0.0)
        fb.on_imu(imu)
        if baro is not None:
            fb.on_baro(baro)
        if inject is not None:
            inject(k, imu, baro, fb)
    return fb


def test_bad_samples_are_ignored_counted_and_change_nothing():
    stream = clean_stream()
    nan, inf = math.nan, math.inf
    used = {"imu": [], "baro": [], "seed": []}

    def inject(k, imu, baro, fb):
        if k == 50:
            t = imu.time_us
            for bad in (imu._replace(gyro_body_rad_s=(nan, 0.0, 0.0)),
                        imu._replace(accel_body_m_s2=(0.0, inf, -9.8)),
                        imu._replace(accel_body_m_s2=(0.0, 0.0, -200.0)),  # beyond 16 g
                        imu._replace(gyro_body_rad_s=(0.0, 0.0, 40.0)),  # beyond 2000 deg/s
                        imu._replace(time_us=t),  # repeated
                        imu._replace(time_us=t - 5_000),  # out of order
                        imu._replace(accel_body_m_s2=(0.0, 0.0)),  # malformed
                        None):
                used["imu"].append(fb.on_imu(bad))
            for bad in (BaroSample(t + 1, nan, 273.0), BaroSample(t + 2, 0.0, 273.0),
                        BaroSample(t + 3, inf, 273.0), BaroSample(nan, 101000.0, 273.0),
                        BaroSample(t - 200_000, 101000.0, 273.0), "not a sample"):
                used["baro"].append(fb.on_baro(bad))
            used["seed"].append(fb.seed_from(t, (nan, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0))
            used["seed"].append(fb.seed_from(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), inf, 0.0))
            used["seed"].append(fb.seed_from(t - 300_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0))  # too old
            used["seed"].append(fb.seed_from(t + 300_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0))  # another clock
            used["seed"].append(fb.seed_from(t, (0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0))

    clean = feed(FallbackEstimator(), stream)
    dirty = feed(FallbackEstimator(), stream, inject)
    assert used == {"imu": [False] * 8, "baro": [False] * 6, "seed": [False] * 5}
    assert dirty.state() == clean.state()  # bit for bit: nothing bad got in
    c = dirty.counts()
    assert (c["imu_rejected"], c["imu_out_of_order"], c["baro_rejected"], c["seeds_rejected"]) == (6, 2, 6, 5)
    assert c["imu_used"] == clean.counts()["imu_used"] == len(stream)


def test_a_bad_magnetometer_is_dropped_but_its_gyro_and_accel_are_used():
    (imu0, baro0), (imu1, _) = clean_stream(2)
    fb = FallbackEstimator()
    fb.seed_from(imu0.time_us, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    assert fb.on_imu(imu0)
    assert fb.on_imu(imu1._replace(mag_body_t=(math.nan, 0.0, 0.0)))
    assert fb.counts()["mag_rejected"] == 1 and fb.time_us == imu1.time_us
    assert all(math.isfinite(v) for v in fb.euler_rad)


def test_a_baro_spike_is_gated_and_a_lasting_step_is_accepted_after_2_s():
    fb = FallbackEstimator()
    g = SEED_WORLD.gravity_m_s2
    p_ground = atmosphere.pressure_pa(0.0)
    p_step = atmosphere.pressure_pa(-30.0)  # 30 m up: a reference change the filter cannot follow
    for k in range(800):
        t = k * 10_000
        fb.on_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -g), SEED_WORLD.mag_ned_t, 298.0))
        if k == 0:
            fb.seed_from(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, baro_offset_m=0.0)
        if k % 10 == 0:
            spike = k == 200
            step = k >= 500
            fb.on_baro(BaroSample(t, p_step if (spike or step) else p_ground, 273.0))
            if spike:
                assert fb.baro_test_ratio > 1.0 and abs(fb.z_ned_m) < 0.01
    c = fb.counts()
    # the spike, then the step's samples for 2 s (t = 5.0 .. 7.0 s), then a reset to the baro
    assert c["baro_gated"] == 1 + 21 and c["baro_resets"] == 1
    assert fb.z_ned_m == pytest.approx(-30.0, abs=0.5)


def test_a_late_seed_is_moved_forward_to_the_latest_imu_sample():
    stream = clean_stream(30)
    fb = FallbackEstimator()
    for imu, _ in stream:
        fb.on_imu(imu)
    t_last = stream[-1][0].time_us
    # an estimate two ticks old, climbing at 2 m/s (vz = -2), yawing at 0.5 rad/s
    assert fb.seed_from(t_last - 20_000, (0.0, 0.0, 0.1), (0.0, 0.0, 0.5), -10.0, -2.0)
    assert fb.time_us == t_last
    assert fb.z_ned_m == pytest.approx(-10.0 - 2.0 * 0.02, abs=1e-3)  # moved on at the seeded vz
    # the rotation over the two ticks is the latest gyro's (the grounded vehicle's: ~0), not the seed's
    assert fb.euler_rad[2] == pytest.approx(0.1, abs=1e-3)
    assert fb.vz_ned_m_s == pytest.approx(-2.0, abs=0.02 * 0.1)  # a_d at rest ~ 0


def test_seeding_with_whole_vectors_is_a_caller_bug_and_says_what_to_pass():
    fb = FallbackEstimator()
    with pytest.raises(TypeError, match=r"pass p_ned\[2\], v_ned\[2\]"):
        fb.seed_from(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 2.0, -10.0), (0.0, 0.0, -1.0))
    assert fb.seed_from(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), np.float64(-10.0), 0, position_ne_m=(1.0, 2.0))
    assert fb.last_seeded_position_ne_m == (1.0, 2.0, 0) and fb.z_ned == -10.0 and fb.vz_ned == 0.0


def test_bad_options_are_refused_with_the_range():
    with pytest.raises(ValueError, match=r"FallbackEstimator accel_gain_1_s = -1.0 is not a number in \[0, 10\] 1/s"):
        FallbackEstimator(accel_gain_1_s=-1.0)
    with pytest.raises(ValueError, match="unknown FallbackEstimator option 'kp'"):
        FallbackEstimator(kp=0.5)


def _imu_stream(fb, seed: int = 7) -> tuple:
    """A stream that takes every branch of on_imu, into fb: the field used and refused, gaps, a
    clock reset, tilts beyond the correction's tolerance, rates and forces out of range, seeds and
    baro samples between, and samples of the API's other types (lists, ints, numpy float32, a
    float time, no field, a gyro of two components). Returns (what fb holds after each sample,
    fb.counts())."""
    import random

    from quadmodel.samples import BaroSample, ImuSample
    rng, t, out = random.Random(seed), 0, []
    for k in range(3000):
        t += 10_000 if rng.random() > 0.01 else rng.choice((150_000, 20_000, -5_000))
        if k == 1500:
            t -= 3_000_000
        gyro = tuple(rng.gauss(0, 0.5) for _ in range(3))
        accel = (rng.gauss(0, 2), rng.gauss(0, 2), rng.gauss(-9.8, 2 if rng.random() < 0.9 else 20))
        mag = ((2e-5 + rng.gauss(0, 3e-6), rng.gauss(0, 3e-6), 4e-5 + rng.gauss(0, 3e-6)) if rng.random() > 0.05
               else (math.nan, 0.0, 0.0))
        time = t
        odd = k % 97
        if odd == 1:
            mag = None
        elif odd == 2:
            gyro = list(gyro)
        elif odd == 3:
            accel = (0, 0, -10)
        elif odd == 4:
            gyro = tuple(np.float32(c) for c in gyro)
        elif odd == 5:
            time = float(t)
        elif odd == 6:
            gyro = gyro[:2]
        elif odd == 7:
            accel = (200.0, 0.0, -9.8)
        elif odd == 8:
            gyro = (math.inf, 0.0, 0.0)
        fb.on_imu(ImuSample(time, gyro, accel, mag, 300.0))
        if k % 10 == 0:
            fb.on_baro(BaroSample(t, 101325.0 - 12 * rng.gauss(10, 3), 288.15))
        if k % 37 == 0:
            fb.seed_from(t - 10_000 * rng.randint(0, 3), (rng.gauss(0, .2), rng.gauss(0, .2), rng.uniform(-3, 3)),
                         tuple(gyro) if len(gyro) == 3 else (0.0, 0.0, 0.0), rng.gauss(-10, 1), rng.gauss(0, 1))
        out.append(repr((fb.state(), fb.q, fb.gyro_bias_body_rad_s, fb.covariance_z_vz, fb.accel_weight,
                         fb.counts(), fb.time_us)))
    return out, fb.counts()


@pytest.mark.parametrize("options", [{}, {"gyro_bias_gain_1_s2": 0.5, "mag_gain_1_s": 0.0}])
def test_the_compiled_sample_is_the_path_of_every_check(monkeypatch, options):
    """on_imu's common sample in one compiled call (`kernels.fallback_imu_sample`) against the path
    of every check in Python, over a stream that takes every branch and odd types: the same
    filter after every sample, to the bit, the compiled call taken for most samples (those of
    ints, float32 and lists too; the rest, no field, a float time, a short gyro, go the Python
    way)."""
    from autopilot import fallback as fallback_module
    taken = []
    sample = fallback_module.fallback_imu_sample

    def counted(*args):
        taken.append(args)
        return sample(*args)
    monkeypatch.setattr(fallback_module, "fallback_imu_sample", counted)
    one_call, counts = _imu_stream(FallbackEstimator(**options))

    def refused(*args):
        raise TypeError("the path of every check")
    monkeypatch.setattr(fallback_module, "fallback_imu_sample", refused)
    every_check, _ = _imu_stream(FallbackEstimator(**options))
    assert one_call == every_check
    assert len(taken) > 2500 and counts["imu_rejected"] > 50 and counts["mag_rejected"] > 100
    assert counts["imu_gaps"] > 3 and counts["clock_resets"] == 1
    # ints and numpy float32 reach the call (converted as float() converts them, as the equality shows)
    assert any(type(a) is int for args in taken for a in args[8:11])
    assert any(type(a) is np.float32 for args in taken for a in args[5:8])


@pytest.mark.skipif(not JIT_ENABLED, reason="NUMBA_DISABLE_JIT=1: the kernel is its Python already")
def test_the_compiled_imu_step_is_its_python_twin(monkeypatch):
    """`autopilot.kernels.fallback_imu_step` compiled and as the plain Python it is (its
    quaternion step too) give the same filter to the bit on the path of every check (where the
    step is called by name), over the stream of every branch."""
    from autopilot import fallback as fallback_module
    from autopilot import kernels as fallback_kernels
    from autopilot.kernels import fallback_imu_step
    from quadmodel.rotation import quat_step

    def run(step, options):
        def refused(*args):
            raise TypeError("the path of every check")
        monkeypatch.setattr(fallback_module, "fallback_imu_sample", refused)
        monkeypatch.setattr(fallback_module, "fallback_imu_step", step)
        if step is not fallback_imu_step:  # the Python twin calls the plain quaternion step
            monkeypatch.setattr(fallback_kernels, "quat_step_kernel", quat_step)
        return _imu_stream(FallbackEstimator(**options))

    for options in ({}, {"gyro_bias_gain_1_s2": 0.5, "mag_gain_1_s": 0.0}):
        compiled, counts = run(fallback_imu_step, options)
        monkeypatch.undo()
        assert compiled == run(fallback_imu_step.py_func, options)[0]
        monkeypatch.undo()
        assert counts["imu_gaps"] > 3 and counts["mag_rejected"] > 50 and counts["clock_resets"] == 1
