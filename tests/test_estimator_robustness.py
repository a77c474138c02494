"""Both filters: gating, resets after continuous rejection, GNSS timeout, bad inputs, the output
contract. Given/when/then on a synthetic hover (estimator_truth)."""
import math

import numpy as np
import pytest

import estimator
from estimator_truth import hover_path, make_truth, run_filter, sensor_stream, shifted, wobbling_yaw

FILTERS = ["seed", "ins"]


@pytest.fixture(scope="module")
def hover():
    truth = make_truth(hover_path(), 40.0, wobbling_yaw())
    return truth, sensor_stream(truth, seed=11)


def fly(name, hover, **kw):
    truth, stream = hover
    f = estimator.make(name)
    run_filter(f, truth, stream, control=(name == "seed"), **kw)
    return f


def horizontal_var(est) -> float:
    return float(est.position_cov[0, 0] + est.position_cov[1, 1])


@pytest.mark.parametrize("name", FILTERS)
def test_a_single_50_m_gnss_jump_is_rejected_and_does_not_move_the_estimate(name, hover):
    jump_k = 3000  # t = 30 s, in the hover
    seen = {}

    def mutate(k, imu, baro, gnss):
        if k == jump_k:
            seen["before"] = None
            return imu, baro, shifted(gnss, (50.0, 0.0, 0.0))
        return imu, baro, gnss

    def on_step(k, f):
        if k == jump_k - 1:
            seen["pos_before"] = f.estimate().position_ned.copy()
        if k == jump_k:
            e = f.estimate()
            seen["record"] = e.records["gnss_hpos"]
            seen["pos_after"] = e.position_ned.copy()
        if k == jump_k + 10:
            seen["next"] = f.estimate().records["gnss_hpos"]

    fly(name, hover, mutate=mutate, on_step=on_step)
    rec = seen["record"]
    assert rec.rejected and not rec.fused, rec
    assert rec.max_test_ratio > 1.0
    moved = np.linalg.norm(seen["pos_after"][:2] - seen["pos_before"][:2])
    assert moved < 0.5, f"want the estimate to stay within 0.5 m, moved {moved:.2f} m"
    assert seen["next"].fused and seen["next"].rejected_count == 1


@pytest.mark.parametrize("name", FILTERS)
def test_a_persistent_50_m_offset_is_accepted_by_a_reset_after_the_timeout(name, hover):
    truth, _ = hover
    start_k = 2000  # t = 20 s
    log = []

    def mutate(k, imu, baro, gnss):
        if gnss is not None and k >= start_k:
            gnss = shifted(gnss, (50.0, 0.0, 0.0))
        return imu, baro, gnss

    def on_step(k, f):
        if k >= start_k and k % 10 == 0:
            e = f.estimate()
            log.append((k, e.records["gnss_hpos"], e.position_ned[0] - truth.p_ned[k, 0]))

    f = fly(name, hover, mutate=mutate, on_step=on_step)
    timeout_s = f.channels["gnss_hpos"].reset_after_us * 1e-6
    first = log[0][1]
    assert first.rejected, "the offset must first be rejected"
    resets = [k for k, rec, _ in log if rec.reset_count == 1]
    assert resets, "want a reset of the position after continuous rejection, got none"
    t_reset = (resets[0] - start_k) * 0.01
    assert timeout_s <= t_reset <= timeout_s + 0.2, f"want the reset at {timeout_s} s, got {t_reset:.2f} s"
    k_end, rec_end, err_end = log[-1]
    assert rec_end.fused and rec_end.reset_count == 1
    assert abs(err_end - 50.0) < 3.0, f"want the estimate on the new fixes (50 m), got {err_end:.2f} m"


