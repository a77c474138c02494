"""What a tlog holds, before anything is replayed: message counts and rates, the IMU streams, the
vehicle's armed spans and modes, and the time base of its messages.

Time base. A tlog stamps each record with the recording computer's clock (UNIX microseconds) when
it arrived; over a telemetry radio that is the send time plus a latency that jitters by tenths of
a second (0.35 s between the 5th and 95th percentile on the Omaha fixture), and a simulator run
faster than real time (lockstep) makes it no clock of the flight at all. The autopilot's own time
fields (`time_boot_ms`, `time_usec`) are exact, on its boot clock, which starts again when the
autopilot reboots (and GPS_RAW_INT.time_usec is UNIX time on modern ArduPilot). So `LogClock`:

- a message's own time is its boot-time field; a message without one (HEARTBEAT, SIMSTATE), or
  whose field is on another clock (GPS_RAW_INT more than an hour from the boot clock: UNIX time), gets the
  last boot time seen plus the tlog time elapsed since that message was recorded;
- a boot time that goes back by more than `CLOCK_BACK_US`, or forward by more than
  `CLOCK_FORWARD_US`, against the newest one seen starts a new *segment* (a reboot, a second
  flight, a corrupted stamp): replay starts a new filter there;
- the *log time* is the own time placed on one axis: each segment starts at its first record's
  tlog stamp, counted from the log's first record, and runs on the boot clock from there. It is
  continuous across segments, and the axis telemetry-rate replay's estimates, records and
  figures use.
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

JUMP_US = 5_000_000  # a change of d this large starts a new segment...
CONFIRM = 3  # ...when this many boot-stamped messages in a row agree with the new d
OFFSET_PERCENTILE = 2.0
# time_usec is boot time in these (in GPS_RAW_INT it is UNIX time on modern ArduPilot: judged by d)
BOOT_USEC_TYPES = frozenset(("RAW_IMU", "HIGHRES_IMU", "HIL_STATE_QUATERNION", "GPS_RAW_INT", "ODOMETRY",
                             "ESTIMATOR_STATUS"))
IMU_STREAMS = ("HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")
# ArduPilot's instance numbers (1-based here): RAW_IMU and SCALED_IMU the first, SCALED_IMU2 the second, ...
IMU_INSTANCE = {"RAW_IMU": 1, "SCALED_IMU": 1, "SCALED_IMU2": 2, "SCALED_IMU3": 3}
NOT_A_VEHICLE = frozenset((mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                           mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA))


def own_time_us(m) -> int | None:
    """A message's own time field in microseconds (None: it has none)."""
    t = getattr(m, "time_boot_ms", None)
    if t is not None:
        return int(t) * 1000
    if m.get_type() in BOOT_USEC_TYPES:
        return int(m.time_usec)
    return None


@dataclass(frozen=True)
class ImuStream:
    """One IMU's samples: a message type (and the HIGHRES_IMU `id`), how many, at what rate."""

    msgtype: str
    sensor_id: int | None  # HIGHRES_IMU's id field (MAVLink 2); None for the other types
    count: int
    rate_hz: float

    @property
    def instance(self) -> int:
        """ArduPilot's 1-based IMU number: what `--imu N` selects."""
        return self.sensor_id + 1 if self.sensor_id is not None else IMU_INSTANCE[self.msgtype]

    @property
    def label(self) -> str:
        return self.msgtype + (f" id {self.sensor_id}" if self.sensor_id else "")

    def matches(self, m) -> bool:
        return m.get_type() == self.msgtype and (self.sensor_id is None or getattr(m, "id", 0) == self.sensor_id)


CLOCK_BACK_US = 1_000_000
CLOCK_FORWARD_US = 30_000_000
OTHER_CLOCK_US = 3_600_000_000  # a time field of these types this far from the boot clock is on another (UNIX time)
OTHER_CLOCK_TYPES = frozenset(("GPS_RAW_INT",))


@dataclass
class Segment:
    """A stretch of the log on one boot clock."""

    start_stamp_us: int  # tlog stamp of its first record
    own_start_us: int  # boot time of its first boot-stamped message
    log_start_us: int  # its place on the log-time axis


