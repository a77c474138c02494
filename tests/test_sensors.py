"""Sensor models: noise at its setting, exact sample times, biases, geodesy and pressure round trips."""
import math

import numpy as np
import pytest

from quadmodel import atmosphere
from quadmodel.geodesy import LocalFrame
from quadmodel.jit import JIT_ENABLED
from quadmodel.params import SEED_WORLD
from quadmodel.rotation import dcm_to_euler, euler_to_dcm, euler_to_dcm_rows, euler_to_quat, quat_to_dcm, quat_to_euler
from sitl.sensors import BaroConfig, GnssConfig, ImuConfig
from sitl.simulation import SimConfig, Simulation

G = SEED_WORLD.gravity_m_s2


@pytest.fixture(scope="module")
def ground_run():
    """1000 s on the ground, motors off: 100,000 IMU samples and 10,000 baro and GNSS samples."""
    sim = Simulation(SimConfig(), seed=7)
    frames = []
    for _ in range(100_000):
        frames.append(sim.sample())
        sim.step([0.0] * 4)
    return sim, frames


def within_5_percent(samples, expected_std):
    std = np.std(samples, axis=0, ddof=1)
    assert np.all(np.abs(std / expected_std - 1.0) < 0.05), (std, expected_std)


def test_sample_times_are_exact_multiples_of_the_periods(ground_run):
    _, frames = ground_run
    imu_t = [f.imu.time_us for f in frames]
    baro_t = [f.baro.time_us for f in frames if f.baro]
    gnss_t = [f.gnss.time_us for f in frames if f.gnss]
    assert imu_t == [k * 10_000 for k in range(100_000)]
    assert baro_t == [k * 100_000 for k in range(10_000)]
    assert gnss_t == [k * 100_000 for k in range(10_000)]


def test_imu_noise_at_its_setting(ground_run):
    sim, frames = ground_run
    cfg = sim.config.imu
    gyro = np.array([f.imu.gyro_body_rad_s for f in frames])
    accel = np.array([f.imu.accel_body_m_s2 for f in frames])
    mag = np.array([f.imu.mag_body_t for f in frames])
    within_5_percent(gyro, cfg.gyro_noise_rad_s)
    within_5_percent(accel, cfg.accel_noise_m_s2)
    within_5_percent(mag, cfg.mag_noise_t)
    assert np.allclose(accel.mean(axis=0), [0, 0, -G], atol=1e-3)
    assert np.allclose(mag.mean(axis=0), SEED_WORLD.mag_ned_t, atol=1e-8)  # level, yaw 0: body = NED
    assert cfg.gyro_noise_rad_s == pytest.approx(math.radians(0.14))  # 0.014 deg/s/rtHz at 100 Hz


def test_baro_noise_and_level(ground_run):
    sim, frames = ground_run
    baro = np.array([(f.baro.pressure_pa, f.baro.temperature_k) for f in frames if f.baro])
    assert len(baro) >= 10_000
    within_5_percent(baro[:, 0], sim.config.baro.pressure_noise_pa)
    within_5_percent(baro[:, 1], sim.config.baro.temperature_noise_k)
    assert baro[:, 0].mean() == pytest.approx(SEED_WORLD.baro.p_base_pa, abs=0.5)
    assert baro[:, 1].mean() == pytest.approx(SEED_WORLD.baro.t_base_k, abs=0.05)


def test_gnss_noise_in_ned(ground_run):
    sim, frames = ground_run
    gnss = [f.gnss for f in frames if f.gnss]
    ned = np.array([sim.frame.to_ned(g.lat_deg, g.lon_deg, g.alt_m) for g in gnss])
    vel = np.array([g.v_ned_m_s for g in gnss])
    cfg = sim.config.gnss
    within_5_percent(ned[:, :2], cfg.horizontal_noise_m)
    within_5_percent(ned[:, 2], cfg.vertical_noise_m)
    within_5_percent(vel, cfg.velocity_noise_m_s)
    assert np.all(np.abs(ned.mean(axis=0)) < 0.1)
    assert {g.fix_type for g in gnss} == {3}


