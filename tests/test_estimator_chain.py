"""The estimator node's quiet tick in one compiled call (`EstimatorCore.chain_datagram`,
`runtime.kernels.ins_imu_datagram`) against the Python path it stands for: the same bytes out
and the same filter after every datagram, whatever the datagram holds, and the same flights."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc

from estimator.ins_ekf import InsEkf
from estimator.seed_ekf import SeedEkf
from mavlink_bridge import codec as codec_module
from mavlink_bridge import wire
from mavlink_bridge.codec import Codec, split_frames
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
from quadsitl.fly import FlySpec, fly_in_process
from runtime import kernels
from runtime.estimator_node import NOT_TRIED, EstimatorNode
from runtime.sim_node import SimNode
from sitl.plant import PlantState
from sitl.simulation import SimConfig, Simulation

HOVER = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s  # the command that holds the vehicle up


def in_the_air() -> PlantState:
    x = [0.05, -0.03, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -10.0]
    return PlantState(x=x, omega_rotor_rad_s=[hover_rotor_speed()] * 4, landed=False)


def ins_without_ground_calibration(**kw):
    return InsEkf(**{"baro_calibration": False, **kw})


def seed_without_ground_calibration(**kw):
    return SeedEkf(**{"baro_calibration": False, **kw})


def filter_state(node: EstimatorNode) -> tuple:
    """Everything of the node's filter a later output depends on, comparable with ==."""
    f = node.filter
    est = f.estimate()
    return (f.time_us, est.values, f.P.tobytes(), dict(est.records), dict(est.sensors), est.health,
            node.core.imu_steps, node.core.filter_restarts, node.bad_frames, dict(node.codec.stats.bad_frame_kinds))


def imu_frame(data: bytes) -> int:
    """The index of the HIGHRES_IMU frame among a datagram's frames."""
    frames = split_frames(data)
    return next(i for i, f in enumerate(frames) if f[7] == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)


def with_imu(data: bytes, **changes) -> bytes:
    """data with its HIGHRES_IMU's fields changed (and framed again, its CRC right)."""
    frames = split_frames(data)
    i = imu_frame(data)
    msg = Codec().parse(frames[i])[0]
    fields = {name: getattr(msg, name) for name in mavlink.MAVLink_highres_imu_message.fieldnames}
    fields.update(changes)
    mav = mavlink.MAVLink(None, 1, 25)
    mav.seq = frames[i][4]
    frames[i] = mavlink.MAVLink_highres_imu_message(**fields).pack(mav)
    return b"".join(frames)


def flip(data: bytes, at: int) -> bytes:
    return data[:at] + bytes((data[at] ^ 0x40,)) + data[at + 1:]


def signed_first_frame(data: bytes) -> bytes:
    """data with its first frame (the forwarded command) flagged signed (13 bytes of signature)."""
    frames = split_frames(data)
    f = frames[0]
    frames[0] = f[:2] + bytes((f[2] | 1,)) + f[3:] + bytes(13)
    return b"".join(frames)


def with_imu_crc_broken(data: bytes) -> bytes:
    frames = split_frames(data)
    i = imu_frame(data)
    frames[i] = flip(frames[i], len(frames[i]) - 1)
    return b"".join(frames)


