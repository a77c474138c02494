"""The replay runner: a tlog's sensor messages through a filter, as fast as it goes, scored.

The log is read by `mavlink_bridge.tlog.TlogReader` (the project's one reader: MAVLink 1 and 2,
frames decoded by pymavlink, unknown and damaged frames skipped and counted) and first scanned
(`runtime.log_scan`: counts, rates, IMU streams, the vehicle's armed spans and modes). Then one
of two modes, chosen by what the log holds and named in the result with the reason:

- **imu** (the log's IMU at `IMU_MODE_MIN_HZ` or more: this project's own logs, SITL logs at full
  rate): the IMU-driven filter (ins, or seed) in recorded order through the `EstimatorCore` the
  live estimator node runs, one IMU stream only (`--imu N`). Clock: the messages' own time fields
  for logs with HIGHRES_IMU (sim time in ours, so a replay reproduces the live run exactly), the
  tlog's stamps for the others, as before.
- **telemetry** (slower IMU, or none): `estimator.telemetry_kf.TelemetryKf` on what a telemetry
  log carries at its rates: the recording autopilot's ATTITUDE as an attitude measurement,
  GPS_RAW_INT, SCALED_PRESSURE and the accelerometer of the chosen IMU, all on the log time of
  `log_scan.LogClock` (the autopilot's boot clock, a new filter after each reboot) and fed in
  time order.

NED origin: the one our live estimator announced in the log (GPS_GLOBAL_ORIGIN), so that a replay
of our own flight reproduces it; otherwise the first good GNSS fix. The result names it.

Reference, in this order: truth (HIL_STATE_QUATERNION, this project's simulator; SIM_STATE;
SIMSTATE, ArduPilot SITL's, which has no altitude: its vertical reference is then the autopilot's
GLOBAL_POSITION_INT); else the recording autopilot's own estimate (GLOBAL_POSITION_INT or
LOCAL_POSITION_NED, and ATTITUDE). Scored over the flight (armed, from the first moment the
reference is `FLYING_HEIGHT_M` above where it was armed to the last) with the whole log beside it.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

import numpy as np

from mavlink_bridge import wire
from mavlink_bridge.tlog import TlogReader
from quadmodel.rotation import quat_to_euler, wrap_pi

from . import log_scan
from .estimator_node import (ESTIMATOR_COMPONENT, FOREIGN_IMU_TYPES, PREDICTION_SENSOR, EstimateRecorder,
                             EstimatorCore)

TRUTH_TYPES = ("HIL_STATE_QUATERNION", "SIM_STATE", "SIMSTATE")
ESTIMATE_TYPES = ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE")
REFERENCE_TYPES = TRUTH_TYPES + ESTIMATE_TYPES
IMU_MODE_MIN_HZ = 40.0  # an IMU this fast predicts well enough for ins (the seed and ins run at 100 Hz)
FLYING_HEIGHT_M = 1.0
CLOCK_COLUMN = {"tlog": 0, "message": 1, "log": 2}  # a replay clock's column of log_scan's heartbeat records
MIN_SEGMENT_SAMPLES = 10  # a stretch between two jumps of the clock with fewer samples is left out
MODES = ("auto", "imu", "telemetry")
ESTIMATORS = ("auto", "ins", "seed", "telemetry")


def sensor_types() -> tuple:
    """The message types replay feeds the filter: every registered sensor's (`wire.CODECS`), the
    forwarded actuator commands and the foreign IMU messages."""
    return tuple(c.message.msgname for c in wire.CODECS.values()) + ("HIL_ACTUATOR_CONTROLS",) + FOREIGN_IMU_TYPES


def tick_openers() -> tuple:
    """Messages that open a new tick. The live estimator takes its estimate after a whole datagram
    (one tick: IMU, then the other samples of that tick); replay takes it when the next tick opens."""
    return ("HIL_ACTUATOR_CONTROLS", wire.codec_of(PREDICTION_SENSOR).message.msgname) + FOREIGN_IMU_TYPES


class ReplayError(Exception):
    """A log that cannot be replayed; the message is one sentence naming what is missing."""


SCORE_FIELDS = ("compared", "position_rmse_m", "horizontal_rmse_m", "vertical_rmse_m", "seed_score_m",
                "max_position_error_m", "attitude_rmse_deg", "nees_mean", "nees_samples")


@dataclass
class ReplayResult:
    log: str
    estimator: str
    clock: str  # "message", "tlog" (imu mode) or "log" (telemetry mode)
    reference: str  # "truth (...)" or "autopilot estimate (...)" or "none"
    mode: str = "imu"  # "imu" or "telemetry"
    mode_reason: str = ""
    imu: str = ""  # the IMU stream used, e.g. "RAW_IMU (IMU 1 of 1, 1.3 Hz)"
    time_base: str = ""
    origin: dict = field(default_factory=dict)  # lat_deg, lon_deg, alt_m (AMSL), source
    messages: int = 0
    sensor_counts: dict = field(default_factory=dict)
    ignored_types: int = 0
    estimates: int = 0
    duration_s: float = 0.0
    scored_over: str = "the whole log"
    flight_s: list = field(default_factory=list)  # [start, end] of the scored flight, s on the clock
    modes: list = field(default_factory=list)  # the vehicle's modes while armed
    compared: int = 0
    position_rmse_m: float = math.nan
    horizontal_rmse_m: float = math.nan
    vertical_rmse_m: float = math.nan
    seed_score_m: float = math.nan
    attitude_rmse_deg: dict = field(default_factory=dict)
    max_position_error_m: float = math.nan
    nees_mean: float = math.nan  # position NEES against the reference (not truth unless it is)
    nees_samples: int = 0
    whole_log: dict = field(default_factory=dict)  # the same numbers over the whole log
    notes: list = field(default_factory=list)
    dropped: dict = field(default_factory=dict)
    filter_restarts: int = 0  # jumps of the clock: each started a new filter

    def as_dict(self) -> dict:
        return asdict(self)

    def table(self) -> str:
        head = [
            f"replay of {self.log} with {self.estimator} (mode {self.mode}: {self.mode_reason}): {self.messages} "
            f"messages, {self.estimates} estimates over {self.duration_s:.1f} s",
            f"  IMU: {self.imu or 'none'}; sensors used: {self.sensor_counts}; dropped by the filter: {self.dropped}"
            + (f"; the clock jumped {self.filter_restarts} time{'s' if self.filter_restarts > 1 else ''}, each "
               f"starting a new filter" if self.filter_restarts else ""),
            f"  time base: {self.time_base}",
        ]
        if self.origin:
            o = self.origin
            head.append(f"  NED origin: {o['lat_deg']:.7f} deg, {o['lon_deg']:.7f} deg, {o['alt_m']:.2f} m AMSL "
                        f"({o['source']})")
        if not self.compared:
            why = (f"the log has none of {', '.join(REFERENCE_TYPES[:-1])}"
                   if self.reference == "none" else f"{self.reference} never overlaps the estimates in time")
            return "\n".join(head + [f"  no error to report: {why}."] + [f"  note: {n}" for n in self.notes])
        lines = head + [f"  reference: {self.reference}",
                        f"  scored over {self.scored_over}" + (f" (modes {', '.join(self.modes)})" if self.modes else "")]
        w = self.whole_log
        cols = [("flight" if self.flight_s else "whole log", asdict(self))] + ([("whole log", w)] if self.flight_s and w else [])
        lines.append("  " + " " * 30 + "".join(f"{name:>14}" for name, _ in cols))

        def row(label, get, fmt):
            vals = []
            for _, d in cols:
                v = get(d)
                vals.append(f"{'n/a':>14}" if v is None or (isinstance(v, float) and not math.isfinite(v))
                            else f"{v:>14{fmt}}")
            lines.append(f"  {label:<30}" + "".join(vals))

        row("comparisons", lambda d: d.get("compared"), "d")
        row("position RMSE (m)", lambda d: d.get("position_rmse_m"), ".3f")
        row("  horizontal (m)", lambda d: d.get("horizontal_rmse_m"), ".3f")
        row("  vertical (m)", lambda d: d.get("vertical_rmse_m"), ".3f")
        row("seed score (m)", lambda d: d.get("seed_score_m"), ".3f")
        row("max position error (m)", lambda d: d.get("max_position_error_m"), ".3f")
        for axis in ("roll", "pitch", "yaw"):
            row(f"{axis} RMSE (deg)", lambda d, a=axis: (d.get("attitude_rmse_deg") or {}).get(a), ".2f")
        row("position NEES, mean (3 dof)", lambda d: d.get("nees_mean"), ".2f")
        return "\n".join(lines + [f"  note: {n}" for n in self.notes])


# ---- what the log holds, and which mode ------------------------------------------------------------
def _messages(path: str):
    """(record stamp us, message) of every message of the log, in recorded order."""
    if not os.path.exists(path):
        raise ReplayError(f"{path}: no such file.")
    try:
        reader = TlogReader(path)
    except OSError as err:
        raise ReplayError(f"{path}: cannot read it ({err.strerror}).") from None
    return reader.messages()


def summarise(path: str) -> log_scan.LogSummary:
    return log_scan.scan(_messages(path), path, ESTIMATOR_COMPONENT, log_scan.find_vehicle(_messages(path)))


def choose_mode(summary, stream, estimator_name: str, mode: str) -> tuple[str, str, str]:
    """(mode, why, filter name) for this log: imu mode when the IMU is fast enough to predict
    with, else telemetry; --estimator and --mode as given win, and the reason says so."""
    if mode not in MODES:
        raise ReplayError(f"mode must be one of {', '.join(MODES)}, got {mode!r}.")
    if estimator_name not in ESTIMATORS:
        import estimator
        try:
            estimator.resolve(estimator_name)  # a filter of the user's: IMU-driven, as ins
        except ValueError as err:
            raise ReplayError(f"{err}.") from None
    rate = f"{stream.label} at {stream.rate_hz:.1f} Hz" if stream else "no IMU"
    if estimator_name == "telemetry" or mode == "telemetry":
        if mode == "imu":
            raise ReplayError("--mode imu needs an IMU-driven filter (ins or seed), not telemetry.")
        if estimator_name not in ("auto", "telemetry"):
            raise ReplayError(f"--mode telemetry runs the telemetry filter, not {estimator_name}: leave out one of "
                              f"the two.")
        return "telemetry", f"chosen ({rate} in the log)", "telemetry"
    if estimator_name not in ("auto", "telemetry") or mode == "imu":
        if stream is None:
            raise ReplayError(f"{summary.path}: no IMU messages (HIGHRES_IMU, RAW_IMU or SCALED_IMU*), which the "
                              f"{estimator_name if estimator_name != 'auto' else 'ins'} filter needs to predict; the log has "
                              f"{', '.join(sorted(summary.counts)) or 'nothing'}.")
        why = f"chosen ({rate}" + (f", below the {IMU_MODE_MIN_HZ:g} Hz an IMU-driven filter needs: expect it to "
                                    f"diverge)" if stream.rate_hz < IMU_MODE_MIN_HZ else ")")
        return "imu", why, estimator_name if estimator_name != "auto" else "ins"
    if stream is not None and stream.rate_hz >= IMU_MODE_MIN_HZ:
        return "imu", f"{rate}, fast enough to predict with", "ins"
    slow = (f"{rate}, too slow to predict with (an IMU-driven filter needs {IMU_MODE_MIN_HZ:g} Hz)" if stream
            else "no IMU in the log")
    return "telemetry", (f"{slow}; from {log_scan.rate_text(summary, ('ATTITUDE', 'GPS_RAW_INT', 'SCALED_PRESSURE'))}"
                         ), "telemetry"


def _reference_kind(counts: dict) -> tuple[str, str | None, str | None, str | None]:
    """(description, position type, vertical type, attitude type) of the best reference the log has."""
    if counts.get("HIL_STATE_QUATERNION"):
        return "truth (HIL_STATE_QUATERNION)", "HIL_STATE_QUATERNION", "HIL_STATE_QUATERNION", "HIL_STATE_QUATERNION"
    if counts.get("SIM_STATE"):
        return "truth (SIM_STATE)", "SIM_STATE", "SIM_STATE", "SIM_STATE"
    est_pos = next((t for t in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED") if counts.get(t)), None)
    if counts.get("SIMSTATE"):
        vertical = est_pos
        text = "truth (SIMSTATE" + (f"; it has no altitude: vertical against the autopilot's {vertical})" if vertical
                                    else "; it has no altitude: no vertical reference)")
        return text, "SIMSTATE", vertical, "SIMSTATE"
    if est_pos:
        att = "ATTITUDE" if counts.get("ATTITUDE") else None
        return f"autopilot estimate ({est_pos}" + (", ATTITUDE)" if att else ")"), est_pos, est_pos, att
    return "none", None, None, None


def _reference_sample(m):
    """(position: ("geo", lat, lon, alt) / ("ned", x, y, z) / None, horizontal only?, euler or None)."""
    t = m.get_type()
    if t == "HIL_STATE_QUATERNION":
        return ("geo", *wire.geodetic(m)), False, quat_to_euler(m.attitude_quaternion)
    if t == "SIM_STATE":
        if getattr(m, "lat_int", 0) or getattr(m, "lon_int", 0):
            lat, lon = m.lat_int * 1e-7, m.lon_int * 1e-7
        else:
            lat, lon = m.lat, m.lon
        return ("geo", lat, lon, m.alt), False, (m.roll, m.pitch, m.yaw)
    if t == "SIMSTATE":
        return ("geo", m.lat * 1e-7, m.lng * 1e-7, math.nan), True, (m.roll, m.pitch, m.yaw)
    if t == "GLOBAL_POSITION_INT":
        return ("geo", *wire.geodetic(m)), False, None
    if t == "LOCAL_POSITION_NED":
        return ("ned", m.x, m.y, m.z), False, None
    if t == "ATTITUDE":
        return None, False, (m.roll, m.pitch, m.yaw)
    return None, False, None


class _Series:
    """What a replay collects on one time axis: estimates and reference samples."""

    def __init__(self) -> None:
        self.t, self.p, self.e, self.cov = [], [], [], []
        self.ref_pos, self.ref_vert, self.ref_att = [], [], []  # (t_us, segment, kind/NED..., values)

    def take(self, est, t_us: int) -> None:
        self.t.append(t_us)
        self.p.append(np.array(est.position_ned, dtype=float))
        self.e.append(np.array(est.euler, dtype=float))
        self.cov.append(np.array(est.position_cov, dtype=float))


# ---- the replay ----------------------------------------------------------------------------------
def replay(path: str, make_filter=None, estimator_name: str = "auto", record_path: str | None = None,
           imu: int | None = None, mode: str = "auto", series_out: dict | None = None,
           filter_options: dict | None = None) -> ReplayResult:
    """Replay the log at `path` and score it (see the module's docstring).

    make_filter(origin, foreign) -> the IMU-mode filter (default: `estimator.make(name)`); origin is
    what our live estimator announced in the log, else "first_fix"; foreign is True for logs
    replayed on the tlog clock (another autopilot's: the world's magnetic field is not theirs).
    imu: ArduPilot's 1-based IMU number (default the first in the log). series_out, if a dict,
    receives the time series the figures of `--report` are drawn from. filter_options: keyword
    options of the telemetry filter."""
    summary = summarise(path)
    if not summary.counts:
        raise ReplayError(f"{path}: no MAVLink message in it; is it a tlog (8-byte time stamps, then frames)?")
    try:
        stream = summary.imu(imu)
    except ValueError as err:
        raise ReplayError(f"{path}: {err}.") from None
    if make_filter is not None and estimator_name == "auto" and mode == "auto":
        # a caller's own IMU filter: imu mode when the log allows, else the telemetry filter
        chosen, why, name = choose_mode(summary, stream, "auto", "auto")
        name = "ins" if chosen == "imu" else name
    else:
        chosen, why, name = choose_mode(summary, stream, estimator_name, mode)
    reference = _reference_kind(summary.counts)
    result = ReplayResult(os.path.basename(path), name, "", reference[0], chosen, why)
    if stream is not None:
        result.imu = f"{stream.label} (IMU {stream.instance} of {len(summary.imus)}, {stream.rate_hz:.1f} Hz)"
    series = _Series()
    if chosen == "imu":
        if make_filter is None:
            import estimator

            def make_filter(origin, foreign):
                learn = {"learn_mag_field": True} if foreign and name == "ins" else {}
                return estimator.make(name, origin=origin, **learn)
        core = _replay_imu(path, summary, stream, make_filter, result, series, reference, record_path)
        filters = {0: core.filter}
    else:
        filters = _replay_telemetry(path, summary, stream, result, series, reference, record_path, filter_options or {})
    result.modes = list(summary.modes)
    last = filters[max(filters)]
    if not series.t:
        raise ReplayError(_no_estimate(path, chosen, last, summary))
    est = last.estimate()
    result.dropped = {k: s.dropped for k, s in est.sensors.items() if s.dropped}
    result.duration_s = (series.t[-1] - series.t[0]) / 1e6
    frame = getattr(filters[min(filters)], "frame", None)
    if frame is not None:
        source = "announced by this project's estimator in the log" if summary.announced_origin else "the first good GNSS fix"
        result.origin = {"lat_deg": frame.lat0_deg, "lon_deg": frame.lon0_deg, "alt_m": frame.alt0_m, "source": source}
    frames = {seg: getattr(f, "frame", None) for seg, f in filters.items()}  # each boot clock's filter's NED frame
    _score_all(result, series, reference, frames, summary)
    _notes(result, reference, chosen, summary)
    if series_out is not None:
        series_out.update(_series_arrays(series, frames))
    return result


def _no_estimate(path, chosen, filt, summary) -> str:
    if chosen == "telemetry":
        missing = [t for t in ("GPS_RAW_INT", "ATTITUDE") if not summary.counts.get(t)]
        if missing:
            return (f"{path}: the telemetry-rate filter needs a GNSS position (GPS_RAW_INT) and an attitude "
                    f"(ATTITUDE), and the log has no {' and no '.join(missing)}.")
        return f"{path}: the filter produced no estimate: no GNSS fix with an attitude ({_drops(filt)})."
    return f"{path}: the filter produced no estimate: every IMU sample was dropped ({_drops(filt)})."


def _replay_imu(path, summary, stream, make_filter, result, series, reference, record_path):
    """The IMU-driven filter in recorded order, through the live estimator's core."""
    has_highres = summary.counts.get("HIGHRES_IMU", 0) > 0
    clock = "message" if has_highres else "tlog"
    result.clock = clock
    result.time_base = ("the messages' own time fields (sim time in this project's logs)" if clock == "message"
                        else "tlog stamps: microseconds since the log's first record")
    origin, foreign = summary.announced_origin or "first_fix", clock == "tlog"
    core = EstimatorCore(lambda: make_filter(origin, foreign))
    recorder = _Recorder(record_path, result) if record_path else None
    sensor_msg_types, openers = frozenset(sensor_types()), frozenset(tick_openers())
    imu_types = frozenset(("HIGHRES_IMU",) + FOREIGN_IMU_TYPES)
    ref_types = _reference_types(reference)
    frame_of_autopilot = _autopilot_frame(summary)
    t0_tlog = None
    due = False

    def take_estimate():
        est = core.filter.estimate()
        series.take(est, est.time_us)
        if recorder is not None:
            recorder.write(est, est.time_us)

    try:
        for t_tlog, m in _messages(path):
            result.messages += 1
            mtype = m.get_type()
            if t0_tlog is None:
                t0_tlog = t_tlog
            t_override = None if clock == "message" else t_tlog - t0_tlog
            if mtype in sensor_msg_types:
                if mtype in imu_types and not stream.matches(m):
                    continue  # another IMU's samples: one stream only, never interleaved
                result.sensor_counts[mtype] = result.sensor_counts.get(mtype, 0) + 1
                if due and mtype in openers:
                    take_estimate()  # the previous tick's aiding samples are all in: as the live process
                    due = False
                due |= core.feed(m, t_override)
            elif mtype in ref_types:
                if m.get_srcComponent() == ESTIMATOR_COMPONENT:
                    continue  # our own live estimator's output: what is being replayed, not a reference
                t_ref = t_override if clock == "tlog" else log_scan.own_time_us(m)
                if t_ref is not None:
                    _add_reference(series, reference, m, t_ref, 0, frame_of_autopilot)
            else:
                result.ignored_types += 1
        if due:
            take_estimate()
    finally:
        if recorder is not None:
            recorder.close()
    result.estimates = len(series.t)
    result.filter_restarts = core.filter_restarts
    return core


def _reference_types(reference) -> frozenset:
    return frozenset(t for t in reference[1:] if t) | ({"ATTITUDE"} if reference[3] == "ATTITUDE" else set())


def _add_reference(series, reference, m, t_us: int, segment: int, autopilot_frame=None) -> None:
    """Keep m's reference position and attitude; samples that are not one (an autopilot's
    GLOBAL_POSITION_INT at 0, 0 before it has a position, NaN fields) are left out."""
    _, pos_type, vert_type, att_type = reference
    mtype = m.get_type()
    pos, horizontal_only, euler = _reference_sample(m)
    if pos is not None:
        if pos[0] == "geo" and (pos[1] == 0 and pos[2] == 0 or not (math.isfinite(pos[1]) and math.isfinite(pos[2]))):
            pos = None
        elif pos[0] == "ned":
            if not all(math.isfinite(v) for v in pos[1:]):
                pos = None
            elif autopilot_frame is not None:
                pos = ("geo", *autopilot_frame.to_geodetic(*pos[1:]))
    if euler is not None and not all(math.isfinite(a) for a in euler):
        euler = None
    if mtype == pos_type and pos is not None:
        series.ref_pos.append((t_us, segment, pos))
    if mtype == vert_type and pos is not None and not horizontal_only:
        series.ref_vert.append((t_us, segment, pos))
    if mtype == att_type and euler is not None:
        series.ref_att.append((t_us, euler))


def _replay_telemetry(path, summary, stream, result, series, reference, record_path, options) -> list:
    """The telemetry-rate filter over the log's samples in log-time order, a new one per boot clock."""
    from estimator.telemetry_kf import AttitudeSample, TelemetryKf
    origin = summary.announced_origin or "first_fix"
    result.clock = "log"
    clock = summary.clock
    if clock.jumps_ignored > clock.witnesses / 2:
        raise ReplayError(f"{path}: the autopilot's time fields jump: {clock.jumps_ignored} of its {clock.witnesses} "
                          f"boot times are out of line with those around them, which leaves no clock to replay on.")
    ref_types = _reference_types(reference)
    frame_of_autopilot = _autopilot_frame(summary)
    samples = []  # (log us, order, segment, kind, sample)
    for i, (t_tlog, m) in enumerate(_messages(path)):
        result.messages += 1
        mtype = m.get_type()
        seg, own, log_us = clock.time(i)
        # the chosen IMU stream, and the vehicle's other sensors only: never a companion's or another vehicle's
        imu = stream is not None and stream.matches(m)
        used = imu or (mtype not in log_scan.IMU_STREAMS and summary.from_vehicle(m))
        if not used:
            pass
        elif imu:
            sample = wire.scaled_imu_sample(m, log_us) if mtype != "HIGHRES_IMU" else wire.codec_of("imu").decode(m)._replace(time_us=log_us)
            samples.append((log_us, len(samples), seg, "on_imu", sample))
        elif mtype == "GPS_RAW_INT":
            samples.append((log_us, len(samples), seg, "on_gnss", wire.gnss_sample(m)._replace(time_us=log_us)))
        elif mtype == "SCALED_PRESSURE":
            samples.append((log_us, len(samples), seg, "on_baro", wire.baro_sample(m)._replace(time_us=log_us)))
        elif mtype == "ATTITUDE" and m.get_srcComponent() != ESTIMATOR_COMPONENT:
            samples.append((log_us, len(samples), seg, "on_attitude",
                            AttitudeSample(log_us, (m.roll, m.pitch, m.yaw), (m.rollspeed, m.pitchspeed, m.yawspeed))))
        else:
            used = False
        if used:
            result.sensor_counts[mtype] = result.sensor_counts.get(mtype, 0) + 1
        if mtype in ref_types and m.get_srcComponent() != ESTIMATOR_COMPONENT and (
                summary.from_vehicle(m) or mtype in TRUTH_TYPES):
            _add_reference(series, reference, m, log_us, seg, frame_of_autopilot)
        elif not used:
            result.ignored_types += 1
    result.time_base = clock.description
    if clock.jumps_ignored:
        result.notes.append(f"{clock.jumps_ignored} boot time{'s' if clock.jumps_ignored > 1 else ''} out of line "
                            f"with those around {'them' if clock.jumps_ignored > 1 else 'it'} taken as wrong and "
                            f"placed by the tlog stamp")
    # by boot clock, then time: each segment is one filter's, never interleaved with another's
    samples.sort(key=lambda s: (s[2], s[0], s[1]))
    per_segment: dict = {}
    for s in samples:
        per_segment[s[2]] = per_segment.get(s[2], 0) + 1
    kept = {seg for seg, n in per_segment.items() if n >= MIN_SEGMENT_SAMPLES}
    if per_segment and not kept:
        raise ReplayError(f"{path}: the autopilot's time fields jump {len(per_segment) - 1} times (back by more "
                          f"than 1 s or ahead by more than 30 s), so no stretch of the log holds "
                          f"{MIN_SEGMENT_SAMPLES} samples on one clock.")
    if len(kept) < len(per_segment):
        result.notes.append(f"{len(per_segment) - len(kept)} stretches of the log between jumps of the "
                            f"autopilot's clock had fewer than {MIN_SEGMENT_SAMPLES} samples and were left out")
        samples = [s for s in samples if s[2] in kept]
    recorder = _Recorder(record_path, result) if record_path else None
    filters, filt, segment = {}, None, None
    try:
        for t_us, _, seg, handler, sample in samples:
            if seg != segment:
                # one NED origin for the whole log: a later boot's filter starts on the first one's
                previous = next((f.frame for f in filters.values() if f.frame is not None), None)
                filt = filters[seg] = _telemetry_filter(TelemetryKf, previous or origin, options)
                segment = seg
            if getattr(filt, handler)(sample) and filt.initialised:
                est = filt.estimate()
                series.take(est, t_us)
                if recorder is not None:
                    recorder.write(est, t_us)
    finally:
        if recorder is not None:
            recorder.close()
    result.estimates = len(series.t)
    result.filter_restarts = max(0, len(filters) - 1)
    return filters or {0: _telemetry_filter(TelemetryKf, origin, options)}


def _telemetry_filter(cls, origin, options):
    try:
        return cls(origin=origin, **options)
    except (TypeError, ValueError) as err:
        raise ReplayError(f"telemetry filter options: {err}.") from None


def _autopilot_frame(summary):
    """The NED frame of the recording autopilot's LOCAL_POSITION_NED (its GPS_GLOBAL_ORIGIN), if known."""
    from quadmodel.geodesy import LocalFrame
    return LocalFrame(*summary.autopilot_origin) if summary.autopilot_origin else None


class _Recorder(EstimateRecorder):
    """--record: a header line naming the time base and the mode, then one line per estimate with
    its NED origin (lat, lon, alt AMSL), so the file can be scored against the log independently."""

    def __init__(self, path: str, result: ReplayResult) -> None:
        super().__init__(path)
        r = result
        self._f.write(_json_line({"log": r.log, "estimator": r.estimator, "mode": r.mode, "clock": r.clock,
                                  "time_base": r.time_base, "t_us": None}))
        self._f.flush()

    def write(self, est, t_us: int) -> None:
        super().write(est, t_us=t_us, origin=est.origin)


def _json_line(obj) -> str:
    import json
    return json.dumps(obj) + "\n"


def _drops(filt) -> str:
    est = filt.estimate()
    return ", ".join(f"{k}: {s.last_drop_reason}" for k, s in est.sensors.items() if s.dropped) or "no reason given"


# ---- scoring ---------------------------------------------------------------------------------------
def _interp(t_query, t_ref, values):
    """Linear interpolation of rows of values at t_query (inside the reference's span only)."""
    values = np.asarray(values, dtype=float)
    return np.column_stack([np.interp(t_query, t_ref, values[:, i]) for i in range(values.shape[1])])


def _ned(samples, frames) -> tuple[np.ndarray, np.ndarray]:
    """(t_us, NED rows) of reference position samples, each in the frame of its segment's filter
    (samples of a segment without a filter, or whose filter never had a fix, are left out)."""
    t, rows = [], []
    for t_us, seg, pos in samples:
        frame = frames.get(seg)
        if frame is None:
            continue
        t.append(t_us)
        if pos[0] == "geo":
            lat, lon, alt = pos[1:]
            n, e, d = frame.to_ned(lat, lon, alt if math.isfinite(alt) else frame.alt0_m)
            rows.append((n, e, d if math.isfinite(alt) else math.nan))
        else:
            rows.append(pos[1:])
    return np.array(t, dtype=float), np.array(rows, dtype=float).reshape(-1, 3)


def _reference_at(series, frames, est_t):
    """Reference position (N, 3; NaN where none), attitude (N, 3 or None) at the estimates' times."""
    ref = np.full((len(est_t), 3), math.nan)
    t, ned = _ned(series.ref_pos, frames)
    if len(t):
        inside = (est_t >= t[0]) & (est_t <= t[-1])
        if inside.any():
            ref[inside, 0:2] = _interp(est_t[inside], t, ned[:, 0:2])
        if series.ref_vert:
            tv, nedv = _ned(series.ref_vert, frames)
            ok = np.isfinite(nedv[:, 2])
            if len(tv) and ok.any():
                tv, zv = tv[ok], nedv[ok, 2]
                inside = (est_t >= tv[0]) & (est_t <= tv[-1])
                ref[inside, 2] = np.interp(est_t[inside], tv, zv)
    att = None
    if series.ref_att:
        ta = np.array([r[0] for r in series.ref_att], dtype=float)
        a = np.unwrap(np.array([r[1] for r in series.ref_att], dtype=float), axis=0)
        att = np.full((len(est_t), 3), math.nan)
        inside = (est_t >= ta[0]) & (est_t <= ta[-1])
        if inside.any():
            att[inside] = _interp(est_t[inside], ta, a)
    return ref, att


def _flight_mask(summary, clock: str, est_t, ref):
    """(mask, spans, what) of the estimates in the flight: armed (the vehicle's HEARTBEATs), from
    the first moment the reference is FLYING_HEIGHT_M above its height at arming to the last
    ("flight"); without a vertical reference to tell the flight from the ground, the armed spans
    ("armed"). mask None: no armed span."""
    spans = log_scan.armed_spans(summary.heartbeats, CLOCK_COLUMN[clock])
    if not spans:
        return None, [], None
    mask = np.zeros(len(est_t), bool)
    up = -ref[:, 2]
    if not np.isfinite(up).any():
        for start, end in spans:
            mask |= (est_t >= start) & (est_t <= end)
        return mask, spans, "armed"
    flights = []
    for start, end in spans:
        armed = (est_t >= start) & (est_t <= end) & np.isfinite(up)
        if not armed.any():
            continue
        idx = np.flatnonzero(armed)
        base = up[idx[0]]
        flying = idx[up[idx] > base + FLYING_HEIGHT_M]
        if len(flying):
            mask[flying[0]:flying[-1] + 1] = True
            flights.append((est_t[flying[0]], est_t[flying[-1]]))
    return mask, flights, "flight"


def _scores(est_t, est_p, est_e, est_cov, ref, att, mask) -> dict:
    out = {k: math.nan for k in SCORE_FIELDS}
    out.update(compared=0, attitude_rmse_deg={}, nees_samples=0)
    have = mask & np.isfinite(ref[:, 0])
    if not have.any():
        return out
    e = est_p[have] - ref[have]
    vert = np.isfinite(e[:, 2])
    out["compared"] = int(have.sum())
    out["horizontal_rmse_m"] = float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))
    if vert.all():
        out["position_rmse_m"] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
        out["seed_score_m"] = float(np.sum(np.mean(np.abs(e), axis=0)))
        out["max_position_error_m"] = float(np.max(np.linalg.norm(e, axis=1)))
    if vert.any():
        out["vertical_rmse_m"] = float(np.sqrt(np.mean(e[vert, 2] ** 2)))
    if vert.all():
        covs = est_cov[have]
        nees = []
        for err, c in zip(e, covs):
            try:
                nees.append(float(err @ np.linalg.solve(c, err)))
            except np.linalg.LinAlgError:
                pass
        nees = [v for v in nees if math.isfinite(v)]
        if nees:
            out["nees_mean"], out["nees_samples"] = float(np.mean(nees)), len(nees)
    if att is not None:
        ok = mask & np.isfinite(att[:, 0])
        if ok.any():
            d = np.vectorize(wrap_pi)(est_e[ok] - att[ok])
            rms = np.degrees(np.sqrt(np.mean(d * d, axis=0)))
            out["attitude_rmse_deg"] = {"roll": float(rms[0]), "pitch": float(rms[1]), "yaw": float(rms[2])}
    return out


