"""The telemetry-rate filter (estimator/telemetry_kf.py) against independent truth: its own model
sampled (chi-square consistency over Monte Carlo runs), the Euler kinematics between attitude
samples, and bad input dropped and counted."""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.telemetry_kf import AttitudeSample, TelemetryKf
from quadmodel.geodesy import LocalFrame
from quadmodel.samples import GnssSample

ORIGIN = (47.397742, 8.545594, 488.0)
FRAME = LocalFrame(*ORIGIN)
SIGMA_A, SIGMA_P, SIGMA_V, SIGMA_VD0 = 1.0, 1.5, 0.5, 5.0  # the test's noises; SIGMA_VD0 the filter's prior


def fix(t_us, p_ned, v_ned, rng):
    """A GNSS fix of truth p_ned, v_ned (horizontal velocity only, as GPS_RAW_INT), with the filter's noises."""
    n, e, d = np.asarray(p_ned) + rng.normal(0.0, [SIGMA_P, SIGMA_P, 3.0])
    lat, lon, alt = FRAME.to_geodetic(n, e, d)
    vn, ve = np.asarray(v_ned[:2]) + rng.normal(0.0, SIGMA_V, 2)
    return GnssSample(t_us, lat, lon, alt, (vn, ve, math.nan), 3, 12, math.nan, math.nan, math.nan, 1.0, 1.5)


def test_nees_of_its_own_model_sampled_is_chi_square():
    """Truth drawn from the filter's model (white acceleration of SIGMA_A, exact discrete constant
    velocity), fixes at 1 Hz with the noises the filter is told: the position NEES averaged over
    runs must lie in the chi-square bounds of that average at every checked time."""
    runs, steps, dt = 60, 40, 1.0
    q = SIGMA_A ** 2 * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    L = np.linalg.cholesky(q)
    rng = np.random.default_rng(7)
    nees = np.zeros((runs, steps))
    for run in range(runs):
        f = TelemetryKf(origin=ORIGIN, accel_input=False, noise={
            "accel_noise_m_s2": SIGMA_A, "gnss_hpos_noise_m": SIGMA_P, "gnss_vpos_noise_m": 3.0,
            "gnss_vel_noise_m_s": SIGMA_V, "rate_noise_rad_s": 1e-3})
        p = rng.normal(0.0, 10.0, 3)
        v = np.array([*rng.normal(0.0, 3.0, 2), rng.normal(0.0, SIGMA_VD0)])
        for k in range(steps):
            t_us = 1_000_000 + int(k * dt * 1e6)
            if k:
                for axis in range(3):
                    dp, dv = L @ rng.normal(size=2)
                    p[axis] += v[axis] * dt + dp
                    v[axis] += dv
            assert f.on_attitude(AttitudeSample(t_us - 1, (0.0, 0.0, 0.5), (0.0, 0.0, 0.0)))
            assert f.on_gnss(fix(t_us, p, v, rng))
            est = f.estimate()
            e = np.asarray(est.position_ned) - p
            nees[run, k] = e @ np.linalg.solve(np.asarray(est.position_cov), e)
    for k in (5, 20, steps - 1):
        lo, hi = chi2.ppf(0.005, 3 * runs) / runs, chi2.ppf(0.995, 3 * runs) / runs
        assert lo <= nees[:, k].mean() <= hi, (k, nees[:, k].mean(), lo, hi)


def test_attitude_between_samples_follows_the_euler_kinematics():
    """Level, turning at r: yaw advances by r t between samples; pitched, rolling at p: roll
    advances by p (the body rate is the Euler rate about x)."""
    f = TelemetryKf(origin=ORIGIN)
    r = 0.3
    assert f.on_attitude(AttitudeSample(1_000_000, (0.0, 0.0, 0.1), (0.0, 0.0, r)))
    f._predict_to(3_000_000)
    assert f.x[8] == pytest.approx(0.1 + 2.0 * r, abs=1e-12)
    f = TelemetryKf(origin=ORIGIN)
    assert f.on_attitude(AttitudeSample(1_000_000, (0.0, 0.2, 0.0), (0.1, 0.0, 0.0)))
    f._predict_to(1_500_000)
    assert f.x[6] == pytest.approx(0.05, abs=1e-12) and f.x[7] == pytest.approx(0.2, abs=1e-12)
    # banked and pitched, all three rates: one small step against the Euler-rate map written out
    # independently, W(phi, theta) [p q r] (SEED.md erratum 1), rows by hand
    phi, theta, psi, p, q, r = 0.4, -0.3, 1.0, 0.05, -0.08, 0.11
    f = TelemetryKf(origin=ORIGIN)
    assert f.on_attitude(AttitudeSample(1_000_000, (phi, theta, psi), (p, q, r)))
    f._predict_to(1_001_000)
    W = np.array([[1.0, math.sin(phi) * math.tan(theta), math.cos(phi) * math.tan(theta)],
                  [0.0, math.cos(phi), -math.sin(phi)],
                  [0.0, math.sin(phi) / math.cos(theta), math.cos(phi) / math.cos(theta)]])
    assert np.allclose(f.x[6:9], np.array([phi, theta, psi]) + 1e-3 * W @ [p, q, r], atol=1e-12)


def test_bad_samples_are_dropped_and_counted():
    f = TelemetryKf(origin=ORIGIN)
    rng = np.random.default_rng(1)
    assert f.on_attitude(AttitudeSample(1_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert not f.on_attitude(AttitudeSample(2_000_000, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert not f.on_attitude(AttitudeSample(2_000_000, (0.0, 2.0, 0.0), (0.0, 0.0, 0.0)))  # pitch beyond 90 deg
    assert not f.on_attitude(AttitudeSample(500_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert not f.on_attitude("not a sample")
    assert f.on_gnss(fix(2_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng))
    assert not f.on_gnss(fix(3_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), rng)._replace(fix_type=1))
    s = f.estimate().sensors
    assert s["attitude"].received == 5 and s["attitude"].dropped == 4
    assert s["gnss"].dropped == 1 and s["gnss"].last_drop_reason == "no_fix"
    assert np.all(np.isfinite(f.estimate().values))
    with pytest.raises(ValueError, match="noise: unknown name"):
        TelemetryKf(noise={"gps": 1.0})
    with pytest.raises(ValueError, match="accel_noise_m_s2 must be a finite number > 0, got nan"):
        TelemetryKf(noise={"accel_noise_m_s2": math.nan})