class LogClock:
    """Own time and log time of each message, fed in recorded order (see the module's docstring)."""

    def __init__(self) -> None:
        self.first_stamp: int | None = None
        self.segments: list[Segment] = []
        self._last_own: int | None = None
        self._last_own_stamp = 0
        self._last_log_us = 0

    def time(self, stamp: int, m) -> tuple[int, int | None, int]:
        """(segment index, own time us or None before the first boot time, log time us)."""
        if self.first_stamp is None:
            self.first_stamp = stamp
        own = own_time_us(m)
        last = self._last_own
        witness = own is not None
        if own is not None and m.get_type() in OTHER_CLOCK_TYPES:
            witness = False  # may be on UNIX time: used where it agrees with the boot clock, never to set it
            if last is None or abs(own - last) > OTHER_CLOCK_US:
                own = None
        if own is None:
            if last is None:
                return 0, None, stamp - self.first_stamp
            own = last + max(0, stamp - self._last_own_stamp)
        elif witness:
            if last is None or not -CLOCK_BACK_US <= own - last <= CLOCK_FORWARD_US:
                # placed by its tlog stamp, never before the log time already reached (a stamp may jump too)
                start = stamp - self.first_stamp
                if self.segments:
                    start = max(start, self._last_log_us + 1)
                self.segments.append(Segment(stamp, own, start))
            if last is None or own > last or own < last - CLOCK_BACK_US:
                self._last_own, self._last_own_stamp = own, stamp
        seg = self.segments[-1] if self.segments else None
        if seg is None:
            return 0, own, stamp - self.first_stamp
        log_us = seg.log_start_us + own - seg.own_start_us
        if log_us > self._last_log_us:
            self._last_log_us = log_us
        return len(self.segments) - 1, own, log_us

    @property
    def description(self) -> str:
        n = len(self.segments)
        if not n:
            return "tlog stamps (no message carries a boot time): microseconds since the log's first record"
        return (f"log time: the autopilot's boot time (time_boot_ms, time_usec), or for a message without one the "
                f"last boot time plus the tlog time since, placed on one axis in microseconds from the log's first "
                f"record (tlog stamp {self.first_stamp} us UNIX); {n} boot clock{'s' if n > 1 else ''}"
                + (", each a new filter" if n > 1 else ""))


@dataclass
class LogSummary:
    path: str
    counts: dict
    rates_hz: dict
    imus: list  # ImuStream, in IMU_STREAMS order, then by id
    first_stamp_us: int
    segments: int  # boot clocks (see LogClock)
    heartbeats: list  # (tlog stamp - first stamp, own time or None, log time, armed, mode) of the vehicle's
    modes: list  # mode names in the order first flown while armed
    announced_origin: tuple | None  # GPS_GLOBAL_ORIGIN of our own live estimator, if it ran
    vehicle: tuple | None  # (system, component) of the vehicle's HEARTBEATs

    def imu(self, instance: int | None):
        """The IMU stream `instance` (1-based, ArduPilot's numbering), default the first present;
        None if the log has none. ValueError naming the streams when `instance` is not there."""
        if instance is None:
            return self.imus[0] if self.imus else None
        found = [s for s in self.imus if s.instance == instance]
        if not found:
            have = ", ".join(f"{s.instance} ({s.label})" for s in self.imus) or "none"
            raise ValueError(f"--imu {instance}: the log has no IMU {instance}; it has {have}")
        return found[0]


def scan(messages, path: str, our_estimator_component: int) -> LogSummary:
    """One pass over (tlog stamp us, message) in recorded order."""
    counts: dict = {}
    first: dict = {}
    last: dict = {}
    imu_keys: dict = {}
    heartbeats = []
    vehicle = None
    origin = None
    clock = LogClock()
    for stamp, m in messages:
        t = m.get_type()
        _, own, log_us = clock.time(stamp, m)
        counts[t] = counts.get(t, 0) + 1
        first.setdefault(t, stamp)
        last[t] = stamp
        if t in IMU_STREAMS:
            key = (t, int(getattr(m, "id", 0)) if t == "HIGHRES_IMU" else None)
            imu_keys[key] = imu_keys.get(key, 0) + 1
        if t == "GPS_GLOBAL_ORIGIN" and origin is None and m.get_srcComponent() == our_estimator_component:
            origin = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        if t == "HEARTBEAT" and m.type not in NOT_A_VEHICLE and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            src = (m.get_srcSystem(), m.get_srcComponent())
            if vehicle is None:
                vehicle = src
            if src == vehicle:
                heartbeats.append((stamp - clock.first_stamp, own, log_us,
                                   bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), mavutil.mode_string_v10(m)))
    rates = {}
    for t, n in counts.items():
        span = (last[t] - first[t]) / 1e6
        rates[t] = (n - 1) / span if n > 1 and span > 0 else 0.0
    imus = []
    for name in IMU_STREAMS:
        for (t, sid), n in sorted(imu_keys.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)):
            if t == name:
                imus.append(ImuStream(t, sid if t == "HIGHRES_IMU" else None, n, rates.get(t, 0.0) * n / counts[t]))
    modes = []
    for *_, armed, mode in heartbeats:
        if armed and mode not in modes:
            modes.append(mode)
    return LogSummary(path, counts, rates, imus, clock.first_stamp or 0, len(clock.segments), heartbeats, modes,
                      origin, vehicle)


def armed_spans(heartbeats, column: int) -> list:
    """(start, end) of the spans the vehicle said it was armed, on the time of `column` of the
    heartbeat records (0 tlog, 1 own, 2 log time)."""
    spans, start = [], None
    for hb in heartbeats:
        t, armed = hb[column], hb[3]
        if t is None:
            continue
        if armed and start is None:
            start = t
        elif not armed and start is not None:
            spans.append((start, t))
            start = None
    if start is not None and heartbeats[-1][column] is not None:
        spans.append((start, heartbeats[-1][column]))
    return spans


def rate_text(summary: LogSummary, types) -> str:
    return ", ".join(f"{t} {summary.rates_hz[t]:.1f} Hz" for t in types if summary.counts.get(t))