def _score_all(result, series, reference, frames, summary) -> None:
    if reference[1] is None or not any(f is not None for f in frames.values()):
        return
    est_t = np.array(series.t, dtype=float)
    est_p, est_e, est_cov = np.array(series.p), np.array(series.e), np.array(series.cov)
    ref, att = _reference_at(series, frames, est_t)
    whole = _scores(est_t, est_p, est_e, est_cov, ref, att, np.ones(len(est_t), bool))
    mask, flights, what = _flight_mask(summary, result.clock, est_t, ref)
    if mask is not None and mask.any():
        scored = _scores(est_t, est_p, est_e, est_cov, ref, att, mask)
        result.flight_s = [flights[0][0] / 1e6, flights[-1][1] / 1e6]
        how = (f"the flight: armed and more than {FLYING_HEIGHT_M:g} m above the arming height" if what == "flight"
               else "the armed spans (no vertical reference to tell the flight from the ground)")
        result.scored_over = how + ", " + ", ".join(f"{a / 1e6:.1f}-{b / 1e6:.1f} s" for a, b in flights)
        result.whole_log = whole
    else:
        scored = whole
        result.scored_over = ("the whole log (the vehicle's HEARTBEAT never says armed)" if mask is None else
                              f"the whole log (armed, but never {FLYING_HEIGHT_M:g} m above the arming height)")
    for k in SCORE_FIELDS:
        setattr(result, k, scored[k])