@pytest.mark.parametrize("name", FILTERS)
def test_gnss_outage_flags_gnss_lost_and_the_position_covariance_grows(name, hover):
    lo, hi = 2000, 2500  # no GNSS from 20 s to 25 s
    log = {}

    def mutate(k, imu, baro, gnss):
        return imu, baro, (None if lo <= k < hi else gnss)

    def on_step(k, f):
        if k in (lo - 1, lo + 40, lo + 60, hi - 1, hi + 200):
            e = f.estimate()
            log[k] = (e.health.gnss_lost, horizontal_var(e), e.sensors["gnss"].timed_out)

    fly(name, hover, mutate=mutate, on_step=on_step)
    assert log[lo - 1][0] is False
    assert log[lo + 40][0] is False, "0.4 s without GNSS is within the 0.5 s timeout"
    assert log[lo + 60][0] is True and log[lo + 60][2] is True, "0.6 s without GNSS must flag it lost"
    assert log[hi - 1][0] is True
    assert log[hi - 1][1] > 2.0 * log[lo - 1][1], (log[lo - 1][1], log[hi - 1][1])
    assert log[hi + 200][0] is False
    assert log[hi + 200][1] < log[hi - 1][1]


@pytest.mark.parametrize("name", FILTERS)
def test_bad_inputs_are_dropped_counted_and_never_raised(name, hover):
    truth, stream = hover
    k_bad = 1500
    _, imu, baro, gnss = stream[k_bad]
    nan = math.nan
    bad_imu = [
        imu._replace(gyro_body_rad_s=(nan, 0.0, 0.0)),
        imu._replace(accel_body_m_s2=(0.0, math.inf, -9.8)),
        imu._replace(gyro_body_rad_s=(100.0, 0.0, 0.0)),
        imu._replace(time_us=imu.time_us - 20_000),  # older than the last sample
        imu._replace(gyro_body_rad_s=(0.0, 0.0)),  # malformed
        None,
        "not a sample",
    ]
    bad_baro = [baro._replace(pressure_pa=nan), baro._replace(pressure_pa=0.0), baro._replace(temperature_k=nan)]
    bad_gnss = [gnss._replace(lat_deg=200.0), gnss._replace(lon_deg=nan), gnss._replace(fix_type=0),
                gnss._replace(v_ned_m_s=(1e3, 0.0, 0.0)), gnss._replace(time_us=None)]
    counts = {}

    def mutate(k, i, b, g):
        if k == k_bad + 1:
            for s in bad_imu:
                assert f.on_imu(s) is False
            for s in bad_baro:
                assert f.on_baro(s) is False
            for s in bad_gnss:
                assert f.on_gnss(s) is False
            assert f.on_control(i.time_us, (nan, 0.0, 0.0, 0.0)) is False
            assert f.on_control(i.time_us, (1.0, 0.0)) is False
            # the IMU sample with a broken magnetometer is still used, without its field
            assert f.on_imu(i._replace(mag_body_t=(nan, 0.0, 0.0))) is True
            counts.update({n: s.dropped for n, s in f.estimate().sensors.items()})
            return None, b, g
        return i, b, g

    f = estimator.make(name)
    run_filter(f, truth, stream, control=(name == "seed"), mutate=mutate)
    assert counts == {"imu": len(bad_imu), "mag": 1, "baro": len(bad_baro), "gnss": len(bad_gnss), "control": 2}, counts
    e = f.estimate()
    assert np.all(np.isfinite(e.position_ned)) and e.health.numerical_errors == 0
    err = np.linalg.norm(e.position_ned - truth.p_ned[-1])
    assert err < 2.0, f"want the filter to fly on after bad inputs, position error {err:.2f} m"


