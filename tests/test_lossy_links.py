"""20 % packet loss, duplicates and reordering on every UDP link of the stack, in real time: the
seed's Hover and Box missions still complete.

Each link runs through a lossy proxy (tests/lossy_proxy.py, all four in a process of their own):
estimator <-> simulator, vehicle <-> simulator, vehicle <-> estimator, ground station <-> vehicle.
Each datagram is lost with probability 0.2, duplicated with 0.02, and held a uniform 0-6 ms, more
than a tick of the simulator's clock (5 ms at 2x), so datagrams of one link overtake each other.
The simulator runs on its real-time clock at 2x (to keep the test at two minutes), so what is
lost is lost: a tick's sensors missing at the estimator and the vehicle, its estimate missing or
late at the vehicle, a command missing at the simulator (which then holds the last one). The
ground station retransmits as real ones do: a command until its ACK comes, a mission item until
the next request or the ACK.

Why 2x and not 5x: on a loaded two-core machine a process may get no processor for 50-100 ms.
At 5x that is a quarter to half a second of simulated flight on one held command, enough to flip
the vehicle (seen in bench/lossy_links.py --stacks 3 at 5x beside other work: the pitch rate
grows at a constant 8.5 rad/s^2, a held command's signature); at 2x it is survivable, at 1x
(`python bench/lossy_links.py --speed 1`) more so.
"""
from __future__ import annotations

import re
import subprocess
import threading
import time

import pytest

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import free_udp_port
from lossy_proxy import ProxyProcess
from mavlink_bridge.mission_files import read_mission
from quadsitl.fly import FlySpec

M = mavlink
SPEED = 2.0
LOSS = 0.2
MAX_DELAY_S = 0.006
# The clock starts once the processes are up (imports, the kernels loaded from numba's cache): on a
# loaded 2-core machine with two stacks starting at once that is longer than the 5 s a clock that
# has run may stand still.
STACK_START_S = 60.0


class LossyStack:
    def __init__(self, processes, tmp_path, name: str, seed: int, losses=(LOSS,) * 4, speed: float = SPEED,
                 max_delay_s: float = MAX_DELAY_S) -> None:
        sim_port, est_port, veh_port, gcs_port = (free_udp_port() for _ in range(4))
        # estimator <-> simulator, vehicle <-> simulator, vehicle <-> estimator, ground station <-> vehicle
        self.proxy = ProxyProcess(processes, [("127.0.0.1", p) for p in (sim_port, sim_port, est_port, gcs_port)],
                                  losses, seed=seed * 10, max_delay_s=max_delay_s)
        to_sim_e, to_sim_v, to_est, to_vehicle = (f"127.0.0.1:{p}" for p in self.proxy.ports)
        self.speed = speed
        self.logs = [open(tmp_path / f"{name}-{k}.log", "w") for k in ("sim", "est", "veh")]
        self.procs = [
            processes.start("-m", "sitl", "--port", str(sim_port), "--speed", str(speed), "--seed", str(seed),
                            "--wait-for", "2",
                            stdout=self.logs[0], stderr=self.logs[0]),
            processes.start("-m", "estimator", "--port", str(est_port), "--sim", to_sim_e,
                            stdout=self.logs[1], stderr=self.logs[1]),
            processes.start("-m", "quadsitl", "vehicle", "--port", str(veh_port), "--sim", to_sim_v, "--estimator",
                            to_est, "--gcs-port", str(gcs_port), "--out", f"127.0.0.1:{free_udp_port()}",
                            "--tlog", str(tmp_path / f"{name}-veh.tlog"),
                            stdout=self.logs[2], stderr=self.logs[2])]
        self.gcs = mavutil.mavlink_connection(f"udpout:{to_vehicle}", source_system=255, source_component=190,
                                              dialect="ardupilotmega")

    def close(self) -> None:
        self.gcs.close()
        for p in self.procs:  # SIGTERM: each writes its summary (commands, clock slips, lost estimates) to its log
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass  # the fixture kills it
        try:
            self.proxy.counts()
        except (OSError, ValueError, IndexError, subprocess.TimeoutExpired) as err:  # a proxy that died: the fixture reaps it
            print(f"lossy proxy: no counts ({err})")
        for log in self.logs:
            log.close()


