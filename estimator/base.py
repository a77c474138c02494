"""What both filters share: input checks, sensor book-keeping, and *when* to fuse (gates, timeouts,
resets). The math of a fusion is in `estimator.kalman`; the models are in the filters.

A filter is driven by four calls, each with SI samples from `quadmodel.samples`:

    on_imu(ImuSample)      100 Hz: predicts the state to the sample time, then fuses what the
                           IMU measures (the seed: attitude and rates; ins: magnetometer)
    on_baro(BaroSample)    fuses static pressure (after the ground calibration of P_b, T_b)
    on_gnss(GnssSample)    fuses position (and velocity in ins)
    on_control(time_us, u) commanded [f_t, tau_x, tau_y, tau_z] (N, N m); the seed's input

Each returns True if the sample was used and False if it was dropped. Nothing is raised into the
caller for bad data: NaN, out-of-range and out-of-order samples are dropped and counted in the
sensor's `SensorStatus`. Aiding samples are fused against the state at the last IMU time; in a
tick, call on_imu first.
"""
from __future__ import annotations

import math

import numpy as np

from quadmodel.geodesy import LocalFrame
from quadmodel.params import SEED_WORLD, World

from . import kalman, kernels
from .calibration import GroundBaroCalibration
from .records import EMPTY_RECORD, Estimate, Health, InnovationRecord, OutputSummary, SensorStatus, stacked_covariances

# Plausibility limits of raw inputs (beyond them a sample is a fault, not a measurement).
GYRO_LIMIT_RAD_S = 35.0  # 2000 deg/s, the BNO055's largest range
ACCEL_LIMIT_M_S2 = 160.0  # 16 g
MAG_LIMIT_T = 1e-3  # 10 gauss; the earth's field is 25-65 uT
MAG_MIN_T = 1e-6  # below this the field is missing (sensor unplugged or saturated to zero)
PRESSURE_RANGE_PA = (30_000.0, 120_000.0)  # DPS310: 300-1200 hPa
TEMPERATURE_RANGE_K = (200.0, 360.0)
ALT_RANGE_M = (-1000.0, 50_000.0)
GNSS_SPEED_LIMIT_M_S = 100.0
CONTROL_THRUST_LIMIT_N = 200.0
CONTROL_TORQUE_LIMIT_NM = 50.0
GNSS_MIN_FIX = 3  # MAVLink GPS_FIX_TYPE_3D_FIX
MAX_PREDICTION_STEPS = 50  # 1 s of 20 ms steps; a longer gap is bridged by longer steps

# Take-off detection (ends the ground calibration): the specific force's magnitude changes by more
# than this, or the rates by more than this, from the first IMU sample's.
REST_ACCEL_TOL_M_S2 = 0.3
REST_GYRO_TOL_RAD_S = 0.1