@pytest.mark.parametrize("name", FILTERS)
def test_innovation_is_observation_minus_prediction(name, hover):
    truth, stream = hover
    k = 2500
    seen = {}

    def mutate(kk, imu, baro, gnss):
        if kk == k:
            f.on_imu(imu)
            seen["pred"] = f.estimate().position_ned.copy()
            f.on_gnss(gnss)
            seen["rec"] = f.estimate().records["gnss_hpos"]
            return None, None, None
        return imu, baro, gnss

    f = estimator.make(name)
    run_filter(f, truth, stream[: k + 1], control=(name == "seed"), mutate=mutate)
    rec = seen["rec"]
    assert rec.fused
    np.testing.assert_allclose(rec.innovation, np.array(rec.observation) - seen["pred"][:2], atol=1e-9)


@pytest.mark.parametrize("name", FILTERS)
def test_estimate_is_immutable_and_complete(name, hover):
    f = fly(name, hover)
    e = f.estimate()
    assert e.filter_name == name and e.time_us == hover[1][-1][1].time_us
    for field in ("position_ned", "velocity_ned", "euler", "omega_body", "quaternion"):
        arr = getattr(e, field)
        assert np.all(np.isfinite(arr)), field
        with pytest.raises(ValueError):
            arr[0] = 1.0
    for field in ("position_cov", "velocity_cov", "attitude_cov"):
        c = getattr(e, field)
        assert c.shape == (3, 3) and np.allclose(c, c.T) and np.linalg.eigvalsh(c).min() > 0, field
    with pytest.raises(AttributeError):
        e.time_us = 0
    with pytest.raises(AttributeError):
        del e.health
    with pytest.raises(TypeError):
        e.records["gnss_hpos"] = None
    assert abs(np.linalg.norm(e.quaternion) - 1.0) < 1e-12
    x = e.seed_state()
    assert x.shape == (12,) and np.allclose(x[9:12], e.position_ned)
    assert np.isclose(np.linalg.norm(x[6:9]), np.linalg.norm(e.velocity_ned))
    assert set(e.sensors) == {"imu", "mag", "baro", "gnss", "control"}
    assert e.health.initialised and e.health.baro_calibrated and not e.health.gnss_lost
    for rec in e.records.values():
        assert rec.fused_count > 0 and rec.rejected_count < 0.01 * rec.fused_count + 3, rec


def test_an_unknown_filter_name_is_refused_with_the_known_names():
    with pytest.raises(ValueError, match="ins"):
        estimator.make("ekf3")


def test_before_any_sample_the_estimate_says_not_initialised():
    for name in FILTERS:
        e = estimator.make(name).estimate()
        assert not e.health.initialised and e.health.gnss_lost and e.health.imu_lost
        assert e.records["gnss_hpos"].time_us is None


@pytest.mark.parametrize("name", FILTERS)
def test_samples_as_mavlink_delivers_them_are_used(name, hover):
    """GPS_RAW_INT has no vertical velocity (NaN) and may lack accuracies; SCALED_PRESSURE may lack
    the temperature: the rest of such samples is still fused."""
    truth, stream = hover
    nan = math.nan

    def mutate(k, imu, baro, gnss):
        if gnss is not None:
            v = gnss.v_ned_m_s
            gnss = gnss._replace(v_ned_m_s=(v[0], v[1], nan), eph_m=nan, epv_m=nan, speed_acc_m_s=nan)
        if baro is not None and k % 20 == 0:
            baro = baro._replace(temperature_k=nan)
        return imu, baro, gnss

    f = fly(name, hover, mutate=mutate)
    e = f.estimate()
    assert e.sensors["gnss"].dropped == 0 and e.sensors["baro"].dropped == 0
    assert e.records["gnss_hpos"].fused_count == len([s for s in stream if s[3] is not None])
    if name == "ins":
        rec = e.records["gnss_vel"]
        assert len(rec.observation) == 2 and rec.fused_count > 0
        assert rec.observation_variance == pytest.approx((0.01, 0.01))  # the configured 0.1 m/s stands in
    assert np.linalg.norm(e.position_ned - truth.p_ned[-1]) < 1.0


