"""Gust statistics against the filter's analytic response, and SI <-> MAVLink round trips."""
import math

import numpy as np
import pytest
from scipy.signal import butter, lfilter, welch

from mavlink_bridge import wire
from quadmodel.samples import BaroSample, GnssSample, ImuSample
from sitl.gust import SEED_GUST_VARIANCE_N2, Gust
from sitl.kernels import butter2_lowpass, iir2_filter


def gust_series(n=100_000, seed=3, strength=1.0):
    g = Gust(np.random.default_rng(seed), strength=strength)
    return np.array([g.next() for _ in range(n)])


@pytest.mark.parametrize("cutoff_hz, fs_hz", [(10.0, 100.0), (1.0, 100.0), (45.0, 100.0), (5.0, 1000.0)])
def test_the_gust_filter_is_scipys_butterworth_and_lfilter(cutoff_hz, fs_hz):
    b_ref, a_ref = butter(2, cutoff_hz, fs=fs_hz)
    b, a = butter2_lowpass(cutoff_hz, fs_hz)
    assert np.allclose(b, b_ref, rtol=1e-14, atol=0) and np.allclose(a, a_ref, rtol=1e-13, atol=1e-15)
    x = np.random.default_rng(7).standard_normal((3, 1000))
    z, y = np.zeros((3, 2)), np.empty((3, 1000))
    zi = np.zeros((3, 2))
    for half in (slice(0, 500), slice(500, 1000)):  # the state carried from block to block
        block = np.ascontiguousarray(x[:, half])
        out = np.empty_like(block)
        iir2_filter(b, a, block, z, out)
        y[:, half] = out
        ref, zi = lfilter(b, a, block, axis=1, zi=zi)
        assert np.array_equal(out, ref) and np.array_equal(z, zi)  # lfilter's arithmetic, bit for bit


def test_gust_variance_matches_the_butterworth_response():
    b, a = butter(2, 10.0, fs=100.0)
    impulse = np.zeros(2000)
    impulse[0] = 1.0
    energy = np.sum(lfilter(b, a, impulse) ** 2)  # output variance per unit input variance
    series = gust_series()
    expected = SEED_GUST_VARIANCE_N2 * energy
    assert np.allclose(series.var(axis=0), expected, rtol=0.03), (series.var(axis=0), expected)
    assert np.all(np.abs(series.mean(axis=0)) < 0.01)


def test_gust_is_band_limited_at_10_hz():
    f, pxx = welch(gust_series()[:, 0], fs=100.0, nperseg=1024)
    low = pxx[(f > 0.5) & (f < 3)].mean()
    at_cutoff = pxx[np.argmin(np.abs(f - 10.0))]
    high = pxx[(f > 35) & (f < 45)].mean()
    assert at_cutoff / low == pytest.approx(0.5, rel=0.25)  # -3 dB at the cut-off
    assert high / low < 0.01  # -20 dB and more past 35 Hz (2nd order: -40 dB/decade)


def test_gust_strength_scales_and_zero_is_calm():
    assert np.allclose(gust_series(20_000, strength=2.0), 2.0 * gust_series(20_000, strength=1.0))
    assert not np.any(gust_series(1000, strength=0.0))


def test_imu_round_trip():
    s = ImuSample(1_230_000, (0.1, -0.2, 0.3), (0.5, -0.4, -9.7), (15e-6, 1.6e-6, 49.7e-6), 300.0)
    msg = wire.highres_imu(s)
    back = wire.imu_sample(msg)
    assert back.time_us == s.time_us
    assert np.allclose(back.gyro_body_rad_s, s.gyro_body_rad_s)
    assert np.allclose(back.accel_body_m_s2, s.accel_body_m_s2)
    assert np.allclose(back.mag_body_t, s.mag_body_t)
    assert msg.xmag == pytest.approx(0.15)  # gauss
    assert msg.temperature == pytest.approx(26.85)  # degC
    assert back.temperature_k == pytest.approx(300.0)


def test_imu_fields_not_updated_decode_as_nan():
    msg = wire.highres_imu(ImuSample(0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 300.0))
    msg.fields_updated = wire.IMU_UPDATED_GYRO
    back = wire.imu_sample(msg)
    assert all(math.isnan(v) for v in back.accel_body_m_s2 + back.mag_body_t)
    assert back.gyro_body_rad_s == (0.0, 0.0, 0.0)


