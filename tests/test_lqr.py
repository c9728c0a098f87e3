"""LQR against answers known in closed form, and against the paper's published K."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.common.errors import DesignError
from pipebot.designer.linearize import closed_form_ab, numerical_ab
from pipebot.designer.lqr import continuous_lqr, discrete_lqr
from pipebot.designer.model import RobotParams

# Section 5 of the paper, as printed: the reference, not an input.
PUBLISHED_K = np.array([[0, 0, -11.5470, -2.5889],
                        [-10, -2.2442, 5.7735, 1.2945],
                        [10, 2.2442, 5.7735, 1.2945]])

double_integrator = st.tuples(st.floats(0.1, 1e3), st.floats(0.0, 1e3), st.floats(0.01, 1e2), st.floats(0.1, 1e3))


@settings(max_examples=60, deadline=None)
@given(double_integrator)
def test_double_integrator_gain_matches_closed_form(qqrb):
    """x'' = b u, J = int q1 x^2 + q2 x'^2 + r u^2: K = [sqrt(q1/r), sqrt((q2 + 2 sqrt(q1 r)/b)/r)]."""
    q1, q2, r, b = qqrb
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    bm = np.array([[0.0], [b]])
    k = continuous_lqr(a, bm, np.diag([q1, q2]), np.array([[r]])).K
    expected = [math.sqrt(q1 / r), math.sqrt((q2 + 2.0 * math.sqrt(q1 * r) / b) / r)]
    np.testing.assert_allclose(k[0], expected, rtol=1e-7)


def test_discrete_gain_tends_to_continuous_as_rate_rises():
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [2.0]])
    q, r = np.diag([4.0, 1.0]), np.array([[1.0]])
    kc = continuous_lqr(a, b, q, r).K
    errors = [np.abs(discrete_lqr(a, b, q, r, 1.0 / f).K - kc).max() for f in (10.0, 100.0, 1000.0, 10000.0)]
    assert all(e2 < e1 for e1, e2 in zip(errors, errors[1:]))
    assert errors[-1] < 1e-3 * np.abs(kc).max()


def test_uncontrollable_pair_is_refused_with_advice():
    a = np.array([[0.0, 1.0, 0.0, 0.0], [0.0] * 4, [0.0, 0.0, 0.0, 1.0], [0.0] * 4])
    b = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(DesignError, match="not controllable.*rank 2 of 4"):
        continuous_lqr(a, b, np.eye(4), np.eye(3))


def test_paper_preset_reproduces_the_published_gain(paper_design):
    """Section 5: K to its 4 printed decimals, computed from eqs. (3)-(4)."""
    np.testing.assert_array_equal(np.round(paper_design.lqr.K, 4) + 0.0, PUBLISHED_K)


def _k_for_diameter(d: float, printed_sqrt3: bool = False) -> np.ndarray:
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["pipe"]["diameter_m"] = d
    p = RobotParams.from_config(config.validate(raw, "test"))
    a, b = closed_form_ab(p)
    if printed_sqrt3:  # eq. (15) exactly as printed
        b[3, 1:] *= math.sqrt(3.0)
    return continuous_lqr(a, b, cfg.Q, cfg.R).K


def test_published_gain_pins_the_diameter_to_0_398_to_0_401_m():
    """docs/errata.md E1: only D in [0.3978, 0.4007] m gives the printed K."""
    def matches(d):
        return np.array_equal(np.round(_k_for_diameter(d), 4) + 0.0, PUBLISHED_K)
    assert matches(0.3979) and matches(0.4) and matches(0.4006)
    assert not matches(0.3975) and not matches(0.4010)


def test_printed_eq15_does_not_give_the_published_gain():
    """docs/errata.md E2: with sqrt(3) in row 4 of (15), K[0][2] would be -8.9443, not -11.5470."""
    k = _k_for_diameter(0.4, printed_sqrt3=True)
    assert round(k[0, 2], 4) == -8.9443
    assert not np.array_equal(np.round(k, 4), PUBLISHED_K)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.2, 0.42), st.floats(0.5, 10.0), st.floats(0.002, 0.05), st.floats(0.002, 0.05))
def test_numerical_linearization_equals_closed_form(d, m, iyy, izz):
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["pipe"]["diameter_m"], raw["robot"]["mass_kg"] = d, m
    raw["robot"]["Iyy_kgm2"], raw["robot"]["Izz_kgm2"] = iyy, izz
    p = RobotParams.from_config(config.validate(raw, "test"))
    a_n, b_n = numerical_ab(p)
    a_c, b_c = closed_form_ab(p)
    np.testing.assert_allclose(a_n, a_c, atol=1e-6)
    np.testing.assert_allclose(b_n, b_c, rtol=1e-7, atol=1e-6)


def test_discrete_design_is_stable_where_the_continuous_gain_is_not():
    cfg = config.load(preset="paper").with_rate(500.0)
    with pytest.raises(DesignError, match="stable from 835"):
        make_design(cfg)
    d = make_design(cfg, discrete=True)
    assert d.doc["sampled"]["stabilizer"]["spectral_radius"] < 1.0
    assert np.all(np.abs(d.lqr.poles) < 1.0)