def test_ins_without_any_gnss_velocity_fuses_position_only(hover):
    def mutate(k, imu, baro, gnss):
        if gnss is not None:
            gnss = gnss._replace(v_ned_m_s=(math.nan, math.nan, math.nan))
        return imu, baro, gnss

    f = fly("ins", hover, mutate=mutate)
    e = f.estimate()
    assert e.records["gnss_vel"].fused_count == 0 and e.records["gnss_hpos"].fused_count > 0
    assert np.linalg.norm(e.position_ned - hover[0].p_ned[-1]) < 1.5


@pytest.mark.parametrize("name", FILTERS)
def test_runs_are_deterministic_and_estimate_has_no_side_effects(name, hover):
    """The same samples give bit-identical estimates, however often estimate() is called."""
    truth, stream = hover
    part = stream[:1500]
    a = estimator.make(name)
    run_filter(a, truth, part, control=(name == "seed"), on_step=lambda k, f: f.estimate())
    b = estimator.make(name)
    run_filter(b, truth, part, control=(name == "seed"))
    ea, eb = a.estimate(), b.estimate()
    for field in ("position_ned", "velocity_ned", "euler", "position_cov", "attitude_cov"):
        assert np.array_equal(getattr(ea, field), getattr(eb, field)), field
    assert np.array_equal(a.P, b.P)


@pytest.mark.parametrize("name", FILTERS)
def test_an_estimate_read_later_still_describes_its_own_time(name, hover):
    """Covariances, records and sensor statuses are computed on first access: they must be those
    of the moment the estimate was made, whatever the filter did since (fusions, a reset)."""
    truth, stream = hover
    f = estimator.make(name)
    run_filter(f, truth, stream[:2000], control=(name == "seed"))
    early, late = f.estimate(), f.estimate()
    read_now = (early.position_cov.copy(), early.velocity_cov.copy(), early.attitude_cov.copy(),
                dict(early.records), dict(early.sensors))

    def mutate(k, imu, baro, gnss):  # go on, with a 200 m offset from 25 s so that a reset happens
        return imu, baro, (shifted(gnss, (200.0, 0.0, 0.0)) if gnss is not None and k >= 2500 else gnss)

    run_filter(f, truth, stream[2000:3200], control=(name == "seed"), mutate=mutate)
    assert f.estimate().records["gnss_hpos"].reset_count == 1
    assert np.array_equal(late.position_cov, read_now[0]) and np.array_equal(late.velocity_cov, read_now[1])
    assert np.array_equal(late.attitude_cov, read_now[2])
    assert dict(late.records) == read_now[3] and dict(late.sensors) == read_now[4]


def test_ins_imu_gap_inflates_velocity_and_position_variance():
    """Two IMU samples 0.75 s apart (a telemetry-rate log): the interval's manoeuvre is unknown."""
    from quadmodel.samples import ImuSample
    from estimator.ins_ekf import InsEkf

    def after_gap(gap_us):
        f = InsEkf()
        s = ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.82), (15.1e-6, 1.6e-6, 49.7e-6), 298.0)
        f.on_imu(s)
        before = f.P.copy()
        f.on_imu(s._replace(time_us=gap_us))
        return before, f.P

    before, after = after_gap(750_000)
    q = InsEkf.GAP_ACCEL_STD_M_S2 ** 2
    for i in range(3):
        assert after[3 + i, 3 + i] - before[3 + i, 3 + i] >= q * 0.75
        assert after[6 + i, 6 + i] - before[6 + i, 6 + i] >= q * 0.75 ** 3 / 3
    before, after = after_gap(10_000)  # a normal sample period: no inflation
    assert after[3, 3] - before[3, 3] < 1e-3