def test_baro_round_trip():
    s = BaroSample(2_300_000, 100_123.4, 290.12)
    msg = wire.scaled_pressure(s)
    back = wire.baro_sample(msg)
    assert msg.press_abs == pytest.approx(1001.234)  # hPa
    assert msg.time_boot_ms == 2300
    assert back.pressure_pa == pytest.approx(s.pressure_pa, abs=0.01)
    assert back.temperature_k == pytest.approx(s.temperature_k, abs=0.006)  # cdegC on the wire


def test_gnss_round_trip_to_wire_resolution():
    s = GnssSample(5_000_000, 59.2816353, 18.1076279, 58.25, (3.0, -4.0, 0.5), 3, 12, 2.0, 3.0, 0.1, 1.0, 1.5)
    msg = wire.gps_raw_int(s)
    back = wire.gnss_sample(msg)
    assert (msg.lat, msg.lon, msg.alt) == (592816353, 181076279, 58250)
    assert msg.vel == 500 and msg.cog == pytest.approx(36000 - 5313, abs=1)  # 5 m/s towards -53.13 deg
    assert (msg.eph, msg.epv, msg.h_acc, msg.v_acc, msg.vel_acc) == (100, 150, 2000, 3000, 100)
    assert back.lat_deg == pytest.approx(s.lat_deg, abs=1e-7) and back.alt_m == pytest.approx(58.25)
    assert back.v_ned_m_s[0] == pytest.approx(3.0, abs=0.01) and back.v_ned_m_s[1] == pytest.approx(-4.0, abs=0.01)
    assert math.isnan(back.v_ned_m_s[2])  # GPS_RAW_INT has no vertical velocity
    assert back.eph_m == pytest.approx(2.0)


def test_actuator_round_trip_and_disarmed_means_stopped():
    msg = wire.hil_actuator_controls(40_000, [0.1, 0.2, 0.3, 0.4])
    assert wire.motor_commands(msg) == (40_000, pytest.approx([0.1, 0.2, 0.3, 0.4]))
    disarmed = wire.hil_actuator_controls(40_000, [0.1, 0.2, 0.3, 0.4], armed=False)
    assert wire.motor_commands(disarmed) == (40_000, [0.0, 0.0, 0.0, 0.0])


def test_global_position_round_trip_to_wire_resolution():
    m = wire.global_position_int(12_345_678, 59.3293235, 18.0685808, 47.25, 10.0, (1.23, -4.56, 0.5), -0.01)
    lat, lon, alt = wire.geodetic(m)
    assert abs(lat - 59.3293235) < 1e-7 and abs(lon - 18.0685808) < 1e-7 and abs(alt - 47.25) < 1e-3
    assert m.time_boot_ms == 12_345 and m.relative_alt == 10_000 and (m.vx, m.vy, m.vz) == (123, -456, 50)
    assert m.hdg == 35943  # -0.01 rad is 359.43 deg: a heading in [0, 360) deg, in cdeg
    origin = wire.geodetic(wire.gps_global_origin(0, -33.8688197, 151.2092955, 58.0))
    assert abs(origin[0] + 33.8688197) < 1e-7 and abs(origin[1] - 151.2092955) < 1e-7 and origin[2] == 58.0


def test_battery_and_stick_conversions():
    b = wire.battery_status((4.2, 4.1, 4.0, 3.9), 12.345, 321.4, 0.876)
    assert b.voltages[:5] == [4200, 4100, 4000, 3900, 65535] and b.current_battery == 1234
    assert b.current_consumed == 321 and b.battery_remaining == 88
    assert wire.battery_fields(16.2, 11.7, 0.5) == (16200, 1170, 50)
    assert wire.battery_fields(math.nan, -5.0, 2.0) == (65535, -1, 100)  # NaN: "unknown" (max); clamped
    assert wire.rc_sticks((1500, 1500, 1000, 1500)) == (0.0, 0.0, 0.0, 0.0)
    assert wire.rc_sticks((2000, 1000, 2000, 1000)) == (1.0, 1.0, 1.0, -1.0)  # RC2 low: stick forward
    assert wire.manual_control_sticks(1000, -1000, -200, 500) == (-1.0, 1.0, 0.0, 0.5)