# tick -> (what is done to the datagram, the compiled call's code for it: QUIET when it takes
# it). Every one falls on a tick whose datagram is [command, HIGHRES_IMU] (not a multiple of ten:
# the 10 Hz samples) and whose outputs are the 100 Hz ones alone (the test checks both).
ODD_DATAGRAMS = {
    43: ("the IMU frame's CRC broken", with_imu_crc_broken, kernels.NOT_QUIET),
    65: ("a byte of the forwarded command changed (skipped, as parse skips it)", lambda d: flip(d, 20), kernels.QUIET),
    87: ("the datagram resent (an IMU sample out of order)", None, kernels.SAMPLE_REFUSED),
    103: ("a gyro that is NaN", lambda d: with_imu(d, xgyro=math.nan), kernels.SAMPLE_REFUSED),
    125: ("a gyro beyond 2000 deg/s", lambda d: with_imu(d, zgyro=40.0), kernels.SAMPLE_REFUSED),
    147: ("no magnetometer in fields_updated", lambda d: with_imu(d, fields_updated=0b111111), kernels.SAMPLE_REFUSED),
    163: ("a magnetometer of zero field", lambda d: with_imu(d, xmag=0.0, ymag=0.0, zmag=0.0), kernels.SAMPLE_REFUSED),
    185: ("a magnetometer twice the field (rejected by its gate)",
          lambda d: with_imu(d, xmag=2 * Codec().parse(split_frames(d)[imu_frame(d)])[0].xmag), kernels.NOT_FUSED),
    203: ("a heartbeat after the IMU", lambda d: d + Codec(1, 25).pack(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)),
          kernels.NOT_QUIET),
    225: ("the forwarded command signed", signed_first_frame, kernels.NOT_QUIET),
    243: ("the IMU frame twice", lambda d: d + split_frames(d)[imu_frame(d)], kernels.NOT_QUIET),
    263: ("the datagram cut short", lambda d: d[:-1], kernels.NOT_QUIET),
    283: ("an empty datagram", lambda d: b"", kernels.NOT_QUIET),
    305: ("a payload longer than HIGHRES_IMU's", None, kernels.NOT_QUIET),
    323: ("the IMU's time 40 s ahead (a jump of its clock)", lambda d: with_imu(d, time_usec=d_time(d) + 40_000_000),
          kernels.OTHER_STEP),
    365: ("no accelerometer in fields_updated", lambda d: with_imu(d, fields_updated=0b111111000), kernels.SAMPLE_REFUSED),
    373: ("no gyro in fields_updated", lambda d: with_imu(d, fields_updated=0b111000111), kernels.SAMPLE_REFUSED),
    385: ("an accelerometer beyond 16 g", lambda d: with_imu(d, zacc=-200.0), kernels.SAMPLE_REFUSED),
    394: ("a magnetometer beyond 10 gauss", lambda d: with_imu(d, xmag=20.0), kernels.SAMPLE_REFUSED),
    407: ("a magnetometer below 0.01 gauss", lambda d: with_imu(d, xmag=0.005, ymag=0.0, zmag=0.0),
          kernels.SAMPLE_REFUSED),
}
GAP_TICKS = (352, 353)  # not sent: the next sample comes after 30 ms, more than one step


def d_time(data: bytes) -> int:
    return Codec().parse(split_frames(data)[imu_frame(data)])[0].time_usec


def long_payload(data: bytes) -> bytes:
    """The IMU frame with one byte more payload than the type has (a newer dialect's extension)."""
    frames = split_frames(data)
    i = imu_frame(data)
    f = frames[i]
    payload = f[10:-2] + bytes(64 - (len(f) - 12)) + b"\x01"
    body = bytes((0xFD, len(payload))) + f[2:10] + payload
    crc = x25crc(body[1:])
    crc.accumulate(bytes((mavlink.MAVLink_highres_imu_message.crc_extra,)))
    frames[i] = body + crc.crc.to_bytes(2, "little")
    return b"".join(frames)