class PatientGroundStation:
    """A ground station for a lossy link: every request is repeated until it is answered."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.state = {"armed": False, "mode": None, "ready": False, "complete": False, "t_s": 0.0}
        self.texts: list[str] = []
        self._beat = 0.0

    def pump(self, timeout: float = 0.1):
        if time.monotonic() - self._beat > 0.5:
            self._beat = time.monotonic()
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None or m.get_type() == "BAD_DATA" or m.get_srcComponent() != 1:
            return m
        t, s = m.get_type(), self.state
        if hasattr(m, "time_boot_ms"):
            s["t_s"] = m.time_boot_ms / 1000.0
        if t == "HEARTBEAT":
            s["armed"], s["mode"] = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), m.custom_mode
        elif t == "SYS_STATUS":
            s["ready"] = bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "MISSION_CURRENT" and m.mission_state == 5:
            s["complete"] = True
        elif t == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def until(self, what: str, ok, timeout: float, resend=None, every_s: float = 0.5):
        end, last = time.monotonic() + timeout, 0.0
        clock, clock_wall = self.state["t_s"], time.monotonic()
        while time.monotonic() < end:
            crash = next((t for t in self.texts if "CRASHED" in t), None)
            if crash is not None:
                raise AssertionError(f"{crash} waiting for {what}; state {self.state}")
            if self.state["t_s"] != clock:
                clock, clock_wall = self.state["t_s"], time.monotonic()
            elif time.monotonic() - clock_wall > (5.0 if clock > 0.0 else STACK_START_S):
                raise AssertionError(f"the vehicle's clock stopped at {clock:.2f} s waiting for {what}")
            if resend is not None and time.monotonic() - last > every_s:
                resend()
                last = time.monotonic()
            m = self.pump()
            if ok(m):
                return m
        raise AssertionError(f"no {what} in {timeout} s; state {self.state}, last texts {self.texts[-4:]}")

    def command(self, cmd: int, *params: float, timeout: float = 30.0):
        p = list(params) + [0.0] * (7 - len(params))
        return self.until(f"ACK of {cmd}", lambda m: m is not None and m.get_type() == "COMMAND_ACK"
                          and m.command == cmd, timeout, lambda: self.conn.mav.command_long_send(1, 1, cmd, 0, *p))

    def upload(self, items) -> None:
        msgs = [M.MAVLink_mission_item_int_message(1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
                                                   it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                                   M.MAV_MISSION_TYPE_MISSION) for it in items]
        last = {"msg": M.MAVLink_mission_count_message(1, 1, len(msgs), M.MAV_MISSION_TYPE_MISSION)}
        while True:
            m = self.until("mission request or ACK", lambda m: m is not None and m.get_type() in (
                "MISSION_REQUEST_INT", "MISSION_ACK"), 60, lambda: self.conn.mav.send(last["msg"]), every_s=0.3)
            if m.get_type() == "MISSION_ACK":
                if m.type == M.MAV_MISSION_INVALID_SEQUENCE:  # a repeated or reordered item: the transfer goes
                    continue                                   # on, the vehicle requests the one it expects
                assert m.type == M.MAV_MISSION_ACCEPTED, m.type
                return
            last["msg"] = msgs[m.seq]


def _fly(stack: LossyStack, mission: str, outcome: dict, key=None) -> None:
    key = mission if key is None else key
    try:
        g = PatientGroundStation(stack.gcs)
        g.upload(read_mission(FlySpec(mission).mission_path()))
        g.until("ready to arm", lambda m: g.state["ready"] and g.state["t_s"] > 5.0, 120)
        while g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3).result != M.MAV_RESULT_ACCEPTED:
            time.sleep(0.2)
        while not g.state["armed"]:
            if g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.2)
        g.until("armed", lambda m: g.state["armed"], 30)
        g.until("mission complete and disarmed", lambda m: g.state["complete"] and not g.state["armed"],
                400.0 / stack.speed + 60)
        outcome[key] = "COMPLETED"
    except AssertionError as err:
        outcome[key] = str(err)


def fly_all(flights: dict, timeout_s: float | None = None) -> dict:
    """Fly {key: (stack, mission)} at once, a ground station each; {key: outcome} (a key still
    flying after timeout_s has none)."""
    outcome: dict = {}
    threads = [threading.Thread(target=_fly, args=(stack, mission, outcome, key), daemon=True)
               for key, (stack, mission) in flights.items()]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=timeout_s)
    return outcome


@pytest.mark.realtime
def test_hover_and_box_complete_with_a_fifth_of_every_link_lost_and_reordered(processes, tmp_path):
    stacks = {"hover": LossyStack(processes, tmp_path, "hover", 1), "box": LossyStack(processes, tmp_path, "box", 2)}
    outcome: dict = {}
    try:
        outcome = fly_all({name: (s, name) for name, s in stacks.items()})
        for name, s in stacks.items():
            assert all(p.poll() is None for p in s.procs), f"{name}: a process died"
    finally:
        for s in stacks.values():
            s.close()
    assert outcome == {"hover": "COMPLETED", "box": "COMPLETED"}, outcome
    for name, s in stacks.items():
        counts = s.proxy.counts()
        dropped = sum(c["dropped"] for c in counts) / max(1, sum(c["dropped"] + c["forwarded"] for c in counts))
        assert 0.15 < dropped < 0.25, counts  # the links really lost a fifth
        # ... and reordered: the simulator saw commands older than one it had (its summary line)
        summary = (tmp_path / f"{name}-sim.log").read_text().splitlines()[-1]
        stale = re.search(r"(\d+) stale", summary)
        assert stale and int(stale.group(1)) > 0, summary


def test_in_real_time_a_command_flies_from_its_tick_and_a_reordered_older_one_is_stale():
    """Real time: a command stamped for a later tick waits for it (the vehicle's command for
    tick k+1, decided from tick k's sensors, flies from k+1 as in lockstep, not at once), the one
    due holding meanwhile. A command for an earlier tick than one due already (reordered on the
    way) is stale: the simulator keeps flying the newer one, and counts it. A stamp beyond
    `max_ticks_ahead` or a clock that goes back by a second or more (a controller on a clock of
    its own, a restarted one) is flown at once; a command due on the simulator's clock replaces
    the first kind. A second command for a tick replaces the first."""
    from mavlink_bridge.codec import Codec, pack_hil_actuator_controls
    from runtime.sim_node import SimNode
    from sitl.simulation import Simulation
    node = SimNode(Simulation(), policy="newest")
    vehicle = Codec(1, 1)

    def send(t_us, c):
        assert node.receive(pack_hil_actuator_controls(vehicle.mav, t_us, [c] * 4)) == b""

    def flown():
        """The command the next tick flies: the one the datagram after it forwards."""
        node.step()
        frame = node.codec.parse(node.publish())[0]
        assert frame.get_type() == "HIL_ACTUATOR_CONTROLS"
        return list(frame.controls[:4])

    send(20_000, 0.5)  # for tick 2
    send(0, 0.25)  # for tick 0, due
    assert flown() == [0.25] * 4  # tick 0
    assert flown() == [0.25] * 4  # tick 1: held, the next one is not due
    assert flown() == [0.5] * 4  # tick 2
    send(30_000, 0.625)
    send(20_000, 0.875)  # older than the one due, arriving late
    assert flown() == [0.625] * 4 and node.stats.stale_commands == 1
    send(0, 0.375)  # 40 ms back: stale too
    assert flown() == [0.625] * 4 and node.stats.stale_commands == 2
    send(40_000, 0.75)  # late (the simulator is at 50 ms) but newer than the one flying: flown at once
    assert flown() == [0.75] * 4 and node.stats.stale_commands == 2
    send(5_000_000, 0.125)  # 5 s ahead, beyond max_ticks_ahead: a clock of its own, flown at once
    assert flown() == [0.125] * 4
    send(0, 0.375)  # on the simulator's clock again (late): replaces it, not stale
    assert flown() == [0.375] * 4 and node.stats.stale_commands == 2
    send(1_090_000, 0.5)  # a stray stamp just beyond max_ticks_ahead (the simulator is at 80 ms): flown at once
    assert flown() == [0.5] * 4
    send(90_000, 0.625)  # the controller on the simulator's clock is not held off by it
    assert flown() == [0.625] * 4 and node.stats.stale_commands == 2
    send(110_000, 0.875)  # a second command for one tick replaces the first (one of an old clock's)
    send(110_000, 0.25)
    assert flown() == [0.625] * 4 and flown() == [0.25] * 4
    for k in range(12, 112):  # to 1.12 s
        send(k * 10_000, 0.5)
        assert flown() == [0.5] * 4
    send(0, 0.125)  # a second or more back from the simulator's clock: a restarted controller, followed
    assert flown() == [0.125] * 4 and node.stats.stale_commands == 2


class RealTimeTicks:
    """The three nodes ticking on a wall clock the test sets (`now`, 1x: 10 ms a tick), the
    vehicle in real time and the simulator flying its newest command that is due; the test
    chooses which estimates reach the vehicle, and when."""

    def __init__(self) -> None:
        import estimator
        from mavlink_bridge.vehicle import VehicleFace
        from runtime.estimator_node import EstimatorNode
        from runtime.sim_node import SimNode
        from runtime.vehicle_node import VehicleNode
        from sitl.simulation import Simulation
        self.sim = SimNode(Simulation(seed=0), policy="newest")
        self.est = EstimatorNode(lambda **kw: estimator.make("ins", **kw))
        self.vehicle = VehicleNode(VehicleFace(), 1, realtime=True)
        self.held: dict[int, bytes] = {}  # estimates kept back, by tick

    def tick(self, now: float, estimate: bool = True) -> float | None:
        """Tick k's sensors (and, if `estimate`, its estimate) reach the vehicle at `now`; the
        vehicle decides what it can; the simulator flies tick k on the newest due command. Returns
        the vehicle's next deadline."""
        sim, vehicle = self.sim, self.vehicle
        d_sim = sim.publish()
        t_us = sim.time_us
        d_est = self.est.receive(d_sim).estimate
        vehicle.receive_sim(d_sim, now)
        if d_est is not None:
            if estimate:
                vehicle.receive_estimator(d_est, now)
            else:
                self.held[t_us] = d_est
        deadline = vehicle.advance(now)
        for frame in vehicle.take_commands():
            sim.receive(frame)
        assert sim.step()
        return deadline


def test_in_real_time_a_lost_estimate_costs_half_a_tick_and_a_late_one_is_still_used():
    """Real time: a tick whose estimate does not come is decided half of the simulator's tick
    period (measured from the sensors' arrivals) after its sensors, on the last estimate, and
    counted as lost, not as a silent estimator; its estimate coming later is applied for the
    next decision. (In lockstep it would wait estimate_wait_s, 50 ms: five ticks at 1x.)"""
    rt = RealTimeTicks()
    vehicle, ap = rt.vehicle, rt.vehicle.face.autopilot
    now = 100.0
    for k in range(200):  # 2 s on the ground, every estimate on time
        assert rt.tick(now + 0.01 * k) is None
    assert vehicle.ticks == 200 and vehicle.ticks_without_estimate == 0
    assert vehicle.tick_wall_s == pytest.approx(0.01)
    t_lost = rt.sim.time_us
    k_lost = 200
    deadline = rt.tick(now + 0.01 * k_lost, estimate=False)
    assert deadline == pytest.approx(now + 0.01 * k_lost + 0.005)  # half a tick, not 50 ms
    assert vehicle.advance(deadline - 1e-4) == pytest.approx(deadline) and vehicle.ticks == 200
    assert vehicle.advance(deadline) is None  # decided without it
    assert vehicle.ticks == 201 and vehicle.lost_estimates == 1 and not vehicle.estimator_silent
    assert ap.estimate.time_us == t_lost - 10_000  # flown on the last one
    vehicle.receive_estimator(rt.held.pop(t_lost), deadline + 0.001)  # it comes, late
    assert vehicle.late_estimates == 1 and ap.estimate.time_us == t_lost
    assert rt.tick(now + 0.01 * (k_lost + 1)) is None and vehicle.ticks == 202
    # An older estimate than one applied already is not applied again.
    vehicle.receive_estimator(rt.est.core.datagram(rt.est.codec), now + 3)
    assert vehicle.late_estimates == 1


@pytest.mark.realtime
def test_in_real_time_the_simulator_slips_its_clock_rather_than_fly_a_stall_in_a_burst():
    """A simulator process that got no processor for 200 ms at 10x (20 ticks of 1 ms) does not
    fly the lost ticks back to back on a held command: its clock slips by the lag, counted. With
    slipping off (an unbounded lag) it catches up instead, and the run takes its 0.3 s."""
    from conftest import free_udp_port
    from runtime.sim_node import SimNode
    from runtime.sim_process import SimProcess, SimProcessConfig
    from sitl.simulation import Simulation
    for max_lag in (2.0, 1e6):
        sim = Simulation()
        process = SimProcess(SimNode(sim, policy="newest", duration_s=3.0),
                             SimProcessConfig(bind=("127.0.0.1", 0), outs=(("127.0.0.1", free_udp_port()),),
                                              clock="realtime", speed=10.0, max_lag_ticks=max_lag))
        real_step = sim.step

        def step(commands, real_step=real_step, sim=sim):
            if sim.tick == 100:
                time.sleep(0.2)
            return real_step(commands)

        sim.step = step
        try:
            assert process.run() == "DURATION_REACHED"
        finally:
            process.close()
        wall = time.monotonic() - process.stats.started_wall_s
        assert process.node.stats.ticks == 300
        period = 0.001
        if max_lag == 2.0:  # the lag is measured at the next tick's target, a period after the stall began
            assert process.stats.slips >= 1 and 0.2 - 2 * period <= process.stats.slipped_s < 0.3, process.summary()
            assert wall > 0.3 + process.stats.slipped_s - 0.01
        else:
            assert process.stats.slips == 0 and wall < 0.3 + 0.19, process.summary()


def test_the_vehicle_follows_a_restarted_simulator():
    """A simulator restarted mid-run starts its clock at 0 again: the vehicle follows the new
    clock (its ticks are decided, commands stamped on it) instead of taking every new tick for
    an old one already decided."""
    from runtime.sim_node import SimNode
    from sitl.simulation import Simulation
    rt = RealTimeTicks()
    for k in range(300):
        rt.tick(100.0 + 0.01 * k)
    decided = rt.vehicle.ticks
    assert decided == 300
    rt.sim = SimNode(Simulation(seed=1), policy="newest")  # restarted: t = 0 again
    for k in range(100):
        rt.tick(103.0 + 0.01 * k)
    assert rt.vehicle.ticks == decided + 100
    assert rt.vehicle.face.now_us == 990_000
    stamps = [rt.sim.codec.parse(rt.sim.publish())[0].time_usec]  # the command the last tick flew:
    assert stamps == [990_000]  # the one for it (0.99 s on the new clock), decided a tick before


def test_an_estimate_that_beats_the_simulators_first_datagram_is_kept_for_its_tick():
    """In lockstep the estimator may answer tick 0 before the simulator's datagram of tick 0
    reaches the vehicle (the simulator sends to the estimator first, or is preempted between
    its sends). The estimate is kept: tick 0 is decided at once, on it. It was dropped, and the
    first tick waited 2 s and flew without its estimate (a test comparing the UDP and in-memory
    flights' bytes failed on it, on a loaded machine)."""
    import estimator
    from mavlink_bridge.vehicle import VehicleFace
    from runtime.estimator_node import EstimatorNode
    from runtime.sim_node import SimNode
    from runtime.vehicle_node import VehicleNode
    from sitl.simulation import Simulation
    sim = SimNode(Simulation(seed=0))
    est = EstimatorNode(lambda **kw: estimator.make("ins", **kw))
    vehicle = VehicleNode(VehicleFace(), 1, estimate_wait_s=2.0)
    d_sim = sim.publish()
    vehicle.receive_estimator(est.receive(d_sim).estimate, 100.0)  # first
    vehicle.receive_sim(d_sim, 100.001)
    assert vehicle.advance(100.001) is None  # nothing left to wait for
    assert vehicle.ticks == 1 and vehicle.ticks_without_estimate == 0
    assert vehicle.face.autopilot.estimate.time_us == sim.time_us


# ---- the same links emulated in one process (runtime.lossy): deterministic ------------------------
def _flight_record(links=None, seed=2, duration_s=40.0, settings=(("CTRL_TYPE", 0),)):
    """A Hover's ticks flown by the LQR (lockstep, or over emulated links): the truth's state at
    each tick, the command arrival the autopilot measured and the law the LQR flew."""
    from quadsitl.fly import FlySpec, fly_in_process
    record = []

    def observe(stack):
        ap = stack.vehicle.face.autopilot
        record.append((tuple(stack.sim.truth().x), ap.command_arrival, ap.pilot.controller.arrival))

    result = fly_in_process(FlySpec("hover", seed=seed, duration_s=duration_s, settings=settings), on_tick=observe,
                            links=links)
    return result, record


def test_over_a_quick_link_a_real_time_flight_is_the_lockstep_flight():
    """Real time with links that lose and delay nothing flies what lockstep flies, tick for tick:
    the simulator flies the vehicle's command for tick k+1 from tick k+1 (not at once, which was
    a tick less delay than lockstep's), and the LQR measures every command acting in its tick
    and flies its one-tick law."""
    from runtime.lossy import LinkModel
    _, lockstep = _flight_record()
    _, quick = _flight_record(links=(LinkModel(loss=0.0, duplicate=0.0, max_delay_s=0.0), 2.0, 0))
    assert len(lockstep) >= 3000 and len(quick) >= 3000
    assert [r[0] for r in quick[:3000]] == [r[0] for r in lockstep[:3000]]
    assert all(arrival == 1.0 and law == 1.0 for _, arrival, law in lockstep + quick)


def test_the_lqr_flies_an_emulated_lossy_link_on_the_law_for_it():
    """The test above's links (a fifth of every datagram lost, up to 6 ms of delay at 2x), emulated:
    the LQR measures about half of the ticks flying their own command (a fifth of the commands
    lost, a fifth of the decisions not made: their sensors lost; some late), flies the law
    designed for that, and completes the Hover without saturating the rotors. On its one-tick law it flipped
    the vehicle in 4 Hovers of 4 (seeds 1-4, docs/vehicle.md)."""
    from runtime.lossy import LinkModel
    result, record = _flight_record(links=(LinkModel(), 2.0, 2), duration_s=400.0)
    assert result["outcome"] == "COMPLETED", result
    assert result["saturated_ticks"] == 0 and result["tracking_rmse_m"] < 0.35
    lost = [int(n) for n in re.findall(r"(\d+)/\d+", result["links"])]
    sent = [int(n) for n in re.findall(r"\d+/(\d+)", result["links"])]
    assert all(0.18 < a / b < 0.22 for a, b in zip(lost, sent)), result["links"]
    arrivals = [arrival for _, arrival, _ in record[1000:]]  # measured: 0.40-0.58, median 0.51
    assert 0.35 < min(arrivals) and max(arrivals) < 0.65
    assert {law for _, _, law in record[1000:]} <= {0.4, 0.5, 0.6}


def test_emulated_links_refuse_what_they_cannot_be():
    from runtime.lossy import LinkModel
    with pytest.raises(ValueError, match=r"loss must be in \[0, 1\)"):
        LinkModel(loss=1.0)
    with pytest.raises(ValueError, match="max_delay_s"):
        LinkModel(max_delay_s=-0.001)
