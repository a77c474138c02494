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
    source: tuple = (0, 0)  # (system, component) that sent it: another sender's copy is another stream

    @property
    def instance(self) -> int:
        """ArduPilot's 1-based IMU number: what `--imu N` selects."""
        return self.sensor_id + 1 if self.sensor_id is not None else IMU_INSTANCE[self.msgtype]

    @property
    def label(self) -> str:
        return (self.msgtype + (f" id {self.sensor_id}" if self.sensor_id else "")
                + f" from {self.source[0]}/{self.source[1]}")

    def matches(self, m) -> bool:
        return (m.get_type() == self.msgtype and (self.sensor_id is None or getattr(m, "id", 0) == self.sensor_id)
                and (m.get_srcSystem(), m.get_srcComponent()) == self.source)


CLOCK_BACK_US = 1_000_000
CLOCK_FORWARD_US = 30_000_000
CONFIRM = 3  # a jump of the boot clock is a new clock when the next CONFIRM - 1 boot times agree with it
OTHER_CLOCK_TYPES = frozenset(("GPS_RAW_INT",))


class LogClock:
    """Own time and log time of every message of a log, by its index in recorded order (see the
    module's docstring), worked out once from (stamp, own time, witness) of each message: a
    witness is a boot-time field of the vehicle's own messages, the only ones that set the clock."""

    def __init__(self, records) -> None:
        n = len(records)
        self.segment = [0] * n
        self.own: list = [None] * n
        self.log_us = [0] * n
        self.first_stamp = records[0][0] if n else 0
        self.jumps_ignored = 0  # single boot times out of line with those around them (left timeless)
        witnesses = [i for i, (_, own, w) in enumerate(records) if w and own is not None]
        self.witnesses = len(witnesses)
        accepted, starts = set(), set()  # witnesses on the clock, and those that start a new one
        last = None
        for k, i in enumerate(witnesses):
            own = records[i][1]
            if last is None or -CLOCK_BACK_US <= own - last <= CLOCK_FORWARD_US:
                accepted.add(i)
                if last is None:
                    starts.add(i)
                if last is None or own > last:
                    last = own
                continue
            ahead = [records[j][1] for j in witnesses[k + 1:k + CONFIRM]]
            if len(ahead) == CONFIRM - 1 and all(-CLOCK_BACK_US <= t - own <= CLOCK_FORWARD_US
                                                 and not -CLOCK_BACK_US <= t - last <= CLOCK_FORWARD_US for t in ahead):
                accepted.add(i)  # a new clock: a reboot, a second flight
                starts.add(i)
                last = own
            else:
                self.jumps_ignored += 1
        self.segments = 0
        seg_own0 = seg_log0 = None
        last_own = None  # the newest boot time on the current clock, and its tlog stamp
        last_own_stamp = 0
        last_log = 0
        for i, (stamp, own, witness) in enumerate(records):
            if i in starts:
                self.segments += 1
                # placed by its tlog stamp, never before the log time already reached (stamps jump too)
                seg_own0 = own
                seg_log0 = stamp - self.first_stamp if self.segments == 1 else max(stamp - self.first_stamp,
                                                                                   last_log + 1)
                last_own = None
            if i in accepted:
                if last_own is None or own > last_own:
                    last_own, last_own_stamp = own, stamp
            elif last_own is None:
                own = None
            elif own is None or witness or abs(own - last_own) > CLOCK_FORWARD_US:
                # no boot time of its own (or a wrong one): the last one plus the tlog time since
                own = last_own + max(0, stamp - last_own_stamp)
            # else: another sender's field on the boot clock (our simulator's, GPS_RAW_INT of older firmware): kept
            self.segment[i] = max(0, self.segments - 1)
            self.own[i] = own
            if own is None or seg_own0 is None:
                self.log_us[i] = stamp - self.first_stamp
            else:
                self.log_us[i] = seg_log0 + own - seg_own0
            last_log = max(last_log, self.log_us[i])

    def time(self, i: int) -> tuple[int, int | None, int]:
        """(segment index, own time us or None before the first boot time, log time us) of message i."""
        return self.segment[i], self.own[i], self.log_us[i]

    @property
    def description(self) -> str:
        n = self.segments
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
    rates_hz: dict  # by type: 1 / the median interval of its own time fields, else count over the tlog span
    imus: list  # ImuStream, in IMU_STREAMS order, then by id
    clock: LogClock
    heartbeats: list  # (tlog stamp - first stamp, own time or None, log time, armed, mode) of the vehicle's
    modes: list  # mode names in the order first flown while armed
    announced_origin: tuple | None  # GPS_GLOBAL_ORIGIN of our own live estimator, if it ran
    autopilot_origin: tuple | None  # GPS_GLOBAL_ORIGIN of the recording autopilot (its LOCAL_POSITION_NED's)
    vehicle: tuple | None  # (system, component) of the vehicle's HEARTBEATs

    def imu(self, instance: int | None):
        """The IMU stream `instance` (1-based, ArduPilot's numbering), default the first: of the
        lowest instance, the fastest stream (a simulator's 100 Hz samples rather than the vehicle's
        10 Hz telemetry copies of them); None if the log has none. ValueError naming the streams
        when `instance` is not there."""
        if instance is None:
            if not self.imus:
                return None
            lowest = min(s.instance for s in self.imus)
            return max((s for s in self.imus if s.instance == lowest), key=lambda s: s.rate_hz)
        found = sorted((s for s in self.imus if s.instance == instance), key=lambda s: -s.rate_hz)
        if not found:
            have = ", ".join(f"{s.instance} ({s.label})" for s in self.imus) or "none"
            raise ValueError(f"--imu {instance}: the log has no IMU {instance}; it has {have}")
        return found[0]

    def from_vehicle(self, m) -> bool:
        """Whether m comes from the vehicle (every message does when the log has no vehicle HEARTBEAT)."""
        return self.vehicle is None or (m.get_srcSystem(), m.get_srcComponent()) == self.vehicle


