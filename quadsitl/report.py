"""quadsitl report FILE.tlog --out DIR: a flight's figures (PNG), drawn from the tlog `quadsitl fly` writes.

One figure answers one question, over the whole flight, with the scored window (take-off done to
landing started, `FlightData.scored_window_us`) shaded:

  plan.png            where did it fly: reference, truth and estimate seen from above; altitude
  position_error.png  how wrong was the estimate, per axis, against the filter's own 3-sigma
  nees.png            was the filter's covariance honest: position NEES against chi-square bounds
  attitude_error.png  how wrong was the attitude estimate
  motors.png          did the motors saturate
  tracking.png        how far was the vehicle from where it was told to be

Times are sim time (s) from the messages' own time fields; positions NED (m) about the
estimator's origin.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global figure registry to leak into
from scipy.stats import chi2

from quadsitl.flightdata import FlightData, attitude_error_rad, position_nees, score

NEES_AVERAGE_SAMPLES = 20  # the moving average's length: 2 s of ODOMETRY at 10 Hz
SATURATED_HIGH, SATURATED_LOW = 0.999, 0.001  # motor command limits (normalised), as score() counts them
AXES_NED = ("North", "East", "Down")
SCORED_COLOUR = "0.88"
WIDE, TALL = (11.0, 4.5), (11.0, 8.0)  # figure sizes, inches


class ReportError(Exception):
    """The tlog cannot be drawn: what it lacks."""


def load(tlog_path: str, component: int = 26) -> FlightData:
    """The flight of a `quadsitl fly` tlog, scoring the estimator `component` (26 the filter flown,
    27 one run beside it: `fly --fly-on`); ReportError naming what is missing when it is not one."""
    if not os.path.isfile(tlog_path):
        raise ReportError(f"{tlog_path}: {'not a file' if os.path.exists(tlog_path) else 'no such file'}")
    data = FlightData.from_tlog(tlog_path, component)
    missing = []
    if not data.truth:
        missing.append("no truth (HIL_STATE_QUATERNION from the simulator, component 25)")
    if not data.estimate:
        missing.append(f"no estimate (LOCAL_POSITION_NED from the estimator, component {component})")
    if not missing and not data.truth.keys() & data.estimate.keys():
        missing.append("no instant with both truth and estimate")
    if missing:
        raise ReportError(f"{tlog_path}: {' and '.join(missing)}; is it a tlog of `quadsitl fly`?")
    return data


# ---- helpers -------------------------------------------------------------------------------------
def euler_from_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, ZYX), shape (N, 3), of body-to-NED quaternions (N, 4), scalar first."""
    w, x, y, z = (q_wxyz / np.linalg.norm(q_wxyz, axis=1)[:, None]).T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=1)


def wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Angles to [-180, 180) deg."""
    return (angle_deg + 180.0) % 360.0 - 180.0


def sigma3_m(series: dict) -> np.ndarray:
    """The filter's 3-sigma position bound per axis (N, 3), m: 3 sqrt(diag(P)); NaN without ODOMETRY."""
    var_m2 = np.diagonal(series["cov_p"], axis1=1, axis2=2)
    with np.errstate(invalid="ignore"):
        return 3.0 * np.sqrt(var_m2)


def _title(fig: Figure, question: str, ident: str, numbers: str = "") -> None:
    fig.suptitle("\n".join(line for line in (question, ident, numbers) if line), fontsize=11)


def _shade(ax, window_s) -> None:
    if window_s is not None:
        ax.axvspan(*window_s, color=SCORED_COLOUR, zorder=0, label="scored window")


def _finish_plan(plan, alt, window_s, time_label: str) -> None:
    """Axes, labels and legends of a plan view and its altitude panel."""
    plan.set_aspect("equal", adjustable="datalim")
    plan.set(xlabel="East (m)", ylabel="North (m)", title="plan view")
    plan.legend(fontsize=8)
    _shade(alt, window_s)
    alt.set(xlabel=time_label, ylabel="altitude, -z (m)", title="altitude")
    alt.legend(fontsize=8)


