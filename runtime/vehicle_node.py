"""The vehicle as a node: `VehicleFace` (the autopilot's MAVLink face) behind the tick sequencing.

Timing. Tick k is decided once the simulator's datagram of tick k and the estimator's estimate
of tick k are both in: the autopilot steps at t_k and the command goes out stamped
t_k + delay x 10 ms. `delay_ticks` = 1 (the default: the report's unit delay, and the simulator
flies tick k+1 while the estimator and the vehicle work on tick k) or 0 (the same tick). With
delay 1, the command for the first tick the vehicle sees is its current output (motors off)
sent at once. The delay is fixed, so a lockstep flight is deterministic. If the estimate of tick
k has not come `estimate_wait_s` of wall time after the sensors, the tick is decided without
it (the EKF failsafe counts such ticks in sim time); while the estimator stays silent the wait
shrinks to `silent_wait_s`, so a dead estimator costs 0.5 s of sim time, not minutes. In real
time the wait is at most half a tick of the simulator's clock (`realtime`).
"""
from __future__ import annotations

import logging
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.interface import Estimate
from mavlink_bridge.codec import Codec, pack_hil_actuator_controls
from mavlink_bridge.vehicle import COMPONENT_ID, SYSTEM_ID, VehicleFace
from quadmodel.samples import ImuSample
from runtime import chains

log = logging.getLogger("vehicle")
TICK_US = 10_000

# What the simulator and the estimator send every tick: decoded by the codec's struct path. The
# command frame the simulator forwards says which of ours acted over the last tick (the
# autopilot's measure of the commands acting in their tick, `Autopilot.command_arrival`); the
# truth in its datagram is not the vehicle's business.
INTERNAL_MESSAGES = (mavlink.MAVLink_highres_imu_message, mavlink.MAVLink_scaled_pressure_message,
                     mavlink.MAVLink_gps_raw_int_message, mavlink.MAVLink_local_position_ned_message,
                     mavlink.MAVLink_attitude_message, mavlink.MAVLink_estimator_status_message,
                     mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_hil_actuator_controls_message)