def _is_vehicle_heartbeat(m) -> bool:
    return (m.get_type() == "HEARTBEAT" and m.type not in NOT_A_VEHICLE
            and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID)


def find_vehicle(messages):
    """(system, component) of the first vehicle HEARTBEAT (an autopilot's, not a ground station's,
    a companion's or our estimator's), None without one."""
    for _, m in messages:
        if _is_vehicle_heartbeat(m):
            return m.get_srcSystem(), m.get_srcComponent()
    return None


def scan(messages, path: str, our_estimator_component: int, vehicle=None) -> LogSummary:
    """One pass over (tlog stamp us, message) in recorded order; vehicle: `find_vehicle`'s."""
    counts: dict = {}
    first: dict = {}
    last: dict = {}
    own_times: dict = {}  # type (or IMU key) -> own times, for the rates
    imu_keys: dict = {}
    beats = []  # (index, stamp, armed, mode)
    origin = autopilot_origin = None
    records = []
    for i, (stamp, m) in enumerate(messages):
        t = m.get_type()
        own = own_time_us(m)
        mine = vehicle is None or (m.get_srcSystem(), m.get_srcComponent()) == vehicle
        records.append((stamp, own, mine and t not in OTHER_CLOCK_TYPES))
        counts[t] = counts.get(t, 0) + 1
        first.setdefault(t, stamp)
        last[t] = stamp
        if own is not None and mine:
            own_times.setdefault(t, []).append(own)
        if t in IMU_STREAMS:
            key = (t, int(getattr(m, "id", 0)) if t == "HIGHRES_IMU" else None, m.get_srcSystem(), m.get_srcComponent())
            imu_keys[key] = imu_keys.get(key, 0) + 1
            if own is not None:
                own_times.setdefault(key, []).append(own)
        if t == "GPS_GLOBAL_ORIGIN":
            o = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
            if m.get_srcComponent() == our_estimator_component:
                origin = origin or o
            elif mine:
                autopilot_origin = autopilot_origin or o
        if _is_vehicle_heartbeat(m) and (vehicle is None or (m.get_srcSystem(), m.get_srcComponent()) == vehicle):
            beats.append((i, stamp, bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), mavutil.mode_string_v10(m)))
    clock = LogClock(records)
    heartbeats = [(stamp - clock.first_stamp, clock.own[i], clock.log_us[i], armed, mode)
                  for i, stamp, armed, mode in beats]
    rates = {}
    for t, n in counts.items():
        span = (last[t] - first[t]) / 1e6
        rates[t] = _rate(own_times.get(t), (n - 1) / span if n > 1 and span > 0 else 0.0)
    imus = []
    for name in IMU_STREAMS:
        for key, n in sorted(imu_keys.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0, kv[0][2], kv[0][3])):
            t, sid, sysid, comp = key
            if t == name:
                imus.append(ImuStream(t, sid if t == "HIGHRES_IMU" else None, n, _rate(own_times.get(key), 0.0),
                                      (sysid, comp)))
    modes = []
    for *_, armed, mode in heartbeats:
        if armed and mode not in modes:
            modes.append(mode)
    return LogSummary(path, counts, rates, imus, clock, heartbeats, modes, origin, autopilot_origin, vehicle)


def _rate(own_times, fallback: float) -> float:
    """1 / the median positive interval of a stream's own times (gaps and copies do not move it)."""
    if not own_times or len(own_times) < 2:
        return fallback
    d = [b - a for a, b in zip(own_times, own_times[1:]) if b > a]
    if not d:
        return fallback
    d.sort()
    return 1e6 / d[len(d) // 2]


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