def _notes(result, reference, mode, summary=None) -> None:
    desc = reference[0]
    if desc.startswith("truth (SIMSTATE") and reference[2]:
        result.notes.append(f"SIMSTATE has no altitude: the vertical errors, and the NEES with them, are against "
                            f"the autopilot's {reference[2]}, not truth")
    if reference[1] == "LOCAL_POSITION_NED" and summary is not None and not summary.autopilot_origin:
        result.notes.append("the log has no GPS_GLOBAL_ORIGIN of the autopilot's: its LOCAL_POSITION_NED is taken "
                            "as about the same origin as the filter's (the first good GNSS fix)")
    if desc.startswith("autopilot"):
        result.notes.append("the reference is the recording autopilot's own estimate, not truth: the errors and "
                            "the NEES say how far the two filters disagree")
    if mode == "telemetry" and reference[3] == "ATTITUDE":
        result.notes.append("the filter takes the log's ATTITUDE as its attitude measurement, so the attitude "
                            "errors against that same ATTITUDE are circular; only attitude against truth counts")


def _series_arrays(series, frames) -> dict:
    est_t = np.array(series.t, dtype=float)
    ref, att = _reference_at(series, frames, est_t)
    cov = np.array(series.cov)
    return {"t_s": est_t / 1e6, "est_p": np.array(series.p), "est_euler": np.array(series.e),
            "sigma3_m": 3.0 * np.sqrt(np.maximum(np.stack([cov[:, i, i] for i in range(3)], axis=1), 0.0)),
            "ref_p": ref, "ref_euler": att}
