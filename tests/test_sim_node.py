"""The simulator node's handling of bad commands, socket-free: warnings keep coming on the clock the
runner gives (a lockstep run stalled on bad stamps keeps saying so), at most one per 5 s of it."""
import logging

from mavlink_bridge.codec import Codec, pack_hil_actuator_controls
from runtime.sim_node import SimNode
from sitl.simulation import Simulation


def test_bad_stamps_are_warned_about_every_5_s_of_the_runners_clock_while_the_run_stalls(caplog):
    clock = [100.0]
    node = SimNode(Simulation(), warn_clock=lambda: clock[0])
    vehicle = Codec(1, 1)
    caplog.set_level(logging.WARNING, logger="sitl")
    for k in range(60):  # a command off the 10 ms grid, 10 times a second of wall time for 6 s
        node.receive(pack_hil_actuator_controls(vehicle.mav, 5_000 + k, [0.5] * 4))
        clock[0] += 0.1
    warned = [r for r in caplog.records if "not on the 10000 us tick grid" in r.getMessage()]
    assert node.stats.dropped_commands == 60 and not node.ready and node.time_us == 0  # the clock stands
    assert len(warned) == 2  # at 100 s and at 105 s of the runner's clock