class Channel:
    """One aiding channel (a group of measurement components gated together): its gate, its
    reset timeout, its innovation-bias monitor, counters and its last fusion attempt."""

    __slots__ = ("name", "gate", "gate_sq", "reset_after_us", "last", "fused_count", "rejected_count",
                 "reset_count", "rejecting_since_us", "bias_tau_us", "bias_limit_sq", "bias_lpf", "bias_time_us",
                 "bias_var", "bias_ratio", "biased_count")

    def __init__(self, name: str, gate: float, reset_after_s: float, bias_tau_s: float | None = None,
                 bias_limit: float = 5.0) -> None:
        if not (gate > 0.0):
            raise ValueError(f"gate of {name} must be > 0 (in standard deviations), got {gate}")
        if not (reset_after_s > 0.0):
            raise ValueError(f"reset timeout of {name} must be > 0 s, got {reset_after_s}")
        self.name = name
        self.gate = float(gate)
        self.gate_sq = self.gate * self.gate
        self.reset_after_us = int(reset_after_s * 1e6) if math.isfinite(reset_after_s) else None
        # (time_us, observation, observation_variance, innovation, innovation_variance, NIS per
        # component, fused, rejected): a plain tuple on the hot path, a record on request
        self.last = None
        self.fused_count = self.rejected_count = self.reset_count = 0
        self.rejecting_since_us: int | None = None
        # Innovation-bias monitor (bias_tau_s None: off). The gate catches single outliers; a
        # sensor that disagrees a little but always the same way (a bias step the filter believes
        # it knows to a milligravity, a drifting barometer) passes it and drags the state. So each
        # component's normalised innovation, innovation / sqrt(S), is low-passed over the fused
        # samples with time constant bias_tau_s. In a consistent filter the input is white N(0, 1)
        # (measured: std 0.97-1.02 in the simulator's flights) and the low-pass's variance is
        # known (bias_var, carried through uneven steps); beyond bias_limit of its standard
        # deviations the innovations have a mean, and the filter is told at each such sample
        # (FilterBase._innovation_bias) to make the states that explain it uncertain.
        if bias_tau_s is not None and not (bias_tau_s > 0.0 and bias_limit > 0.0):
            raise ValueError(f"innovation-bias monitor of {name}: time constant and limit must be > 0, "
                             f"got {bias_tau_s} s and {bias_limit}")
        self.bias_tau_us = None if bias_tau_s is None else bias_tau_s * 1e6
        self.bias_limit_sq = float(bias_limit) ** 2
        self.bias_lpf: list | None = None  # per component, in standard deviations of one innovation
        self.bias_var = 0.0  # variance of bias_lpf's components for white unit input
        self.bias_time_us: int | None = None
        self.bias_ratio = 0.0  # max bias_lpf^2 / (bias_limit^2 bias_var): > 1 is biased
        self.biased_count = 0  # fused samples found biased

    def reset_bias_monitor(self) -> None:
        self.bias_lpf = self.bias_time_us = None
        self.bias_var = self.bias_ratio = 0.0

    def state(self) -> tuple:
        """What `make_record` needs, captured now (the tuples are never changed, only replaced)."""
        return (self.last, self.gate_sq, self.fused_count, self.rejected_count, self.reset_count)

    @property
    def record(self) -> InnovationRecord:
        return make_record(*self.state())

    def record_summary(self) -> tuple:
        """(rejected, max_test_ratio, reset_count) of `record`, without making the record."""
        last, gate_sq, _, _, reset_count = self.state()  # what make_record is given
        if last is None:
            return _EMPTY_SUMMARY
        ratios = test_ratios(last[5], gate_sq)
        return last[7], max(ratios) if ratios else 0.0, reset_count


def make_record(last, gate_sq, fused_count, rejected_count, reset_count) -> InnovationRecord:
    if last is None:
        return EMPTY_RECORD
    t, obs, var, innov, s, nis, fused, rejected = last
    return InnovationRecord(t, tuple(obs), tuple(var), tuple(innov), tuple(s), test_ratios(nis, gate_sq),
                            fused, rejected, fused_count, rejected_count, reset_count)


def test_ratios(nis, gate_sq: float) -> tuple:
    """The test ratios of a record: each component's NIS over the gate squared (> 1 fails it)."""
    return tuple([r / gate_sq for r in nis])


_EMPTY_SUMMARY = (EMPTY_RECORD.rejected, EMPTY_RECORD.max_test_ratio, EMPTY_RECORD.reset_count)


class SensorBook:
    """Counters and timing of one input stream."""

    __slots__ = ("name", "timeout_us", "received", "dropped", "last_time_us", "last_drop_reason")

    def __init__(self, name: str, timeout_s: float) -> None:
        if not (timeout_s > 0.0):
            raise ValueError(f"timeout of {name} must be > 0 s, got {timeout_s}")
        self.name = name
        self.timeout_us = int(timeout_s * 1e6)
        self.received = self.dropped = 0
        self.last_time_us: int | None = None
        self.last_drop_reason: str | None = None

    def drop(self, reason: str) -> bool:
        self.dropped += 1
        self.last_drop_reason = reason
        return False

    def timed_out(self, now_us: int | None) -> bool:
        if self.last_time_us is None:
            return True
        return now_us is not None and now_us - self.last_time_us > self.timeout_us

    def state(self) -> tuple:
        return (self.received, self.dropped, self.last_time_us, self.timeout_us, self.last_drop_reason)

    def status(self, now_us: int | None) -> SensorStatus:
        return make_status(self.state(), now_us)


