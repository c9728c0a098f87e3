"""Number formats, the two integer primitives, and the worst-case range proofs."""
from __future__ import annotations

import itertools
from fractions import Fraction
import math

import pytest
from hypothesis import given, strategies as st

from pipebot.designer import bittrue, config, fixedpoint
from pipebot.designer.design import make_design
from pipebot.common.errors import DesignError
from pipebot.designer.qformat import QFormat, format_for_range, saturate, shift_round


@pytest.mark.parametrize("rng,name", [(0.8, "Q0.15"), (20.0, "Q5.10"), (1.0, "Q1.14"), (15.0, "Q4.11"),
                                      (40.0, "Q6.9"), (0.49, "Q0.15")])
def test_format_for_range_picks_the_most_fraction_bits_that_hold_the_range(rng, name):
    f = format_for_range(rng, 16)
    assert f.name == name and f.max_value >= rng
    assert QFormat(16, f.frac_bits + 1).max_value < rng or f.frac_bits == 15


def test_format_for_range_refuses_what_no_word_holds():
    with pytest.raises(ValueError):
        format_for_range(40000.0, 16)


@given(st.integers(-2**62, 2**62), st.integers(1, 40))
def test_shift_round_nearest_is_round_half_up(x, s):
    exact = Fraction(x, 2**s)
    assert shift_round(x, s, "nearest") == math.floor(exact + Fraction(1, 2))
    assert shift_round(x, s, "floor") == math.floor(exact)


@given(st.integers(-2**40, 2**40), st.integers(0, 2**30))
def test_saturate_clamps_both_ends(x, lim):
    y = saturate(x, lim)
    assert -lim <= y <= lim and (y == x or abs(x) > lim)


def test_every_coefficient_fits_its_word(paper_design):
    fx = paper_design.fixed
    cmax = 2 ** (fx.coeff_bits - 1) - 1
    assert all(abs(g) <= cmax for row in fx.lqr for g in row)
    assert all(abs(v) <= cmax for k, v in fx.pid.items() if k not in ("i_limit",))


def test_worst_case_bounds_fit_the_accumulator_and_state_words(paper_config, paper_design):
    fx = paper_design.fixed
    assert max(fx.bounds.values()) <= fx.formats["acc"].raw_max
    assert max(fx.pid["i_limit"], fx.pid["d_limit"]) <= 2**31 - 1
    # and the choice is the largest such: one more fraction bit would overflow or not fit
    sig = fixedpoint.signal_formats(paper_config)
    assert fixedpoint._build(paper_config, paper_design.lqr.K, paper_design.pid, sig, fx.acc_frac + 1) is None


def _extremes(fmt):
    return [fmt.raw_min, fmt.raw_max]


def test_adversarial_inputs_stay_inside_every_worst_case_bound(paper_design):
    """Inputs that swing between the ends of their words every step pump the filter and the integrator as hard as possible."""
    fx = paper_design.fixed
    f = fx.formats
    trace: dict[str, int] = {}
    for pattern in itertools.product((0, 1), repeat=3):
        s = bittrue.ControllerState()
        for k in range(400):
            flip = k % 2
            x = [_extremes(f[n])[(b + flip) % 2] for n, b in zip(("phi", "phidot", "psi", "psidot"), pattern + (1,))]
            omega = [_extremes(f["omega"])[(pattern[0] + flip) % 2]] * 3
            v_ref = _extremes(f["v_ref"])[(pattern[1] + flip + 1) % 2]
            bittrue.step(fx, s, x, omega, v_ref, trace)
    for name, seen in trace.items():
        assert seen <= fx.bounds[name], name
    # the bounds are not vacuous: the adversary gets within a factor 4 of the output-sum bound
    assert trace["output_sum"] > fx.bounds["output_sum"] / 4


def test_too_narrow_accumulator_is_refused():
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["fixed_point"]["accumulator_bits"] = 32
    with pytest.raises(DesignError, match="accumulator_bits"):
        make_design(config.validate(raw, "test"))


def test_narrower_words_still_give_a_proven_design():
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["fixed_point"].update(signal_bits=12, coeff_bits=24, accumulator_bits=48, rounding="floor")
    d = make_design(config.validate(raw, "test"))
    assert max(d.fixed.bounds.values()) <= 2**47 - 1
    assert d.fixed.formats["phi"].word_bits == 12
