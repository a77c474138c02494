"""A filter of the user's in the loop: named as module:Class, path/to/file.py:Class or an entry
point, made through the same `estimator.make` as the built-in ones, flown, replayed and swept
(the example of examples/my_filter.py)."""
import json
import subprocess
import sys
from importlib.metadata import EntryPoint

import pytest

import estimator
from conftest import REPO
from quadsitl.fly import FlySpec, fly_in_process
from runtime.replay import replay

EXAMPLE = f"{REPO}/examples/my_filter.py:MyFilter"


def test_names_resolve_to_the_same_mechanism_as_the_built_in_filters(monkeypatch):
    assert type(estimator.make("ins")).__name__ == "InsEkf"
    assert type(estimator.make("estimator.seed_ekf:SeedEkf")).__name__ == "SeedEkf"
    f = estimator.make("examples/my_filter.py:MyFilter", origin="first_fix", accel_noise_m_s2=0.7)
    assert f.name == "my_filter" and f.q_accel == pytest.approx(0.49) and f.frame is None
    assert estimator.make(EXAMPLE, baro_calibration=False).calibration.done  # FilterBase's options reach it
    # a factory without **options gets only the options it names (the runtime passes origin and,
    # to a filter started in flight, baro_calibration)

    def factory(origin=None):
        return origin
    assert estimator._accepted(factory, {"origin": "first_fix", "baro_calibration": False}) == {"origin": "first_fix"}
    monkeypatch.setattr(estimator, "_entry_points", lambda: {
        "mine": EntryPoint("mine", "estimator.seed_ekf:SeedEkf", estimator.ENTRY_POINT_GROUP)})
    assert type(estimator.make("mine")).__name__ == "SeedEkf"
    assert estimator.canonical("examples/my_filter.py:MyFilter") == EXAMPLE


@pytest.mark.parametrize("name, words", [
    ("kalman", "unknown filter 'kalman': expected one of ['ins', 'seed'], module:Class or path/to/file.py:Class"),
    ("examples/nothing.py:MyFilter", "no such file"),
    ("examples/my_filter.py:Nope", "has no Nope"),
    ("no_such_module_here:Filter", "cannot import no_such_module_here"),
    ("math:pi", "is a float, not a class or a function"),
    ("collections:OrderedDict", "made an object without on_imu, on_baro"),
])
def test_a_wrong_name_is_refused_saying_what_is_wrong(name, words):
    with pytest.raises(ValueError) as err:
        estimator.make(name)
    assert words in str(err.value)


def test_the_cli_refuses_a_wrong_name_before_it_starts_anything():
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "fly", "hover", "--estimator", "examples/my_filter.py:Nope"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "has no Nope" in proc.stderr and "Traceback" not in proc.stderr


def test_the_example_filter_flies_the_hover_and_is_scored_like_ins(tmp_path):
    tlog = str(tmp_path / "hover.tlog")
    res = fly_in_process(FlySpec("hover", EXAMPLE, seed=1), tlog_path=tlog)
    assert res["outcome"] == "COMPLETED" and res["estimator"] == EXAMPLE
    assert res["position_rmse_m"] < 0.5 and 0.5 < res["nees_mean"] < 6.0, res
    # and a replay of that flight's tlog with it gives its live estimates back
    r = replay(tlog, estimator_name=EXAMPLE)
    assert r.mode == "imu" and r.estimator == EXAMPLE and r.reference.startswith("truth")
    assert abs(r.horizontal_rmse_m - res["horizontal_rmse_m"]) < 0.05, (r.table(), res)


def test_a_sweep_runs_the_example_filter_in_its_workers(tmp_path):
    out = tmp_path / "sweep.json"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "sweep", "hover", "--estimator",
                           "examples/my_filter.py:MyFilter", "--seeds", "2", "--duration", "25", "--json", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr  # TIMEOUT: cut short at 25 s by design
    runs = json.loads(out.read_text())["runs"]
    assert [r["seed"] for r in runs] == [0, 1] and all(r["estimator"] == EXAMPLE for r in runs)
    assert all(r["position_rmse_m"] < 0.6 and r["nees_samples"] > 100 for r in runs), runs


FAILING = '''
import sys
sys.path.insert(0, {examples!r})
from my_filter import MyFilter


class Failing(MyFilter):
    """MyFilter with a bug that shows 20 s into the flight."""

    def _gnss(self, t, p_ned, v_ned, accuracy):
        if t > 20_000_000:
            return 1 / 0
        return super()._gnss(t, p_ned, v_ned, accuracy)
'''


def test_a_filter_that_raises_is_the_users_bug_named_and_landed(tmp_path):
    """In flight (20 s: the Hover's climb is done) the filter raises: its estimates stop, the
    vehicle's EKF failsafe takes it down on its own attitude (LAND), and `fly` ends there with
    ESTIMATOR_FAILED and the traceback, whose last frame is the user's file."""
    from quadsitl.flightdata import FlightData
    path = tmp_path / "failing.py"
    path.write_text(FAILING.format(examples=f"{REPO}/examples"))
    tlog = tmp_path / "f.tlog"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "fly", "hover", "--in-process", "--estimator",
                           f"{path}:Failing", "--json", str(tmp_path / "res.json"), "--tlog", str(tlog)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    res = json.loads((tmp_path / "res.json").read_text())
    assert res["outcome"] == "ESTIMATOR_FAILED", res["outcome"]
    assert "ZeroDivisionError: division by zero" in res["estimator_error"]
    assert f'File "{path}"' in res["estimator_error"] and "return 1 / 0" in res["estimator_error"]
    assert "the filter" in proc.stdout and "return 1 / 0" in proc.stdout  # the table ends with it
    texts = [text for _, comp, _, text in FlightData.from_tlog(str(tlog), 26).texts]
    assert "estimator failed: ZeroDivisionError: division by z" in texts  # the estimator said so, once
    assert texts.count("estimator failed: ZeroDivisionError: division by z") == 1
    assert any(t.startswith("EKF failsafe: estimator silent") for t in texts) and "Mode LAND: EKF failsafe" in texts
    assert 20.0 < res["sim_duration_s"] < 25.0  # ended when the failsafe took over, not timed out
