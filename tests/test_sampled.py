"""The sampled-loop check and the lowest-stable-rate search."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.designer.linearize import numerical_ab
from pipebot.designer.pid import discretize, velocity_loop_matrix
from pipebot.designer.controller import FloatControllerState, step
from pipebot.designer.sampled import RESOLUTION_HZ, lowest_stable_rate, lqr_loop, spectral_radius


@settings(max_examples=25, deadline=None)
@given(st.floats(1.0, 1e3), st.floats(0.5, 1e3))
def test_integrator_loop_is_stable_above_b_k_over_2(b, k):
    """x' = b u, u = -k x, ZOH at f: x+ = (1 - b k / f) x, stable iff f > b k / 2."""
    a, bm, km = np.zeros((1, 1)), np.array([[b]]), np.array([[k]])
    found = lowest_stable_rate(lambda f: lqr_loop(a, bm, km, f).spectral_radius)
    assert found == pytest.approx(b * k / 2, abs=2 * RESOLUTION_HZ)


def test_always_unstable_loop_has_no_lowest_rate():
    assert lowest_stable_rate(lambda f: 1.5) is None


def test_paper_gain_loses_stability_at_the_reported_rate(paper_design):
    d = paper_design
    a, b = numerical_ab(d.params)
    f_min = d.doc["sampled"]["stabilizer"]["lowest_stable_rate_hz"]
    assert 800 < f_min < 900
    assert lqr_loop(a, b, d.lqr.K, f_min + 0.05).stable
    assert not lqr_loop(a, b, d.lqr.K, f_min - 0.05).stable
    # the fast closed-loop pole sets it: ZOH of s = -p is stable while p / f < 2
    fast = -min(p[0] for p in d.doc["lqr"]["poles"])
    assert f_min == pytest.approx(fast / 2, rel=0.01)


def test_velocity_loop_matrix_matches_the_controller_in_closed_loop(paper_config, paper_design):
    """Iterating the matrix gives the same velocities as the float controller driving the ZOH plant."""
    c = discretize(paper_config)
    radius, mass = paper_design.params.wheel_radius_m, paper_design.params.mass_kg
    g = 3.0 / (mass * radius)
    m = velocity_loop_matrix(c, g)
    state = np.array([0.01, 0.0, 0.0, 0.01])  # V_0 = 1 cm/s, set-point 0; the first step primes V_-1 = V_0
    s, v = FloatControllerState(), 0.01
    for _ in range(200):
        tau = step(np.zeros((3, 4)), c, radius, 1e9, s, np.zeros(4), np.full(3, v / radius), 0.0)
        assert np.allclose(tau, tau[0])
        v = v + g * c.ts * tau[0]
        state = m @ state
        assert state[0] == pytest.approx(v, rel=1e-9, abs=1e-15)


def test_velocity_loop_spectral_radius_is_below_one_at_1khz(paper_config, paper_design):
    r = paper_design.doc["sampled"]["velocity"]["spectral_radius"]
    assert r == pytest.approx(spectral_radius(velocity_loop_matrix(
        discretize(paper_config), paper_design.doc["sampled"]["velocity"]["plant_gain_mps2_per_Nm"])), rel=1e-9)
    assert r < 1.0
