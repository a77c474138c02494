"""quadsitl report: the figures of a flight, from its tlog.

One 30 s Hover is flown in process for the module (about 4 s) and reported once through the
CLI; the tests read that report, its figures and its tlog."""
import contextlib
import io
import os
import re

import numpy as np
import pytest

from mavlink_bridge.tlog import TlogReader, TlogWriter
from quadsitl.flightdata import FlightData, attitude_error_rad
from quadsitl.fly import FlySpec, fly_in_process
from quadsitl.report import euler_from_quaternion, figures, load, main

FOREIGN_TLOG = os.path.join(os.path.dirname(__file__), "fixtures", "arducopter-2013-omaha-auto.tlog")
STEMS = ("plan", "position_error", "nees", "attitude_error", "motors", "tracking")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
UNIT = re.compile(r"[(\[][^)\]]+[)\]]")  # "(m)", "[deg]", ...


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """(tlog path, fly result, report dir, CLI status, CLI stdout) of one 30 s Hover."""
    folder = tmp_path_factory.mktemp("report")
    tlog = str(folder / "hover.tlog")
    result = fly_in_process(FlySpec("hover", duration_s=30.0), tlog)
    out_dir = str(folder / "figures")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = main([tlog, "--out", out_dir])
    return tlog, result, out_dir, status, stdout.getvalue()


@pytest.fixture(scope="module")
def data(flight):
    return load(flight[0])


def test_the_cli_draws_every_figure_and_prints_its_path(flight):
    _, _, out_dir, status, stdout = flight
    assert status == 0
    want = [os.path.join(out_dir, f"{stem}.png") for stem in STEMS]
    assert stdout.splitlines() == want


@pytest.mark.parametrize("stem", STEMS)
def test_every_figure_is_a_png_of_sensible_size(flight, stem):
    path = os.path.join(flight[2], f"{stem}.png")
    with open(path, "rb") as f:
        head = f.read(8)
    size = os.path.getsize(path)
    assert head == PNG_MAGIC, f"{path}: want a PNG, starts with {head!r}"
    assert 10_000 < size < 2_000_000, f"{path}: want 10 kB to 2 MB, got {size} bytes"


def test_every_axis_is_labelled_with_its_unit(data, flight):
    for stem, fig in figures(data, flight[1]).items():
        for ax in fig.axes:
            assert UNIT.search(ax.get_ylabel()), f"{stem}: y label {ax.get_ylabel()!r} has no unit"
            # stacked panels share their x axis and label it once, under the bottom one
            xlabels = [a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)]
            assert any(UNIT.search(x) for x in xlabels), f"{stem}: x labels {xlabels!r} have no unit"


def test_titles_name_mission_estimator_and_seed(data, flight):
    for stem, fig in figures(data, flight[1]).items():
        title = fig.get_suptitle()
        assert "hover" in title and "estimator ins" in title and "seed 0" in title, f"{stem}: {title!r}"


def test_the_scored_window_is_shaded_on_every_time_axis(data, flight):
    lo_s, hi_s = flight[1]["scored_from_s"], flight[1]["scored_to_s"]
    assert 10.0 < lo_s < hi_s <= 30.0, f"want the window after the take-off, up to 30 s, got {lo_s}..{hi_s} s"
    for stem, fig in figures(data, flight[1]).items():
        for ax in fig.axes:
            if not any("time" in a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)):
                continue  # the plan view
            spans = [p for p in ax.patches if p.get_label() == "scored window"]
            assert len(spans) == 1, f"{stem}: want one scored-window span, got {len(spans)}"
            assert spans[0].get_x() == pytest.approx(lo_s)
            assert spans[0].get_x() + spans[0].get_width() == pytest.approx(hi_s)


def test_the_3_sigma_band_is_the_filters_own_covariance(data):
    s = data.series()
    have = np.isfinite(s["cov_p"][:, 0, 0])
    axes = figures(data)["position_error"].axes
    for i, ax in enumerate(axes):
        upper = next(line for line in ax.lines if line.get_gid() == "+3sigma")
        lower = next(line for line in ax.lines if line.get_gid() == "-3sigma")
        k = len(upper.get_xdata()) // 2
        t_s = s["t_s"][have][k]
        want_m = 3.0 * np.sqrt(s["cov_p"][have][k, i, i])
        assert upper.get_xdata()[k] == t_s
        assert upper.get_ydata()[k] == pytest.approx(want_m, rel=1e-12)
        assert lower.get_ydata()[k] == pytest.approx(-want_m, rel=1e-12)
        assert 0.01 < want_m < 5.0, f"axis {i}: 3 sigma {want_m} m at {t_s} s is not a position's"


def test_motor_commands_are_read_and_saturated_ticks_counted(data):
    flown = data.motor_series()
    assert len(flown["t_s"]) > 1000 and flown["armed"].any(), "want the flight's motor commands in the report"
    edited = FlightData(**vars(data))
    edited.motors = dict(data.motors)
    armed_t = [t for t, (_, armed) in sorted(data.motors.items()) if armed]
    for t in armed_t[100:103]:  # three armed ticks at full command; one disarmed tick at zero is not counted
        edited.motors[t] = ((1.0, 0.7, 0.7, 0.7), True)
    edited.motors[armed_t[200]] = ((0.0, 0.0, 0.0, 0.0), False)
    title = figures(edited)["motors"].get_suptitle()
    assert "3 saturated ticks" in title, title


def test_euler_from_quaternion_inverts_the_estimators_attitude():
    rng = np.random.default_rng(7)
    q = rng.normal(size=(200, 4))
    euler = euler_from_quaternion(q)
    assert np.max(attitude_error_rad(q, euler)) < 1e-6
    level_east = np.array([[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])  # yaw 90 deg, scalar first
    assert np.degrees(euler_from_quaternion(level_east)[0]) == pytest.approx([0.0, 0.0, 90.0], abs=1e-9)


def _run(argv, capsys) -> tuple:
    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def test_a_tlog_of_another_autopilot_is_refused_naming_what_is_missing(tmp_path, capsys):
    status, out, err = _run([FOREIGN_TLOG, "--out", str(tmp_path / "figures")], capsys)
    assert status == 1
    assert "no truth" in err and "no estimate" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and out == ""
    assert not (tmp_path / "figures").exists()


def test_a_tlog_without_the_estimator_is_refused(flight, tmp_path, capsys):
    reader = TlogReader(flight[0])
    tlog = tmp_path / "no-estimator.tlog"
    with TlogWriter(str(tlog)) as w:
        for t_us, frame in reader.records():  # all but the estimator's (MAVLink 2: component id at byte 6)
            if frame[6] != 26:
                w.write_frames([frame], t_us)
    assert reader.bad == 0 and not reader.truncated
    status, _, err = _run([str(tlog), "--out", str(tmp_path / "figures")], capsys)
    assert status == 1
    assert "no estimate" in err and "no truth" not in err, err


def test_a_missing_file_is_named(tmp_path, capsys):
    missing = str(tmp_path / "nowhere.tlog")
    status, _, err = _run([missing, "--out", str(tmp_path / "figures")], capsys)
    assert status == 1
    assert missing in err and "no such file" in err


def test_bad_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["flight.tlog"])  # no --out
    assert exit_info.value.code == 2
    assert "--out" in capsys.readouterr().err