def _nothing(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in this tlog", transform=ax.transAxes, ha="center", va="center")


def _fmt(value, spec: str = ".3f") -> str:
    return "n/a" if value is None else format(value, spec)


# ---- the figures ---------------------------------------------------------------------------------
def figures(data: FlightData, result: dict | None = None, name: str = "") -> dict[str, Figure]:
    """The report's figures by file stem. result: `quadsitl fly`'s result dict (titles and
    numbers); without it the numbers are score(data) and the title is `name`."""
    numbers = result if result is not None else score(data)
    if result is not None:
        ident = f"{result.get('mission')}, estimator {result.get('estimator')}, seed {result.get('seed')}"
        ident += f", {result['outcome']}" if result.get("outcome") else ""
    else:
        ident = name
    if numbers.get("scored_complete") is False:
        ident += " (scored window cut short: not flown to its end)"
    # the window the numbers are over: fly's result ends it where the flight was called over
    window_s = (numbers.get("scored_from_s"), numbers.get("scored_to_s"))
    if None in window_s:
        window_s = None
    s = data.series()
    t_s = s["t_s"]
    in_window = np.ones(len(t_s), bool) if window_s is None else (t_s >= window_s[0]) & (t_s <= window_s[1])
    out = {}

    # plan.png: where did it fly
    fig = Figure(figsize=WIDE, layout="constrained")
    plan, alt = fig.subplots(1, 2, width_ratios=(1, 1.5))
    styles = (("ref_p", "reference", dict(color="k", ls="--", lw=1.0, zorder=3)),
              ("truth_p", "truth", dict(color="C0")), ("est_p", "estimate", dict(color="C1", lw=0.8)))
    for key, label, style in styles:
        plan.plot(s[key][:, 1], s[key][:, 0], label=label, **style)
        alt.plot(t_s, -s[key][:, 2], label=label, **style)
    ref_m = s["ref_p"][np.isfinite(s["ref_p"][:, 0])]
    if len(ref_m):  # a hover's reference is one point, which a line does not show
        plan.plot(ref_m[[0, -1], 1], ref_m[[0, -1], 0], "k+", ms=12, label="reference: first, last")
    if window_s is not None and in_window.any():
        first, last = s["truth_p"][in_window][[0, -1]]
        plan.plot(first[1], first[0], "g^", label="scored window: start")
        plan.plot(last[1], last[0], "rv", label="scored window: end")
    _finish_plan(plan, alt, window_s, "sim time (s)")
    _title(fig, "Where did it fly?", ident, f"tracking RMSE {_fmt(numbers.get('tracking_rmse_m'))} m")
    out["plan"] = fig

    # position_error.png: the estimate's error per axis against the filter's own 3 sigma
    fig = Figure(figsize=TALL, layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    error_m = s["est_p"] - s["truth_p"]
    band_m = sigma3_m(s)
    have_cov = np.isfinite(band_m[:, 0])
    for i, ax in enumerate(axes):
        _shade(ax, window_s)
        ax.fill_between(t_s[have_cov], -band_m[have_cov, i], band_m[have_cov, i], color="C0", alpha=0.15, lw=0)
        ax.plot(t_s[have_cov], band_m[have_cov, i], color="C0", lw=0.8, label="±3σ (filter)", gid="+3sigma")
        ax.plot(t_s[have_cov], -band_m[have_cov, i], color="C0", lw=0.8, gid="-3sigma")
        ax.plot(t_s, error_m[:, i], color="C3", lw=1.0, label="estimate - truth")
        ax.set_ylabel(f"{AXES_NED[i]} error (m)")
        # the scale of the scored window: the 3-sigma of the first GPS fixes would flatten the rest
        scale_m = np.nanmax(np.abs(np.concatenate((error_m[in_window, i], band_m[in_window & have_cov, i]))),
                            initial=0.0)
        if scale_m > 0:
            ax.set_ylim(-1.3 * scale_m, 1.3 * scale_m)
    axes[0].legend(fontsize=8, ncol=3, loc="upper right")
    axes[-1].set_xlabel("sim time (s)")
    _title(fig, "How wrong was the position estimate, and did the filter know?", ident,
           f"RMSE {_fmt(numbers.get('position_rmse_m'))} m, seed score {_fmt(numbers.get('seed_score_m'))} m"
           " (scored window)")
    out["position_error"] = fig

    # nees.png: was the covariance honest
    fig = Figure(figsize=WIDE, layout="constrained")
    ax = fig.subplots()
    nees = position_nees(s)
    t_nees_s = t_s[np.isfinite(s["odo_p"][:, 0])]
    n_avg = NEES_AVERAGE_SAMPLES
    _shade(ax, window_s)
    if len(nees):
        ax.semilogy(t_nees_s, nees, ".", ms=2, color="C0", label="NEES, one sample")
        lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
        ax.axhline(lo, color="C0", ls=":", label=f"95 % bounds, one sample ({lo:.2f}, {hi:.2f})")
        ax.axhline(hi, color="C0", ls=":")
        if len(nees) >= n_avg:
            avg = np.convolve(nees, np.ones(n_avg) / n_avg, mode="valid")
            ax.semilogy(t_nees_s[n_avg - 1:], avg, color="C3", label=f"mean of the last {n_avg} samples")
            lo, hi = chi2.ppf(0.025, 3 * n_avg) / n_avg, chi2.ppf(0.975, 3 * n_avg) / n_avg
            ax.axhline(lo, color="C3", ls="--", label=f"95 % bounds, mean of {n_avg} ({lo:.2f}, {hi:.2f})")
            ax.axhline(hi, color="C3", ls="--")
        ax.axhline(3.0, color="k", lw=0.8, label="expected (3)")
        fig.legend(fontsize=8, loc="outside lower center", ncol=3)  # outside: the samples reach every corner
    else:
        _nothing(ax, "ODOMETRY (the filter's covariance)")
    ax.set(xlabel="sim time (s)", ylabel="position NEES, 3 dof (1)")
    scored = nees[in_window[np.isfinite(s["odo_p"][:, 0])]] if len(nees) else nees
    verdict = ""
    if len(scored):
        m = len(scored)
        verdict = (f"mean {np.mean(scored):.2f} over the {m} samples of the scored window (3 expected; "
                   f"95 % bounds for that mean, were the samples independent: {chi2.ppf(0.025, 3 * m) / m:.2f}, "
                   f"{chi2.ppf(0.975, 3 * m) / m:.2f})")
    _title(fig, "Was the filter's position covariance honest?", ident, verdict)
    out["nees"] = fig

    # attitude_error.png
    fig = Figure(figsize=TALL, layout="constrained")
    angle_ax, axis_ax = fig.subplots(2, 1, sharex=True)
    have_att = np.isfinite(s["est_euler"][:, 0])
    for ax in (angle_ax, axis_ax):
        _shade(ax, window_s)
    if have_att.any():
        t_att_s = t_s[have_att]
        angle_deg = np.degrees(attitude_error_rad(s["truth_q"][have_att], s["est_euler"][have_att]))
        angle_ax.plot(t_att_s, angle_deg, color="C3", lw=1.0, label="angle of the error rotation")
        truth_euler_rad = euler_from_quaternion(s["truth_q"][have_att])
        euler_error_deg = wrap_deg(np.degrees(s["est_euler"][have_att] - truth_euler_rad))
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            axis_ax.plot(t_att_s, euler_error_deg[:, i], lw=0.8, label=axis)
        angle_ax.legend(fontsize=8, loc="upper right")
        axis_ax.legend(fontsize=8, loc="upper right", ncol=3)
    else:
        _nothing(angle_ax, "ATTITUDE from the estimator")
    angle_ax.set(ylabel="attitude error (deg)")
    axis_ax.set(xlabel="sim time (s)", ylabel="estimate - truth (deg)")
    _title(fig, "How wrong was the attitude estimate?", ident,
           f"RMSE {_fmt(numbers.get('attitude_rmse_deg'))} deg (scored window)")
    out["attitude_error"] = fig

    # motors.png
    fig = Figure(figsize=WIDE, layout="constrained")
    ax = fig.subplots()
    motors = data.motor_series()
    c, armed, t_m_s = motors["controls"], motors["armed"], motors["t_s"]
    saturated = ((c >= SATURATED_HIGH) | (c <= SATURATED_LOW)) & armed[:, None]
    ticks = np.any(saturated, axis=1)
    _shade(ax, window_s)
    for i in range(4):
        ax.plot(t_m_s, c[:, i], lw=0.7, label=f"motor {i + 1}")
        ax.plot(t_m_s[saturated[:, i]], c[saturated[:, i], i], "x", color=f"C{i}", ms=5)
    if ticks.any():
        ax.plot([], [], "kx", label="saturated, armed")
    if not len(t_m_s):
        _nothing(ax, "HIL_ACTUATOR_CONTROLS")
    ax.set(xlabel="sim time (s)", ylabel="motor command (normalised, 0..1)", ylim=(-0.05, 1.05))
    ax.legend(fontsize=8, loc="lower right", ncol=5)
    in_scored = ticks if window_s is None else ticks & (t_m_s >= window_s[0]) & (t_m_s <= window_s[1])
    _title(fig, "Did the motors saturate?", ident,
           f"{int(ticks.sum())} saturated ticks of {len(t_m_s)} ({int(in_scored.sum())} in the scored window)")
    out["motors"] = fig

    # tracking.png
    fig = Figure(figsize=WIDE, layout="constrained")
    ax = fig.subplots()
    track_m = s["truth_p"] - s["ref_p"]
    _shade(ax, window_s)
    ax.plot(t_s, np.linalg.norm(track_m, axis=1), color="C3", label="distance |truth - reference|")
    ax.plot(t_s, np.linalg.norm(track_m[:, :2], axis=1), color="C0", lw=0.8, label="horizontal")
    ax.plot(t_s, np.abs(track_m[:, 2]), color="C2", lw=0.8, label="vertical")
    ax.set(xlabel="sim time (s)", ylabel="tracking error (m)")
    ax.legend(fontsize=8, loc="upper right")
    _title(fig, "How far was the vehicle from its reference?", ident,
           f"RMSE {_fmt(numbers.get('tracking_rmse_m'))} m (scored window)")
    out["tracking"] = fig
    return out


def write_report(tlog_path: str, out_dir: str, result: dict | None = None, component: int | None = None) -> list[str]:
    """Draw the figures of a `quadsitl fly` tlog into out_dir (made if needed); their paths.
    The estimate drawn is the result's scored one (or `component`'s, default 26, the flown
    filter). ReportError when the tlog lacks what they need."""
    if component is None:
        component = int((result or {}).get("scored_component", 26))
    data = load(tlog_path, component)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for stem, fig in figures(data, result, os.path.basename(tlog_path)).items():
        path = os.path.join(out_dir, f"{stem}.png")
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


# ---- the figures of a replay (quadsitl replay --report) -----------------------------------------------
def replay_figures(series: dict, result) -> dict[str, Figure]:
    """The figures of a replay by file stem: `figures`' plan view and altitude, per-axis position
    error with the filter's 3-sigma, and attitude error, against the replay's reference (truth, or
    the recording autopilot's estimate: the titles say which). series: `runtime.replay.replay`'s
    series_out; result: its ReplayResult."""
    t_s, est_p, ref_p = series["t_s"], series["est_p"], series["ref_p"]
    window_s = tuple(result.flight_s) if result.flight_s else None
    ident = f"{result.log}, {result.estimator} (mode {result.mode}); reference: {result.reference}"
    pure_truth = result.reference.startswith("truth") and not any("not truth" in n for n in result.notes)
    against = "truth" if pure_truth else "reference (not truth)" if not result.reference.startswith("truth") else \
        "reference (truth, vertical not)"
    out = {}

    fig = Figure(figsize=WIDE, layout="constrained")
    plan, alt = fig.subplots(1, 2, width_ratios=(1, 1.5))
    for p, label, style in ((ref_p, against, dict(color="k", lw=1.0)),
                            (est_p, "estimate", dict(color="C1", lw=0.8))):
        plan.plot(p[:, 1], p[:, 0], label=label, **style)
        alt.plot(t_s, -p[:, 2], label=label, **style)
    _finish_plan(plan, alt, window_s, "log time (s)")
    _title(fig, "Where did it fly, and where did the filter think it flew?", ident,
           f"horizontal RMSE {_fmt(result.horizontal_rmse_m)} m, vertical {_fmt(result.vertical_rmse_m)} m "
           f"({result.scored_over})")
    out["plan"] = fig

    fig = Figure(figsize=TALL, layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    error_m = est_p - ref_p
    band_m = series["sigma3_m"]
    in_window = np.ones(len(t_s), bool) if window_s is None else (t_s >= window_s[0]) & (t_s <= window_s[1])
    for i, ax in enumerate(axes):
        _shade(ax, window_s)
        ax.fill_between(t_s, -band_m[:, i], band_m[:, i], color="C0", alpha=0.15, lw=0)
        ax.plot(t_s, band_m[:, i], color="C0", lw=0.8, label="±3σ (filter)", gid="+3sigma")
        ax.plot(t_s, -band_m[:, i], color="C0", lw=0.8, gid="-3sigma")
        ax.plot(t_s, error_m[:, i], color="C3", lw=1.0, label=f"estimate - {against}")
        ax.set_ylabel(f"{AXES_NED[i]} error (m)")
        finite = error_m[in_window, i][np.isfinite(error_m[in_window, i])]
        scale_m = max(np.max(np.abs(finite), initial=0.0), np.nanmedian(band_m[in_window, i]) if in_window.any() else 0.0)
        if scale_m > 0:
            ax.set_ylim(-1.3 * scale_m, 1.3 * scale_m)
    axes[0].legend(fontsize=8, ncol=3, loc="upper right")
    axes[-1].set_xlabel("log time (s)")
    _title(fig, f"How far was the estimate from the {against}, and did the filter know?", ident,
           f"RMSE {_fmt(result.position_rmse_m)} m, NEES {_fmt(result.nees_mean, '.2f')}"
           + (" (3 expected: against truth)" if pure_truth else " (against a reference that is not truth)"))
    out["position_error"] = fig

    fig = Figure(figsize=WIDE, layout="constrained")
    ax = fig.subplots()
    _shade(ax, window_s)
    ref_e = series.get("ref_euler")
    if ref_e is not None:
        d = wrap_deg(np.degrees(series["est_euler"] - ref_e))
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            ax.plot(t_s, d[:, i], lw=0.8, label=axis)
        ax.legend(fontsize=8, loc="upper right", ncol=3)
    else:
        _nothing(ax, "attitude reference")
    ax.set(xlabel="log time (s)", ylabel=f"estimate - {against} (deg)")
    att = result.attitude_rmse_deg or {}
    circular = " (circular: the filter takes this ATTITUDE as a measurement)" if any("circular" in n for n in result.notes) else ""
    _title(fig, "How wrong was the attitude estimate?", ident,
           ", ".join(f"{k} {v:.2f}" for k, v in att.items()) + (" deg RMSE" if att else "") + circular)
    out["attitude_error"] = fig
    return out


def write_replay_report(series: dict, result, out_dir: str) -> list[str]:
    """Draw `replay_figures` into out_dir (made if needed); their paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for stem, fig in replay_figures(series, result).items():
        path = os.path.join(out_dir, f"{stem}.png")
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


def read_result(path: str) -> dict:
    """The result dict `quadsitl fly --json` wrote; ReportError when the file is not one."""
    try:
        with open(path, encoding="utf-8") as f:
            result = json.load(f)
    except ValueError as err:  # not UTF-8, not JSON
        raise ReportError(f"--result {path}: not the JSON of `quadsitl fly --json` ({err})") from None
    if not isinstance(result, dict):
        raise ReportError(f"--result {path}: want the JSON object of `quadsitl fly --json`, "
                          f"got a {type(result).__name__}")
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="quadsitl report", description=(
        "Draw a flight's figures (PNG) from the tlog `quadsitl fly --tlog` wrote: plan view and altitude, "
        "position error with the filter's 3-sigma, NEES, attitude error, motor commands, tracking error. "
        "Exit status 0 when drawn, 1 when the tlog cannot be, 2 on bad arguments."))
    p.add_argument("tlog", help="a tlog of `quadsitl fly` (simulator truth and estimator output in it)")
    p.add_argument("--out", required=True, metavar="DIR", help="write the PNGs here (made if needed)")
    p.add_argument("--result", metavar="JSON", help="the flight's `quadsitl fly --json` file, for the titles")
    p.add_argument("--component", type=int, choices=(26, 27), metavar="N", help=(
        "which estimate to draw: 26 the filter the vehicle flew on, 27 the one run beside it (fly --fly-on); "
        "default the --result's scored one, else 26"))
    args = p.parse_args(argv)
    try:
        result = None
        if args.result:
            result = read_result(args.result)
        paths = write_report(args.tlog, args.out, result, args.component)
    except (ReportError, OSError) as err:
        print(f"quadsitl report: error: {err}", file=sys.stderr)
        return 1
    print("\n".join(paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
