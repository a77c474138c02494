"""The Estimate is made cheaply and lazily (values at once, arrays, health and details on first
access): what is read later must be what was true when it was made, and the 100 Hz shortcut
`estimate_values()` must give the estimate's own numbers."""
import math

import numpy as np
import pytest

import estimator
from estimator_truth import hover_path, make_truth, run_filter, sensor_stream, wobbling_yaw

FILTERS = ["seed", "ins"]


@pytest.fixture(scope="module")
def hover():
    truth = make_truth(hover_path(), 20.0, wobbling_yaw())
    return truth, sensor_stream(truth, seed=12)


def same_floats(a, b) -> bool:
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


@pytest.mark.parametrize("name", FILTERS)
def test_estimate_values_are_the_estimates_numbers_at_every_step(name, hover):
    truth, stream = hover
    f = estimator.make(name)
    assert same_floats(f.estimate_values(), f.estimate().values)  # before the first sample
    if name == "ins":  # no state before its alignment (the seed starts from mu0)
        assert all(math.isnan(v) for v in f.estimate_values())
    checked = []

    def check(k, filt):
        if k % 7:
            return
        est = filt.estimate()
        values = filt.estimate_values()
        assert type(values) is tuple and len(values) == 16 and all(type(v) is float for v in values)
        assert values == est.values, f"step {k}"
        arrays = np.concatenate([est.position_ned, est.velocity_ned, est.euler, est.quaternion, est.omega_body])
        assert arrays.tolist() == list(values), f"step {k}"
        checked.append(k)

    run_filter(f, truth, stream, control=(name == "seed"), on_step=check)
    assert len(checked) > 200


@pytest.mark.parametrize("name", FILTERS)
def test_health_read_later_is_the_health_when_the_estimate_was_made(name, hover):
    """Given an estimate made during GNSS reception, when its health is first read after the
    GNSS stopped for longer than the timeout, then it still says GNSS was not lost."""
    truth, stream = hover
    f = estimator.make(name)
    n = len(stream) // 2
    run_filter(f, truth, stream[:n], control=(name == "seed"))
    est, health_then = f.estimate(), f.health()
    assert not health_then.gnss_lost

    def no_gnss(k, imu, baro, gnss):
        return imu, baro, None

    run_filter(f, truth, stream[n:n + 200], control=(name == "seed"), mutate=no_gnss)
    assert f.health().gnss_lost, "the GNSS outage did not happen"
    assert est.health == health_then
    assert not est.sensors["gnss"].timed_out


def test_an_estimate_still_refuses_changes_after_its_lazy_parts_are_made(hover):
    truth, stream = hover
    f = estimator.make("ins")
    run_filter(f, truth, stream[:300])
    est = f.estimate()
    for name in ("position_ned", "health", "position_cov", "values", "records"):
        getattr(est, name)
        with pytest.raises(AttributeError):
            setattr(est, name, None)
        with pytest.raises(AttributeError):
            delattr(est, name)
    with pytest.raises(ValueError):
        est.velocity_cov[0, 0] = 1.0