def test_ins_learns_the_earth_field_of_a_foreign_log():
    from quadmodel.samples import ImuSample
    from estimator.ins_ekf import InsEkf
    import math as m

    f = InsEkf(learn_mag_field=True)
    # level, at rest, in a field of 20 uT horizontal and 45 uT down seen at a heading of 0.3 rad
    mag_body = (20e-6 * m.cos(0.3), -20e-6 * m.sin(0.3), 45e-6)
    f.on_imu(ImuSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.82), mag_body, 298.0))
    assert f._mag_ned == pytest.approx((20e-6, 0.0, 45e-6), abs=1e-12)
    assert f.estimate().euler[2] == pytest.approx(0.3, abs=1e-9)  # the heading from magnetic north


def test_ins_started_in_the_air_without_ground_calibration_takes_its_height_from_the_baro():
    """A restarted estimator mid-flight (no ground below it): calm hover at 10 m."""
    from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
    from sitl.plant import hovering
    from sitl.simulation import SimConfig, Simulation
    from estimator.ins_ekf import InsEkf

    sim = Simulation(SimConfig(gust_strength=0.0), seed=4, initial=hovering(-10.0, hover_rotor_speed()))
    c = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
    f = InsEkf(baro_calibration=False)
    for _ in range(300):
        frame = sim.sample()
        f.on_imu(frame.imu)
        if frame.baro:
            f.on_baro(frame.baro)
        if frame.gnss:
            f.on_gnss(frame.gnss)
        sim.step([c] * 4)
    assert abs(sim.truth().x[11] + 10.0) < 0.05  # still hovering
    assert f.estimate().position_ned[2] == pytest.approx(sim.truth().x[11], abs=0.5)


# ---- ins: faults the sensor figures do not describe -------------------------------------------
FAULT_ON_S = 60.0


@pytest.fixture(scope="module")
def box_stream():
    from estimator_truth import box_path, constant_yaw
    truth = make_truth(box_path(), 150.0, constant_yaw())
    return truth, sensor_stream(truth, seed=7)


def with_fault(kind, value):
    """mutate() for run_filter: from FAULT_ON_S on, an accelerometer or gyro bias step (body
    axes), or a pressure drift (Pa/s)."""
    k_on = int(FAULT_ON_S * 100)

    def mutate(k, imu, baro, gnss):
        if k >= k_on:
            if kind == "accel_bias":
                imu = imu._replace(accel_body_m_s2=tuple(a + b for a, b in zip(imu.accel_body_m_s2, value)))
            elif kind == "gyro_bias":
                imu = imu._replace(gyro_body_rad_s=tuple(a + b for a, b in zip(imu.gyro_body_rad_s, value)))
            elif kind == "baro_drift" and baro is not None:
                baro = baro._replace(pressure_pa=baro.pressure_pa + value * (k - k_on) * 0.01)
        return imu, baro, gnss
    return mutate


@pytest.mark.parametrize("kind,value,max_error_m", [("accel_bias", (0.2, 0.0, 0.0), 1.0),
                                                    ("gyro_bias", (0.0, 0.0, 0.01), 1.0),
                                                    ("baro_drift", 1.0, 2.5)])
def test_ins_follows_a_bias_step_or_a_baro_drift_without_locking_out_the_gnss(kind, value, max_error_m, box_stream):
    """Given the synthetic Box, when at 60 s a 0.2 m/s^2 accelerometer step (body x), a 0.01 rad/s
    gyro step (body z) or a 1 Pa/s pressure drift starts, then the GNSS is not rejected as a
    glitch and the position error stays bounded to the end (150 s). Before the innovation-bias
    monitors the filter, sure of its biases to 0.001 m/s^2 and 1e-4 rad/s, rejected the GNSS
    velocity ~300 times with 8.5 m and 27 m errors, and followed the drifting baro down 3.9 m."""
    from estimator.ins_ekf import InsEkf
    truth, stream = box_stream
    f = InsEkf()
    errors = []

    def on_step(k, f):
        if k >= int(FAULT_ON_S * 100):
            errors.append(np.linalg.norm(np.subtract(f.nominal.p_ned, truth.p_ned[k])))

    run_filter(f, truth, stream, mutate=with_fault(kind, value), on_step=on_step)
    records = f.estimate().records
    rejected = {name: records[name].rejected_count for name in ("gnss_vel", "gnss_hpos", "gnss_vpos")}
    assert sum(rejected.values()) <= 5, f"want the GNSS fused (<= 5 rejections), got {rejected}"
    assert max(errors) < max_error_m, f"want position error < {max_error_m} m, got up to {max(errors):.2f} m"
    if kind == "accel_bias":
        assert f.nominal.accel_bias[0] == pytest.approx(0.2, abs=0.02), f.nominal.accel_bias
    elif kind == "gyro_bias":
        assert f.nominal.gyro_bias[2] == pytest.approx(0.01, abs=0.001), f.nominal.gyro_bias
    monitor = f.channels["gnss_vpos" if kind == "baro_drift" else "gnss_vel"]
    assert monitor.biased_count > 0  # the monitor saw it (and nothing else did the job)


