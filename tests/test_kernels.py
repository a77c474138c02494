"""The compiled kernels (numba) are the Python they are written in: a flight with NUMBA_DISABLE_JIT=1
(every kernel interpreted) and the same flight compiled give the same estimates and the same truth.

On these machines the two are bitwise equal (no fastmath: LLVM keeps every operation and its
order, and the libm is the same); the test allows 1e-9 relative, for a platform whose compiled
math functions differ from CPython's in the last bit."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from conftest import REPO

FLIGHT = """
import json, sys
from quadsitl.fly import FlySpec, fly_in_process
rows = []

def sample(stack):
    if stack.time_us % 50_000 == 0:  # 20 Hz: the estimate, its covariance's diagonal, the truth
        f = stack.estimator.filter
        rows.append([stack.time_us, *f.estimate_values(), *f.P.diagonal().tolist(), *stack.sim.truth().x])

res = fly_in_process(FlySpec("hover", "ins", 4, 14.0), on_tick=sample)
json.dump({"rows": rows, "seed_score_m": res["seed_score_m"]}, sys.stdout)
"""


def fly(jit: bool) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    out = subprocess.run([sys.executable, "-c", FLIGHT], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


def test_a_hover_flies_the_same_compiled_and_interpreted():
    compiled, interpreted = fly(True), fly(False)
    a, b = np.array(compiled["rows"]), np.array(interpreted["rows"])
    assert a.shape == b.shape and a.shape[0] > 250  # 14 s at 20 Hz: on the ground, take-off, hover
    assert np.all(a[:, 0] == b[:, 0])
    scale = np.maximum(np.abs(a[:, 1:]), 1e-3)  # relative, with a floor for values near zero
    worst = float(np.max(np.abs(a[:, 1:] - b[:, 1:]) / scale))
    assert worst <= 1e-9, f"compiled and interpreted differ by {worst:.3g} (relative)"
    assert compiled["seed_score_m"] == interpreted["seed_score_m"]
    climbed = -a[:, 1 + 16 + 16 + 11]  # truth height (the truth's Z, NED)
    assert climbed.max() > 5.0  # it really flew
