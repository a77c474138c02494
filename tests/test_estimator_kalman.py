"""The shared measurement update: batch vs sequential, Joseph form, gain, selection rows."""
import numpy as np
import pytest

from estimator import kalman
from estimator.ins_ekf import InsEkf
from estimator.seed_ekf import SeedEkf
from estimator.seed_ekf import SEED_MEAS_NOISE, seed_measurement


def random_covariance(rng, n, scales):
    A = rng.normal(size=(n, n))
    C = A @ A.T / n + 0.1 * np.eye(n)
    s = np.asarray(scales)
    return C * np.outer(s, s)


def rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("seed", range(5))
def test_seed_nine_measurements_batch_and_sequential_agree_to_1e_12(seed):
    """Given the report's 9-component measurement with diagonal noise (eq. 11, 13), when fused as one
    batch and as nine scalar updates about the same linearisation, then the states and the
    covariances agree to 1e-12."""
    rng = np.random.default_rng(seed)
    P = random_covariance(rng, 12, [0.1] * 3 + [0.3] * 3 + [1.0] * 3 + [5.0] * 3)
    mu = np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.uniform(-3, 3, 3), [3.0, -4.0, -10.0]])
    h, H = seed_measurement(mu)
    z = h + rng.normal(size=9) * np.sqrt(SEED_MEAS_NOISE)
    dx_b, P_b, _ = kalman.kalman_update(P, H, z - h, SEED_MEAS_NOISE)
    dx_s, P_s = kalman.sequential_update(P, H, z - h, SEED_MEAS_NOISE)
    assert rel(dx_s, dx_b) < 1e-12, f"dx: relative difference {rel(dx_s, dx_b):.2e}"
    assert rel(P_s, P_b) < 1e-12, f"P: relative difference {rel(P_s, P_b):.2e}"


@pytest.mark.parametrize("seed", range(3))
def test_ins_gnss_six_components_batch_and_sequential_agree(seed):
    rng = np.random.default_rng(10 + seed)
    P = random_covariance(rng, 16, [1e-2] * 3 + [0.5] * 3 + [3.0] * 3 + [1e-3] * 3 + [0.1] * 3 + [0.3])
    H = slice(3, 9)
    var = [0.01] * 3 + [4.0, 4.0, 9.0]
    nu = rng.normal(size=6)
    dx_b, P_b, _ = kalman.kalman_update(P, H, nu, var)
    dx_s, P_s = kalman.sequential_update(P, H, nu, var)
    assert rel(dx_s, dx_b) < 1e-12 and rel(P_s, P_b) < 1e-12


def test_selection_slice_and_its_matrix_give_the_same_update():
    rng = np.random.default_rng(3)
    P = random_covariance(rng, 12, [1.0] * 12)
    nu, var = rng.normal(size=6), rng.uniform(0.1, 1.0, 6)
    dx1, P1, S1 = kalman.kalman_update(P, slice(0, 6), nu, var)
    dx2, P2, S2 = kalman.kalman_update(P, kalman.as_matrix(slice(0, 6), 12), nu, var)
    assert rel(dx1, dx2) < 1e-14 and rel(P1, P2) < 1e-14 and rel(S1, S2) < 1e-14


@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_gain_equals_numpy_solve(m):
    rng = np.random.default_rng(m)
    P = random_covariance(rng, 16, [1.0] * 16)
    H = rng.normal(size=(m, 16))
    HP, S = kalman.innovation_covariance(P, H, rng.uniform(0.1, 1.0, m))
    K = kalman.gain(HP, S)
    assert rel(K, P @ H.T @ np.linalg.inv(S)) < 1e-12


