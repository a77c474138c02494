"""Faults injected into the lockstep stack (issue 6): the Box flown by `quadsitl fly`'s client
over UDP with `--sim-arg=--fault=...` passed to the simulator, and the flight's tlog checked.

`quadsitl.fly.FlySpec` has no field for simulator arguments yet, so `fly_with_faults` runs
`fly_udp` with `subprocess.Popen` wrapped to add them to the `quadsitl run` command line; the
flight is otherwise exactly `quadsitl fly box` (same client, tlog, scoring).
"""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadsitl import fly as fly_module
from quadsitl.flightdata import FlightData

ESTIMATOR_POS_HORIZ_ABS = mavlink.ESTIMATOR_POS_HORIZ_ABS
ESTIMATOR_GPS_GLITCH = mavlink.ESTIMATOR_GPS_GLITCH

GPS_LOSS = (60.0, 10.0)  # start, duration (s of sim time): in the Box's second side
GLITCH = (100.0, 5.0)


def fly_with_faults(tmp_path, faults, seed=0, mission="box"):
    """Fly `mission` with the simulator's --fault arguments; (result dict, FlightData)."""
    real_popen = subprocess.Popen

    def popen(args, *a, **kw):
        if isinstance(args, list) and args[1:4] == ["-m", "quadsitl", "run"]:
            args = args + [f"--sim-arg=--fault={f}" for f in faults]
        return real_popen(args, *a, **kw)

    tlog = str(tmp_path / "flight.tlog")
    mp = pytest.MonkeyPatch()
    mp.setattr(fly_module.subprocess, "Popen", popen)
    try:
        res = fly_module.fly_udp(fly_module.FlySpec(mission, seed=seed), tlog)
    finally:
        mp.undo()
    return res, FlightData.from_tlog(tlog)


def _flags_at(data: FlightData, lo_s: float, hi_s: float) -> list:
    return [f for t, f in sorted(data.estimator_status.items()) if lo_s * 1e6 <= t < hi_s * 1e6]


def _errors(data: FlightData):
    s = data.series()
    return s["t_s"], np.linalg.norm(s["est_p"] - s["truth_p"], axis=1), s


def gps_loss_numbers(res, data) -> dict:
    t0, d = GPS_LOSS
    t, err, _ = _errors(data)
    during = (t >= t0) & (t < t0 + d)
    after = t >= t0 + d
    under_1m = t[after & (err < 1.0)]
    # back under 1 m and staying there for 2 s
    recovered = next((ts for ts in under_1m if np.all(err[(t >= ts) & (t < ts + 2.0)] < 1.0)), None)
    return {"outcome": res["outcome"], "max_error_during_m": float(err[during].max()),
            "max_error_10s_after_m": float(err[after & (t < t0 + d + 10.0)].max()),
            "recovered_after_s": None if recovered is None else float(recovered - (t0 + d)),
            "flags_without_pos_abs": sum(1 for f in _flags_at(data, t0 + 0.5, t0 + d)
                                         if not f & ESTIMATOR_POS_HORIZ_ABS),
            "flags_during": len(_flags_at(data, t0 + 0.5, t0 + d)),
            "texts": [x[3] for x in data.texts if "FAULT" in x[3] or "GPS" in x[3]]}


def glitch_numbers(res, data) -> dict:
    t0, d = GLITCH
    t, err, s = _errors(data)
    window = (t >= t0) & (t < t0 + d + 5.0)
    dev = np.linalg.norm(s["truth_p"] - s["ref_p"], axis=1)
    flags = _flags_at(data, t0, t0 + d)
    return {"outcome": res["outcome"], "max_error_m": float(err[window].max()),
            "max_truth_from_reference_m": float(np.nanmax(dev[window])),
            "max_truth_from_reference_before_m": float(np.nanmax(dev[(t >= t0 - 20) & (t < t0)])),
            "glitch_flagged": sum(1 for f in flags if f & ESTIMATOR_GPS_GLITCH), "flags_during": len(flags),
            "texts": [x[3] for x in data.texts if "FAULT" in x[3] or "GPS" in x[3]]}


def test_gps_lost_for_10_s_in_the_box(tmp_path):
    res, data = fly_with_faults(tmp_path, [f"gps_loss=1@{GPS_LOSS[0]:g}+{GPS_LOSS[1]:g}"])
    n = gps_loss_numbers(res, data)
    print(n)
    assert "SIM: FAULT gps_loss on" in n["texts"] and "SIM: FAULT gps_loss off" in n["texts"]
    assert n["flags_during"] > 0 and n["flags_without_pos_abs"] == n["flags_during"]  # degraded, said so
    assert n["max_error_during_m"] < 5.0
    assert n["recovered_after_s"] is not None and n["recovered_after_s"] <= 10.0
    assert res["outcome"] == "COMPLETED"


def test_a_50_m_gps_glitch_is_rejected_and_flagged(tmp_path):
    res, data = fly_with_faults(tmp_path, [f"gps_glitch=50,0,0@{GLITCH[0]:g}+{GLITCH[1]:g}"])
    n = glitch_numbers(res, data)
    print(n)
    assert "SIM: FAULT gps_glitch on 50,0,0" in n["texts"] and "SIM: FAULT gps_glitch off" in n["texts"]
    assert n["glitch_flagged"] > 0
    assert n["max_error_m"] < 2.0
    assert n["max_truth_from_reference_m"] < 2.0  # the vehicle does not jump
    assert res["outcome"] == "COMPLETED"
