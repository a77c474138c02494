"""The replay runner: a tlog's sensor messages through the estimator's core, as fast as it goes, scored.

The log is read by `mavlink_bridge.tlog.TlogReader` (the project's one reader: MAVLink 1 and 2,
frames decoded by pymavlink, unknown and damaged frames skipped and counted) and fed in recorded
order to the `EstimatorCore` the live estimator node runs. Clock: logs with HIGHRES_IMU (ours, or any SITL-style log) are replayed on the
messages' own time fields, which are sim time in our logs, so a replay reproduces the live
run exactly; other logs (RAW_IMU / SCALED_IMU at telemetry rates) on the tlog's receive
timestamps, because autopilots fill GPS_RAW_INT.time_usec with GPS time and IMU times with boot
time, which cannot be mixed.

NED origin: the one our live estimator announced in the log (GPS_GLOBAL_ORIGIN), so that a
replay of our own flight reproduces it; otherwise the first good GNSS fix.

Reference, in this order: the simulator's truth (HIL_STATE_QUATERNION); else the recording
autopilot's own estimate (GLOBAL_POSITION_INT for position, ATTITUDE for attitude; or
LOCAL_POSITION_NED, taken as sharing our origin). The result says which one it used.
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

import numpy as np

from mavlink_bridge import wire
from mavlink_bridge.tlog import TlogReader
from quadmodel.rotation import quat_to_euler, wrap_pi

from .estimator_node import (ESTIMATOR_COMPONENT, FOREIGN_IMU_TYPES, PREDICTION_SENSOR, EstimateRecorder,
                             EstimatorCore)

REFERENCE_TYPES = ("HIL_STATE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE")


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


@dataclass
class ReplayResult:
    log: str
    estimator: str
    clock: str  # "message" or "tlog"
    reference: str  # "truth (HIL_STATE_QUATERNION)" or "autopilot estimate (...)" or "none"
    messages: int = 0
    sensor_counts: dict = field(default_factory=dict)
    ignored_types: int = 0
    estimates: int = 0
    compared: int = 0
    duration_s: float = 0.0
    position_rmse_m: float = math.nan
    horizontal_rmse_m: float = math.nan
    vertical_rmse_m: float = math.nan
    seed_score_m: float = math.nan
    attitude_rmse_deg: dict = field(default_factory=dict)
    max_position_error_m: float = math.nan
    dropped: dict = field(default_factory=dict)
    filter_restarts: int = 0  # jumps of the IMU clock: each started a new filter

    def as_dict(self) -> dict:
        return asdict(self)

    def table(self) -> str:
        head = [
            f"replay of {self.log} with {self.estimator} ({self.clock} clock): {self.messages} messages, "
            f"{self.estimates} estimates over {self.duration_s:.1f} s",
            f"  sensors used: {self.sensor_counts}; dropped by the filter: {self.dropped}"
            + (f"; {self.filter_restarts} jumps of the IMU clock, each starting a new filter" if self.filter_restarts else ""),
        ]
        if not self.compared:
            why = ("the log has no HIL_STATE_QUATERNION, GLOBAL_POSITION_INT or LOCAL_POSITION_NED"
                   if self.reference == "none" else f"{self.reference} never overlaps the estimates in time")
            return "\n".join(head + [f"  no error to report: {why}."])
        att = ", ".join(f"{k} {v:.2f}" for k, v in self.attitude_rmse_deg.items())
        return "\n".join(head + [
            f"  reference: {self.reference} ({self.compared} comparisons)",
            f"  position RMSE {self.position_rmse_m:.3f} m (horizontal {self.horizontal_rmse_m:.3f}, "
            f"vertical {self.vertical_rmse_m:.3f}); seed score {self.seed_score_m:.3f} m; "
            f"max error {self.max_position_error_m:.3f} m",
            f"  attitude RMSE (deg): {att or 'n/a'}",
        ])


def _messages(path: str):
    """(record stamp us, message) of every message of the log, in recorded order."""
    if not os.path.exists(path):
        raise ReplayError(f"{path}: no such file.")
    try:
        reader = TlogReader(path)
    except OSError as err:
        raise ReplayError(f"{path}: cannot read it ({err.strerror}).") from None
    return reader.messages()


def _scan(path: str) -> tuple[dict, tuple | None]:
    """Message counts by type, and the NED origin our live estimator announced (if it ran)."""
    counts: dict = {}
    origin = None
    for _, m in _messages(path):
        t = m.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "GPS_GLOBAL_ORIGIN" and origin is None and m.get_srcComponent() == ESTIMATOR_COMPONENT:
            origin = wire.geodetic(m)
    return counts, origin


def replay(path: str, make_filter, estimator_name: str = "ins", record_path: str | None = None) -> ReplayResult:
    """make_filter(origin, foreign) -> a filter. origin is what our live estimator announced in
    the log (GPS_GLOBAL_ORIGIN from component 26), else "first_fix"; foreign is True for logs
    replayed on the tlog clock (another autopilot's: the world's magnetic field is not theirs)."""
    counts, announced_origin = _scan(path)
    has_highres = counts.get("HIGHRES_IMU", 0) > 0
    imu_types = [t for t in ("HIGHRES_IMU",) + FOREIGN_IMU_TYPES if counts.get(t)]
    if not imu_types:
        raise ReplayError(f"{path}: no IMU messages (HIGHRES_IMU, RAW_IMU or SCALED_IMU*), "
                          f"which the estimator needs to predict; the log has {', '.join(sorted(counts)) or 'nothing'}.")
    clock = "message" if has_highres else "tlog"
    if counts.get("HIL_STATE_QUATERNION"):
        reference = "truth (HIL_STATE_QUATERNION)"
    elif counts.get("GLOBAL_POSITION_INT") or counts.get("LOCAL_POSITION_NED"):
        pos = "GLOBAL_POSITION_INT" if counts.get("GLOBAL_POSITION_INT") else "LOCAL_POSITION_NED"
        reference = f"autopilot estimate ({pos}" + (", ATTITUDE)" if counts.get("ATTITUDE") else ")")
    else:
        reference = "none"
    origin, foreign = announced_origin or "first_fix", clock == "tlog"
    core = EstimatorCore(lambda: make_filter(origin, foreign))
    recorder = EstimateRecorder(record_path) if record_path else None
    result = ReplayResult(os.path.basename(path), estimator_name, clock, reference)
    sensor_msg_types, openers = frozenset(sensor_types()), frozenset(tick_openers())
    est_t, est_p, est_e = [], [], []
    ref_pos, ref_att = [], []  # (t_us, lat/lon/alt or ned), (t_us, euler)
    t0_tlog = None
    due = False

    def take_estimate():
        est = core.filter.estimate()
        est_t.append(est.time_us)
        est_p.append(np.array(est.position_ned, dtype=float))
        est_e.append(np.array(est.euler, dtype=float))
        if recorder is not None:
            recorder.write(est)

    try:
        for t_tlog, m in _messages(path):
            result.messages += 1
            mtype = m.get_type()
            if t0_tlog is None:
                t0_tlog = t_tlog
            t_override = None if clock == "message" else t_tlog - t0_tlog
            if mtype in sensor_msg_types:
                result.sensor_counts[mtype] = result.sensor_counts.get(mtype, 0) + 1
                if due and mtype in openers:
                    take_estimate()  # the previous tick's aiding samples are all in: as the live process
                    due = False
                due |= core.feed(m, t_override)
            elif mtype in REFERENCE_TYPES:
                if m.get_srcComponent() == ESTIMATOR_COMPONENT:
                    continue  # our own live estimator's output: what is being replayed, not a reference
                t_ref = _reference_time(m, clock, t_override)
                if mtype == "HIL_STATE_QUATERNION":
                    ref_pos.append((t_ref, "geo", wire.geodetic(m)))
                    ref_att.append((t_ref, quat_to_euler(m.attitude_quaternion)))
                elif reference.startswith("autopilot"):
                    if mtype == "GLOBAL_POSITION_INT" and "GLOBAL_POSITION_INT" in reference:
                        ref_pos.append((t_ref, "geo", wire.geodetic(m)))
                    elif mtype == "LOCAL_POSITION_NED" and "LOCAL_POSITION_NED" in reference:
                        ref_pos.append((t_ref, "ned", (m.x, m.y, m.z)))
                    elif mtype == "ATTITUDE":
                        ref_att.append((t_ref, (m.roll, m.pitch, m.yaw)))
            else:
                result.ignored_types += 1
        if due:
            take_estimate()
    finally:
        if recorder is not None:
            recorder.close()
    result.estimates = len(est_t)
    result.filter_restarts = core.filter_restarts
    if not est_t:
        raise ReplayError(f"{path}: the filter produced no estimate: every IMU sample was dropped "
                          f"({_drops(core.filter)}).")
    est = core.filter.estimate()
    result.dropped = {k: s.dropped for k, s in est.sensors.items() if s.dropped}
    result.duration_s = (est_t[-1] - est_t[0]) / 1e6
    if ref_pos:
        frame = getattr(core.filter, "frame", None)
        _score(result, np.array(est_t), np.array(est_p), np.array(est_e), ref_pos, ref_att, frame)
    return result


def _reference_time(m, clock: str, t_override):
    if clock == "tlog":
        return t_override
    if hasattr(m, "time_usec"):
        return int(m.time_usec)
    return int(m.time_boot_ms) * 1000


def _drops(filt) -> str:
    est = filt.estimate()
    return ", ".join(f"{k}: {s.last_drop_reason}" for k, s in est.sensors.items() if s.dropped) or "no reason given"


def _interp(t_query, t_ref, values):
    """Linear interpolation of rows of values at t_query (inside the reference's span only)."""
    values = np.asarray(values, dtype=float)
    return np.column_stack([np.interp(t_query, t_ref, values[:, i]) for i in range(values.shape[1])])


def _score(result, est_t, est_p, est_e, ref_pos, ref_att, frame) -> None:
    if frame is None:
        return
    t_ref = np.array([r[0] for r in ref_pos], dtype=float)
    ned = np.array([frame.to_ned(*r[2]) if r[1] == "geo" else r[2] for r in ref_pos])
    inside = (est_t >= t_ref[0]) & (est_t <= t_ref[-1])
    if not np.any(inside):
        return
    p_ref = _interp(est_t[inside], t_ref, ned)
    e = est_p[inside] - p_ref
    result.compared = int(np.sum(inside))
    result.position_rmse_m = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
    result.horizontal_rmse_m = float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1))))
    result.vertical_rmse_m = float(np.sqrt(np.mean(e[:, 2] ** 2)))
    result.seed_score_m = float(np.sum(np.mean(np.abs(e), axis=0)))
    result.max_position_error_m = float(np.max(np.linalg.norm(e, axis=1)))
    if ref_att:
        ta = np.array([r[0] for r in ref_att], dtype=float)
        att = np.unwrap(np.array([r[1] for r in ref_att], dtype=float), axis=0)
        inside_a = (est_t >= ta[0]) & (est_t <= ta[-1])
        if np.any(inside_a):
            a_ref = _interp(est_t[inside_a], ta, att)
            d = np.vectorize(wrap_pi)(est_e[inside_a] - a_ref)
            rms = np.degrees(np.sqrt(np.mean(d * d, axis=0)))
            result.attitude_rmse_deg = {"roll": float(rms[0]), "pitch": float(rms[1]), "yaw": float(rms[2])}
