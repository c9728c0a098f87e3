"""The bit-true step against the floating-point controller: within the reported bound."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipebot.designer import bittrue, config, controller
from pipebot.designer.design import make_design

STATES = ("phi", "phidot", "psi", "psidot")
# Float evaluation of the reference itself rounds at ~1e-15 N*m; the bound is ~1e-3.
FLOAT_SLACK = 1e-12


def word(fmt):
    return st.integers(fmt.raw_min, fmt.raw_max)


def compare(design, x, omega, v_ref, wheels):
    """Run both controllers from the same (raw) state; return |error| and the bound, per wheel."""
    fx = design.fixed
    f = fx.formats
    acc_lsb = 2.0 ** -fx.acc_frac
    s_q = bittrue.ControllerState([bittrue.WheelState(*w) for w in wheels], primed=True)
    s_f = controller.FloatControllerState([
        controller.FloatWheelState(i * acc_lsb, d * acc_lsb, f["omega"].to_real(wp), f["v_ref"].to_real(vp), sp)
        for i, d, wp, vp, sp in wheels], primed=True)
    tau_q = bittrue.step(fx, s_q, x, omega, v_ref)
    tau_f = controller.step(design.lqr.K, design.pid, design.params.wheel_radius_m,
                            design.doc["pid"]["torque_limit_Nm"], s_f,
                            np.array([f[n].to_real(v) for n, v in zip(STATES, x)]),
                            np.array([f["omega"].to_real(w) for w in omega]), f["v_ref"].to_real(v_ref))
    err = np.abs(np.array(tau_q) * f["tau"].lsb - tau_f)
    return err, np.array(design.doc["quantization"]["torque_error_bound_Nm"]), tau_q


def inputs_and_state(design):
    fx = design.fixed
    f = fx.formats
    dmax = fx.bounds["derivative_state"]
    wheel = st.tuples(st.integers(-fx.pid["i_limit"], fx.pid["i_limit"]), st.integers(-dmax, dmax),
                      word(f["omega"]), word(f["v_ref"]), st.sampled_from([-1, 0, 1]))
    return st.tuples(st.tuples(*(word(f[n]) for n in STATES)), st.lists(word(f["omega"]), min_size=3, max_size=3),
                     word(f["v_ref"]), st.lists(wheel, min_size=3, max_size=3))


@pytest.fixture(scope="module")
def floor_design():
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["fixed_point"]["rounding"] = "floor"
    raw["pid"]["derivative_on"] = "error"
    return make_design(config.validate(raw, "floor"))


# 1,000 drawn states here (as for the floor design below); the bound's every corner is in
# test_edge_cases..., and 100,000 random states are checked bit for bit in tests/test_bitexact.py
@settings(max_examples=1000, deadline=None)
@given(data=st.data())
def test_random_states_stay_within_the_bound(paper_design, data):
    x, omega, v_ref, wheels = data.draw(inputs_and_state(paper_design))
    err, bound, _ = compare(paper_design, list(x), omega, v_ref, wheels)
    assert np.all(err <= bound + FLOAT_SLACK), (err, bound)


@settings(max_examples=1000, deadline=None)
@given(data=st.data())
def test_floor_rounding_and_derivative_on_error_stay_within_their_bound(floor_design, data):
    x, omega, v_ref, wheels = data.draw(inputs_and_state(floor_design))
    err, bound, _ = compare(floor_design, list(x), omega, v_ref, wheels)
    assert np.all(err <= bound + FLOAT_SLACK), (err, bound)


def test_edge_cases_stay_within_the_bound_and_saturate_both_ends(paper_design):
    """Every input at its minimum, zero or maximum (3^8 combinations), from rest."""
    f = paper_design.fixed.formats
    limit = paper_design.fixed.pid["tau_limit"]
    seen = set()
    ends = {n: (f[n].raw_min, 0, f[n].raw_max) for n in (*STATES, "omega", "v_ref")}
    worst = 0.0
    for combo in itertools.product(*(ends[n] for n in STATES), ends["omega"], ends["omega"], ends["omega"], ends["v_ref"]):
        x, omega, v_ref = list(combo[:4]), list(combo[4:7]), combo[7]
        err, bound, tau = compare(paper_design, x, omega, v_ref, [(0, 0, 0, 0, 0)] * 3)
        assert np.all(err <= bound + FLOAT_SLACK), (combo, err, bound)
        worst = max(worst, float((err / bound).max()))
        seen.update(tau)
    assert limit in seen and -limit in seen  # every output saturates at both ends somewhere
    assert worst > 0.05  # the bound is not absurdly loose


def test_bit_true_outputs_are_integers_and_deterministic(paper_design):
    f = paper_design.fixed.formats
    runs = []
    for _ in range(2):
        s = bittrue.ControllerState()
        runs.append([bittrue.step(paper_design.fixed, s, [f["phi"].to_raw(-0.4), 0, f["psi"].to_raw(-0.43), 0],
                                  [0, 0, 0], f["v_ref"].to_raw(0.5)) for _ in range(50)])
    assert runs[0] == runs[1]
    assert all(isinstance(t, int) for step in runs[0] for t in step)
