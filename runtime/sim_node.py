"""The simulator as a node: actuator commands in, one datagram per tick out. No socket, no clock.

Per tick k (sim time t_k = k * 10 ms) `publish()` makes one datagram holding, in this order: the
HIL_ACTUATOR_CONTROLS frame that drove tick k-1, forwarded verbatim (so the estimator sees the
applied command in order with the sensors it produced), one message per sensor sample due, in the
order of the registry (`mavlink_bridge.wire.CODECS`): HIGHRES_IMU (every tick), SCALED_PRESSURE
and GPS_RAW_INT (when due, 10 Hz) and any registered sensor's, a STATUSTEXT per fault that starts or ends at this tick,
HIL_STATE_QUATERNION (ground truth, `truth_rate_hz`) and HEARTBEAT (1 Hz of sim time,
component 25). `step()` then flies tick k, with

- `policy="lockstep"`: the command stamped t_k (`ready` says whether it is in). Commands stamped
  for later ticks (up to `max_ticks_ahead`) are queued, so a controller that computes the command
  for tick k+1 from the sensors of tick k (a fixed one-tick delay) sends it before it is needed.
  Commands for ticks already flown are late, counted and dropped; the first command for a tick
  wins.
- `policy="newest"` (real time, free run): the newest command that is due, the zero-order hold
  of a real ESC. A command stamped for a later tick waits for it (up to `max_ticks_ahead`), so
  a controller whose command for tick k+1 comes back within the tick flies with the same one-tick
  delay as in lockstep, and one that comes back late is flown from the tick after it came (its predecessor
  held meanwhile). One for an earlier tick than a command already due (reordered on the way) is
  stale, counted and not flown. A command stamped beyond `max_ticks_ahead` (a controller on a
  clock of its own) flies at once, until one due on the simulator's clock replaces it.

Runners (`runtime.processes.SimProcess`, `runtime.lockstep`) decide when to publish and step.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import wire
from mavlink_bridge.codec import Codec, compiled_framing, unpack_hil_actuator_controls
from mavlink_bridge.params import statustext
from mavlink_bridge.sim_params import PARAM_IDS, SIM_COMPONENT, SYSTEM_ID, SimParamProtocol
from runtime import chains
from sitl.sensors import ticks_per_sample
from sitl.simulation import Simulation

log = logging.getLogger("sitl")

HAC_ID = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
HSQ = mavlink.MAVLink_hil_state_quaternion_message
WARNING_EVERY_S = 5.0  # warnings about bad input: at most one per 5 s (of `warn_clock`)
COUNTERS_EVERY_TICKS = 1000


@dataclass
class SimStats:
    ticks: int = 0
    commands: int = 0
    late_commands: int = 0
    dropped_commands: int = 0  # queue full or not on the tick grid
    stale_commands: int = 0  # newest policy: older than the newest one, arriving after it (reordered)


class SimNode:
    def __init__(self, sim: Simulation, truth_rate_hz: float = 10.0, policy: str = "lockstep",
                 max_ticks_ahead: int = 100, duration_s: float = 0.0, warn_clock=None) -> None:
        """warn_clock() -> seconds: the clock that spaces warnings about bad input 5 s apart (a
        process gives the wall's, so that a lockstep run stalled on bad commands keeps saying
        so); by default sim time."""
        if policy not in ("lockstep", "newest"):
            raise ValueError(f"policy must be lockstep or newest, got {policy!r}")
        tick_hz = sim.config.tick_hz
        if truth_rate_hz:
            ticks_per_sample("--truth-rate", truth_rate_hz, tick_hz)
        self.sim = sim
        self.policy = policy
        self.max_ticks_ahead = max_ticks_ahead
        self.end_us = int(round(duration_s * 1e6)) if duration_s else 0
        # the vehicle's command of every tick decoded by the codec's struct path
        self.codec = Codec(SYSTEM_ID, SIM_COMPONENT, fast_types=(mavlink.MAVLink_hil_actuator_controls_message,))
        self.params = SimParamProtocol(sim)
        self.stats = SimStats()
        self.outcome: str | None = None
        self._pending: dict[int, tuple] = {}  # tick time -> (commands, frame bytes)
        self._latest = ([0.0, 0.0, 0.0, 0.0], b"")
        self._latest_t_us = -1  # the stamp of _latest (newest policy: older commands are stale)
        self._ahead: dict[int, tuple] = {}  # newest policy: commands waiting for their tick
        self._latest_own_clock = False  # newest policy: _latest came stamped beyond max_ticks_ahead (or unstamped)
        self._applied_frame = b""  # the command frame that drove the last tick
        self._truth_every = ticks_per_sample("truth", truth_rate_hz, tick_hz) if truth_rate_hz else 0
        self._heartbeat_every = int(round(tick_hz))
        # the same every second: made once, framed with each second's sequence number
        self._heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
        self._warn_clock = warn_clock or (lambda: self.sim.time_us * 1e-6)
        self._warned_s = -WARNING_EVERY_S
        self._reported = (0, 0, 0, 0)
        # the codec of each of the simulation's sensors, in the order of its frame's samples
        self._codecs = [wire.codec_of(name) for name in sim.sensor_names]
        # A tick whose samples are the built-in IMU's alone, framed by the built-in codec: its
        # reading and frame in one compiled call (`_imu_datagram`). The frame's buffer and float32 scratch:
        imu_codec = self._codecs[sim.sensor_names.index("imu")] if "imu" in sim.sensor_names else None
        self.chain = imu_codec is not None and imu_codec.fields is wire.highres_imu_fields  # False: the Python path
        self._imu_first = sim.sensor_names[:1] == ("imu",)  # its frame the first of the samples' (`publish`)
        self.chained = 0  # the ticks published that way
        self._imu_buffer = np.zeros(80, dtype=np.uint8)
        self._f32 = np.zeros(1, dtype=np.float32)
        self._u32 = self._f32.view(np.uint32)
        self._kernels = chains() if self.chain else None
        if self.chain:
            self._kernels.warm_up_imu_frame()  # loaded (or compiled) now, not at the first quiet tick

    # --- status -----------------------------------------------------------------------------------
    @property
    def time_us(self) -> int:
        return self.sim.time_us

    @property
    def ready(self) -> bool:
        """lockstep: the command for the current tick is in."""
        return self.sim.time_us in self._pending

    @property
    def bad_frames(self) -> int:
        return self.codec.stats.bad_frames

    def truth(self):
        return self.sim.truth()

    # --- out --------------------------------------------------------------------------------------
    def publish(self) -> bytes:
        """The datagram of the current tick: sensors at t_k (call once per tick, before `step`)."""
        sim = self.sim
        k = sim.tick
        if (self.chain and sim.imu_alone() and not sim.fault_changes and k % self._heartbeat_every
                and not (self._truth_every and k % self._truth_every == 0)):
            data = self._imu_datagram()
            if data is not None:
                self.chained += 1
                return self._applied_frame + data
        parts = [self._applied_frame]
        # Where other samples are due too (the 10 Hz ticks), the IMU's frame first (its place in
        # the registry: `_imu_first`) from the same compiled call: code that every quiet tick keeps
        # warm, instead of the Python path's reading and framing run once in ten ticks (in a Box,
        # medians: 8.1 us against 6.9 for the reading and 5.6 for the frame); the other sensors
        # then sample as they would have (streams of their own).
        data = self._imu_datagram() if self.chain and self._imu_first and sim.imu_due() else None
        if data is not None:
            parts.append(data)
            frame = sim.sample_others()
        else:
            frame = sim.sample()
        codec = self.codec
        pack = codec.pack
        # each sample framed without its message object where its codec says how: from the
        # payload's values (GPS_RAW_INT) or the fields (HIGHRES_IMU, SCALED_PRESSURE)
        for sample, sensor in zip(frame.samples, self._codecs):
            if sample is not None:
                if sensor.payload is not None:
                    parts.append(codec.pack_payload(sensor.message, sensor.payload(sample)))
                elif sensor.fields is not None:
                    parts.append(codec.pack_fields(sensor.message, sensor.fields(sample)))
                else:
                    parts.append(pack(sensor.encode(sample)))
        if sim.fault_changes:  # fault starts and ends of this tick, in its datagram (so in every tlog)
            for t_us, text in sim.fault_changes:
                parts.append(pack(statustext(text, mavlink.MAV_SEVERITY_WARNING)))
                log.warning("t = %.2f s: %s", t_us / 1e6, text)
            sim.fault_changes = []
        if self._truth_every and k % self._truth_every == 0:
            t = sim.truth()
            x = t.x
            lat, lon, alt = sim.frame.to_geodetic(x[9], x[10], x[11])
            parts.append(codec.pack_payload(HSQ, wire.hil_state_quaternion_payload(
                t.time_us, x, t.v_ned_m_s, t.specific_force_body_m_s2, lat, lon, alt)))
        if k % self._heartbeat_every == 0:
            parts.append(pack(self._heartbeat))
        return b"".join(parts)

    def _imu_datagram(self) -> bytes | None:
        """The frame of the IMU's sample (a quiet tick's one, or a 10 Hz tick's first): what
        `sim.sample()` and the codec's `pack_fields(HIGHRES_IMU, wire.highres_imu_fields(sample))`
        give it, in one compiled call (`runtime.kernels.imu_frame`); None on a link the call does
        not frame (signed, ids beyond 255), before anything is drawn."""
        mav = self.codec.mav
        if not compiled_framing(mav):
            return None
        sim = self.sim
        seq, buf = mav.seq, self._imu_buffer
        imu = sim.imu
        n = self._kernels.imu_frame(*sim.plant.arrays, *imu.reading_inputs(sim.gust_body), sim.time_us,
                                    imu.config.temperature_k - wire.KELVIN_OFFSET, wire.IMU_FIELDS, buf, seq,
                                    mav.srcSystem, mav.srcComponent, self._f32, self._u32)
        if n < 0:
            raise OverflowError("float too large to pack with f format")  # struct's words, as pack_fields
        mav.seq = (seq + 1) & 0xFF
        return buf[:n].tobytes()

    def farewell(self) -> bytes:
        """The datagram that says why the run ended (a crash: STATUSTEXT "SIM: CRASHED_... t=..."),
        or b"" when it did not end that way."""
        if self.outcome is None or self.outcome == "DURATION_REACHED":
            return b""
        return self.codec.pack(mavlink.MAVLink_statustext_message(
            mavlink.MAV_SEVERITY_CRITICAL, f"SIM: {self.outcome} t={self.sim.time_us / 1e6:.2f}s"[:50].encode(), 0, 0))

    # --- in ---------------------------------------------------------------------------------------
    def receive(self, data: bytes) -> bytes | None:
        """One datagram from a peer: commands are queued (or kept as the newest), parameter
        messages answered. Returns the reply for the sender (b"" when there is none), or None when
        the datagram held no valid MAVLink message (so the sender is no peer)."""
        command = unpack_hil_actuator_controls(data)  # the vehicle's datagram of every tick
        if command is not None:
            t_us, controls, mode = command
            self._command(wire.armed_commands(t_us, controls, mode), bytes(data))
            return b""
        msgs = self.codec.parse(data)
        if not msgs:
            return None
        replies = []
        for m in msgs:
            mid = m.get_msgId()
            if mid == HAC_ID:
                self._command(wire.motor_commands(m), bytes(m.get_msgbuf()))
            elif mid in PARAM_IDS:
                try:
                    replies += self.params.handle(m)
                except Exception as err:  # hostile input never stops the simulator
                    log.warning("parameter message %s refused: %s", m.get_type(), err)
            # heartbeats and anything else: they only make the sender a peer
        return self.codec.pack_all(replies)

    def _command(self, stamped, frame: bytes) -> None:
        """stamped: (time_us, four commands) of the HIL_ACTUATOR_CONTROLS frame `frame`."""
        t_us, cmd = stamped
        self.stats.commands += 1
        entry = (cmd, frame)
        if self.policy == "newest":
            self._newest(t_us, entry)
            return
        self._latest = entry
        now, tick_us = self.sim.time_us, self.sim.tick_us
        if t_us % tick_us:
            self.stats.dropped_commands += 1
            self._warn(f"actuator command at {t_us} us is not on the {tick_us} us tick grid: dropped")
        elif t_us < now:
            self.stats.late_commands += 1
        elif t_us > now + self.max_ticks_ahead * tick_us:
            self.stats.dropped_commands += 1
            self._warn(f"actuator command for {t_us} us is more than {self.max_ticks_ahead} ticks ahead "
                       f"of the simulator ({now} us): dropped")
        elif t_us not in self._pending:  # the first command for a tick wins; repeats are duplicates
            self._pending[t_us] = entry

    def _newest(self, t_us, entry) -> None:
        """newest policy: a command due now or late flies from now on unless a later one of the
        simulator's clock is flying already (then it is stale, unless the stamps went back a
        second or more: a restarted controller, followed); one for a later tick within
        `max_ticks_ahead` waits for it (`_due`; a second one for that tick replaces it); one
        stamped further ahead is a controller on a clock of its own, flown at once, which a
        command due on the simulator's clock replaces."""
        now = self.sim.time_us
        ahead_us = now + self.max_ticks_ahead * self.sim.tick_us
        if not isinstance(t_us, int):  # no stamp of ours: flown at once
            self._latest, self._latest_own_clock = entry, True
            return
        ours = not self._latest_own_clock  # the command flying is on the simulator's clock
        if ours and t_us <= self._latest_t_us - 1_000_000:  # a clock a second or more back: followed
            self._ahead.clear()
            self._latest, self._latest_t_us = entry, t_us
        elif now < t_us <= ahead_us:
            self._ahead[t_us] = entry
        elif t_us > ahead_us:
            self._latest, self._latest_t_us, self._latest_own_clock = entry, t_us, True
        elif ours and t_us < self._latest_t_us:
            self.stats.stale_commands += 1
        else:  # due (or late) and the newest on the simulator's clock
            self._latest, self._latest_t_us, self._latest_own_clock = entry, t_us, False

    def _due(self) -> None:
        """newest policy: the latest of the commands waiting for their tick that is due now flies
        from this tick on (the earlier ones due with it are superseded)."""
        now = self.sim.time_us
        due = [t for t in self._ahead if t <= now]
        if due:
            t_us = max(due)
            if t_us >= self._latest_t_us or self._latest_own_clock:
                self._latest, self._latest_t_us, self._latest_own_clock = self._ahead[t_us], t_us, False
            for t in due:
                del self._ahead[t]

    # --- the tick ---------------------------------------------------------------------------------
    def step(self) -> bool:
        """Fly the current tick (lockstep: with its command, which must be in; newest: with the
        newest command). False once the run is over (`outcome` says why)."""
        if self.policy == "lockstep":
            entry = self._pending.pop(self.sim.time_us, None)
            if entry is None:
                raise RuntimeError(f"no command for t = {self.sim.time_us} us: step() before the tick is ready")
        else:
            if self._ahead:
                self._due()
            entry = self._latest
        outcome = self.sim.step(entry[0])
        self._applied_frame = entry[1]
        self.stats.ticks += 1
        if outcome is not None:
            self.outcome = outcome
            log.error("run ended: %s at t = %.2f s", outcome, self.sim.time_us / 1e6)
            return False
        if self.end_us and self.sim.time_us >= self.end_us:
            self.outcome = "DURATION_REACHED"
            return False
        if self.stats.ticks % COUNTERS_EVERY_TICKS == 0:
            self.report_counters()
        return True

    # --- telling the user -------------------------------------------------------------------------
    def _warn(self, text: str, force: bool = False) -> None:
        now = self._warn_clock()
        if force or now - self._warned_s >= WARNING_EVERY_S:
            self._warned_s = now
            log.warning(text)

    def report_counters(self) -> None:
        """Say what was wrong with the input so far, when it changed (at most every 5 s)."""
        s = self.sim
        stats = self.codec.stats
        counters = (s.rejected_command_values, s.clamped_command_values, stats.bad_frames, self.stats.late_commands)
        if counters != self._reported and self._warn_clock() - self._warned_s >= WARNING_EVERY_S:
            self._reported = counters
            self._warn(f"so far: {counters[0]} NaN/inf command values held at the previous value (expected finite "
                       f"numbers in [0, 1]), {counters[1]} clamped to [0, 1], {counters[2]} malformed frames "
                       f"ignored {dict(stats.bad_frame_kinds)}, {counters[3]} late commands dropped", force=True)