def test_gain_refuses_a_non_positive_definite_innovation_covariance():
    HP = np.ones((2, 4))
    with pytest.raises(np.linalg.LinAlgError):
        kalman.gain(HP, np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(np.linalg.LinAlgError):
        kalman.gain(HP[:1], np.array([[0.0]]))


def test_joseph_equals_the_short_form_for_the_optimal_gain():
    rng = np.random.default_rng(4)
    P = random_covariance(rng, 12, [1.0] * 12)
    H = rng.normal(size=(3, 12))
    var = np.array([0.5, 1.0, 2.0])
    HP, S = kalman.innovation_covariance(P, H, var)
    K = kalman.gain(HP, S)
    short = (np.eye(12) - K @ H) @ P
    assert rel(kalman.joseph_covariance(P, K, H, var), short) < 1e-12


def test_joseph_stays_symmetric_positive_definite_for_a_wrong_gain_where_the_short_form_does_not():
    """A precise measurement on a large prior with a gain 10 % off (as a gated subset or rounding
    can produce): the short form loses symmetry and positive definiteness, Joseph keeps both."""
    P = np.diag([1e4, 1e4, 1.0])
    P[0, 1] = P[1, 0] = 0.999e4
    H = np.array([[1.0, 0.0, 0.0]])
    var = np.array([1e-6])
    HP, S = kalman.innovation_covariance(P, H, var)
    K = 1.1 * kalman.gain(HP, S)
    short = (np.eye(3) - K @ H) @ P
    joseph = kalman.joseph_covariance(P, K, H, var)
    assert np.linalg.eigvalsh(0.5 * (short + short.T)).min() < 0.0
    assert np.array_equal(joseph, joseph.T)
    assert np.linalg.eigvalsh(joseph).min() > 0.0


def test_nis_of_a_consistent_update_is_chi_square():
    rng = np.random.default_rng(5)
    P = random_covariance(rng, 6, [1.0] * 6)
    H = rng.normal(size=(2, 6))
    var = np.array([0.3, 0.7])
    _, S = kalman.innovation_covariance(P, H, var)
    L = np.linalg.cholesky(S)
    values = [kalman.nis(L @ rng.normal(size=2), S) for _ in range(4000)]
    assert abs(np.mean(values) - 2.0) < 0.15



def test_a_scalar_noise_is_every_components_and_a_wrong_length_is_refused():
    """The compiled kernels read exactly m variances, unchecked: the Python face broadcasts a
    number, as numpy did, and refuses a vector of another length instead of reading past it."""
    P, H = np.eye(4), np.eye(4)[:2]
    _, S = kalman.innovation_covariance(P, H, 0.5)
    assert np.array_equal(S, 1.5 * np.eye(2))
    with pytest.raises(ValueError, match="meas_var"):
        kalman.innovation_covariance(P, H, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="H must be"):
        kalman.innovation_covariance(P, np.ones((2, 3)), 1.0)
    HP, S = kalman.innovation_covariance(P, H, 1.0)
    K = kalman.gain(HP, S)
    with pytest.raises(ValueError, match="meas_var"):
        kalman.joseph_covariance(P, K, H, [1.0, 2.0, 3.0], HP)


def _hover_samples(seconds: float, glitch_s: tuple, seed: int = 3, mag_glitch_s: tuple = (0.0, 0.0),
                   gyro_glitch_s: tuple = (0.0, 0.0)):
    """Samples of a vehicle hovering at 10 m (IMU 100 Hz, baro and GNSS 10 Hz, noise of the
    simulator's order), with GNSS 40 m off to the north during glitch_s = (start, end), and the
    magnetometer reading a field 1.5 times the earth's and turned 90 degrees during mag_glitch_s,
    and the gyro reading 1 rad/s more about x during gyro_glitch_s."""
    import math
    from quadmodel import atmosphere
    from quadmodel.geodesy import LocalFrame
    from quadmodel.params import SEED_WORLD
    from quadmodel.samples import BaroSample, GnssSample, ImuSample
    rng = np.random.default_rng(seed)
    frame, g, mag = LocalFrame.seed(), SEED_WORLD.gravity_m_s2, np.array(SEED_WORLD.mag_ned_t)
    turned = 1.5 * np.array([-mag[1], mag[0], mag[2]])  # the field 1.5 times as strong, turned 90 deg about down
    out = []
    for k in range(int(seconds * 100)):
        t_us = k * 10_000
        spike = 1.0 if gyro_glitch_s[0] <= t_us / 1e6 < gyro_glitch_s[1] else 0.0
        imu = ImuSample(t_us, tuple((math.radians(0.14) * rng.standard_normal(3) + [spike, 0.0, 0.0]).tolist()),
                        tuple((np.array([0.0, 0.0, -g]) + 0.015 * rng.standard_normal(3)).tolist()),
                        tuple(((turned if mag_glitch_s[0] <= t_us / 1e6 < mag_glitch_s[1] else mag)
                               + 0.3e-6 * rng.standard_normal(3)).tolist()), 298.15)
        baro = gnss = None
        if k % 10 == 0:
            baro = BaroSample(t_us, atmosphere.pressure_pa(-10.0) + 6.0 * rng.standard_normal(), 288.0)
            north = 40.0 if glitch_s[0] <= t_us / 1e6 < glitch_s[1] else 0.0
            lat, lon, alt = frame.to_geodetic(north + 2.0 * rng.standard_normal(), 2.0 * rng.standard_normal(),
                                              -10.0 + 3.0 * rng.standard_normal())
            gnss = GnssSample(t_us, lat, lon, alt, tuple((0.1 * rng.standard_normal(3)).tolist()), 3, 12,
                              2.0, 3.0, 0.1, 1.0, 1.5)
        out.append((imu, baro, gnss))
    return out


def _flown(f, samples, control: bool = False) -> tuple:
    """f fed samples (and, with control, a varying commanded thrust at every IMU sample): its
    estimate's values, P, numerical errors, each channel's counts and last record, its state."""
    for k, (imu, baro, gnss) in enumerate(samples):
        if control:
            f.on_control(imu.time_us, (9.8 + 0.1 * (k % 7), 0.0, 0.0, 0.0))
        f.on_imu(imu)
        if baro is not None:
            f.on_baro(baro)
        if gnss is not None:
            f.on_gnss(gnss)
    channels = {n: (c.fused_count, c.rejected_count, c.reset_count, c.last) for n, c in f.channels.items()}
    state = list(f.mu) if isinstance(f, SeedEkf) else f.nominal
    return f.estimate_values(), f.P.copy(), f.numerical_errors, channels, state


@pytest.mark.parametrize("name", ["ins", "seed"])
def test_the_compiled_gated_update_is_the_python_update_bit_for_bit(name, monkeypatch):
    """Given a filter fed a hover with a 40 m GNSS glitch long enough to be rejected and then
    reset, when the updates that pass their gates go through the one compiled call
    (kernels.gated_update) and when every update takes the Python path, then the states, the
    covariances and every channel's counts and last records are the same to the bit."""
    import estimator
    from estimator import kernels

    samples = _hover_samples(40.0, (20.0, 27.0))

    def fly():
        return _flown(estimator.make(name, baro_calibration=False), samples)[:4]

    gated = kernels.gated_update
    statuses = []
    for cls in (InsEkf, SeedEkf):  # their compiled IMU steps have their own test, below: every update through _fuse
        monkeypatch.setattr(cls, "compiled_imu_step", False)

    def counted(*args):
        P, status = gated(*args)
        statuses.append(status)
        return P, status

    with monkeypatch.context() as m:
        m.setattr(kernels, "gated_update", counted)
        compiled = fly()
    with monkeypatch.context() as m:
        m.setattr(kernels, "gated_update", lambda P, *args: (P, kernels.GATED))
        python = fly()
    assert statuses.count(kernels.OK) > 3000 and statuses.count(kernels.GATED) > 10, statuses.count(kernels.OK)
    assert compiled[0] == python[0]
    assert np.array_equal(compiled[1], python[1])
    assert compiled[2:] == python[2:]
    counts = {n: c[:3] for n, c in compiled[3].items()}
    assert sum(c[0] for c in counts.values()) > 3000, counts  # the compiled call did fuse ...
    assert any(c[1] > 0 for c in counts.values()) and any(c[2] > 0 for c in counts.values()), counts  # ... and the Python rejected and reset
    P = np.eye(3)
    assert gated(P, np.eye(3), np.array([0.1, 0.0, 0.0]), np.ones(3), np.array([9.0, 9.0, 9.0]),
                 np.empty(3), np.empty(3), np.empty(3))[1] == kernels.OK
    assert gated(P, np.eye(3), np.array([10.0, 0.0, 0.0]), np.ones(3), np.array([9.0, 9.0, 9.0]),
                 np.empty(3), np.empty(3), np.empty(3))[1] == kernels.GATED  # NIS 50 > 9
    assert gated(np.zeros((3, 3)), np.eye(3), np.array([0.1, 0.0, 0.0]), np.zeros(3), np.array([9.0, 9.0, 9.0]),
                 np.empty(3), np.empty(3), np.empty(3))[1] == kernels.GATED  # s = 0: the Python's ZeroDivisionError
    assert gated(-2.0 * P, np.eye(3), np.array([0.1, 0.0, 0.0]), np.ones(3), np.array([9.0, 9.0, 9.0]),
                 np.empty(3), np.empty(3), np.empty(3))[1] == kernels.NOT_POSITIVE_DEFINITE  # s = -1: NIS < 0 passes
    assert gated(P, np.eye(3), np.array([np.nan, 0.0, 0.0]), np.ones(3), np.array([9.0, 9.0, 9.0]),
                 np.empty(3), np.empty(3), np.empty(3))[1] == kernels.GATED  # NaN


@pytest.mark.parametrize("name", ["ins", "seed"])
def test_the_compiled_imu_step_is_the_python_path_bit_for_bit(name, monkeypatch):
    """Given a filter fed a hover with a magnetometer fault (a field 1.5 times the earth's, turned
    90 degrees, for 3 s: the ins filter rejects it, then resets after the channel's 2 s), a gyro
    spike (the seed's rates channel rejects it, then resets), a GNSS glitch, two-step intervals, a
    gap and an uneven clock, when each IMU sample goes
    through the one compiled call (`imu_step` of ins_ekf and seed_ekf, `compiled_imu_step`) and
    when it takes the Python path (predict, the models, _fuse), then the states, the covariances
    and every channel's counts and last records are the same to the bit."""
    import estimator
    from estimator import ins_ekf, kernels, seed_ekf

    samples = _hover_samples(40.0, (20.0, 27.0), mag_glitch_s=(10.0, 13.0), gyro_glitch_s=(30.0, 30.3))
    # Where the compiled step hands over to the Python and back: an interval of two prediction
    # steps (30 ms: max_imu_step_s is 20 ms), a gap (70 ms: the ins filter's IMU_GAP_S is 50 ms),
    # and a clock 3 us late on every seventh sample (another dt, another Q of a step).
    drop = {1500, 1501} | set(range(2500, 2506))
    samples = [(imu._replace(time_us=imu.time_us + 3) if k % 7 == 0 else imu, baro, gnss)
               for k, (imu, baro, gnss) in enumerate(samples) if k not in drop]
    module, cls = (ins_ekf, InsEkf) if name == "ins" else (seed_ekf, SeedEkf)

    def fly():
        return _flown(estimator.make(name, baro_calibration=False), samples, control=name == "seed")

    step, statuses = module.imu_step, []

    def counted(*args):
        out = step(*args)
        statuses.append(out[3])
        return out

    with monkeypatch.context() as m:
        m.setattr(module, "imu_step", counted)
        compiled = fly()
    with monkeypatch.context() as m:
        m.setattr(cls, "compiled_imu_step", False)
        python = fly()
    assert statuses.count(kernels.OK) > 2000 and statuses.count(kernels.GATED) > 5, statuses.count(kernels.GATED)
    assert compiled[0] == python[0]
    assert np.array_equal(compiled[1], python[1])
    assert compiled[2:] == python[2:]
    channel = compiled[3]["mag" if name == "ins" else "rates"]
    assert channel[0] > 2000 and channel[1] > 5 and channel[2] >= 1, channel


@pytest.mark.parametrize("cls", [InsEkf, SeedEkf])
def test_a_subclass_that_overrides_predict_gets_the_python_path(cls):
    """Given a subclass of a filter whose predict counts its calls, when it is fed a second of
    samples, then every sample after the first goes through its predict (the compiled IMU step,
    which does not call it, is not taken)."""
    calls = []

    class Counting(cls):
        def predict(self, *args):
            calls.append(args[0])
            return super().predict(*args)

    f = Counting(baro_calibration=False)
    for imu, _, _ in _hover_samples(1.0, (0.0, 0.0)):
        f.on_imu(imu)
    assert len(calls) == 99 and all(abs(dt - 0.01) < 1e-12 for dt in calls)
