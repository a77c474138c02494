"""The default integration step is fine enough: halving it changes a 200 s Box flight by < 1 cm."""
import numpy as np

from flight import Mixer, make_controller, make_scenario
from sitl.simulation import SimConfig, Simulation


def fly_box_on_truth(substeps: int) -> np.ndarray:
    """Box with the seed's gusts and drag, tracking controller on true state; NED path at 10 Hz."""
    scenario = make_scenario("box")
    sim = Simulation(SimConfig(substeps=substeps), seed=4)
    ctl = make_controller("tracking")
    mixer = Mixer(sim.config.vehicle)
    path = []
    n_ticks = int(round(scenario.t_end_s * 100))
    for k in range(n_ticks):
        sim.sample()
        x = sim.truth().x
        if k % 10 == 0:
            path.append(x[9:12])
        u = ctl.control(x, scenario.trajectory.sample(k * 0.01))
        assert sim.step(mixer.allocate(*u).commands) is None
    return np.array(path)


def test_halving_the_step_changes_the_box_by_less_than_1cm():
    coarse, fine = fly_box_on_truth(1), fly_box_on_truth(2)
    assert np.ptp(coarse[:, 0]) > 99 and np.ptp(coarse[:, 2]) > 99  # it did fly the box
    worst = np.max(np.linalg.norm(coarse - fine, axis=1))
    assert worst < 0.01, f"want < 1 cm between 10 ms and 5 ms steps, got {worst * 100:.3f} cm"
