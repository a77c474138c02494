"""The estimator as a node: the simulator's sensor datagrams in, estimate datagrams out. No socket.

In: the registered sensors' messages (`mavlink_bridge.wire.CODECS`: HIGHRES_IMU, SCALED_PRESSURE,
GPS_RAW_INT and any other) from the simulator, each decoded and handed to the filter's handler of
that sensor (`quadmodel.samples.SENSORS`: on_imu, on_baro, on_gnss, ...; a filter without the
handler ignores the sensor), HIL_ACTUATOR_CONTROLS (the
commands the vehicle sends the simulator, forwarded by it: the seed filter's input), and for
foreign logs RAW_IMU or SCALED_IMU* when there is no HIGHRES_IMU. HIL_STATE_QUATERNION (truth)
is never decoded.

Out, after each IMU sample, one datagram:
  LOCAL_POSITION_NED, ATTITUDE     every IMU sample (100 Hz), time_boot_ms = sim time
  ODOMETRY                         every `covariance_every` samples (10 Hz): pose and velocity covariance
  ESTIMATOR_STATUS                 same rate: flags, innovation test ratios, accuracies
  GPS_GLOBAL_ORIGIN                once the NED origin is known, then 1 Hz
  HEARTBEAT                        1 Hz of sim time (component 26, type ONBOARD_CONTROLLER)

Other filters can run beside the one that is flown (`also`, as ArduPilot runs EKF lanes it does
not fly on): each gets the same sensor messages and makes the same outputs as component 27, 28,
..., which the runner sends to the --out addresses only (a logger, an evaluation tool), never to
the vehicle.

`EstimatorCore` is the message-to-filter part without any framing: the node and replay
(`runtime.replay`) feed it messages.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from estimator.records import summary_of
from mavlink_bridge import wire
from mavlink_bridge.codec import Codec, compiled_framing, pack_position_attitude
from quadmodel.params import SEED_VEHICLE, Vehicle, commanded_wrench
from quadmodel.samples import SENSORS
from runtime import chains

log = logging.getLogger("estimator")

ESTIMATOR_COMPONENT = mavlink.MAV_COMP_ID_USER2  # 26
SYSTEM_ID = 1
FOREIGN_IMU_TYPES = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
MID_RUN_START_US = 1_000_000  # sim time; the simulator's clock starts at 0 with the run

# How long after the last GNSS fix the horizontal velocity and relative position are still
# trusted (dead reckoning) before ESTIMATOR_STATUS says constant-position mode.
DEAD_RECKONING_US = 10_000_000

NOT_TRIED = -1  # EstimatorCore.chain_declined: the compiled call was not made (runtime.kernels' codes otherwise)

# An IMU clock that goes back by more than CLOCK_BACK_US or forward by more than CLOCK_FORWARD_US
# starts a new filter: a restarted simulator, a second flight in one log, a corrupted time stamp.
# Shorter forward gaps (telemetry logs have gaps of seconds) are the filter's to bridge.
CLOCK_BACK_US = 1_000_000
CLOCK_FORWARD_US = 30_000_000

# What the simulator sends at every tick and the filters read: decoded by the codec's struct path
# (CRC checked; light records with the messages' fields, not pymavlink messages: 8.1 us -> 1.6 us
# for a datagram with one HIGHRES_IMU).
SENSOR_MESSAGES = (mavlink.MAVLink_highres_imu_message, mavlink.MAVLink_scaled_pressure_message,
                   mavlink.MAVLink_gps_raw_int_message, mavlink.MAVLink_hil_actuator_controls_message)
HAC_ID, HSQ_ID = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
FOREIGN_IMU_IDS = tuple(getattr(mavlink, f"MAVLINK_MSG_ID_{t}") for t in FOREIGN_IMU_TYPES)
PREDICTION_SENSOR = "imu"  # the sensor whose samples advance the filter (and make the outputs due)
# The decoders whose sample of a message is shared by the filters beside the flown one: the
# built-in sensors', which make an immutable sample from the message alone (a registered
# sensor's decoder is called once per filter, as it may keep state or return something mutable).
SHARED_DECODERS = frozenset({wire.imu_sample, wire.baro_sample, wire.gnss_sample})


def sensor_messages() -> tuple:
    """SENSOR_MESSAGES with the messages of every sensor registered now (`wire.CODECS`)."""
    extra = tuple(c.message for c in wire.CODECS.values() if c.message not in SENSOR_MESSAGES)
    return SENSOR_MESSAGES + extra


class EstimatorCore:
    """Feeds MAVLink messages to a filter and encodes its outputs: the node's, and replay's.

    make_filter() -> a new filter, used at the start and again after a jump of the IMU clock.
    """

    def __init__(self, make_filter, vehicle: Vehicle = SEED_VEHICLE, covariance_every: int = 10,
                 heartbeat_every: int = 100, mid_run_start_us: int | None = None) -> None:
        self.make_filter = make_filter
        self._routes: dict = {}  # message id -> route(msg, time_us) -> bool, made with each filter
        # The forwarded commands' way to the seed filter's chain (`_wrench`'s, for a kernel that
        # reads them itself): the mixer, the rotors' top speed, and the square's exponent, a value
        # the kernel reads at run time so that it calls pow as Python's ** does.
        self._chain_wrench = (np.array(vehicle.mixer_rows, dtype=float), float(vehicle.rotor_speed_max_rad_s), 2.0)
        # What the cores of one node made of the messages of the datagram being fed (a dict the
        # node shares among them and empties at each datagram; None: decode alone). The filters
        # beside the flown one get the same message objects.
        self.decoded: dict | None = None
        self._use(make_filter())
        # Live only: a first IMU sample later than this means we were (re)started during a run,
        # perhaps in flight, so the barometer must not be calibrated as if on the ground.
        self.mid_run_start_us = mid_run_start_us
        self.filter_restarts = 0
        self._last_imu_us: int | None = None
        self.vehicle = vehicle
        # commanded_wrench reads only these two of a vehicle, and Vehicle.mixer_rows is a property
        # that rebuilds the numpy mixer at every call (6 of the 9 us of each HIL_ACTUATOR_CONTROLS
        # the seed filter takes), so it gets the rows made once.
        self._wrench_vehicle = SimpleNamespace(rotor_speed_max_rad_s=vehicle.rotor_speed_max_rad_s,
                                               mixer_rows=vehicle.mixer_rows)
        self.covariance_every = max(1, int(covariance_every))
        self.heartbeat_every = max(1, int(heartbeat_every))
        self.imu_steps = 0
        self.seen_highres_imu = False
        # chain_datagram's outputs: the sample's readings, the estimate's frames, float32 scratch
        self._chain_readings = np.empty(32)
        self._chain_frames = np.zeros(128, dtype=np.uint8)
        self._chain_f32 = np.zeros(1, dtype=np.float32)
        self._chain_u32 = self._chain_f32.view(np.uint32)
        self.chain_declined = NOT_TRIED  # why chain_datagram's last datagram took the Python path (0: it did not)

    def _use(self, filt) -> None:
        """Fly `filt` from now on, with a route for each registered sensor it has a handler for
        (the registries are read here: at the start and after each jump of the IMU clock)."""
        self.filter = filt
        routes = {HAC_ID: self._control}
        routes.update((mid, self._foreign_imu) for mid in FOREIGN_IMU_IDS)
        for name, codec in wire.CODECS.items():
            kind = SENSORS.get(name)
            if name == PREDICTION_SENSOR:
                routes[codec.message.id] = self._prediction
                self._decode_imu = codec.decode
            elif kind is not None and hasattr(filt, kind.handler):
                routes[codec.message.id] = _route(self if codec.decode in SHARED_DECODERS else None, name,
                                                  codec.decode, getattr(filt, kind.handler))
        self._routes = routes
        # the filter's whole IMU step in one compiled call (chain_datagram), where it has one and
        # the IMU's messages take the built-in decoder
        self._chain = self._chain_kernel = None
        chain, name = getattr(filt, "imu_chain", None), getattr(filt, "IMU_CHAIN", None)
        if chain is not None and name is not None and getattr(self, "_decode_imu", None) is wire.imu_sample:
            # the filter's kernel, and whether it reads the forwarded commands (its arguments then
            # start with the core's way of them to a wrench)
            self._chain_kernel, reads_control = chains().IMU_CHAINS.get(name, (None, False))
            self._chain = chain if self._chain_kernel is not None else None
            self._chain_prefix = self._chain_wrench if reads_control else ()
        # the ids the chain passes over as parse skips them: the truth, and the forwarded commands
        # unless the filter reads them (HIL_STATE_QUATERNION twice then)
        self.chain_skips = (HSQ_ID, HSQ_ID if filt.uses_control else HAC_ID)

    def feed(self, msg, time_us: int | None = None) -> bool:
        """Hand one message to the filter. time_us overrides the message's own time (foreign logs).

        Returns True when an IMU sample advanced the filter (outputs are then due). A message of
        no registered sensor the filter handles, HIL_STATE_QUATERNION included (the estimator never
        reads truth), is ignored.
        """
        route = self._routes.get(msg.get_msgId())
        return False if route is None else route(msg, time_us)

    def shared_decode(self, what, msg, make):
        """make(msg), or what a core beside this one made of the same message object (`decoded`);
        make must depend on the message alone and return something immutable."""
        cache = self.decoded
        if cache is None:
            return make(msg)
        key = (id(msg), what)
        value = cache.get(key)
        if value is None:
            value = cache[key] = make(msg)
        return value

    def _prediction(self, msg, time_us) -> bool:
        self.seen_highres_imu = True
        decode = self._decode_imu
        s = self.shared_decode(PREDICTION_SENSOR, msg, decode) if decode in SHARED_DECODERS else decode(msg)
        if time_us is not None:
            s = s._replace(time_us=time_us)
        return self._imu(s)

    def _control(self, msg, time_us) -> bool:
        t_us, wrench = self.shared_decode(("wrench", id(self.vehicle)), msg, self._wrench)
        # NaN commands give a NaN wrench, which the filter drops and counts
        self.filter.on_control(t_us if time_us is None else time_us, list(wrench))
        return False

    def _wrench(self, msg) -> tuple:
        """(time_us, the wrench as a tuple) of a HIL_ACTUATOR_CONTROLS, through the motors and the mixer."""
        t_us, commands = wire.motor_commands(msg)
        return t_us, tuple(commanded_wrench(self._wrench_vehicle, commands))

    def _foreign_imu(self, msg, time_us) -> bool:
        if self.seen_highres_imu:
            return False
        if time_us is None:
            time_us = int(getattr(msg, "time_usec", 0) or msg.time_boot_ms * 1000)
        return self._imu(wire.scaled_imu_sample(msg, time_us))

    def _imu(self, sample) -> bool:
        last = self._last_imu_us
        t = sample.time_us
        if last is None and self.mid_run_start_us is not None and t > self.mid_run_start_us and self.imu_steps == 0:
            log.info("first IMU sample at t = %.2f s: started during the run; no ground calibration of the "
                     "barometer", t / 1e6)
            self._use(self.make_filter(baro_calibration=False))
        elif last is not None and isinstance(t, int) and not -CLOCK_BACK_US <= t - last <= CLOCK_FORWARD_US:
            log.warning("IMU clock jumped from %.3f s to %.3f s: starting a new filter", last / 1e6, t / 1e6)
            self._use(self.make_filter())
            self.filter_restarts += 1
        used = self.filter.on_imu(sample)
        if used:
            self._last_imu_us = t
            self.imu_steps += 1
        return bool(used)

    def chain_datagram(self, data: bytes, codec: Codec) -> bytes | None:
        """What feeding the messages of the simulator's datagram `data` and then `datagram(codec)`
        would give, in one compiled call (the filter's kernel: `runtime.kernels.IMU_CHAINS`), when
        the datagram is a quiet tick's: one HIGHRES_IMU (after the forwarded command the seed
        filter reads; frames of `chain_skips` are passed over), a filter with the call
        (`InsEkf.imu_chain`, `SeedEkf.imu_chain`) whose sample passes every check and gate in one
        step, no slower output due, an unsigned link. None otherwise, with nothing
        changed: the caller then parses and feeds the datagram as always. `chain_declined` says
        why: the kernel's code (`runtime.kernels`; QUIET when it took the datagram), or NOT_TRIED
        when the call was not made. The estimator's share of a Box's quiet tick: 54 -> 32 us
        (docs/speed.md)."""
        self.chain_declined = NOT_TRIED
        chain, last, mav = self._chain, self._last_imu_us, codec.mav
        k = self.imu_steps  # the output's index, as in datagram
        if (chain is None or last is None or k % self.covariance_every == 0 or k % self.heartbeat_every == 0
                or not -(1 << 63) <= last < 1 << 63  # int64 for the kernel
                or not compiled_framing(mav)):
            return None
        args = chain()
        if args is None:
            return None
        frames, readings, seq, skips = self._chain_frames, self._chain_readings, mav.seq, self.chain_skips
        code, t, n, x, P = self._chain_kernel(
            np.frombuffer(data if type(data) is bytes else bytes(data), np.uint8), skips[0], skips[1], last,
            CLOCK_BACK_US, CLOCK_FORWARD_US, *self._chain_prefix, *args, readings, frames, seq, mav.srcSystem,
            mav.srcComponent, self._chain_f32, self._chain_u32)
        self.chain_declined = code
        if code:
            return None
        self.seen_highres_imu = True
        self.filter.keep_imu_chain(t, x, P, readings)
        self._last_imu_us = t
        self.imu_steps += 1
        mav.seq = (seq + 2) & 0xFF
        return frames[:n].tobytes()

    def warm_up_chain(self, codec: Codec) -> None:
        """Load (or compile) chain_datagram's kernel now, for the types of its calls, on an empty
        datagram, which it refuses at once: the node calls this when it is made, before any clock
        starts (and `runtime.kernels.warm_up` before the processes are)."""
        if self._chain is None:
            return
        mav, skips = codec.mav, self.chain_skips
        self._chain_kernel(
            np.frombuffer(b"", np.uint8), skips[0], skips[1], 0, CLOCK_BACK_US, CLOCK_FORWARD_US, *self._chain_prefix,
            *self.filter.imu_chain_template(), self._chain_readings, self._chain_frames, mav.seq, mav.srcSystem,
            mav.srcComponent, self._chain_f32, self._chain_u32)

    def outputs(self, est) -> list:
        """Output messages for the current estimate (call after feed returned True)."""
        t = est.time_us
        return [wire.local_position_ned(t, est.position_ned, est.velocity_ned),
                wire.attitude(t, est.euler, est.omega_body)] + self._slower_outputs(est)

    def datagram(self, codec: Codec, est=None) -> bytes:
        """This IMU step's outputs as one datagram of frames packed by link: the bytes of
        codec.pack_all(self.outputs(self.filter.estimate())).

        The two 100 Hz messages are framed by wire's struct packers straight from the state's
        floats (`FilterBase.estimate_values`): no Estimate, no arrays, no message objects. When a
        slower message is due and the caller has no estimate (`est`: the filter's estimate of
        this step, if made), they are made from the filter's `output_summary`, which reads what
        they say without making an Estimate; a filter without one gets its estimate made.
        Measured on a Box, estimate and encode: 30 us -> 6 us per tick; the datagram of a tenth of
        a second's first tick 135-138 -> 108-110 us (medians in flight, docs/speed.md)."""
        f = self.filter
        k = self.imu_steps - 1  # 0 at the first output, so each slower message starts with it
        covariance_due = k % self.covariance_every == 0
        slower_due = covariance_due or k % self.heartbeat_every == 0
        summary = None
        if slower_due:
            if est is None:
                make = getattr(f, "output_summary", None)
                summary = make(covariance_due) if make is not None else None
                if summary is None:
                    est = f.estimate()
            if summary is None:
                summary = summary_of(est, covariance_due)
            t, v = summary.time_us, summary.values
        elif est is None:
            t, v = f.time_us, f.estimate_values()
        else:
            t, v = est.time_us, est.values
        if not math.isfinite(sum(v)):  # NaN or inf anywhere (one sum: 0.3 us): the filter's bug, not ours
            def part(i, j):
                return "(" + ", ".join(f"{x:.6g}" for x in v[i:j]) + ")"
            raise FloatingPointError(
                f"{type(f).__name__} gave a non-finite estimate at t = {t / 1e6:.2f} s: position {part(0, 3)}, "
                f"velocity {part(3, 6)}, euler {part(6, 9)}, quaternion {part(9, 13)}, omega {part(13, 16)}")
        data = pack_position_attitude(codec.mav, t, v)
        if slower_due:
            data += codec.pack_all(self._slower_messages(summary))
        return data

    def _slower_outputs(self, est) -> list:
        """The messages of lower rates due with this estimate (an `Estimate`)."""
        return self._slower_messages(summary_of(est, (self.imu_steps - 1) % self.covariance_every == 0))

    def _slower_messages(self, s) -> list:
        """The messages of lower rates due now, from the `OutputSummary` s of this step's estimate
        (with its details when ODOMETRY and ESTIMATOR_STATUS are due)."""
        msgs = []
        t = s.time_us
        k = self.imu_steps - 1  # 0 at the first output, so each slower message starts with it
        if k % self.covariance_every == 0:
            v = s.values  # the floats of position_ned, velocity_ned, quaternion, omega_body, without their arrays
            position_cov, velocity_cov, attitude_cov = s.covariances
            msgs.append(wire.odometry(t, v[0:3], v[9:13], v[3:6], v[13:16], position_cov, attitude_cov, velocity_cov,
                                      sum(c[3] for c in s.channels)))
            msgs.append(self.status_of(s))
        if k % self.heartbeat_every == 0:
            if all(math.isfinite(v) for v in s.origin):  # "first_fix": unknown until the first fix
                msgs.append(wire.gps_global_origin(t, *s.origin))
            msgs.append(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE if s.health.initialised else mavlink.MAV_STATE_STANDBY, 3))
        return msgs

    @staticmethod
    def status(est):
        """ESTIMATOR_STATUS of an estimate. Flags follow the MAVLink definitions: ABS needs GNSS
        now; REL and horizontal velocity survive a GNSS loss for DEAD_RECKONING_US, then
        CONST_POS_MODE; PRED (enough data to enter a position mode) needs GNSS now; vertical
        needs the barometer or GNSS height."""
        return EstimatorCore.status_of(summary_of(est))

    @staticmethod
    def status_of(s):
        """`status` of the estimate whose `OutputSummary` is s."""
        h = s.health
        m = mavlink
        flags = 0
        if h.initialised:
            gnss_last = s.last_time_us["gnss"]
            reckoning = gnss_last is not None and s.time_us - gnss_last <= DEAD_RECKONING_US
            flags |= m.ESTIMATOR_ATTITUDE
            if not h.gnss_lost:
                flags |= (m.ESTIMATOR_POS_HORIZ_ABS | m.ESTIMATOR_PRED_POS_HORIZ_REL
                          | m.ESTIMATOR_PRED_POS_HORIZ_ABS)
            if not h.gnss_lost or reckoning:
                flags |= m.ESTIMATOR_VELOCITY_HORIZ | m.ESTIMATOR_POS_HORIZ_REL
            else:
                flags |= m.ESTIMATOR_CONST_POS_MODE
            if not h.baro_lost or not h.gnss_lost:
                flags |= m.ESTIMATOR_VELOCITY_VERT | m.ESTIMATOR_POS_VERT_ABS
        if any(rejected for name, rejected, _, _ in s.channels if name.startswith("gnss")):
            flags |= m.ESTIMATOR_GPS_GLITCH
        ratios = {name: ratio for name, _, ratio, _ in s.channels}

        def ratio(*names):
            return max((ratios[n] for n in names if n in ratios), default=0.0)

        pc = s.covariances[0]
        return wire.estimator_status(
            s.time_us, flags, ratio("gnss_vel"), ratio("gnss_hpos"), ratio("baro", "gnss_vpos"), ratio("mag"),
            math.sqrt(max(pc[0][0], pc[1][1])), math.sqrt(pc[2][2]))