INTERNAL_SKIP = frozenset({mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_ODOMETRY})
CHAIN_SKIP_IDS = tuple(sorted(INTERNAL_SKIP))  # the compiled reads' two skipped ids
_SKIP_A, _SKIP_B = CHAIN_SKIP_IDS
# the quiet reads' ImuSample and Estimate made by tuple.__new__ itself, as their classes' __new__
# (a Python function each, 0.1 us a call) would make them
_new_tuple = tuple.__new__
# a ground station's messages read by struct (the rest by pymavlink): its heartbeat and the
# lockstep sync's answer, which come every second and at every sync
GCS_FAST_MESSAGES = (mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_timesync_message)
IMU_ID = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
LPN_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class VehicleNode:
    """The vehicle as a node: the simulator's and the estimator's datagrams and the ground
    stations' go in as they arrive (`receive_sim`, `receive_estimator`, `receive_gcs`); `advance`
    decides every tick that is ready; command frames for the simulator go to `command_sink` when a
    runner set one, else wait in `commands`, and telemetry datagrams for the ground stations wait
    in `telemetry`, until the runner takes them. Wall time comes in as an argument (`now`,
    seconds): the node reads no clock.

    Each datagram is kept, keyed by its tick, until that tick is decided; then the simulator's
    datagram of tick k, the estimator's of tick k and the autopilot's step at t_k happen in that
    order, whatever order the datagrams arrived in. The vehicle's state at each decision is thus
    a function of the two streams alone, which makes a lockstep flight deterministic and lets an
    in-process run (`runtime.lockstep`) reproduce a flight over UDP exactly.
    """

    def __init__(self, face: VehicleFace, delay_ticks: int = 1,
                 estimate_wait_s: float = 0.05, silent_wait_s: float = 0.002, gcs_sync_ticks: int = 0,
                 gcs_sync_wait_s: float = 10.0, realtime: bool = False) -> None:
        """estimate_wait_s: how long (wall) a tick waits for its estimate before it is decided
        without one. In lockstep nothing is lost by waiting (the simulator waits too), so give
        it seconds there: a scheduler stall then never becomes sim time flown without an
        estimate, and only an estimator that is really gone costs the wait once, then
        silent_wait_s per tick until it is back.

        gcs_sync_ticks > 0: the ground-station sync of scripted flights. After deciding every
        gcs_sync_ticks-th tick k (tick 0 included) the vehicle sends its telemetry and a
        TIMESYNC request with ts1 = t_k in ns, and decides nothing more until a ground station
        answers that request (TIMESYNC, tc1 != 0, ts1 echoed): the simulated clock stands while
        the script reads and acts, and every message the script sent before its answer has
        been applied before tick k+1. A script that acts only on what it has read (and answers
        after acting) thus flies the same flight every time. Without an answer in
        gcs_sync_wait_s of wall time the vehicle goes on, and says so.

        realtime: the simulator flies on the wall clock and holds the last command it has. A
        command for tick k+1 that comes after the simulator flew k+1 is of no use, so a tick
        whose estimate is lost waits at most half of the simulator's tick period (measured from
        the sensors' arrivals) before it is decided on the last estimate and the vehicle's own
        attitude, never the whole estimate_wait_s (50 ms: 25 ticks at 5x held on one command)."""
        self.face = face
        # The internal links: the simulator's and the estimator's datagrams parsed (their per-tick
        # messages by struct), our command frames to the simulator numbered.
        self.internal = Codec(SYSTEM_ID, COMPONENT_ID, fast_types=INTERNAL_MESSAGES, skip_ids=INTERNAL_SKIP)
        # The ground-station link: telemetry and replies framed (and signed, with signing on),
        # ground stations' datagrams parsed by pymavlink but for the unsigned frames of
        # GCS_FAST_MESSAGES (signing reads each frame's bytes, which both keep).
        self.gcs = Codec(SYSTEM_ID, COMPONENT_ID, fast_types=GCS_FAST_MESSAGES)
        if face.signing is not None:
            face.signing.attach(self.gcs.mav)
        # The quiet ticks' datagrams read by compiled code (`runtime.kernels.vehicle_sim_datagram`
        # and `vehicle_estimate_datagram`): the simulator's IMU sample and forwarded command, the
        # estimator's estimate, with the checks of the parse and of `wire.imu_sample`; any other
        # datagram is parsed as always. False: every datagram parsed (the tests compare the two).
        self.chain = True
        self.chained = 0  # the datagrams read that way
        self._kernels = chains()
        self._f32 = np.zeros(1, dtype=np.float32)
        self._u32 = self._f32.view(np.uint32)
        self._kernels.warm_up_vehicle()  # loaded (or compiled) now, not at the first tick
        self.commands: list[bytes] = []  # frames for the simulator, in order (`take_commands`)
        # command_sink(frame), if a runner sets it: each command frame handed over the moment it is
        # decided, before the tick's telemetry is made (over UDP the simulator flies on while the
        # vehicle works on; `take_commands` then has nothing). The frames and their order are the
        # same either way. It must not raise: it runs inside the tick's decision (the vehicle
        # process's sends ignore the socket's errors).
        self.command_sink = None
        self.telemetry: list[bytes] = []  # datagrams for every ground station, in order (`take_telemetry`)
        self.delay_ticks = delay_ticks
        self.estimate_wait_s = estimate_wait_s
        self.silent_wait_s = silent_wait_s
        # tick -> (wall time it came, its messages: a list, or a quiet datagram's compiled read)
        self._sim_q: dict[int, tuple[float, list | tuple]] = {}
        self._est_q: dict[int, list | tuple] = {}  # tick -> the estimate's messages, or (Estimate, datagram)
        self._sent: dict[int, bytes] = {}  # command stamp -> frame (for the simulator's resends)
        self._next_tick: int | None = None
        self._last_sim_tick = -1
        self.estimator_silent = False
        self.realtime = realtime
        self.tick_wall_s: float | None = None  # real time: wall seconds per tick of the simulator (smoothed)
        self._last_arrival: tuple[int, float] | None = None
        self._applied_estimate = -1  # the tick of the newest estimate given to the autopilot
        self.late_estimates = 0  # real time: applied after their tick was decided
        self.last_estimate_wall = -1e9
        self.last_tick_wall = -math.inf
        self.ticks = 0
        self.ticks_without_estimate = 0
        self.lost_estimates = 0  # of those, ticks whose estimate was lost or late while others came
        self._lost_said, self._lost_said_wall = 0, -1e9
        self.step_errors = 0
        self.bugs = 0  # ground-station messages whose handling failed
        self.gcs_sync_ticks = gcs_sync_ticks
        self.gcs_sync_wait_s = gcs_sync_wait_s
        self._sync: tuple[int, float] | None = None  # (ts1 ns awaited, wall time asked)
        # After one sync goes unanswered the requests go on but are not waited for, until a ground
        # station answers one again: a script that died costs one wait, not one per sync.
        self._sync_abandoned = False

    # --- in -----------------------------------------------------------------------------------------
    def receive_sim(self, data: bytes, now: float) -> None:
        """A datagram from the simulator (sensors of one tick), arrived at wall time now."""
        if self.chain:
            if type(data) is not bytes:
                data = bytes(data)
            code, t, stamp, at, end, gyro, accel, mag, temperature = self._kernels.vehicle_sim_datagram(
                np.frombuffer(data, np.uint8), _SKIP_A, _SKIP_B, self._f32, self._u32)
            if code == self._kernels.QUIET:  # kept for its tick as (sample, stamp, frame), as on_sim_imu takes them
                self.chained += 1
                self._sim_tick(t, (_new_tuple(ImuSample, (t, gyro, accel, mag, temperature)), stamp, data[at:end]), now)
                return
        self._on_sim(self.internal.parse(data), now)

    def receive_estimator(self, data: bytes, now: float) -> None:
        """A datagram from the estimator (its estimate of one tick), arrived at wall time now."""
        if self.chain:
            if type(data) is not bytes:
                data = bytes(data)
            code, ms, p_ned, v_ned, euler, omega_body = self._kernels.vehicle_estimate_datagram(
                np.frombuffer(data, np.uint8), _SKIP_A, _SKIP_B, self._f32, self._u32)
            if code == self._kernels.QUIET:  # kept for its tick as (Estimate, datagram)
                self.chained += 1
                t = ms * 1000
                self._estimate_tick(t, (_new_tuple(Estimate, (t, p_ned, v_ned, euler, omega_body)), data), now)
                return
        self._on_estimator(self.internal.parse(data), now)

    def receive_gcs(self, data: bytes, now: float) -> tuple[list, bytes]:
        """A ground station's datagram: (its valid messages, the reply datagram for its sender).
        A message whose handling fails is dropped with the error logged; the vehicle goes on."""
        msgs = self.gcs.parse(data)
        face, frames = self.face, []
        for m in msgs:
            try:
                replies = face.handle_gcs(m, face.now_us, now)
                frames += [self.gcs.pack(r) for r in replies]
            except Exception:
                self.bugs += 1
                if self.bugs <= 5:
                    log.exception("internal error handling %s (message dropped; the vehicle goes on)", m.get_type())
        return msgs, b"".join(frames)

    # --- out ----------------------------------------------------------------------------------------
    def send_gcs(self, msgs) -> None:
        """Messages for every ground station, framed as one datagram."""
        if msgs:
            self.telemetry.append(self.gcs.pack_all(msgs))

    def take_commands(self) -> list[bytes]:
        out, self.commands = self.commands, []
        return out

    def take_telemetry(self) -> list[bytes]:
        out, self.telemetry = self.telemetry, []
        return out

    @property
    def waiting_for_sync(self) -> int | None:
        """ts1 (ns) of the ground-station sync the vehicle waits for before its next tick, if any."""
        return self._sync[0] if self._sync is not None else None

    @property
    def sync_abandoned(self) -> bool:
        """A sync went unanswered: the requests go on unwaited until a ground station answers one."""
        return self._sync_abandoned

    @property
    def bad_frames(self) -> int:
        return self.internal.stats.bad_frames + self.gcs.stats.bad_frames

    # --- the ticks ----------------------------------------------------------------------------------
    def _send_command(self, stamp_us: int, commands) -> None:
        frame = pack_hil_actuator_controls(self.internal.mav, stamp_us, commands, self.face.autopilot.armed)
        self._sent[stamp_us] = frame
        if len(self._sent) > 8:
            del self._sent[min(self._sent)]
        self._command_out(frame)

    def _command_out(self, frame: bytes) -> None:
        if self.command_sink is not None:
            self.command_sink(frame)
        else:
            self.commands.append(frame)

    def _on_sim(self, msgs, now: float) -> None:
        tick = next((m.time_usec for m in msgs if m.get_msgId() == IMU_ID), None)
        if tick is None:  # no IMU in this datagram: nothing to decide on; hold the command
            others = [m for m in msgs if m.get_msgId() == mavlink.MAVLINK_MSG_ID_STATUSTEXT]
            if others:
                self.face.on_sim(others)
            return
        self._sim_tick(tick, msgs, now)

    def _sim_tick(self, tick: int, msgs, now: float) -> None:
        """The simulator's datagram of tick: its messages (a list), or a quiet one's compiled read."""
        if self._next_tick is not None and tick < self._next_tick - 100 * TICK_US:
            # A clock more than a second back: a restarted simulator (or a second run). Followed as
            # a new clock, before the test for resends below would take it for an old tick.
            log.warning("simulator clock went back to %.2f s: following it", tick / 1e6)
            self._next_tick, self._last_sim_tick, self._last_arrival = None, -1, None
            self._applied_estimate = -1
            self._sim_q.clear()
            self._est_q.clear()
        if tick <= self._last_sim_tick:
            if tick in self._sent:
                self._command_out(self._sent[tick])  # a resend: our command for it was lost
            return
        self._last_sim_tick = tick
        if self.realtime:
            last = self._last_arrival
            if last is not None and 0 < tick - last[0] <= 10 * TICK_US:
                per_tick = (now - last[1]) * TICK_US / (tick - last[0])
                if self.tick_wall_s is None:
                    self.tick_wall_s = per_tick
                else:  # a stall (a slip of the simulator's clock) counts as two ticks' worth at most
                    self.tick_wall_s = 0.95 * self.tick_wall_s + 0.05 * min(per_tick, 2 * self.tick_wall_s)
            self._last_arrival = (tick, now)
        if self._next_tick is None:
            self._next_tick = tick
            self._sent.clear()
            # An estimate may beat the simulator's datagram of the same tick here (the simulator
            # sends to the estimator first, or is preempted between its two sends): kept for its
            # tick, only the older ones dropped. Dropped, the first tick waited estimate_wait_s
            # (2 s in lockstep) and was decided without it.
            for t in [t for t in self._est_q if t < tick]:
                del self._est_q[t]
            if self.delay_ticks:
                self._send_command(tick, self.face.autopilot.commands)
        if tick >= self._next_tick:
            self._sim_q[tick] = (now, msgs)

    def _on_estimator(self, msgs, now: float) -> None:
        tick = next((m.time_boot_ms * 1000 for m in msgs if m.get_msgId() == LPN_ID), None)
        if tick is None:
            self.face.on_estimator(msgs)  # heartbeats, an origin: no estimate to sequence
            return
        self._estimate_tick(tick, msgs, now)

    def _estimate_tick(self, tick: int, msgs, now: float) -> None:
        """The estimator's datagram of tick: its messages (a list), or a quiet one's compiled read."""
        self.last_estimate_wall = now
        if self._next_tick is None:  # before the simulator's first datagram: kept for it (a few at most)
            if len(self._est_q) < 8:
                self._est_q[tick] = msgs
        elif tick >= self._next_tick:
            self._est_q[tick] = msgs
        elif self.realtime and tick > self._applied_estimate:
            # Real time: the estimate of a tick already decided without it. Still the newest the
            # vehicle has, so it is applied now, for the next decision (the autopilot knows its
            # age); dropping every late one would starve an estimator slower than half a tick.
            self._applied_estimate = tick
            self.late_estimates += 1
            self._apply_estimator(msgs)

    def _apply_estimator(self, msgs) -> None:
        if type(msgs) is list:
            self.face.on_estimator(msgs)
        elif self.face.estimate_parts_pending:  # parts of estimates in other datagrams: the long way
            self.face.on_estimator(self.internal.parse(msgs[1]))
        else:
            self.face.on_estimate(msgs[0])

    def _decide(self, tick: int, now: float) -> None:
        face = self.face
        _, sim_msgs = self._sim_q.pop(tick)
        if type(sim_msgs) is list:
            face.on_sim(sim_msgs)
        else:
            face.on_sim_imu(*sim_msgs)
        est_msgs = self._est_q.pop(tick, None)
        if est_msgs is not None:
            self._applied_estimate = tick
            self._apply_estimator(est_msgs)
        try:
            commands = face.step(tick, now)
        except Exception:  # a bug in the autopilot: say so, land level, and keep the ticks going
            self.step_errors += 1
            if self.step_errors <= 5:
                log.exception("autopilot step failed at t = %.2f s: landing", tick / 1e6)
            commands = face.autopilot.emergency_commands(tick)
        self._send_command(tick + self.delay_ticks * TICK_US, commands)
        try:
            out = face.telemetry(tick) + face.poll(tick)
        except Exception:  # a bug in telemetry: the tick is decided all the same
            self.step_errors += 1
            if self.step_errors <= 5:
                log.exception("telemetry failed at t = %.2f s", tick / 1e6)
            out = []
        if self.gcs_sync_ticks and (tick // TICK_US) % self.gcs_sync_ticks == 0:
            ts1 = tick * 1000
            out.append(mavlink.MAVLink_timesync_message(0, ts1))
            if self._sync_abandoned and self.face.sync_replies:
                self._sync_abandoned = False
                self.face.sync_replies.clear()
                log.warning("a ground station answers the sync again: waiting for it from t = %.2f s", tick / 1e6)
            if not self._sync_abandoned:
                self._sync = (ts1, now)
        if out:  # (a quiet tick has nothing for the ground stations)
            self.send_gcs(out)
        self.ticks += 1
        self.last_tick_wall = now
        self._next_tick = tick + TICK_US
        if self._sim_q or self._est_q:  # real time: ticks the vehicle missed (in lockstep both are empty here)
            for q in (self._sim_q, self._est_q):
                for old in [k for k in q if k < tick]:
                    del q[old]

    def _synced(self, now: float) -> float | None:
        """None when no ground-station sync is pending; else the wall time to give up waiting."""
        ts1, asked = self._sync
        if ts1 in self.face.sync_replies:
            self.face.sync_replies.clear()
            self._sync = None
            return None
        if now - asked < self.gcs_sync_wait_s:
            return asked + self.gcs_sync_wait_s
        log.warning("no ground station answered the sync of t = %.2f s in %.0f s: going on without waiting "
                    "until one answers again", ts1 / 1e9, self.gcs_sync_wait_s)
        self._sync = None
        self._sync_abandoned = True
        self.face.sync_replies.clear()
        return None

    def _lost_estimate(self, tick: int, now: float) -> None:
        """One tick decided without its estimate (lost on the way, or late): counted, and said at
        most every 5 s of wall time."""
        self.ticks_without_estimate += 1
        self.lost_estimates += 1
        if now - self._lost_said_wall >= 5.0:
            log.warning("t = %.2f s: %d ticks decided without their estimate (lost or late) since the last report"
                        "; %d late estimates applied after their tick in all", tick / 1e6,
                        self.lost_estimates - self._lost_said, self.late_estimates)
            self._lost_said_wall, self._lost_said = now, self.lost_estimates

    def advance(self, now: float) -> float | None:
        """Decide every tick that is ready; return the wall time of the next deadline, if any."""
        while self._sim_q:
            if self._sync is not None:  # checked before every decision: the next tick may be queued already
                waiting = self._synced(now)
                if waiting is not None:
                    return waiting
            tick = min(self._sim_q)
            if tick in self._est_q:
                if self.estimator_silent:
                    self.estimator_silent = False
                    log.warning("estimates again from t = %.2f s", tick / 1e6)
                self._decide(tick, now)
                continue
            wait = self.silent_wait_s if self.estimator_silent else self.estimate_wait_s
            if self.realtime and self.tick_wall_s is not None:
                wait = min(wait, 0.5 * self.tick_wall_s)
            deadline = self._sim_q[tick][0] + wait
            later_estimate = self._est_q and min(self._est_q) > tick
            # The sensors of a tick later than the simulator can fly ahead of us have come (real
            # time): this tick's estimate is lost or late, and waiting for it would make every
            # later tick late too. Decided at once without it, as when a later estimate has come.
            behind = max(self._sim_q) > tick + self.delay_ticks * TICK_US
            if later_estimate or behind:
                self._lost_estimate(tick, now)
                self._decide(tick, now)
                continue
            if now < deadline:
                return deadline
            if self.realtime and now - self.last_estimate_wall < self.estimate_wait_s:
                self._lost_estimate(tick, now)  # lost or late, while estimates come: not silence
                self._decide(tick, now)
                continue
            if not self.estimator_silent:
                log.warning("no estimate for t = %.2f s after %.0f ms: deciding without it", tick / 1e6,
                            wait * 1e3)
            self.estimator_silent = True
            self.ticks_without_estimate += 1
            self._decide(tick, now)
        return None