def test_configured_biases_appear_as_offsets():
    cfg = SimConfig(imu=ImuConfig(gyro_bias_rad_s=(0.01, -0.02, 0.03), accel_bias_m_s2=(0.1, 0.0, -0.1)),
                    baro=BaroConfig(pressure_offset_pa=50.0))
    sim = Simulation(cfg, seed=1)
    frames = []
    for _ in range(20_000):
        frames.append(sim.sample())
        sim.step([0.0] * 4)
    gyro = np.mean([f.imu.gyro_body_rad_s for f in frames], axis=0)
    accel = np.mean([f.imu.accel_body_m_s2 for f in frames], axis=0)
    pressure = np.mean([f.baro.pressure_pa for f in frames if f.baro])
    assert np.allclose(gyro, [0.01, -0.02, 0.03], atol=1e-4)
    assert np.allclose(accel, [0.1, 0.0, -G - 0.1], atol=1e-3)
    assert pressure == pytest.approx(SEED_WORLD.baro.p_base_pa + 50.0, abs=0.5)


def test_bias_random_walk_grows_as_sqrt_time():
    walk = 1e-3  # rad/s per sqrt(s)
    finals = []
    for seed in range(200):
        sim = Simulation(SimConfig(imu=ImuConfig(gyro_bias_walk_rad_s_rts=walk)), seed=seed)
        for _ in range(400):
            sim.sample()
            sim.step([0.0] * 4)
        finals.append(sim.imu.gyro_bias_rad_s[0])
    # after 4 s the bias std is walk * sqrt(4); 200 draws give the std to about 10%
    assert np.std(finals) == pytest.approx(walk * 2.0, rel=0.2)


def test_same_seed_same_samples_other_seed_other_samples():
    def run(seed):
        sim = Simulation(SimConfig(), seed=seed)
        out = []
        for _ in range(50):
            out.append(sim.sample())
            sim.step([0.3] * 4)
        return out
    assert run(5) == run(5)
    assert run(5) != run(6)


@pytest.mark.parametrize("bad, words", [
    (dict(imu=ImuConfig(rate_hz=30.0)), ("imu rate", "30.0")),
    (dict(baro=BaroConfig(pressure_noise_pa=-1.0)), ("baro.pressure_noise_pa", "-1.0")),
    (dict(gnss=GnssConfig(horizontal_noise_m=float("nan"))), ("gnss.horizontal_noise_m", "nan")),
    (dict(wind_ned_m_s=(1.0, float("inf"), 0.0)), ("wind_ned_m_s", "inf")),
])
def test_bad_settings_are_refused_naming_setting_and_value(bad, words):
    with pytest.raises(ValueError) as err:
        Simulation(SimConfig(**bad))
    for w in words:
        assert w in str(err.value)


def test_ned_geodetic_round_trip_under_1mm_over_1km():
    frame = LocalFrame.seed()
    worst = 0.0
    for n in np.linspace(-1000, 1000, 21):
        for e in np.linspace(-1000, 1000, 21):
            for d in (-1000.0, -100.0, 0.0, 50.0):
                back = frame.to_ned(*frame.to_geodetic(n, e, d))
                worst = max(worst, np.max(np.abs(np.array(back) - (n, e, d))))
    assert worst < 1e-3


def test_geodesy_agrees_with_pymap3d():
    pymap3d = pytest.importorskip("pymap3d")
    frame = LocalFrame.seed()
    rng = np.random.default_rng(0)
    for n, e, d in rng.uniform(-1000, 1000, (50, 3)):
        lat, lon, alt = frame.to_geodetic(n, e, d)
        lat2, lon2, alt2 = pymap3d.ned2geodetic(n, e, d, frame.lat0_deg, frame.lon0_deg, frame.alt0_m)
        # 1e-9 deg of latitude is 0.1 mm
        assert abs(lat - lat2) < 1e-9 and abs(lon - lon2) < 1e-9 and abs(alt - alt2) < 1e-4