def fly_both(ticks: int = 420, seed: int = 4, make_filter=None, odd=True, table=ODD_DATAGRAMS):
    """The simulator's datagrams, each fed to two nodes (the compiled call on and off; with odd,
    the odd datagrams of table in place of the simulator's at their ticks); yields (tick,
    what, the code expected, whether the tick is quiet by its index, chained, out_on, out_off,
    node_on, node_off)."""
    sim = Simulation(SimConfig(), seed=seed, initial=in_the_air())
    sim_node = SimNode(sim)
    make_filter = make_filter or ins_without_ground_calibration
    on = EstimatorNode(make_filter, mid_run_start_us=None)
    off = EstimatorNode(make_filter, mid_run_start_us=None)
    off.chain = False
    vehicle = Codec(1, 1)
    previous = b""
    for k in range(ticks):
        data = sim_node.publish()
        what, change, code = table.get(k, ("", None, kernels.QUIET)) if odd else ("", None, kernels.QUIET)
        if odd and k == 87:
            data = previous
        elif odd and k == 305:
            data = long_payload(data)
        elif change is not None:
            data = change(data)
        if k not in GAP_TICKS or not odd:
            before = on.chained
            # quiet by its index: not a 10 Hz sample, not the estimator's 10 Hz outputs
            quiet = k % 10 != 0 and on.core.imu_steps % 10 != 0
            out_on, out_off = on.receive(data), off.receive(data)
            yield k, what, code, quiet, on.chained - before, out_on, out_off, on, off
        previous = data
        t_us = sim_node.time_us
        turn = 0.01 * math.sin(k / 30.0)
        sim_node.receive(codec_module.pack_hil_actuator_controls(
            vehicle.mav, t_us, [HOVER + turn, HOVER - turn, HOVER + turn, HOVER - turn]))
        assert sim_node.step()


def test_every_datagram_gives_the_same_bytes_and_filter_on_both_paths():
    chained, codes, missed = 0, {}, []
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both():
        assert out_on.estimate == out_off.estimate, f"tick {k} ({what or 'a quiet tick'}): the frames differ"
        assert out_on.resent == out_off.resent
        assert filter_state(on) == filter_state(off), f"tick {k} ({what or 'a quiet tick'}): the filters differ"
        if k in ODD_DATAGRAMS:
            assert quiet, f"tick {k} is not a quiet one by its index: move it"
            codes[k] = on.core.chain_declined
            assert bool(took) == (code == kernels.QUIET)
        elif quiet and not took:
            missed.append(k)
        chained += took
    # each odd datagram declined for its own reason (or taken)
    assert codes == {k: code for k, (_, _, code) in ODD_DATAGRAMS.items()}
    # a new filter at the clock's jump (tick 323) and another when it comes back (324)
    assert on.core.filter_restarts == 2
    # the quiet ticks it did not take: each filter's first two samples (its alignment, then its
    # first step, which sets the magnetometer's gates) and the step after the gap (not one step)
    assert missed == [1, 324, 325, 354], missed
    # and the 10 Hz samples and outputs (two ticks in ten) and the odd datagrams
    assert chained > 0.7 * 420, f"the compiled call took only {chained} of 420 datagrams"


def fly_both_plain(**kw):
    """fly_both without the odd datagrams: (ticks taken, the last out_on, out_off, nodes), the
    two nodes compared after every datagram."""
    taken, last = 0, None
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both(ticks=150, odd=False, **kw):
        assert out_on.estimate == out_off.estimate and filter_state(on) == filter_state(off), f"tick {k}"
        taken += took
        last = (out_on, out_off, on, off)
    return taken, last


def test_a_subclass_that_overrides_a_step_of_the_sample_gets_the_python_path():
    class Shifted(InsEkf):
        def estimate_values(self):
            v = super().estimate_values()
            return (v[0] + 100.0,) + v[1:]

    taken, (out_on, _, on, _) = fly_both_plain(make_filter=lambda **kw: Shifted(**{"baro_calibration": False, **kw}))
    assert taken == 0 and on.core.chain_declined == NOT_TRIED
    lpn = Codec().parse(out_on.estimate)[0]
    assert lpn.x > 90.0  # the subclass's estimate is the one sent


def test_a_monitored_magnetometer_takes_the_python_path():
    taken, (_, _, on, _) = fly_both_plain(make_filter=lambda **kw: InsEkf(
        **{"baro_calibration": False, "bias_tau_s": {"mag": 1.0}, **kw}))
    assert taken == 0
    assert on.filter.estimate().records["mag"].fused_count > 100


