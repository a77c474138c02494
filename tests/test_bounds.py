"""The ideal-filter bound against an independent steady-state Riccati solution and SEED.md's figures."""
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from estimator.bounds import axis_bound, ideal_bound


def lifted_steady_state(sigma_a, dt, period, r_pos):
    """Posterior position variance right after a fix, from scipy's DARE on the system sampled at the fix rate."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([[0.5 * dt * dt], [dt]])
    q = g @ g.T * sigma_a ** 2
    fl, ql = np.eye(2), np.zeros((2, 2))
    for _ in range(period):  # accumulate period IMU steps
        fl, ql = f @ fl, f @ ql @ f.T + q
    h = np.array([[1.0, 0.0]])
    prior = solve_discrete_are(fl.T, h.T, ql, np.array([[r_pos]]))
    post = prior - prior @ h.T @ np.linalg.inv(h @ prior @ h.T + r_pos) @ h @ prior
    return post[0, 0]


def test_axis_bound_reaches_the_riccati_steady_state():
    _, var = axis_bound(300.0, 100.0, 0.0147, [(10.0, 2.0, "p")])
    assert var[-10] == pytest.approx(lifted_steady_state(0.0147, 0.01, 10, 4.0), rel=1e-6)  # right after a fix


def test_seed_md_figures():
    b = ideal_bound(400.0, t_from_s=100.0)
    assert b["horizontal_axis_sigma_m"] == pytest.approx(0.165, abs=0.002)  # SEED.md: 0.165 m
    assert b["vertical_sigma_m"] == pytest.approx(0.059, abs=0.002)  # SEED.md: 0.059 m
    assert b["seed_score_m"] == pytest.approx(0.31, abs=0.01)  # SEED.md: about 0.31 m


def test_velocity_aiding_tightens_the_bound():
    assert ideal_bound(100.0, gnss_vel_sigma_m_s=0.1)["horizontal_rms_m"] < ideal_bound(100.0)["horizontal_rms_m"]