@pytest.mark.skipif(not JIT_ENABLED, reason="under NUMBA_DISABLE_JIT the conversions are their Python already")
def test_the_compiled_conversion_is_its_python_to_the_bit():
    """LocalFrame.to_geodetic (compiled) against the plain Python of the same arithmetic (the
    kernel's py_func), at origins from the equator to the pole and points from millimetres to
    100 km away, 2000 of them: the same floats, bit for bit (to_ned is plain Python)."""
    from quadmodel import geodesy
    rng = np.random.default_rng(4)
    to_geodetic_py = geodesy.ecef_to_geodetic.py_func
    compared = 0
    for lat0 in (0.0, 12.5, 59.35, -45.0, 89.9):
        frame = LocalFrame(lat0, float(rng.uniform(-180, 180)), float(rng.uniform(-100, 3000)))
        (a, b, c), (d, e, f), (g, h, i) = frame._r
        x0, y0, z0 = frame._ecef0
        for n, east, down in rng.normal(0.0, 1.0, (400, 3)) * 10.0 ** rng.uniform(-3, 5, (400, 1)):
            want = to_geodetic_py(x0 + a * n + d * east + g * down, y0 + b * n + e * east + h * down,
                                  z0 + c * n + f * east + i * down)
            got = frame.to_geodetic(n, east, down)
            assert np.array(got).tobytes() == np.array(want).tobytes()
            compared += 1
    assert compared == 2000


@pytest.mark.parametrize("lat, lon", [(math.inf, 0.0), (0.0, -math.inf)])
def test_an_infinite_latitude_or_longitude_is_refused(lat, lon):
    with pytest.raises(ValueError, match="finite"):
        LocalFrame.seed().to_ned(lat, lon, 0.0)


def test_one_metre_north_is_one_metre():
    frame = LocalFrame.seed()
    lat, lon, _ = frame.to_geodetic(1.0, 0.0, 0.0)
    # meridian radius of curvature at 59.28 deg: M = a(1-e^2)/(1-e^2 sin^2)^1.5
    a, e2 = 6378137.0, 0.00669437999014
    s = math.sin(math.radians(frame.lat0_deg))
    m_radius = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    assert math.radians(lat - frame.lat0_deg) * (m_radius + frame.alt0_m) == pytest.approx(1.0, abs=1e-6)
    assert lon == pytest.approx(frame.lon0_deg, abs=1e-12)


def test_pressure_altitude_round_trip_under_1mm():
    for z in np.linspace(-500.0, 100.0, 601):
        assert abs(atmosphere.z_ned_from_pressure(atmosphere.pressure_pa(z)) - z) < 1e-3
    assert atmosphere.pressure_pa(0.0) == SEED_WORLD.baro.p_base_pa
    assert atmosphere.pressure_pa(-10.0) == pytest.approx(SEED_WORLD.baro.p_base_pa - 10 * 1.2 * G, rel=0.01)


def test_pressure_round_trip_with_a_base_height():
    from dataclasses import replace
    world = replace(SEED_WORLD, baro=replace(SEED_WORLD.baro, h_base_m=100.0))
    for z in (-300.0, -10.0, 0.0, 50.0):
        assert abs(atmosphere.z_ned_from_pressure(atmosphere.pressure_pa(z, world), world) - z) < 1e-3
    assert atmosphere.pressure_pa(100.0, world) == world.baro.p_base_pa  # z = h_b is the base level