def test_ins_bias_monitors_stay_quiet_without_a_fault(box_stream):
    """The same Box without a fault: no monitor fires, so the filter is the sensor figures' one."""
    from estimator.ins_ekf import InsEkf
    truth, stream = box_stream
    f = run_filter(InsEkf(), truth, stream)
    alarms = {name: ch.biased_count for name, ch in f.channels.items() if ch.biased_count}
    assert not alarms, f"want no innovation-bias alarm, got {alarms}"


def test_bias_monitor_knows_its_own_variance_and_flags_a_one_sigma_mean():
    """White unit innovations at uneven intervals: the low-pass's variance is what the monitor
    assumes (within 5 %) and a 5-sigma limit never fires in 20000 samples; a mean of two standard
    deviations of a single innovation (at 10 Hz and 1 s, the limit is 1.15 of them) is flagged
    within 1.5 time constants."""
    from estimator.base import Channel, FilterBase

    rng = np.random.default_rng(3)
    ch = Channel("x", 5.0, 5.0, bias_tau_s=1.0, bias_limit=5.0)
    t_us, lpf, var = 0, [], []
    for _ in range(20000):
        t_us += int(rng.uniform(50_000, 150_000))
        FilterBase._track_bias(ch, t_us, (float(rng.standard_normal()),), (1.0,))
        lpf.append(ch.bias_lpf[0])
        var.append(ch.bias_var)
    assert np.var(lpf[100:]) == pytest.approx(np.mean(var[100:]), rel=0.05)
    assert ch.biased_count == 0
    start_us = t_us
    while ch.biased_count == 0:
        t_us += 100_000
        FilterBase._track_bias(ch, t_us, (2.0 + float(rng.standard_normal()),), (1.0,))
    assert t_us - start_us <= 1_500_000, f"flagged after {(t_us - start_us) / 1e6:.1f} s"


def test_ins_accepts_a_persistent_gnss_height_offset_once_moving_the_baro_offset_with_it(hover):
    """GNSS height 20 m higher from 20 s on: rejected, then after the timeout the height is reset
    to it and the baro offset moved by the same amount, so the baro (which has not jumped) is
    still fused and does not reset the height back 5 s later (it did before: height ping-pong)."""
    truth, stream = hover
    start_k = 2000

    def mutate(k, imu, baro, gnss):
        if gnss is not None and k >= start_k:
            gnss = shifted(gnss, (0.0, 0.0, -20.0))
        return imu, baro, gnss

    f = fly("ins", hover, mutate=mutate)
    records = f.estimate().records
    assert records["gnss_vpos"].reset_count == 1 and records["gnss_vpos"].fused
    assert records["baro"].reset_count == 0 and records["baro"].fused
    assert f.nominal.p_ned[2] - truth.p_ned[-1, 2] == pytest.approx(-20.0, abs=1.0)
    assert f.nominal.baro_offset == pytest.approx(20.0, abs=1.0)