def _route(core: EstimatorCore | None, name: str, decode, handle):
    """The route of one sensor's messages: decoded (once for the filters beside the flown one,
    through `core`, when given), stamped time_us when given, handed to the filter."""
    def route(msg, time_us) -> bool:
        s = decode(msg) if core is None else core.shared_decode(name, msg, decode)
        handle(s if time_us is None else s._replace(time_us=time_us))
        return False
    return route


def feed_all(core: EstimatorCore, msgs) -> bool:
    """core.feed for every message, the actuator commands only to a filter that takes them."""
    due = False
    takes_control = core.filter.uses_control
    for m in msgs:
        if takes_control or m.get_msgId() != mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            due |= core.feed(m)
    return due


@dataclass
class EstimatorOutput:
    """What one simulator datagram made: the flown filter's datagram (None when no IMU sample
    advanced it; the last one again when the simulator resent a tick already answered) and the
    datagrams of the filters beside it."""

    estimate: bytes | None = None
    beside: list = field(default_factory=list)
    resent: bool = False


class EstimatorNode:
    """make_filter(**kw) -> the flown filter (called again after a jump of the IMU clock); also:
    makers of the filters run beside it. component: the flown filter's (26), the others' follow."""

    def __init__(self, make_filter, also=(), component: int = ESTIMATOR_COMPONENT, covariance_every: int = 10,
                 mid_run_start_us: int | None = MID_RUN_START_US) -> None:
        self.core = EstimatorCore(make_filter, covariance_every=covariance_every, mid_run_start_us=mid_run_start_us)
        self.beside = [EstimatorCore(mk, covariance_every=covariance_every, mid_run_start_us=mid_run_start_us)
                       for mk in also]
        self.beside_codecs = [Codec(SYSTEM_ID, component + 1 + i) for i in range(len(self.beside))]
        # With filters beside the flown one, each message is decoded once for all of them (the
        # built-in sensors' samples, the commanded wrench).
        self._decoded = {} if self.beside else None
        for core in [self.core, *self.beside]:
            core.decoded = self._decoded
        # Never decoded: the truth (the estimator must not read it anyway) and, when no filter
        # takes a control input, the forwarded actuator commands.
        skip = {HSQ_ID}
        if not any(c.filter.uses_control for c in [self.core, *self.beside]):
            skip.add(HAC_ID)
        self.codec = Codec(SYSTEM_ID, component, fast_types=sensor_messages(), skip_ids=frozenset(skip))
        # Each core's call passes over the forwarded commands unless its filter reads them
        # (`EstimatorCore.chain_skips`); a filter beside that reads them gets them parsed.
        for core, codec in zip([self.core, *self.beside], [self.codec, *self.beside_codecs]):
            core.warm_up_chain(codec)
        self.chain = True  # False: every datagram is parsed and fed (the tests compare the two paths)
        self.chained = 0  # the datagrams the flown filter's compiled call took
        self.chained_beside = 0  # the datagrams of filters beside it their calls took (one per filter)
        self.on_estimate = None  # called with every estimate of the flown filter (e.g. a --record file)
        self._last = (None, b"")  # (IMU time, datagram) of the last estimate made
        # A filter's exception (the flown one's or one beside it), as its traceback's text, once
        # one raised: a filter's bug (a user's filter) stops the node's estimates, so the vehicle's
        # EKF failsafe takes over; logged once and announced once (STATUSTEXT "estimator failed: ...").
        self.error: str | None = None
        self._announced = False
        self.received = self.answered = 0

    @property
    def filter(self):
        return self.core.filter

    @property
    def bad_frames(self) -> int:
        return self.codec.stats.bad_frames

    def receive(self, data: bytes) -> EstimatorOutput:
        """One datagram of the simulator's: fed to every filter; their outputs. Once a filter has
        raised (`error`), no estimate again, and one STATUSTEXT saying so."""
        self.received += 1  # calls begun and ended: what the stall watchdog watches (runtime/watchdog.py)
        try:
            if self.error is not None:
                return self._failed_output()
            try:
                return self._receive(data)
            except Exception as err:  # the filter's bug, not the node's: reported, and the vehicle lands
                import traceback
                self.error = "".join(traceback.format_exception(type(err), err, err.__traceback__))
                log.error("the filter %s raised; it gives no estimate from now on (the vehicle's EKF failsafe "
                          "takes over):\n%s", type(self.core.filter).__name__, self.error.rstrip())
                return self._failed_output()
        finally:
            self.answered = self.received

    def _failed_output(self) -> EstimatorOutput:
        out = EstimatorOutput()
        if not self._announced:
            self._announced = True
            kind, sep, text = self.error.strip().splitlines()[-1].partition(": ")
            last = kind.rsplit(".", 1)[-1] + sep + text  # FilterStalled: ..., not runtime.watchdog.FilterStalled
            out.estimate = self.codec.pack_all([mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_CRITICAL, f"estimator failed: {last}"[:50].encode())])
        return out

    def _receive(self, data: bytes) -> EstimatorOutput:
        # Each filter's quiet tick in one compiled call, where it has one and the tick is one; the
        # datagram is parsed only for the filters whose call did not take it.
        estimate = None
        if self.chain and self.on_estimate is None:
            estimate = self.core.chain_datagram(data, self.codec)
            if estimate is not None:
                self.chained += 1
                self._last = (self.core.filter.time_us, estimate)
                if not self.beside:
                    return EstimatorOutput(estimate)
        chained = [None] * len(self.beside)
        if self.chain:
            for i, (core, codec) in enumerate(zip(self.beside, self.beside_codecs)):
                chained[i] = core.chain_datagram(data, codec)
                if chained[i] is not None:
                    self.chained_beside += 1
            if estimate is not None and None not in chained:
                return EstimatorOutput(estimate, chained)
        if self._decoded:
            self._decoded.clear()  # the last datagram's messages
        msgs = self.codec.parse(data)
        out = EstimatorOutput()
        core = self.core
        if estimate is not None:  # the flown filter took it in its call: only the filters beside it are fed
            out.estimate = estimate
        elif feed_all(core, msgs):
            est = None  # made by datagram only when a slower output needs it
            if self.on_estimate is not None:
                est = core.filter.estimate()
                self.on_estimate(est)
            out.estimate = core.datagram(self.codec, est)
            self._last = (core.filter.time_us, out.estimate)
        else:
            # The simulator resends a tick it got no command for; if that is the tick we last
            # answered, our answer may have been lost: the same bytes again.
            imu_t = next((m.time_usec for m in msgs if m.get_type() == "HIGHRES_IMU"), None)
            if imu_t is not None and imu_t == self._last[0] and self._last[1]:
                out.estimate, out.resent = self._last[1], True
        for beside, codec, taken in zip(self.beside, self.beside_codecs, chained):
            if taken is not None:
                out.beside.append(taken)
            elif feed_all(beside, msgs):
                out.beside.append(beside.datagram(codec, None))
        return out


class EstimateRecorder:
    """Full-precision estimates, one JSON line per IMU step, flushed as written."""

    def __init__(self, path: str) -> None:
        self._f = open(path, "w", encoding="utf-8")

    def write(self, est, t_us: int | None = None, origin=None) -> None:
        """One estimate; t_us: its time on another axis than the filter's (replay's log time);
        origin: also write the NED origin (lat deg, lon deg, alt m AMSL) it is about."""
        line = {"t_us": est.time_us if t_us is None else int(t_us), "p_ned": [float(v) for v in est.position_ned],
                "v_ned": [float(v) for v in est.velocity_ned], "euler": [float(v) for v in est.euler],
                "p_var": [float(est.position_cov[i][i]) for i in range(3)]}
        if origin is not None:
            line["origin"] = [float(v) for v in origin]
        self._f.write(json.dumps(line) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()