def test_accelerometer_and_magnetometer_in_flight_at_a_random_attitude():
    """Independent truth: specific force = (thrust + drag + gust) / m in body axes, mag = R^T m_ned."""
    from sitl.plant import PlantState
    from quadmodel.params import SEED_VEHICLE
    cfg = SimConfig(imu=ImuConfig(gyro_noise_density_rad_s_rthz=0.0, accel_noise_density_m_s2_rthz=0.0,
                                  mag_noise_t=0.0), wind_ned_m_s=(2.0, -1.0, 0.5))
    x = [0.3, -0.4, 2.0, 0.2, -0.1, 0.5, 3.0, -1.0, 0.4, 10.0, 20.0, -30.0]
    omega = [900.0, 1000.0, 950.0, 1050.0]
    sim = Simulation(cfg, seed=2, initial=PlantState(x=list(x), omega_rotor_rad_s=list(omega), landed=False))
    imu = sim.sample().imu
    gust = sim.gust_body
    r = euler_to_dcm(*x[0:3])
    v_air = np.array(x[6:9]) - r.T @ np.array(cfg.wind_ned_m_s)
    drag = -SEED_VEHICLE.drag_coeff * np.linalg.norm(v_air) * v_air
    thrust = SEED_VEHICLE.lift_coeff * sum(w * w for w in omega)
    expected = (drag + np.array(gust) + np.array([0.0, 0.0, -thrust])) / SEED_VEHICLE.mass_kg
    assert np.allclose(imu.accel_body_m_s2, expected, atol=1e-12)
    assert np.allclose(imu.mag_body_t, r.T @ np.array(SEED_WORLD.mag_ned_t), atol=1e-18)
    assert np.allclose(imu.gyro_body_rad_s, x[3:6], atol=1e-15)


def test_bias_walk_does_not_change_the_noise_sequence():
    def accel(walk):
        sim = Simulation(SimConfig(imu=ImuConfig(gyro_bias_walk_rad_s_rts=walk)), seed=3)
        out = []
        for _ in range(5000):
            out.append(sim.sample().imu.accel_body_m_s2)
            sim.step([0.0] * 4)
        return out
    assert accel(0.0) == accel(1e-3)


def test_pressure_derivative_matches_finite_difference():
    for z in (-200.0, -10.0, 0.0):
        fd = (atmosphere.pressure_pa(z + 1e-3) - atmosphere.pressure_pa(z - 1e-3)) / 2e-3
        assert atmosphere.dpressure_dz(z) == pytest.approx(fd, rel=1e-7)


def test_euler_dcm_quaternion_round_trips():
    for phi in np.linspace(-3.0, 3.0, 7):
        for theta in np.linspace(-1.5, 1.5, 7):
            for psi in np.linspace(-3.1, 3.1, 7):
                r = euler_to_dcm(phi, theta, psi)
                q = euler_to_quat(phi, theta, psi)
                assert np.allclose(quat_to_dcm(q), r, atol=1e-12)
                assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
                assert np.allclose(dcm_to_euler(r), (phi, theta, psi), atol=1e-9)
                assert np.allclose(quat_to_euler(q), (phi, theta, psi), atol=1e-9)


def test_the_imu_model_of_a_given_state_and_force():
    """Imu.sample (the model, of a state and a specific force given): without noise, gyro = rates
    + bias, accel = force + bias, mag = R^T mag_ned, the same as Imu.reading of a plant in that
    state (its force computed in the call); a bias walk moves the bias the reading adds."""
    from sitl.plant import PlantState
    from sitl.sensors import Imu
    quiet = ImuConfig(gyro_noise_density_rad_s_rthz=0.0, accel_noise_density_m_s2_rthz=0.0, mag_noise_t=0.0,
                      gyro_bias_rad_s=(0.01, -0.02, 0.03), accel_bias_m_s2=(0.1, 0.2, -0.3))
    x = [0.1, -0.2, 2.5, 0.3, -0.4, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, -6.0]
    force = (0.5, -0.25, -9.0)
    imu = Imu(quiet, np.random.default_rng(0), np.random.default_rng(1))
    s = imu.sample(7_000, x, force)
    assert s.time_us == 7_000
    assert np.allclose(s.gyro_body_rad_s, np.add(x[3:6], quiet.gyro_bias_rad_s), rtol=0, atol=1e-15)
    assert np.allclose(s.accel_body_m_s2, np.add(force, quiet.accel_bias_m_s2), rtol=0, atol=1e-15)
    assert np.allclose(s.mag_body_t, euler_to_dcm(*x[:3]).T @ np.array(SEED_WORLD.mag_ned_t), rtol=0, atol=1e-18)
    sim = Simulation(SimConfig(imu=quiet), seed=0, initial=PlantState(x=x, omega_rotor_rad_s=[600.0] * 4, landed=False))
    plant_force = sim.plant.specific_force_body(sim.gust_body)
    r = sim.imu.reading(0, sim.plant.arrays, sim.gust_body)
    assert r == imu.sample(0, x, plant_force)
    walking = Imu(ImuConfig(gyro_noise_density_rad_s_rthz=0.0, gyro_bias_walk_rad_s_rts=1.0),
                  np.random.default_rng(0), np.random.default_rng(1))
    first = walking.sample(0, x, force).gyro_body_rad_s
    assert first == tuple(np.add(x[3:6], walking.gyro_bias_rad_s))
    assert walking.gyro_bias_rad_s != [0.0, 0.0, 0.0]