def test_a_gap_within_a_long_step_takes_the_python_path():
    """max_imu_step_s 0.1 s: a 60 ms gap is one step, but a gap (IMU_GAP_S), which the Python path bridges."""
    sim_node = SimNode(Simulation(SimConfig(), seed=2, initial=in_the_air()))
    make = lambda **kw: InsEkf(**{"baro_calibration": False, "max_imu_step_s": 0.1, **kw})  # noqa: E731
    on, off = EstimatorNode(make, mid_run_start_us=None), EstimatorNode(make, mid_run_start_us=None)
    off.chain = False
    vehicle = Codec(1, 1)
    declined = {}
    for k in range(60):
        data = sim_node.publish()
        if not 41 <= k < 46:  # 50 ms of samples lost: the sample at 46 comes 60 ms after the one at 40
            out_on, out_off = on.receive(data), off.receive(data)
            assert out_on.estimate == out_off.estimate and filter_state(on) == filter_state(off), f"tick {k}"
            declined[k] = on.core.chain_declined
        sim_node.receive(codec_module.pack_hil_actuator_controls(vehicle.mav, sim_node.time_us, [HOVER] * 4))
        sim_node.step()
    assert declined[46] == kernels.OTHER_STEP and declined[47] == kernels.QUIET


def fly_pair(ticks: int, change, seed: int = 5):
    """Two nodes (the call on and off) fed the same datagrams, change(k, data, nodes) -> data at
    each tick; their outputs compared at every tick. Returns the two nodes."""
    sim_node = SimNode(Simulation(SimConfig(), seed=seed, initial=in_the_air()))
    on = EstimatorNode(ins_without_ground_calibration, mid_run_start_us=None)
    off = EstimatorNode(ins_without_ground_calibration, mid_run_start_us=None)
    off.chain = False
    vehicle = Codec(1, 1)
    for k in range(ticks):
        data = change(k, sim_node.publish(), (on, off))
        out_on, out_off = on.receive(data), off.receive(data)
        assert out_on.estimate == out_off.estimate, f"tick {k}"
        sim_node.receive(codec_module.pack_hil_actuator_controls(vehicle.mav, sim_node.time_us, [HOVER] * 4))
        sim_node.step()
    return on, off


def test_a_state_that_is_not_finite_fails_the_filter_as_on_the_python_path():
    def nan_at_31(k, data, nodes):
        if k == 31:  # a filter's bug: a state that is not finite, found at the estimate's check
            for node in nodes:
                node.filter.nominal = node.filter.nominal._replace(p_ned=(math.nan, 0.0, 0.0))
        return data

    on, off = fly_pair(40, nan_at_31)
    assert on.core.chain_declined == kernels.NOT_FINITE  # declined, then the Python path raised
    assert on.error is not None and on.error.splitlines()[-1] == off.error.splitlines()[-1]


def test_clocks_beyond_int64_are_clock_jumps_as_on_the_python_path():
    on, off = fly_pair(60, lambda k, data, nodes: with_imu(data, time_usec=(1 << 63) + k * 10_000) if k >= 30 else data)
    assert on.error is None and off.error is None
    assert on.core.filter_restarts == off.core.filter_restarts == 1
    assert on.core.chain_declined == NOT_TRIED  # beyond int64: never handed to the kernel
    assert filter_state(on) == filter_state(off)


def test_the_odd_datagrams_were_odd_for_the_python_path_too():
    """The mutations do what they say: each one shows in what the Python path made of it."""
    seen = {}
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both(ticks=330):
        if k in ODD_DATAGRAMS:
            seen[k] = (off.bad_frames, off.filter.estimate().records["mag"], out_off.resent, out_off.estimate,
                       off.filter.time_us, off.core.filter_restarts)
    assert seen[43][0] == 1 and seen[43][3] is None  # a bad frame, no estimate
    assert seen[87][2]  # the resent answer
    for k in (147, 163):  # the sample flown without its field
        assert seen[k][3] and seen[k][1].time_us < seen[k][4]
    assert seen[185][1].rejected and seen[185][1].time_us == seen[185][4]  # the gate
    assert seen[103][3] is None and seen[125][3] is None  # refused samples: no step, no estimate
    assert seen[283][3] is None
    assert seen[323][5] == 1  # a new filter


