"""`FallbackEstimator`: the attitude and vertical channel the vehicle has left when the estimator
process goes silent.

The vehicle gets the raw IMU (HIGHRES_IMU, 100 Hz, as `quadmodel.samples.ImuSample`) and the
barometer (`BaroSample`, 10 Hz) straight from the simulator, and the main estimate from the
estimator process. It feeds every sensor sample to this filter all the time, and while the main
estimate is good it calls `seed_from(...)` with it (10 Hz is enough). When the estimator goes
silent the vehicle stops seeding and reads `state()`: the filter has been running all along, so
there is no start-up transient at the hand-over, only the slow growth of its own errors.

    fb = FallbackEstimator()
    fb.on_imu(imu)                    # 100 Hz, first in a tick
    fb.on_baro(baro)                  # 10 Hz
    fb.seed_from(est_time_us, euler_rad, omega_body_rad_s, z_ned_m, vz_ned_m_s)   # while healthy
    x = fb.state()                    # [phi theta psi p q r u v w X Y Z], see `state`
    fb.vz_ned, fb.z_ned               # m/s and m, NED (down positive)

Every `on_*` and `seed_from` returns True if the input was used, False if it was ignored; nothing
is raised for bad data (NaN, inf, out of range, out of order), which is counted in `counts()`.

How it works (a complementary attitude filter, a 2-state Kalman height, seeding, the
barometer's offset) and its assumptions and limits, which matter before trusting it for longer
than a landing: docs/fallback.md.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import numbers

import numpy as np

from quadmodel import atmosphere
from quadmodel.params import SEED_WORLD, World
from quadmodel.rotation import euler_to_quat, quat_to_euler

from . import kernels
from .kernels import SAMPLE_GAP, SAMPLE_NO_FIELD, SAMPLE_USED, fallback_imu_sample, fallback_imu_step
from .settings import Option

# Plausibility limits of raw inputs, the same figures as estimator/base.py (beyond them a sample
# is a fault, not a measurement).
GYRO_LIMIT_RAD_S = 35.0  # 2000 deg/s
ACCEL_LIMIT_M_S2 = 160.0  # 16 g
PRESSURE_RANGE_PA = (30_000.0, 120_000.0)  # DPS310: 300-1200 hPa
CLOCK_RESET_US = 1_000_000  # an IMU clock this far back is a new clock, not a late sample
SEED_BARO_WINDOW_US = 500_000  # baro samples this close to a seed teach the baro offset
BARO_MAX_AGE_US = 500_000  # baro samples this far behind the latest IMU sample are stale
GYRO_HISTORY = 20  # IMU samples kept for late seeds (0.2 s at 100 Hz, as seed_max_age_s)
BIAS_ERR_CLIP_RAD = 0.02  # per axis: the most attitude error the gyro bias integral sees
MAX_TILT_COS = 0.1  # state(): |cos(phi) cos(theta)| floor for w = vz / (cos phi cos theta)


PARAMETERS: tuple[Option, ...] = (
    Option("accel_gain_1_s", 0.1, 0.0, 10.0, "1/s", "tilt correction towards the specific force (1/crossover time)"),
    Option("accel_norm_tolerance", 0.1, 0.001, 1.0, "1", "| |f| - g | / g at which the tilt correction has faded to zero"),
    Option("mag_gain_1_s", 0.05, 0.0, 10.0, "1/s", "heading correction towards the magnetometer"),
    Option("gyro_bias_gain_1_s2", 0.0, 0.0, 1.0, "1/s^2", "integral gain of the gyro bias from the attitude errors (0: off)"),
    Option("gyro_bias_limit_rad_s", 0.1, 0.0, 1.0, "rad/s", "largest gyro bias estimate, per axis"),
    Option("gyro_bias_learn_s", 10.0, 0.1, 1000.0, "s", "time constant of the bias learned from seeds"),
    Option("accel_noise_m_s2_rthz", 0.05, 1e-4, 10.0, "m/s^2/sqrt(Hz)", "vertical acceleration process noise"),
    Option("baro_noise_m", 0.5, 0.01, 100.0, "m", "barometric height noise, 1 sigma per sample"),
    Option("baro_gate", 5.0, 1.0, 100.0, "sigma", "baro innovations beyond this are rejected"),
    Option("baro_reset_after_s", 2.0, 0.1, 60.0, "s", "continuous rejection this long: z is reset to the baro"),
    Option("baro_offset_learn_s", 5.0, 0.1, 1000.0, "s", "time constant of the baro offset learned at seeding"),
    Option("seed_max_age_s", 0.2, 0.0, 5.0, "s", "seeds older than this behind the latest IMU sample are ignored"),
    Option("imu_gap_s", 0.1, 0.02, 10.0, "s", "IMU intervals longer than this are gaps, not integrated"),
    Option("seed_z_std_m", 0.3, 0.001, 100.0, "m", "height uncertainty given to a seed that brings none"),
    Option("seed_vz_std_m_s", 0.1, 0.001, 100.0, "m/s", "vertical velocity uncertainty given to a seed that brings none"),
)
_PARAM_BY_NAME = {p.name: p for p in PARAMETERS}


def _finite3(v) -> bool:
    # a float first: the ABC's isinstance costs a microsecond a component in a 10 Hz tick
    return len(v) == 3 and all((type(c) is float or isinstance(c, numbers.Real)) and math.isfinite(c) for c in v)


class _Kept:
    """An attribute of the filter kept in its `state_array` (n floats from index i), where the
    compiled IMU step (`autopilot.kernels.fallback_imu_step`) reads and writes it: a float, or a
    tuple of n floats."""

    def __init__(self, i: int, n: int = 1) -> None:
        self.i, self.n = i, n

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        if self.n == 1:
            return obj.state_array.item(self.i)
        return tuple(obj.state_array[self.i:self.i + self.n].tolist())

    def __set__(self, obj, value) -> None:
        if self.n == 1:
            obj.state_array[self.i] = value
        else:
            obj.state_array[self.i:self.i + self.n] = value


class FallbackEstimator:
    """Attitude, body rates, z_ned and vz_ned from raw IMU and baro, seeded by the main estimate.

    Options: the names of `PARAMETERS` as keyword arguments (SI units, see the table); a value
    outside its range raises ValueError naming it and the range. `world` gives g, the earth's
    magnetic field and the barometric constants.
    """

    # the state the IMU step moves, kept in `state_array` (`_Kept`)
    q = _Kept(kernels.Q, 4)  # scalar first, body -> NED
    _bias = _Kept(kernels.BIAS, 3)  # gyro bias, body, rad/s
    _accel_bias = _Kept(kernels.ACCEL_BIAS, 3)  # body, m/s^2 (seeded only)
    z_ned_m = _Kept(kernels.Z)
    vz_ned_m_s = _Kept(kernels.VZ)
    _p11, _p12, _p22 = _Kept(kernels.P11), _Kept(kernels.P12), _Kept(kernels.P22)  # covariance of (z, vz): m^2, m^2/s, m^2/s^2
    _omega = _Kept(kernels.OMEGA, 3)  # latest rates (gyro - bias, or the seed's)
    _a_d = _Kept(kernels.A_D)  # latest vertical acceleration NED (m/s^2), for moving a seed forward
    accel_weight = _Kept(kernels.ACCEL_WEIGHT)  # the tilt correction's weight at the last sample, 0..1

    def __init__(self, world: World = SEED_WORLD, **options) -> None:
        for name in options:
            if name not in _PARAM_BY_NAME:
                raise ValueError(f"unknown FallbackEstimator option {name!r}; expected one of {sorted(_PARAM_BY_NAME)}")
        values = {p.name: p.check("FallbackEstimator", options.get(p.name, p.default)) for p in PARAMETERS}
        self.options = values
        self.world = world
        self._g = float(world.gravity_m_s2)
        self._mag_ned = tuple(float(m) for m in world.mag_ned_t)
        mn, me, md = self._mag_ned
        self._decl = math.atan2(me, mn)
        m2 = mn * mn + me * me + md * md
        self._mag_sq_range = (0.25 * m2, 2.25 * m2)  # |m| within 0.5..1.5 of the reference
        self._ka = values["accel_gain_1_s"]
        self._a_tol = values["accel_norm_tolerance"] * self._g
        self._km = values["mag_gain_1_s"]
        self._ki = values["gyro_bias_gain_1_s2"]
        self._b_lim = values["gyro_bias_limit_rad_s"]
        self._q_acc = values["accel_noise_m_s2_rthz"] ** 2  # PSD of the white vertical acceleration
        self._r_baro = values["baro_noise_m"] ** 2
        self._gate_sq = values["baro_gate"] ** 2
        self._baro_reset_us = int(values["baro_reset_after_s"] * 1e6)
        self._seed_age_us = int(values["seed_max_age_s"] * 1e6)
        self._gap_us = int(values["imu_gap_s"] * 1e6)
        self._baro_world = world
        # the compiled IMU step's constants (`autopilot.kernels`' order)
        self._o = np.array((self._g, self._q_acc, self._a_tol, self._ka, self._km, self._decl, self._ki, self._b_lim,
                            BIAS_ERR_CLIP_RAD, GYRO_LIMIT_RAD_S, ACCEL_LIMIT_M_S2, *self._mag_sq_range))
        assert self._o.shape == (kernels.OPTIONS_SIZE,)
        # state
        # the attributes of `_Kept` above, in `autopilot.kernels`' order (read them there, not here)
        self.state_array = np.zeros(kernels.STATE_SIZE)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self._bias = (0.0, 0.0, 0.0)
        self._accel_bias = (0.0, 0.0, 0.0)
        self._gyro = (0.0, 0.0, 0.0)  # latest raw gyro
        # (time_us, raw gyro) of the last samples: an estimate that arrives a few ticks late still
        # finds the gyro sample it answers (to learn the bias)
        self._gyro_hist = collections.deque(maxlen=GYRO_HISTORY)
        self._omega = (math.nan, math.nan, math.nan)
        self._a_d = 0.0
        self.accel_weight = 0.0
        self.z_ned_m = math.nan
        self.vz_ned_m_s = math.nan
        self._p11 = self._p12 = self._p22 = 0.0
        self.attitude_initialised = False
        self.vertical_initialised = False
        self._imu_t_us: int | None = None  # time of the latest accepted IMU sample
        self._state_t_us: int | None = None  # time the attitude/vertical state refers to
        self._baro_t_us: int | None = None
        self._seed_t_us: int | None = None
        self._baro_rejecting_since_us: int | None = None
        self.baro_offset_m = 0.0  # z_baro = z + baro_offset
        self._offset_given = False
        self._offset_samples = 0
        self._seed_ne = None
        # last baro fusion, for inspection: innovation (observation - prediction, m), its variance, ratio
        self.baro_innovation_m = math.nan
        self.baro_innovation_var_m2 = math.nan
        self.baro_test_ratio = math.nan
        # counters
        self.imu_used = self.imu_rejected = self.imu_out_of_order = self.imu_gaps = self.clock_resets = 0
        self.mag_rejected = 0
        self.baro_used = self.baro_rejected = self.baro_gated = self.baro_resets = 0
        self.seeds_used = self.seeds_rejected = 0

    # --- inputs -----------------------------------------------------------------------------
    def on_imu(self, sample) -> bool:
        """Advance to an `ImuSample` (gyro rad/s, specific force m/s^2, mag T, body FRD)."""
        last, t0 = self._imu_t_us, self._state_t_us
        if last is not None and t0 is not None and self.attitude_initialised:
            # the common sample (an int time in order after the state's, float fields): its checks
            # and step in one compiled call (`kernels.fallback_imu_sample`); any other goes the way
            # below, which the tests hold this to
            code = -1
            try:
                t_us = sample[0]
                gx, gy, gz = sample[1]
                ax, ay, az = sample[2]
                mx, my, mz = sample[3]
                if type(t_us) is int and t_us > last and t_us > t0:
                    code = fallback_imu_sample(self.state_array, self._o, t_us - t0, self._gap_us,
                                               self.vertical_initialised, gx, gy, gz, ax, ay, az, mx, my, mz)
            except (TypeError, ValueError, OverflowError, IndexError, KeyError):  # fields of other types or sizes
                code = -1  # nothing changed: the call refuses such arguments before it runs
            if code > 0:
                if code != SAMPLE_USED:  # flagged: the field refused, or a gap coasted
                    if code & SAMPLE_NO_FIELD:
                        self.mag_rejected += 1
                    if code & SAMPLE_GAP:
                        self.imu_gaps += 1
                self._imu_t_us = self._state_t_us = t_us
                self._gyro = g = (gx, gy, gz)
                self._gyro_hist.append((t_us, g))
                self.imu_used += 1
                return True
            if code == 0:
                self.imu_rejected += 1
                return False
        try:
            t_us = sample[0]
            gx, gy, gz = sample[1]
            ax, ay, az = sample[2]
            mag = sample[3]
            last = self._imu_t_us
            in_order = t_us == int(t_us) and (last is None or t_us > last)  # int() refuses NaN and inf
        except (TypeError, ValueError, OverflowError, IndexError):
            self.imu_rejected += 1
            return False
        lim, alim = GYRO_LIMIT_RAD_S, ACCEL_LIMIT_M_S2
        # comparisons are False for NaN: this one test refuses NaN, inf and out-of-range values
        if not (-lim < gx < lim and -lim < gy < lim and -lim < gz < lim
                and -alim < ax < alim and -alim < ay < alim and -alim < az < alim):
            self.imu_rejected += 1
            return False
        if not in_order:
            if t_us == int(t_us) and t_us < last - CLOCK_RESET_US:
                self.clock_resets += 1  # a new clock (restarted simulator): carry on from here
                self._state_t_us = self._baro_t_us = self._seed_t_us = self._baro_rejecting_since_us = None
            else:
                self.imu_out_of_order += 1
                return False
        mx = my = mz = None
        try:
            mx, my, mz = mag
            m2 = mx * mx + my * my + mz * mz
            if not (self._mag_sq_range[0] < m2 < self._mag_sq_range[1]):  # NaN fails too
                mx = None
        except (TypeError, ValueError):
            mx = None
        if mx is None:
            self.mag_rejected += 1  # the sample is used without its field
        self._imu_t_us = t_us
        self._gyro = g = (gx, gy, gz)
        self._gyro_hist.append((t_us, g))
        self.imu_used += 1
        t0 = self._state_t_us
        self._state_t_us = t_us if t0 is None or t_us > t0 else t0
        if not self.attitude_initialised:
            self._align(ax, ay, az, mx, my, mz)
            b = self._bias
            self._omega = (gx - b[0], gy - b[1], gz - b[2])
            return True
        if t0 is None or t_us <= t0:
            # first sample of a new clock, or the state is already ahead (a seed newer than this sample)
            b = self._bias
            self._omega = (gx - b[0], gy - b[1], gz - b[2])
            return True
        dt_us = t_us - t0
        gap = dt_us > self._gap_us
        if gap:
            self.imu_gaps += 1  # the rotation over the gap is unknown: not integrated
        mag_ok = mx is not None
        fallback_imu_step(self.state_array, self._o, dt_us * 1e-6, gap, self.vertical_initialised, float(gx), float(gy),
                          float(gz), float(ax), float(ay), float(az), float(mx) if mag_ok else 0.0,
                          float(my) if mag_ok else 0.0, float(mz) if mag_ok else 0.0, mag_ok)
        return True

    def on_baro(self, sample) -> bool:
        """Fuse a `BaroSample` (pressure Pa) as barometric height."""
        try:
            t_us, p_pa = sample[0], sample[1]
            ok = (PRESSURE_RANGE_PA[0] < p_pa < PRESSURE_RANGE_PA[1] and t_us == int(t_us)
                  and (self._baro_t_us is None or t_us > self._baro_t_us))
        except (TypeError, ValueError, OverflowError, IndexError):
            ok = False
        if not ok or self._imu_t_us is None or t_us < self._imu_t_us - BARO_MAX_AGE_US:
            self.baro_rejected += 1  # bad, out of order, before any IMU sample, or stale
            return False
        prev_t = self._baro_t_us
        self._baro_t_us = t_us
        z_baro = atmosphere.z_ned_from_pressure(p_pa, self._baro_world)
        if not self.vertical_initialised:
            self.z_ned_m = z_baro - self.baro_offset_m
            self.vz_ned_m_s = 0.0
            self._p11, self._p12, self._p22 = self._r_baro, 0.0, 1.0
            self.vertical_initialised = True
            self.baro_used += 1
            return True
        z = self.z_ned_m
        seed_t = self._seed_t_us
        if not self._offset_given and seed_t is not None and abs(t_us - seed_t) <= SEED_BARO_WINDOW_US:
            # z was set by the main estimate less than 0.5 s ago: learn how its frame sits on the baro's
            o = z_baro - z
            # running mean over the first samples, then a low-pass of time constant baro_offset_learn_s
            n = self._offset_samples = self._offset_samples + 1
            dt_b = (t_us - prev_t) * 1e-6 if prev_t is not None else 0.0
            a = min(1.0, max(1.0 / n, dt_b / self.options["baro_offset_learn_s"]))
            self.baro_offset_m += a * (o - self.baro_offset_m)
        y = z_baro - self.baro_offset_m
        nu = y - z  # innovation = observation - prediction
        s = self._p11 + self._r_baro
        ratio = nu * nu / (self._gate_sq * s)
        self.baro_innovation_m, self.baro_innovation_var_m2, self.baro_test_ratio = nu, s, ratio
        if ratio > 1.0:
            self.baro_gated += 1
            since = self._baro_rejecting_since_us
            if since is None:
                self._baro_rejecting_since_us = t_us
            elif t_us - since >= self._baro_reset_us:
                # rejected for long: the height moved (or the reference did); accept the baro
                self.z_ned_m = y
                self._p11, self._p12 = self._r_baro, 0.0
                self._baro_rejecting_since_us = None
                self.baro_resets += 1
            return False
        self._baro_rejecting_since_us = None
        p11, p12, p22, r = self._p11, self._p12, self._p22, self._r_baro
        k1, k2 = p11 / s, p12 / s
        self.z_ned_m = z + k1 * nu
        self.vz_ned_m_s += k2 * nu
        # Joseph form (I - K H) P (I - K H)^T + K R K^T: stays positive definite whatever the
        # gain's rounding (the short form (I - K H) P does not), for three more products
        c = 1.0 - k1
        self._p11 = c * c * p11 + k1 * k1 * r
        self._p12 = c * (p12 - k2 * p11) + k1 * k2 * r
        self._p22 = p22 - 2.0 * k2 * p12 + k2 * k2 * p11 + k2 * k2 * r
        self.baro_used += 1
        return True

    def seed_from(self, time_us: int, euler_rad, omega_body_rad_s, z_ned_m: float, vz_ned_m_s: float, *,
                  gyro_bias_body_rad_s=None, accel_bias_body_m_s2=None, baro_offset_m: float | None = None,
                  baro_reference_pa: float | None = None, baro_reference_temperature_k: float | None = None,
                  position_ne_m=None, z_std_m: float | None = None, vz_std_m_s: float | None = None) -> bool:
        """Take the main estimator's estimate at `time_us` (the IMU sample time it answers).

        euler_rad: (phi, theta, psi) Z-Y-X, rad; omega_body_rad_s: bias-corrected body rates;
        z_ned_m, vz_ned_m_s: height and vertical velocity NED (down positive). Optional, when the
        main estimator has them: its gyro and accelerometer biases (body, rad/s, m/s^2), its baro
        offset (m, z_baro = z + offset) with the barometric reference it belongs to (Pa, K), its
        horizontal position (N, E m, kept for `last_seeded_position_ne_m` only) and its 1-sigma
        z and vz uncertainties. Returns False (and counts it) for non-finite values or a seed
        more than `seed_max_age_s` away from the latest IMU sample (stale, or another clock).
        Raises TypeError if z or vz is not a number (a whole vector passed: a caller's bug).
        """
        # floats first: the ABC's isinstance costs half a microsecond each (10 Hz)
        if not ((type(z_ned_m) is float or isinstance(z_ned_m, numbers.Real))
                and (type(vz_ned_m_s) is float or isinstance(vz_ned_m_s, numbers.Real))):
            # a caller's bug, not bad data: most likely the whole p_ned / v_ned vectors
            raise TypeError(f"seed_from takes z_ned_m and vz_ned_m_s as numbers (m, m/s, NED down), got "
                            f"{z_ned_m!r} and {vz_ned_m_s!r}; from an estimate pass p_ned[2], v_ned[2] "
                            f"(and position_ne_m=p_ned[:2] to keep the position)")
        try:
            ok = (_finite3(euler_rad) and _finite3(omega_body_rad_s) and math.isfinite(z_ned_m)
                  and math.isfinite(vz_ned_m_s) and time_us == int(time_us)
                  and (gyro_bias_body_rad_s is None or _finite3(gyro_bias_body_rad_s))
                  and (accel_bias_body_m_s2 is None or _finite3(accel_bias_body_m_s2))
                  and (baro_offset_m is None or math.isfinite(baro_offset_m))
                  and (baro_reference_pa is None or PRESSURE_RANGE_PA[0] < baro_reference_pa < PRESSURE_RANGE_PA[1])
                  and (baro_reference_temperature_k is None or 150.0 < baro_reference_temperature_k < 400.0)
                  and (position_ne_m is None or (len(position_ne_m) == 2 and all(math.isfinite(c) for c in position_ne_m)))
                  and (z_std_m is None or 0.0 < z_std_m < 1e4) and (vz_std_m_s is None or 0.0 < vz_std_m_s < 1e4))
        except (TypeError, ValueError, OverflowError):
            ok = False
        imu_t = self._imu_t_us
        if not ok or (imu_t is not None and not imu_t - self._seed_age_us <= time_us <= imu_t + self._seed_age_us):
            self.seeds_rejected += 1  # bad values, or a time far from the IMU's (stale, or another clock)
            return False
        prev_seed_t = self._seed_t_us
        q = euler_to_quat(*euler_rad)
        wx, wy, wz = omega_body_rad_s
        z, vz = float(z_ned_m), float(vz_ned_m_s)
        if gyro_bias_body_rad_s is not None:
            self._bias = [float(c) for c in gyro_bias_body_rad_s]
        elif prev_seed_t is not None and time_us > prev_seed_t:
            # the raw gyro of the sample the estimate answers, minus the main estimator's corrected
            # rates, is its bias: low-passed from the prior 0 with time constant gyro_bias_learn_s
            # (one sample carries the gyro's full noise, 0.0024 rad/s here: taken alone it would
            # tilt the estimate by noise / accel_gain, 1.4 deg)
            g = next((g for t, g in self._gyro_hist if t == time_us), None)
            if g is not None:
                a = min(1.0, (time_us - prev_seed_t) * 1e-6 / self.options["gyro_bias_learn_s"])
                b, lim = self._bias, self._b_lim
                self._bias = [min(lim, max(-lim, b[i] + a * (g[i] - omega_body_rad_s[i] - b[i]))) for i in range(3)]
        if accel_bias_body_m_s2 is not None:
            self._accel_bias = tuple(float(c) for c in accel_bias_body_m_s2)
        state_t = time_us
        if imu_t is not None and time_us < imu_t:
            # the estimate is a tick or two behind the IMU: move it forward with the latest sample
            dt = (imu_t - time_us) * 1e-6
            b = self._bias
            gx, gy, gz = self._gyro
            hx, hy, hz = 0.5 * dt * (gx - b[0]), 0.5 * dt * (gy - b[1]), 0.5 * dt * (gz - b[2])
            qw, qx, qy, qz = q
            q = (qw - qx * hx - qy * hy - qz * hz, qw * hx + qx + qy * hz - qz * hy,
                 qw * hy - qx * hz + qy + qz * hx, qw * hz + qx * hy - qy * hx + qz)
            z += dt * (vz + 0.5 * dt * self._a_d)
            vz += dt * self._a_d
            state_t = imu_t
            wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] * n, q[1] * n, q[2] * n, q[3] * n)
        self._omega = (float(wx), float(wy), float(wz))
        self.z_ned_m, self.vz_ned_m_s = z, vz
        zs = self.options["seed_z_std_m"] if z_std_m is None else z_std_m
        vs = self.options["seed_vz_std_m_s"] if vz_std_m_s is None else vz_std_m_s
        self._p11, self._p12, self._p22 = zs * zs, 0.0, vs * vs
        self._baro_rejecting_since_us = None
        if baro_reference_pa is not None or baro_reference_temperature_k is not None:
            b0 = self._baro_world.baro
            p_b = b0.p_base_pa if baro_reference_pa is None else float(baro_reference_pa)
            t_b = b0.t_base_k if baro_reference_temperature_k is None else float(baro_reference_temperature_k)
            if (p_b, t_b) != (b0.p_base_pa, b0.t_base_k):
                self._baro_world = dataclasses.replace(self.world, baro=dataclasses.replace(b0, p_base_pa=p_b, t_base_k=t_b))
        if baro_offset_m is not None:
            self.baro_offset_m = float(baro_offset_m)
            self._offset_given = True
        if position_ne_m is not None:
            self._seed_ne = (float(position_ne_m[0]), float(position_ne_m[1]), time_us)
        self._state_t_us = state_t if self._state_t_us is None or state_t > self._state_t_us else self._state_t_us
        self._seed_t_us = time_us
        self.attitude_initialised = self.vertical_initialised = True
        self.seeds_used += 1
        return True

    # --- outputs ----------------------------------------------------------------------------
    def state(self) -> tuple:
        """(12,) [phi theta psi p q r u v w X Y Z] in the controllers' order (rad, rad/s, m/s, m).

        - phi, theta, psi: Z-Y-X Euler angles of q; p, q, r: the latest gyro minus bias.
        - u = v = 0.0: the body horizontal velocity is *unknown* (nothing here observes it), not
          zero; a controller must not close a horizontal velocity loop on it.
        - w = vz_ned / (cos phi cos theta): with u = v = 0 this is the one body velocity whose
          NED down component, r31 u + r32 v + r33 w, is the estimated vz_ned, which is what a
          vertical-speed loop computes from the 12-state. (|cos phi cos theta| is floored at 0.1.)
        - X = Y = NaN: there is no horizontal position. NaN rather than the last seeded position
          because that position goes stale by the vehicle's speed every second, and a NaN makes a
          position loop fail loudly (flight.Mixer refuses a NaN request) instead of flying to a
          stale point. The last seeded position is `last_seeded_position_ne_m`.
        - Z = z_ned (m, down positive, in the main estimate's frame).
        Components not yet known (no IMU sample or seed; no baro sample or seed) are NaN.
        """
        if self.attitude_initialised:
            phi, theta, psi = quat_to_euler(self.q)
            c = math.cos(phi) * math.cos(theta)
        else:
            phi = theta = psi = c = math.nan
        p, q, r = self._omega
        vz = self.vz_ned_m_s
        if c == c and -MAX_TILT_COS < c < MAX_TILT_COS:
            c = MAX_TILT_COS if c >= 0.0 else -MAX_TILT_COS
        return (phi, theta, psi, p, q, r, 0.0, 0.0, vz / c, math.nan, math.nan, self.z_ned_m)

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """(phi, theta, psi), rad, Z-Y-X (NaN before the first IMU sample or seed)."""
        return quat_to_euler(self.q) if self.attitude_initialised else (math.nan,) * 3

    @property
    def omega_body_rad_s(self) -> tuple[float, float, float]:
        return self._omega

    @property
    def gyro_bias_body_rad_s(self) -> tuple[float, float, float]:
        return tuple(self._bias)

    @property
    def vz_ned(self) -> float:
        """Vertical velocity NED (m/s, down positive; the attribute vz_ned_m_s): the only velocity
        this filter has."""
        return self.vz_ned_m_s

    @property
    def z_ned(self) -> float:
        """Height NED (m, down positive, in the seeding estimate's frame; the attribute z_ned_m)."""
        return self.z_ned_m

    @property
    def covariance_z_vz(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """2x2 covariance of (z_ned m, vz_ned m/s): m^2, m^2/s, m^2/s^2."""
        return ((self._p11, self._p12), (self._p12, self._p22))

    @property
    def z_std_m(self) -> float:
        return math.sqrt(self._p11) if self.vertical_initialised else math.nan

    @property
    def vz_std_m_s(self) -> float:
        return math.sqrt(self._p22) if self.vertical_initialised else math.nan

    @property
    def time_us(self) -> int | None:
        """Time the state refers to (the latest IMU sample, or a newer seed)."""
        return self._state_t_us

    @property
    def last_seed_time_us(self) -> int | None:
        return self._seed_t_us

    @property
    def last_seeded_position_ne_m(self):
        """(north m, east m, time_us) of the last seed that carried a position, or None."""
        return self._seed_ne

    def counts(self) -> dict:
        """Inputs used and ignored, by stream and reason."""
        return {
            "imu_used": self.imu_used, "imu_rejected": self.imu_rejected, "imu_out_of_order": self.imu_out_of_order,
            "imu_gaps": self.imu_gaps, "clock_resets": self.clock_resets, "mag_rejected": self.mag_rejected,
            "baro_used": self.baro_used, "baro_rejected": self.baro_rejected, "baro_gated": self.baro_gated,
            "baro_resets": self.baro_resets, "seeds_used": self.seeds_used, "seeds_rejected": self.seeds_rejected,
        }

    # --- internals --------------------------------------------------------------------------
    def _align(self, ax, ay, az, mx, my, mz) -> None:
        """Attitude from one sample, as if at rest: tilt from the specific force, yaw from the field."""
        phi, theta = math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))
        psi = 0.0
        if mx is not None:
            sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
            hx = cth * mx + sth * sph * my + sth * cph * mz  # the field in the yaw-only frame
            hy = cph * my - sph * mz
            psi = self._decl - math.atan2(hy, hx)
        self.q = euler_to_quat(phi, theta, psi)
        self.attitude_initialised = True