def _imu_as_written(x, contact_rates, force, noise, walk, bias, sigmas, mag_ned):
    """The IMU model as plain Python, operation for operation (the reference of the compiled
    `sitl.kernels.imu_reading`): rates with the touchdown's levelling (added only when it is not
    zero), the bias walked first, then rates + bias + noise, force + bias + noise, R^T mag + noise."""
    p, q, r = x[3], x[4], x[5]
    if tuple(contact_rates) != (0.0, 0.0, 0.0):
        p, q, r = p + contact_rates[0], q + contact_rates[1], r + contact_rates[2]
    bias = list(bias)
    if len(walk):
        for i in range(3):
            bias[i] += sigmas[3] * walk[i]
            bias[3 + i] += sigmas[4] * walk[3 + i]
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = euler_to_dcm_rows(x[0], x[1], x[2])  # as Python
    mn, me, md = mag_ned
    sg, sa, sm = sigmas[0], sigmas[1], sigmas[2]
    return [p + bias[0] + sg * noise[0], q + bias[1] + sg * noise[1], r + bias[2] + sg * noise[2],
            force[0] + bias[3] + sa * noise[3], force[1] + bias[4] + sa * noise[4], force[2] + bias[5] + sa * noise[5],
            (r11 * mn + r21 * me + r31 * md) + sm * noise[6], (r12 * mn + r22 * me + r32 * md) + sm * noise[7],
            (r13 * mn + r23 * me + r33 * md) + sm * noise[8]], bias


def test_the_compiled_imu_reading_is_its_python_to_the_bit():
    """sitl.kernels.imu_reading against the model written out in Python: random states, noise,
    bias walks and touchdown states (rates zero, one of them -0.0, or not zero), bit for bit,
    the bias walked in place as the reference walks it."""
    from sitl import kernels
    from sitl.plant import Plant, PlantState
    rng = np.random.default_rng(21)
    mag_ned = np.array(SEED_WORLD.mag_ned_t)
    for k in range(300):
        x = rng.uniform(-1.0, 1.0, 12)
        x[11] = -abs(x[11]) - 1.0
        plant = Plant(state=PlantState(x=list(x), omega_rotor_rad_s=list(rng.uniform(300.0, 900.0, 4)), landed=False))
        px, omega, mix, c, _ = plant.arrays
        contact = np.zeros(kernels.STATE_SIZE)
        rates = [(0.0, 0.0, 0.0), (0.0, -0.0, 0.0), tuple(rng.normal(0.0, 0.1, 3))][k % 3]
        contact[kernels.CONTACT_RATE:kernels.CONTACT_RATE + 3] = rates
        gust = rng.normal(0.0, 0.5, 3)
        noise, walk = rng.standard_normal(9), rng.standard_normal(6) if k % 2 else np.empty(0)
        bias = rng.normal(0.0, 0.05, 6)
        sigmas = np.abs(rng.normal(0.0, 0.1, 5))
        force, out = np.empty(3), np.empty(9)
        want, want_bias = _imu_as_written(px, rates, plant.specific_force_body(tuple(gust)), noise, walk, bias,
                                          sigmas, mag_ned)
        kernels.imu_reading(px, omega, gust, mix, c, contact, noise, walk, bias, sigmas, mag_ned, force, out)
        assert out.tolist() == want, k
        assert bias.tolist() == want_bias, k