@pytest.mark.parametrize("spec", [FlySpec("box", "ins", seed=0, duration_s=40.0),
                                  FlySpec("box", "ins", seed=2, duration_s=40.0,
                                          faults=("gps_loss=1@20+8", "rotor=2,0.7@30")),
                                  FlySpec("box", "seed", fly_on="ins", seed=1, duration_s=40.0,
                                          settings=(("SEED_QT_GPS", 100.0),)),
                                  FlySpec("hover", "seed", seed=3, duration_s=40.0)],
                         ids=["box", "box with a GPS loss and a weak rotor", "the seed filter beside ins",
                              "a hover flown on the seed filter"])
def test_a_flight_is_the_same_frame_for_frame_with_and_without_the_compiled_calls(spec, tmp_path):
    """The estimator's and the simulator's quiet ticks (tests/test_sim_chain.py), both on and both off."""
    results, frames, chained = [], [], []
    for use_chain in (True, False):
        path = tmp_path / f"{use_chain}.tlog"
        nodes = []

        def first_tick(stack):  # the first tick has the 10 Hz samples: neither call takes it anyway
            if not nodes:
                nodes.append(stack)
                stack.estimator.chain = stack.sim.chain = use_chain

        res = fly_in_process(spec, str(path), on_tick=first_tick)
        results.append({k: v for k, v in res.items() if k not in ("wall_s", "realtime_factor", "tlog")})
        frames.append([bytes(m.get_msgbuf()) for m in _tlog_messages(path)])
        est = nodes[0].estimator
        chained.append((est.chained, nodes[0].sim.chained, est.chained_beside / max(1, len(est.beside))))
    assert results[0] == results[1]
    assert len(frames[0]) == len(frames[1]) and frames[0] == frames[1]
    assert chained[1] == (0, 0, 0) and min(chained[0][:2]) > 0.7 * 4000, chained
    assert chained[0][2] > 0.7 * 4000 or not nodes[0].estimator.beside, chained  # each filter beside, its own calls


def _tlog_messages(path):
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(path), robust_parsing=True)
    out = []
    while True:
        m = log.recv_msg()
        if m is None:
            return out
        out.append(m)


def test_the_kernel_reads_the_dialects_highres_imu():
    assert kernels.highres_imu_layout_ok(mavlink.MAVLink_highres_imu_message)
    assert not kernels.highres_imu_layout_ok(mavlink.MAVLink_scaled_imu_message)


def test_a_filter_without_the_call_takes_the_python_path():
    class PythonInsEkf(InsEkf):
        compiled_imu_step = False

    sim_node = SimNode(Simulation(SimConfig(), seed=1, initial=in_the_air()))
    node = EstimatorNode(lambda **kw: PythonInsEkf(**{"baro_calibration": False, **kw}), mid_run_start_us=None)
    vehicle = Codec(1, 1)
    for _ in range(30):
        out = node.receive(sim_node.publish())
        assert out.estimate
        sim_node.receive(codec_module.pack_hil_actuator_controls(vehicle.mav, sim_node.time_us, [HOVER] * 4))
        sim_node.step()
    assert node.chained == 0


@pytest.mark.parametrize("beside", [(ins_without_ground_calibration,),
                                    (seed_without_ground_calibration, seed_without_ground_calibration)],
                         ids=["ins beside", "two seed filters beside (they read the forwarded commands)"])
