"""The simulator node's quiet tick in one compiled call (`SimNode._imu_datagram`,
`runtime.kernels.imu_frame`: the IMU's reading and its HIGHRES_IMU frame) against the Python
path (`Simulation.sample`, `codec.pack_fields`): the same datagrams, the same random streams
after, and the call taken exactly where the IMU's sample alone is due."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mavlink_bridge import codec as codec_module
from mavlink_bridge import wire
from mavlink_bridge.codec import Codec
from quadmodel.params import SEED_VEHICLE, hover_rotor_speed
from runtime.sim_node import SimNode
from sitl.faults import parse_injection
from sitl.plant import PlantState, level_on_ground
from sitl.simulation import SimConfig, Simulation

HOVER = hover_rotor_speed() / SEED_VEHICLE.rotor_speed_max_rad_s
TICKS = 400
# an accelerometer fault (the IMU's slow path while it lasts), a gust (not the IMU's): both start
# and end off the 10 Hz ticks, so that their announcements fall on ticks the call could take
FAULTS = ("accel_bias=0.5,0,0@1.23+0.5", "gust=3@2.07+0.5")
ACCEL_FAULT_TICKS = range(123, 174)  # announced at 123, on from 123, announced off at 173
GUST_CHANGES = (207, 257)
# where the call is taken: not with the 10 Hz samples and truth, the heartbeat, a fault's
# announcement, or an IMU fault
QUIET_TICKS = [k for k in range(TICKS) if k % 10 and k not in ACCEL_FAULT_TICKS and k not in GUST_CHANGES]


def in_the_air() -> PlantState:
    x = [0.05, -0.03, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -10.0]
    return PlantState(x=x, omega_rotor_rad_s=[hover_rotor_speed()] * 4, landed=False)


def fly(chain: bool, faults=FAULTS, signed=False, seed=3, initial=None):
    sim = Simulation(SimConfig(), seed=seed, initial=initial or in_the_air(),
                     faults=[parse_injection(f) for f in faults])
    node = SimNode(sim)
    node.chain = chain
    if signed:
        node.codec.mav.signing.secret_key = bytes(range(32))
        node.codec.mav.signing.sign_outgoing = True
    vehicle = Codec(1, 1)
    datagrams = []
    for k in range(TICKS):
        datagrams.append(node.publish())
        turn = 0.02 * math.sin(k / 20.0)
        node.receive(codec_module.pack_hil_actuator_controls(
            vehicle.mav, node.time_us, [HOVER + turn, HOVER - turn, HOVER + turn, HOVER - turn]))
        assert node.step()
    return datagrams, node


def state(node: SimNode) -> tuple:
    """What later ticks depend on: the plant, the IMU's bias and its next draws, the sequence number."""
    sim = node.sim
    x, omega, *_ = sim.plant.arrays
    imu = sim.imu
    return (x.tobytes(), omega.tobytes(), tuple(imu.gyro_bias_rad_s), tuple(imu.accel_bias_m_s2),
            imu.reading_inputs((0.0, 0.0, 0.0))[1].tobytes(), node.codec.mav.seq)


def test_the_datagrams_and_streams_are_the_python_paths():
    (on, node_on), (off, node_off) = fly(True), fly(False)
    assert on == off
    assert state(node_on) == state(node_off)
    assert node_off.chained == 0
    assert node_on.chained == len(QUIET_TICKS)


def test_the_frames_are_highres_imu_as_pymavlink_reads_them():
    datagrams, _ = fly(True, faults=())
    parser = mavlink.MAVLink(None, 0, 0)
    parser.robust_parsing = True  # a bad frame is a BAD_DATA message, not an exception
    messages = [m for d in datagrams[1:] for m in parser.parse_buffer(d) or []]
    assert not [m for m in messages if m.get_type() == "BAD_DATA"]
    imus = [m for m in messages if m.get_type() == "HIGHRES_IMU"]
    assert len(imus) == TICKS - 1
    for k, m in enumerate(imus, start=1):
        assert m.time_usec == k * 10_000
        assert m.fields_updated == wire.IMU_FIELDS
        assert abs(math.hypot(m.xacc, m.yacc, m.zacc) - 9.8) < 3.0  # hovering: about g
        assert 0.2 < math.hypot(m.xmag, m.ymag, m.zmag) < 0.7  # the earth's field, in gauss
        assert m.abs_pressure == 0.0 and m.id == 0


def test_the_ten_hz_ticks_take_the_call_for_their_imu_frame(monkeypatch):
    """Where the other samples, the truth or the heartbeat are due too, the IMU's frame comes from
    the same call, first (but under an IMU fault, 123 to 172); with the IMU not first in the
    registry's order, from the Python path. The same datagrams either way."""
    taken = []
    call = SimNode._imu_datagram

    def spy(self):
        data = call(self)
        taken.append(self.sim.tick)
        return data
    monkeypatch.setattr(SimNode, "_imu_datagram", spy)
    on, node = fly(True)
    assert taken == [k for k in range(TICKS) if k not in range(123, 173)]
    assert node.chained == len(QUIET_TICKS)
    original = SimNode.__init__

    def imu_not_first(self, *a, **k):
        original(self, *a, **k)
        self._imu_first = False
    monkeypatch.setattr(SimNode, "__init__", imu_not_first)
    taken.clear()
    assert fly(True)[0] == on == fly(False)[0]
    assert taken == QUIET_TICKS


@pytest.mark.parametrize("case", ["signed link", "on the ground"])
def test_the_call_is_declined_or_agrees_elsewhere(case):
    kw = {"signed": True} if case == "signed link" else {"initial": level_on_ground()}
    (on, node_on), (off, node_off) = fly(True, **kw), fly(False, **kw)
    assert on == off and state(node_on) == state(node_off)
    assert node_on.chained == (0 if case == "signed link" else len(QUIET_TICKS))
