"""A filter of the user's in the loop: named as module:Class, path/to/file.py:Class or an entry
point, made through the same `estimator.make` as the built-in ones, flown, replayed and swept
(the example of examples/my_filter.py)."""
import json
import subprocess
import sys
import time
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


def test_a_sweep_runs_the_example_filter_in_its_workers_over_its_own_parameter(tmp_path):
    """The example declares MYF_GPS_NOISE (its GNSS noise): swept as SEED_QT_GPS is, it reaches the
    filter in each worker (a noise 4x too small makes it overconfident: its NEES goes up)."""
    out = tmp_path / "sweep.json"
    proc = subprocess.run([sys.executable, "-m", "quadsitl", "sweep", "hover", "--estimator",
                           "examples/my_filter.py:MyFilter", "--set", "MYF_GPS_NOISE=0.5,2", "--seeds", "1",
                           "--duration", "25", "--json", str(out), "--plot", str(tmp_path / "sweep.png")],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr  # TIMEOUT: cut short at 25 s by design
    runs = json.loads(out.read_text())["runs"]
    assert [r["settings"] for r in runs] == [{"MYF_GPS_NOISE": 0.5}, {"MYF_GPS_NOISE": 2.0}], runs
    assert all(r["estimator"] == EXAMPLE and r["nees_samples"] > 100 for r in runs), runs
    assert runs[1]["position_rmse_m"] < 0.6, runs
    assert runs[0]["nees_mean"] > 2 * runs[1]["nees_mean"], runs


def test_a_filter_declares_its_parameters_and_gets_them_as_the_built_in_ones_do(tmp_path):
    from mavlink_bridge.params import ParameterStore, declare_filter, estimator_options
    declared = {p.name: p for p in declare_filter(EXAMPLE)}
    assert set(declared) == {"MYF_ACC_NOISE", "MYF_GPS_NOISE", "MYF_GPS_VEL_NSE", "MYF_BARO_NOISE"}
    assert declared["MYF_GPS_NOISE"].default == 2.0  # the keyword's default, one home
    store = ParameterStore()
    assert estimator_options(store, EXAMPLE)["gnss_pos_noise_m"] == 2.0
    assert store.set("MYF_GPS_NOISE", 3.5).ok and not store.set("MYF_GPS_NOISE", 1000.0).ok  # its range
    assert estimator_options(store, EXAMPLE)["gnss_pos_noise_m"] == 3.5
    assert estimator.make(EXAMPLE, **estimator_options(store, EXAMPLE)).r_pos == pytest.approx(3.5 ** 2)
    # the estimator process reads them from its --params file (as quadsitl run passes it)
    path = tmp_path / "f.parm"
    path.write_text("MYF_GPS_NOISE=3.5\n")
    from conftest import free_udp_port
    proc = subprocess.Popen([sys.executable, "-m", "estimator", "--estimator", EXAMPLE, "--params", str(path),
                             "--port", str(free_udp_port()), "--sim", f"127.0.0.1:{free_udp_port()}"],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    import select
    lines, deadline = [], time.monotonic() + 120
    try:
        while not any("filter " in ln or "error" in ln for ln in lines) and time.monotonic() < deadline:
            if select.select([proc.stderr], [], [], 1.0)[0]:
                lines.append(proc.stderr.readline())
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    line = next((ln for ln in lines if "filter " in ln or "error" in ln), "".join(lines))
    assert f"filter {EXAMPLE} with" in line and "gnss_pos_noise_m=3.5," in line, line


@pytest.mark.parametrize("declaration, words", [
    ({"MYF_X": ("gnss_pos_noise_m", 0.1, 10.0, "m")}, "want (keyword, min, max, unit, description)"),
    ({"MYF_X": ("no_such_keyword", 0.1, 10.0, "m", "x")}, "must be an argument of the filter"),
    ({"EKF_GPS_H_NOISE": ("gnss_pos_noise_m", 0.1, 10.0, "m", "x")}, "is a parameter of the vehicle already"),
    ({"myf_x": ("gnss_pos_noise_m", 0.1, 10.0, "m", "x")}, "want <= 16 chars of A-Z 0-9 _"),
    ({"MYF_X": ("gnss_pos_noise_m", 5.0, 10.0, "m", "x")}, "default 2.0 outside [5.0, 10.0]"),
    (["MYF_X"], "PARAMETERS must be a dict"),
])
def test_a_wrong_parameter_declaration_is_refused_saying_what_is_wrong(tmp_path, declaration, words):
    from mavlink_bridge.params import declare_filter
    path = tmp_path / "declares.py"
    path.write_text(f"import sys\nsys.path.insert(0, {REPO + '/examples'!r})\nfrom my_filter import MyFilter\n\n\n"
                    f"class Declares(MyFilter):\n    PARAMETERS = {declaration!r}\n")
    with pytest.raises(ValueError) as err:
        declare_filter(f"{path}:Declares")
    assert words in str(err.value)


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