def test_beside_other_filters_the_flown_one_takes_the_call_and_the_others_the_same_messages(beside):
    """Filters beside the flown one are fed the datagram's messages as on the Python path; the
    flown one takes its quiet ticks in the call, the forwarded commands skipped for it alone when
    a filter beside reads them: the same datagrams out, and the same filters, after every tick."""
    nodes, sims = [], []
    for use_chain in (True, False):
        sims.append(SimNode(Simulation(SimConfig(), seed=1, initial=in_the_air())))
        nodes.append(EstimatorNode(ins_without_ground_calibration, also=beside, mid_run_start_us=None))
        nodes[-1].chain = use_chain
    vehicle = Codec(1, 1)
    for k in range(60):
        data = sims[0].publish()
        assert data == sims[1].publish()
        if k == 35:  # a forwarded command broken: counted by the parse on both paths
            at = data.index(bytes((mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, 0, 0))) - 7
            data = flip(data, at + 20)
        outs = [node.receive(data) for node in nodes]
        assert outs[0].estimate and outs[0].estimate == outs[1].estimate
        assert outs[0].beside == outs[1].beside and len(outs[0].beside) == len(beside)
        assert filter_state(nodes[0]) == filter_state(nodes[1]), k
        for a, b in zip(nodes[0].beside, nodes[1].beside):
            est_a, est_b = a.filter.estimate(), b.filter.estimate()
            assert (a.filter.time_us, est_a.values, a.filter.P.tobytes(), dict(est_a.records), est_a.health) == \
                   (b.filter.time_us, est_b.values, b.filter.P.tobytes(), dict(est_b.records), est_b.health), k
        command = codec_module.pack_hil_actuator_controls(vehicle.mav, sims[0].time_us, [HOVER] * 4)
        for sim in sims:
            sim.receive(command)
            sim.step()
    assert nodes[1].chained == nodes[1].chained_beside == 0 and nodes[0].chained > 40, nodes[0].chained
    assert nodes[0].chained_beside > 40 * len(beside), nodes[0].chained_beside  # each filter's call too
    # decoded (so counted) only for a filter that reads them; skipped by their header otherwise
    assert nodes[0].bad_frames == nodes[1].bad_frames == (1 if beside[0] is seed_without_ground_calibration else 0)


def test_the_readings_kept_are_the_wire_s():
    """keep_imu_chain keeps what wire.imu_sample reads: the gyro, the accelerometer and the field in T."""
    flown = None
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both(ticks=25):
        if took:
            flown = (on, k)
    node, _ = flown
    last = node.filter.estimate().records["mag"]
    assert last.fused and last.time_us == node.filter.time_us
    field_t = np.array(last.observation)
    assert 20e-6 < np.linalg.norm(field_t) < 70e-6  # the earth's field, in tesla
    assert wire.GAUSS_PER_TESLA == kernels.GAUSS_PER_TESLA
    assert (wire.IMU_UPDATED_ACC, wire.IMU_UPDATED_GYRO, wire.IMU_UPDATED_MAG) == (
        kernels.UPDATED_ACC, kernels.UPDATED_GYRO, kernels.UPDATED_MAG)


# --- the seed filter's chain (runtime.kernels.seed_imu_datagram): it reads the forwarded command


def with_command(data: bytes, **changes) -> bytes:
    """data with its forwarded command's fields changed (framed again, its CRC right)."""
    frames = split_frames(data)
    msg = Codec().parse(frames[0])[0]
    fields = {name: getattr(msg, name) for name in mavlink.MAVLink_hil_actuator_controls_message.fieldnames}
    fields.update(changes)
    mav = mavlink.MAVLink(None, 1, 25)
    mav.seq = frames[0][4]
    frames[0] = mavlink.MAVLink_hil_actuator_controls_message(**fields).pack(mav)
    return b"".join(frames)


def command_after_imu(data: bytes) -> bytes:
    frames = split_frames(data)
    return b"".join(frames[1:] + frames[:1])