def make_status(state: tuple, now_us: int | None) -> SensorStatus:
    received, dropped, last_time_us, timeout_us, reason = state
    return SensorStatus(received, dropped, last_time_us, _timed_out(state, now_us), reason)


def make_health(now_us: int | None, baro_calibrated: bool, numerical_errors: int, book_states) -> Health:
    """Health from the `SensorBook.state()` of the five books (imu, mag, baro, gnss, control)."""
    imu, _, baro, gnss, control = book_states[:5]  # a filter may keep books of more streams after these
    imu_last = imu[2]
    if imu_last is None:
        imu_lost = True
    else:  # no IMU sample for longer than its timeout while other streams kept coming
        newest = max([imu_last] + [st[2] for st in (baro, gnss, control) if st[2] is not None])
        imu_lost = newest - imu_last > imu[3]
    return Health(now_us is not None, baro_calibrated, _timed_out(gnss, now_us), _timed_out(baro, now_us), imu_lost,
                  numerical_errors)


def _timed_out(book_state: tuple, now_us: int | None) -> bool:
    last_time_us, timeout_us = book_state[2], book_state[3]
    return last_time_us is None or (now_us is not None and now_us - last_time_us > timeout_us)


def _origin_frame(origin, world: World) -> LocalFrame | None:
    """The NED frame for `origin` (None: the world's); None for "first_fix" (set on the first fix)."""
    if origin is None:
        return LocalFrame(world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_m)
    if isinstance(origin, LocalFrame):
        return origin
    if isinstance(origin, str):
        if origin != "first_fix":
            raise ValueError(f"origin must be None, 'first_fix', a LocalFrame or (lat, lon, alt), got {origin!r}")
        return None
    lat, lon, alt = origin
    return LocalFrame(lat, lon, alt)


