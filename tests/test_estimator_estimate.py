"""The Estimate is made cheaply and lazily (values at once, arrays, health and details on first
access): what is read later must be what was true when it was made, and the 100 Hz shortcut
`estimate_values()` must give the estimate's own numbers."""
import math

import numpy as np
import pytest

import estimator
from estimator.base import FilterBase
from estimator.records import summary_of
from estimator_truth import hover_path, make_truth, run_filter, sensor_stream, shifted, wobbling_yaw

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


def same_bits(a, b) -> bool:
    """a and b the same to the bit: floats (NaN as NaN, -0.0 apart from 0.0), arrays, and nested
    tuples, lists and dicts of them, with the same types of numbers."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(same_bits(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return (type(a) is type(b) and len(a) == len(b)) and all(same_bits(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return type(b) is float and np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("name", FILTERS)
def test_output_summary_is_the_summary_of_the_estimate_to_the_bit(name, hover):
    """Given a filter through a hover whose GNSS goes wrong (fixes 140 m off for 8 s, which the
    gate rejects until the position channel resets, after 1 s here, then none for 2 s), when
    its `output_summary` is compared with `summary_of` its estimate at every third step and
    before the first sample (of a filter whose origin is its first fix), then every field is
    the same to the bit, with the details and without; and the states that matter for
    ESTIMATOR_STATUS all came up (rejections, resets, a GNSS loss, no origin)."""
    truth, stream = hover
    f = estimator.make(name, reset_after_s={"gnss_hpos": 1.0})
    seen = {"rejected": False, "reset": False, "gnss_lost": False, "no_frame": False}

    def compare(k, filt):
        if k % 3:
            return
        est = filt.estimate()
        for details in (False, True):
            mine, want = filt.output_summary(details), summary_of(est, details)
            assert type(mine) is type(want)
            for field in want._fields:
                assert same_bits(getattr(mine, field), getattr(want, field)), f"step {k}: {field}"
        seen["rejected"] |= any(rejected for _, rejected, _, _ in mine.channels)
        seen["reset"] |= any(resets for *_, resets in mine.channels)
        seen["gnss_lost"] |= mine.health.gnss_lost
        seen["no_frame"] |= math.isnan(mine.origin[0])

    def gnss_goes_wrong(k, imu, baro, gnss):
        if gnss is not None and 500 <= k < 1300:
            gnss = shifted(gnss, (100.0, -100.0, 10.0))
        if 1500 <= k < 1700:
            gnss = None
        return imu, baro, gnss

    compare(0, estimator.make(name, origin="first_fix"))  # no origin yet: NaN
    run_filter(f, truth, stream, control=(name == "seed"), on_step=compare, mutate=gnss_goes_wrong)
    assert all(seen.values()), seen


def test_a_filter_with_its_own_estimate_has_no_output_summary(hover):
    """The node makes the Estimate of a filter that overrides `estimate` (its summary could say
    something else than it): output_summary is None there."""
    class OwnEstimate(type(estimator.make("ins"))):
        def estimate(self):
            return FilterBase.estimate(self)

    f = OwnEstimate()
    truth, stream = hover
    run_filter(f, truth, stream[:50])
    assert f.output_summary() is None
    assert estimator.make("ins").output_summary() is not None