# what changes for a filter that reads the forwarded command, and the datagrams only it has
SEED_ODD_DATAGRAMS = {
    **ODD_DATAGRAMS,
    65: ("a byte of the forwarded command changed (its CRC wrong: parsed, counted)", lambda d: flip(d, 20),
         kernels.NOT_QUIET),
    185: ("a magnetometer twice the field (the reference's heading only)",
          lambda d: with_imu(d, xmag=2 * Codec().parse(split_frames(d)[imu_frame(d)])[0].xmag), kernels.QUIET),
    412: ("a command that is NaN (refused by on_control)", lambda d: with_command(d, controls=[math.nan] + [0.5] * 15),
          kernels.SAMPLE_REFUSED),
    415: ("a command disarmed (no thrust)", lambda d: with_command(d, mode=0), kernels.QUIET),
    417: ("a command 1 s behind the last one (out of order)",
          lambda d: with_command(d, time_usec=Codec().parse(split_frames(d)[0])[0].time_usec - 1_000_000),
          kernels.SAMPLE_REFUSED),
    423: ("no command", lambda d: b"".join(split_frames(d)[1:]), kernels.QUIET),
    425: ("the command after the IMU", command_after_imu, kernels.NOT_QUIET),
    427: ("a command beyond 1 (clamped)", lambda d: with_command(d, controls=[1.05] * 4 + [0.0] * 12), kernels.QUIET),
    429: ("a command below 0 (clamped)", lambda d: with_command(d, controls=[-0.02] * 4 + [0.0] * 12), kernels.QUIET),
}


def test_the_seed_filter_gives_the_same_bytes_and_filter_on_both_paths():
    """The flown seed filter, the compiled call on and off, over the odd datagrams of both
    tables: the same frames and the same filter after every datagram, each declined for its
    own reason."""
    chained, codes, missed = 0, {}, []
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both(
            ticks=432, make_filter=seed_without_ground_calibration, table=SEED_ODD_DATAGRAMS):
        assert out_on.estimate == out_off.estimate, f"tick {k} ({what or 'a quiet tick'}): the frames differ"
        assert filter_state(on) == filter_state(off), f"tick {k} ({what or 'a quiet tick'}): the filters differ"
        assert (on.filter.u, on.filter.u_applied, on.filter.attitude_ref.q, on.filter.attitude_ref.bias) == \
               (off.filter.u, off.filter.u_applied, off.filter.attitude_ref.q, off.filter.attitude_ref.bias), k
        if k in SEED_ODD_DATAGRAMS:
            assert quiet, f"tick {k} is not a quiet one by its index: move it"
            codes[k] = on.core.chain_declined
        elif quiet and not took:
            missed.append(k)
        chained += took
    assert codes == {k: code for k, (_, _, code) in SEED_ODD_DATAGRAMS.items()}
    assert on.core.filter_restarts == 2
    assert on.bad_frames == off.bad_frames > 0
    # as for ins: each filter's first two samples (the reference's alignment, then the first
    # step, which sets the gates) and the step after the gap (not one step)
    assert missed == [1, 324, 325, 354], missed
    assert chained > 0.7 * 432, f"the compiled call took only {chained} of 432 datagrams"
    assert on.filter.control_book.dropped == off.filter.control_book.dropped == 2


def test_a_seed_filter_whose_attitude_reference_is_replaced_flies_the_new_one():
    """A reference set after the filter was made (another field, or a class of its own) is the
    one both paths step: the call with the new one's constants, or no call for another class."""
    from estimator.attitude_reference import ComplementaryAttitude

    class Frozen(ComplementaryAttitude):
        def update(self, dt, gyro, accel, mag) -> None:
            pass

    declined = {}
    for k, what, code, quiet, took, out_on, out_off, on, off in fly_both(
            ticks=120, odd=False, make_filter=seed_without_ground_calibration):
        assert out_on.estimate == out_off.estimate and filter_state(on) == filter_state(off), k
        assert on.filter.attitude_ref.q == off.filter.attitude_ref.q, k
        declined[k] = on.core.chain_declined
        if k in (40, 80):
            for node in (on, off):
                old = node.filter.attitude_ref
                new = (ComplementaryAttitude if k == 40 else Frozen)((0.0, 2e-5, 4e-5), 9.81, old.kp, old.ki)
                new.q, new.bias, new.initialised = old.q, list(old.bias), True
                node.filter.attitude_ref = new
    assert any(declined[k] == kernels.QUIET for k in range(41, 50))
    assert all(declined[k] == NOT_TRIED for k in range(81, 120))