class FilterBase:
    """Input handling and gated fusion common to `SeedEkf` and `InsEkf`.

    Subclasses set `self.P` (error covariance), define the channels and implement
    `_imu`, `_baro`, `_gnss`, `_control`, `_correct(dx)`, `_reset_channel` and `_snapshot`.
    """

    name = "base"
    uses_control = True  # whether on_control's input u changes the estimate (the seed's does)
    # Instances share no state (no class attribute or module variable they change, no global
    # random stream): a sweep may run several in one flight (`quadsitl.fly.fly_lanes`).
    SHARES_FLIGHTS = False

    def __init__(self, *, world: World = SEED_WORLD, origin=None, gnss_timeout_s: float = 0.5,
                 baro_timeout_s: float = 0.5, imu_timeout_s: float = 0.1, baro_calibration: bool = True,
                 baro_calibration_s: float = 10.0, ground_z_m: float = 0.0, max_sample_age_s: float = 0.5,
                 max_imu_step_s: float = 0.02) -> None:
        self.world = world
        # NED origin: the world's (default), a LocalFrame, (lat, lon, alt), or "first_fix".
        self.frame = _origin_frame(origin, world)
        self.imu_book = SensorBook("imu", imu_timeout_s)
        self.mag_book = SensorBook("mag", imu_timeout_s)
        self.baro_book = SensorBook("baro", baro_timeout_s)
        self.gnss_book = SensorBook("gnss", gnss_timeout_s)
        self.control_book = SensorBook("control", 1.0)
        self._books = (self.imu_book, self.mag_book, self.baro_book, self.gnss_book, self.control_book)
        self.calibration = GroundBaroCalibration(world, baro_calibration_s, ground_z_m, enabled=baro_calibration)
        self._rest_reference = None  # (gyro, |specific force|) of the first IMU sample on the ground
        self.max_sample_age_us = int(max_sample_age_s * 1e6)
        if not (0.0 < max_imu_step_s <= 0.1):
            raise ValueError(f"max_imu_step_s must be in (0, 0.1] s, got {max_imu_step_s}")
        self.max_imu_step_s = float(max_imu_step_s)
        self.channels: dict[str, Channel] = {}
        self.time_us: int | None = None  # time of the state: the last IMU sample
        self.numerical_errors = 0
        self.P: np.ndarray

    @staticmethod
    def channel_options(option: str, defaults: dict, given) -> dict:
        """defaults updated with a per-channel option dict; unknown channel names are refused."""
        unknown = set(given or {}) - set(defaults)
        if unknown:
            raise ValueError(f"{option}: unknown channel(s) {sorted(unknown)}, expected some of {sorted(defaults)}")
        return dict(defaults, **(given or {}))

    def add_channel(self, name: str, gate: float, reset_after_s: float, bias_tau_s: float | None = None,
                    bias_limit: float = 5.0) -> Channel:
        ch = Channel(name, gate, reset_after_s, bias_tau_s, bias_limit)
        self.channels[name] = ch
        return ch

    # ---- inputs -------------------------------------------------------------------------------
    def on_imu(self, sample) -> bool:
        book = self.imu_book
        book.received += 1
        try:
            t = int(sample.time_us)
            gyro = sample.gyro_body_rad_s
            accel = sample.accel_body_m_s2
            mag = sample.mag_body_t
            gx, gy, gz = gyro
            ax, ay, az = accel
            ok = (abs(gx) <= GYRO_LIMIT_RAD_S and abs(gy) <= GYRO_LIMIT_RAD_S and abs(gz) <= GYRO_LIMIT_RAD_S
                  and abs(ax) <= ACCEL_LIMIT_M_S2 and abs(ay) <= ACCEL_LIMIT_M_S2 and abs(az) <= ACCEL_LIMIT_M_S2)
        except (TypeError, ValueError, AttributeError, OverflowError):
            return book.drop("malformed")
        if not ok:
            return book.drop("out_of_range")
        if book.last_time_us is not None and t <= book.last_time_us:
            return book.drop("out_of_order")
        book.last_time_us = t
        mbook = self.mag_book
        mbook.received += 1
        try:
            mx, my, mz = mag
            if (abs(mx) <= MAG_LIMIT_T and abs(my) <= MAG_LIMIT_T and abs(mz) <= MAG_LIMIT_T
                    and mx * mx + my * my + mz * mz >= MAG_MIN_T ** 2):
                mbook.last_time_us = t
            else:
                mag = None
                mbook.drop("out_of_range")
        except (TypeError, ValueError, OverflowError):
            mag = None
            mbook.drop("malformed")
        if not self.calibration.done:
            self._detect_motion(gx, gy, gz, math.sqrt(ax * ax + ay * ay + az * az))
        self._imu(t, gyro, accel, mag)
        return True

    def _detect_motion(self, gx: float, gy: float, gz: float, f: float) -> None:
        """End the ground calibration at take-off: the IMU's readings leave those of the first
        sample (the vehicle at rest). Against the first sample rather than against g and zero, so
        that sensor biases (up to 0.5 m/s^2, 0.1 rad/s) do not read as motion."""
        ref = self._rest_reference
        if ref is None:
            self._rest_reference = (gx, gy, gz, f)
            return
        dx, dy, dz = gx - ref[0], gy - ref[1], gz - ref[2]
        if abs(f - ref[3]) > REST_ACCEL_TOL_M_S2 or dx * dx + dy * dy + dz * dz > REST_GYRO_TOL_RAD_S ** 2:
            self.calibration.finish("motion")

    def on_baro(self, sample) -> bool:
        book = self.baro_book
        book.received += 1
        try:
            t = int(sample.time_us)
            p = float(sample.pressure_pa)
            temp = float(sample.temperature_k)
        except (TypeError, ValueError, AttributeError, OverflowError):
            return book.drop("malformed")
        if not PRESSURE_RANGE_PA[0] <= p <= PRESSURE_RANGE_PA[1]:
            return book.drop("out_of_range")
        if temp != temp:
            temp = None  # not measured (NaN): only the calibration of T_b needs it
        elif not TEMPERATURE_RANGE_K[0] <= temp <= TEMPERATURE_RANGE_K[1]:
            return book.drop("out_of_range")
        if not self._in_order(book, t):
            return False
        book.last_time_us = t
        if not self.calibration.done:
            self.calibration.add(t, p, temp)
        if self.time_us is not None:
            self._baro(t, p)
        return True

    def on_gnss(self, sample) -> bool:
        book = self.gnss_book
        book.received += 1
        try:
            t = int(sample.time_us)
            fix = int(sample.fix_type)
            lat, lon, alt = float(sample.lat_deg), float(sample.lon_deg), float(sample.alt_m)
            vn, ve, vd = (float(c) for c in sample.v_ned_m_s)
            acc = (float(sample.eph_m), float(sample.epv_m), float(sample.speed_acc_m_s))
        except (TypeError, ValueError, AttributeError, OverflowError):
            return book.drop("malformed")
        if fix < GNSS_MIN_FIX:
            return book.drop("no_fix")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and ALT_RANGE_M[0] <= alt <= ALT_RANGE_M[1]):
            return book.drop("out_of_range")
        # A velocity component may be missing (NaN: GPS_RAW_INT has no vertical velocity); the
        # filters fuse the components they get. A present one must be plausible.
        if any(c == c and not abs(c) <= GNSS_SPEED_LIMIT_M_S for c in (vn, ve, vd)):
            return book.drop("out_of_range")
        if not self._in_order(book, t):
            return False
        book.last_time_us = t
        if self.frame is None:
            self.frame = LocalFrame(lat, lon, alt)
        if self.time_us is None:
            return True
        self._gnss(t, self.frame.to_ned(lat, lon, alt), (vn, ve, vd), acc)
        return True

    def on_control(self, time_us, u) -> bool:
        book = self.control_book
        book.received += 1
        try:
            t = int(time_us)
            f_t, tx, ty, tz = u
            ok = (0.0 <= f_t <= CONTROL_THRUST_LIMIT_N and abs(tx) <= CONTROL_TORQUE_LIMIT_NM
                  and abs(ty) <= CONTROL_TORQUE_LIMIT_NM and abs(tz) <= CONTROL_TORQUE_LIMIT_NM)
        except (TypeError, ValueError, OverflowError):
            return book.drop("malformed")
        if not ok:  # NaN fails every comparison too
            return book.drop("out_of_range")
        if book.last_time_us is not None and t < book.last_time_us:
            return book.drop("out_of_order")
        book.last_time_us = t
        self._control(t, (float(f_t), float(tx), float(ty), float(tz)))
        return True

    def _in_order(self, book: SensorBook, t: int) -> bool:
        if book.last_time_us is not None and t <= book.last_time_us:
            return book.drop("out_of_order")
        if self.time_us is not None and t < self.time_us - self.max_sample_age_us:
            return book.drop("stale")
        return True

    def _imu_steps(self, t: int) -> tuple[int, float]:
        """(n, dt): the interval since the state's time in n equal steps of at most max_imu_step_s
        (at most MAX_PREDICTION_STEPS of them: a jump of the clock must not stall the caller)."""
        dt_total = (t - self.time_us) * 1e-6
        if dt_total <= self.max_imu_step_s:
            return 1, dt_total
        n = min(MAX_PREDICTION_STEPS, math.ceil(dt_total / self.max_imu_step_s - 1e-9))
        return n, dt_total / n

    # ---- gated fusion -------------------------------------------------------------------------
    def _fuse(self, time_us: int, H, parts, meas_var=None, R=None) -> bool:
        """Gate and fuse several channels' components in one update.

        H: (m, n) array or a state `slice` (see kalman), the rows of all parts stacked in order.
        parts: sequence of (channel, observation, innovation, meas_var), each a length-m_i
        sequence. A channel whose components all pass the gate is fused; one that fails is left
        out of the update, and after `reset_after` of continuous failure its states are reset to
        the observation. `meas_var`, if given, is the parts' variances stacked in one array
        (saves the stacking), and `R` its diagonal matrix (saves writing the diagonal of S; see
        kalman.innovation_covariance). Returns True if anything was fused.
        """
        if len(parts) == 1:
            innovation = parts[0][2]
            if meas_var is None:
                meas_var = parts[0][3]
            gates = [parts[0][0].gate_sq] * len(innovation)
        else:
            innovation = [v for p in parts for v in p[2]]
            if meas_var is None:
                meas_var = [v for p in parts for v in p[3]]
            gates = [p[0].gate_sq for p in parts for _ in p[2]]
        n = self.P.shape[0]
        H_dense = kalman.dense(H, n)
        meas_var = np.asarray(meas_var, dtype=float)
        # The update when every component passes its gate (almost every sample), in one compiled
        # call (`kernels.gated_update`); otherwise it changes nothing and the Python below computes it.
        m = len(gates)
        dx, s_out, nis_out = np.empty(n), np.empty(m), np.empty(m)
        P_new, status = kernels.gated_update(self.P, H_dense, np.asarray(innovation, dtype=float), meas_var,
                                             np.array(gates), dx, s_out, nis_out)
        return self._gated(time_us, H, H_dense, parts, innovation, meas_var, P_new, status, dx, s_out, nis_out)

    def _gated(self, time_us: int, H, H_dense, parts, innovation, meas_var, P_new, status, dx, s_out,
               nis_out) -> bool:
        """The rest of `_fuse` once `kernels.gated_update` has run on the stacked parts (its
        outputs P_new, status, dx, s_out, nis_out): each channel's gate, counts and record, the
        correction (the kernel's when every component passed; otherwise computed here), the bias
        monitors and the resets. A filter whose own compiled step ran the kernel calls this too."""
        n = self.P.shape[0]
        if status != kernels.GATED:
            s_diag, nis = s_out.tolist(), nis_out.tolist()
        else:
            # the compiled kernel straight (estimator.kalman's face checks shapes this code gets right)
            HP, S = kernels.innovation_covariance(self.P, H_dense, meas_var)
            s_diag = S.diagonal().tolist()
            try:
                nis = [v * v / s for v, s in zip(innovation, s_diag)]  # per component, before the gate
            except ZeroDivisionError:
                nis = [math.nan] * len(s_diag)
        keep = None  # rows to fuse once some channel failed; None while all pass
        resets = biases = None
        row = 0
        for ch, obs, innov, var in parts:
            m = len(innov)
            if m == len(s_diag):
                s, ratios = s_diag, nis
            else:
                s, ratios = s_diag[row:row + m], nis[row:row + m]
            worst = max(ratios) / ch.gate_sq  # the test ratio: NIS / gate^2
            if worst <= 1.0:
                ok, rejected = True, False
                ch.rejecting_since_us = None
                ch.fused_count += 1
                if keep is not None:
                    keep.extend(range(row, row + m))
                if ch.bias_tau_us is not None:
                    dt_s = self._track_bias(ch, time_us, innov, s)
                    if dt_s:
                        biases = (biases or []) + [(ch.name, dt_s)]
            else:
                ok, rejected = False, worst > 1.0  # NaN: neither (a numerical failure)
                if keep is None:
                    keep = list(range(row))
                if not rejected:
                    self.numerical_errors += 1
                else:
                    ch.rejected_count += 1
                    if ch.rejecting_since_us is None:
                        ch.rejecting_since_us = time_us
                    elif ch.reset_after_us is not None and time_us - ch.rejecting_since_us >= ch.reset_after_us:
                        # Rejected for too long: the sensor is more likely right than the state (EKF2).
                        ch.reset_count += 1
                        ch.rejecting_since_us = None
                        ch.reset_bias_monitor()
                        resets = (resets or []) + [(ch.name, obs, var)]
            ch.last = (time_us, obs, var, innov, s, ratios, ok, rejected)  # ratios: NIS, divided by gate^2 on request
            row += m
        fused, tried = False, True
        if status != kernels.GATED:  # every component passed: the kernel's correction
            fused = status == kernels.OK
            if fused:
                self.P = P_new
                self._correct(dx)
            else:
                self.numerical_errors += 1
        elif keep is None or keep:
            if keep is not None:
                H = kalman.as_matrix(H, n)[keep]
                HP, S = HP[keep], S[np.ix_(keep, keep)]
                innovation = [innovation[i] for i in keep]
                meas_var = meas_var[keep]
            fused = self._apply(H, HP, S, innovation, meas_var)
        else:
            tried = False  # every channel failed its gate
        if tried and not fused:  # numerical failure: nothing was fused after all
            for ch, *_ in parts:
                if ch.last[6]:
                    ch.fused_count -= 1
                    ch.last = ch.last[:6] + (False, False)
        if biases:
            for name, dt_s in biases:
                self._innovation_bias(name, dt_s)
        if resets:
            for name, obs, var in resets:
                self._reset_channel(name, obs, var)
        return fused

    @staticmethod
    def _track_bias(ch: Channel, time_us: int, innov, s) -> float:
        """Add a fused sample (innovation, its variance S per component) to ch's innovation-bias
        monitor. Returns the time since the channel's previous sample (s) if the innovations are
        biased (see Channel), else 0."""
        last, lpf = ch.bias_time_us, ch.bias_lpf
        ch.bias_time_us = time_us
        if last is None or len(lpf) != len(innov):
            ch.bias_lpf, ch.bias_var = [0.0] * len(innov), 0.0
            return 0.0
        a = (time_us - last) / ch.bias_tau_us
        if a > 1.0:
            a = 1.0
        b = 1.0 - a
        ch.bias_var = var = b * b * ch.bias_var + a * a
        worst = 0.0
        for i, v in enumerate(innov):
            x = lpf[i] = b * lpf[i] + a * v / math.sqrt(s[i])
            if x * x > worst:
                worst = x * x
        ch.bias_ratio = worst = worst / (var * ch.bias_limit_sq)
        if worst > 1.0:
            ch.biased_count += 1
            return (time_us - last) * 1e-6
        return 0.0

    def _apply(self, H, HP, S, innovation, meas_var) -> bool:
        """The Kalman correction of the state and the Joseph update of P (estimator.kalman's
        formulas, one compiled call); False on a numerical failure, nothing changed then."""
        n = self.P.shape[0]
        dx = np.empty(n)
        P, status = kernels.correct(self.P, kalman.dense(H, n), np.ascontiguousarray(HP), np.ascontiguousarray(S),
                                    np.asarray(innovation, dtype=float), np.asarray(meas_var, dtype=float), dx)
        if status != kernels.OK:
            self.numerical_errors += 1
            return False
        self.P = P
        self._correct(dx)
        return True

    def _reset_states(self, idx, variances) -> None:
        """Forget what P knew about states idx: zero their correlations, set their variances.

        On a copy: P is never changed in place once set, so an Estimate may keep a reference."""
        P = self.P.copy()
        for i, v in zip(idx, variances):
            P[i, :] = 0.0
            P[:, i] = 0.0
            P[i, i] = v
        self.P = P

    # ---- output -------------------------------------------------------------------------------
    def health(self) -> Health:
        return make_health(self.time_us, self._baro_calibrated(), self.numerical_errors,
                           [b.state() for b in self._books])

    def _baro_calibrated(self) -> bool:
        cal = self.calibration
        return cal.done and cal.end_reason != "disabled" and cal.samples > 0

    def estimate(self) -> Estimate:
        """One immutable snapshot of the filter's output (see `Estimate`).

        Captures only what the snapshot needs later (references to immutable state and the
        counters); health, records, statuses and arrays are made on first access."""
        values, covariances = self._snapshot()
        now = self.time_us
        origin = self._origin()
        channels = [(name, ch.state()) for name, ch in self.channels.items()]
        books = [(b.name, b.state()) for b in self._books]
        calibrated = self._baro_calibrated()
        numerical_errors = self.numerical_errors

        def health():
            return make_health(now, calibrated, numerical_errors, [st for _, st in books])

        def details():
            p_cov, v_cov, a_cov = covariances()
            return (p_cov, v_cov, a_cov, {name: make_record(*st) for name, st in channels},
                    {name: make_status(st, now) for name, st in books})

        return Estimate(self.name, now, values, origin, health, details)

    def _origin(self) -> tuple:
        """The NED origin (lat deg, lon deg, alt m), NaN until it is known (a "first_fix" origin)."""
        frame = self.frame
        return (frame.lat0_deg, frame.lon0_deg, frame.alt0_m) if frame is not None else (math.nan,) * 3

    def output_summary(self, details: bool = True) -> OutputSummary | None:
        """`records.summary_of(self.estimate(), details)` without the Estimate: what the estimator
        node's slower outputs read of it (10 Hz for each filter of a node: 17 us where the
        estimate and its details took 55, in isolation), from the same state by the same
        functions (the covariances converted as the Estimate converts them). None for a filter
        that overrides `estimate`, whose Estimate the node then makes."""
        if type(self).estimate is not FilterBase.estimate or "estimate" in self.__dict__:
            return None
        values, covariances = self._snapshot()
        now = self.time_us
        origin = self._origin()
        books = self._books
        health = make_health(now, self._baro_calibrated(), self.numerical_errors, [b.state() for b in books])
        if not details:
            return OutputSummary(now, tuple(values), origin, health, None, None, None)
        return OutputSummary(now, tuple(values), origin, health, {b.name: b.last_time_us for b in books},
                             tuple([(name, *ch.record_summary()) for name, ch in self.channels.items()]),
                             stacked_covariances(*covariances()))

    def estimate_values(self) -> tuple:
        """`estimate().values` (16 floats: position, velocity, euler, quaternion, omega) without
        the rest of an Estimate: for a caller that needs only these at every tick, as the
        estimator process's 100 Hz output does (1 us where estimate() takes 4 us). A filter may
        override this with a shorter way to the same numbers."""
        return self._snapshot()[0]

    # ---- to implement -------------------------------------------------------------------------
    def _imu(self, t: int, gyro, accel, mag) -> None:
        raise NotImplementedError

    def _baro(self, t: int, pressure_pa: float) -> None:
        raise NotImplementedError

    def _gnss(self, t: int, p_ned, v_ned, accuracy) -> None:
        raise NotImplementedError

    def _control(self, t: int, u) -> None:
        pass

    def _correct(self, dx: np.ndarray) -> None:
        """Add the correction dx (n floats) to the state. dx may be a work array the filter reuses:
        read it here, keep no reference to it."""
        raise NotImplementedError

    def _reset_channel(self, name: str, observation, variance) -> None:
        raise NotImplementedError

    def _innovation_bias(self, name: str, dt_s: float) -> None:
        """Channel `name`'s fused innovations have had a mean for a while (its monitor's time
        constant): make the states that can explain it uncertain, for the dt_s since the channel's
        previous sample. Called after the update; only channels with a bias_tau_s are monitored."""

    def _snapshot(self):
        """(values, covariances): the 16 floats of `Estimate.values` (position, velocity, euler,
        quaternion, omega) as a tuple, and a function of no argument returning the three 3x3
        covariances from the current state (it must not depend on later changes of the filter)."""
        raise NotImplementedError
