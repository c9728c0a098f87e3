"""The specialised step's plan (designer/step_plan.py): widths follow proven bounds, and no input breaks one.

The plan is a proof (sums of magnitudes); these tests hold it against an
adversary: the one integer evaluator of the step (designer/bittrue.py),
tracing every intermediate under the plan's names as the generated C
evaluates it (its order, its mirrored column sums, its biased shifts), run
on random states (hypothesis), on every combination of input extremes from
the ends of the state, and on inputs that swing between the ends of their
words every step, must never exceed a recorded bound. The same extremes and
swings go through both C steps (the reference pb_ctrl_step_q and the
generated pb_ctrl_step_design_q, in each design's SIL library), which must
give the evaluator's torques and memory. An understated bound, a false
mirror and a short shift offset are caught. Every design variant of
tests/variants.py.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import shutil

import pytest
from hypothesis import given, settings, strategies as st

import variants
from pipebot.designer import bittrue, fixedpoint
from pipebot.designer.firmware_build import build_firmware
from pipebot.designer.step_bounds import INT32_MAX
from pipebot.designer.step_plan import StepPlan, plan
from pipebot.hil.links.sil_library import SilController, load_library

STATES = ("phi", "phidot", "psi", "psidot")
NAMES = list(variants.VARIANTS)


@pytest.fixture(scope="module", params=NAMES)
def case(request):
    d = variants.design(request.param)
    return d, plan(d.fixed)


class CSteps:
    """The reference C step and the generated step of one design's SIL library, side by side."""

    def __init__(self, lib) -> None:
        self.lib = lib
        self.reset()

    def reset(self) -> None:
        """Both controllers fresh from pb_ctrl_init_q (unprimed, memory zero)."""
        self.steps = [SilController(self.lib), SilController(self.lib, step="design")]

    def load(self, memory) -> None:
        for c in self.steps:
            for i, w in enumerate(memory):
                c.set_wheel(i, *w)

    def step(self, x, omega, v_ref) -> tuple[list[int], list[tuple[int, ...]]]:
        """One step of both; they must agree on torques, memory and flags. Returns (torques, memory)."""
        got = [(c.step(x, omega, v_ref), [c.get_wheel(i) for i in range(3)], c.flags) for c in self.steps]
        assert got[0] == got[1], "the generated step differs from pb_ctrl_step_q (torques, memory or flags)"
        return got[0][0], got[0][1]


@pytest.fixture(scope="module")
def c_steps(case, tmp_path_factory):
    """Both C steps of the case's design (its own SIL library)."""
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("gcc and make are needed to build the SIL library")
    d, _ = case
    art = build_firmware(d.doc, tmp_path_factory.mktemp("sil"), "gcc", targets=("sil",))
    return CSteps(load_library(art.sil_library))


def _state(wheels) -> bittrue.ControllerState:
    return bittrue.ControllerState([bittrue.WheelState(*w) for w in wheels], primed=True)


def _memory(s: bittrue.ControllerState) -> list[tuple[int, ...]]:
    return [(w.integ, w.deriv, w.omega_prev, w.v_ref_prev, w.sat_prev) for w in s.wheels]


def assert_within(pl: StepPlan, trace: dict[str, int]) -> None:
    """Every traced magnitude is at most its bound; a traced name the plan dropped never left zero."""
    over = {n: (v, pl.quantities[n].bound) for n, v in trace.items() if n in pl.quantities and v > pl.quantities[n].bound}
    assert over == {}
    assert {n: v for n, v in trace.items() if n not in pl.quantities and v != 0} == {}


def _word(fmt):
    return st.integers(fmt.raw_min, fmt.raw_max)


def inputs_and_state(fx):
    f = fx.formats
    dl, il = fx.pid["d_limit"], fx.pid["i_limit"]
    wheel = st.tuples(st.integers(-il, il), st.integers(-dl, dl), _word(f["omega"]), _word(f["v_ref"]),
                      st.sampled_from([-1, 0, 1]))
    return st.tuples(st.tuples(*(_word(f[n]) for n in STATES)), st.lists(_word(f["omega"]), min_size=3, max_size=3),
                     _word(f["v_ref"]), st.lists(wheel, min_size=3, max_size=3))


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_random_states_stay_within_every_bound(name, data):
    d = variants.design(name)
    pl = plan(d.fixed)
    x, omega, v_ref, wheels = data.draw(inputs_and_state(d.fixed))
    trace: dict[str, int] = {}
    bittrue.step(d.fixed, _state(wheels), list(x), list(omega), v_ref, trace, pl)
    assert_within(pl, trace)


def _ends(fmt):
    return (fmt.raw_min, 0, fmt.raw_max)


def extreme_cases(fx):
    """Every input at min, 0 or max (omega[2] = omega[0]) from four memories at the ends of the state.

    Yields (x, omega, v_ref, memory of the three wheels).
    """
    f = fx.formats
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    memories = [(0, 0, 0, 0, 0), (il, dl, f["omega"].raw_min, f["v_ref"].raw_min, 1),
                (-il, -dl, f["omega"].raw_max, f["v_ref"].raw_max, -1), (il, -dl, 0, 0, 0)]
    for combo in itertools.product(*(_ends(f[n]) for n in STATES), _ends(f["omega"]), _ends(f["omega"]),
                                   _ends(f["v_ref"])):
        for mem in memories:
            yield list(combo[:4]), [combo[4], combo[5], combo[4]], combo[6], [mem] * 3


def swinging_runs(fx):
    """Eight runs of 300 steps from reset whose inputs swing between the ends of their words every step.

    As tests/test_fixedpoint.py pumps the filter and the integrator. Yields each run's list of (x, omega, v_ref).
    """
    f = fx.formats
    for pattern in itertools.product((0, 1), repeat=3):
        run = []
        for k in range(300):
            flip = k % 2
            ends = [(f[n].raw_min, f[n].raw_max)[(b + flip) % 2] for n, b in zip(STATES, pattern + (1,))]
            omega = [(f["omega"].raw_min, f["omega"].raw_max)[(pattern[0] + flip) % 2]] * 3
            v_ref = (f["v_ref"].raw_min, f["v_ref"].raw_max)[(pattern[1] + flip + 1) % 2]
            run.append((ends, omega, v_ref))
        yield run


def test_every_extreme_combination_from_the_ends_of_the_state_stays_within_every_bound(case):
    d, pl = case
    trace: dict[str, int] = {}
    for x, omega, v_ref, memory in extreme_cases(d.fixed):
        bittrue.step(d.fixed, _state(memory), x, omega, v_ref, trace, pl)
    assert_within(pl, trace)
    # the extremes reach the bounds that are sums of input ends, but for the one LSB by which
    # the positive end of a word is shorter than the negative one (2^(ws-1) - 1 against -2^(ws-1))
    for name in ("w1.L", "P"):
        if name in pl.quantities:
            assert trace[name] >= pl.quantities[name].bound * (1 - 2.0 ** (1 - pl.signal_bits)), name


def test_inputs_swinging_between_the_ends_every_step_stay_inside(case):
    d, pl = case
    trace: dict[str, int] = {}
    for run in swinging_runs(d.fixed):
        s = bittrue.ControllerState()
        for x, omega, v_ref in run:
            bittrue.step(d.fixed, s, x, omega, v_ref, trace, pl)
    assert_within(pl, trace)
    assert trace["w1.total"] > pl.quantities["w1.total"].bound / 4  # the bound is not vacuous


def test_the_extremes_and_the_swings_give_both_c_steps_the_evaluators_bits(case, c_steps):
    """The adversary's inputs through pb_ctrl_step_q and pb_ctrl_step_design_q: the evaluator's torques and memory."""
    d, _ = case
    fx = d.fixed
    n = 0
    for x, omega, v_ref, memory in extreme_cases(fx):
        c_steps.load(memory)
        state = _state(memory)
        expected = bittrue.step(fx, state, x, omega, v_ref)
        assert c_steps.step(x, omega, v_ref) == (expected, _memory(state)), (x, omega, v_ref, memory)
        n += 1
    assert n == 3 ** 7 * 4
    for run in swinging_runs(fx):
        c_steps.reset()
        state = bittrue.ControllerState()
        for k, (x, omega, v_ref) in enumerate(run):
            expected = bittrue.step(fx, state, x, omega, v_ref)
            assert c_steps.step(x, omega, v_ref) == (expected, _memory(state)), k


def test_an_understated_bound_is_caught(paper_design):
    pl = plan(paper_design.fixed)
    low = {**pl.quantities, "w1.L": dataclasses.replace(pl.quantities["w1.L"], bound=pl.quantities["w1.L"].bound // 2)}
    liar = dataclasses.replace(pl, quantities=low)
    f = paper_design.fixed.formats
    trace: dict[str, int] = {}
    x = [f["phi"].raw_max, f["phidot"].raw_max, f["psi"].raw_min, f["psidot"].raw_min]
    bittrue.step(paper_design.fixed, bittrue.ControllerState(), x, [0, 0, 0], 0, trace, liar)
    with pytest.raises(AssertionError):
        assert_within(liar, trace)


def test_a_false_mirror_and_a_short_shift_offset_are_caught(paper_design):
    """The plan's two identities, checked by the trace on every value: L_3 = same - opposite, and the biased shift."""
    fx = paper_design.fixed
    pl = plan(fx)
    f = fx.formats
    x = [f["phi"].raw_max, f["phidot"].raw_max, f["psi"].raw_min, f["psidot"].raw_min]
    bittrue.step(fx, bittrue.ControllerState(), x, [0, 0, 0], 0, {}, pl)  # the true plan passes
    false_mirror = dataclasses.replace(pl, mirrors={2: {"from": 1, "same": [0, 1, 2, 3], "opposite": []}})
    with pytest.raises(AssertionError, match="w2.L"):
        bittrue.step(fx, bittrue.ControllerState(), x, [0, 0, 0], 0, {}, false_mirror)
    short = dataclasses.replace(pl, out_offset_log2=pl.out_shift)
    with pytest.raises(AssertionError, match="offset"):
        bittrue.step(fx, bittrue.ControllerState(), x, [0, 0, 0], 0, {}, short)
    wrong_half = dataclasses.replace(pl, half_out=0)  # floor where the design rounds to nearest
    with pytest.raises(AssertionError, match="biased shift"):
        for v in range(-40, 40):  # some output lands on the half that nearest rounds up
            bittrue.step(fx, bittrue.ControllerState(), [v, 0, 0, 0], [0, 0, 0], 0, {}, wrong_half)


# ---- the proof's structure ------------------------------------------------------

def test_each_width_is_the_narrowest_its_bound_allows(case):
    _, pl = case
    for name, q in pl.quantities.items():
        limit = (1 << 32) - 1 if name.endswith("+bias") else INT32_MAX
        assert q.bits in (32, 64), name
        if q.bits == 32:
            assert q.bound <= limit, name
    chains = {n for n in pl.quantities if n.endswith((".L", "P", "inc", "drive"))}
    for name in chains:
        assert pl.quantities[name].bits == (32 if pl.quantities[name].bound <= INT32_MAX else 64), name


def test_a_sum_is_bounded_by_its_terms_and_its_terms_share_its_width(case):
    d, pl = case
    q = pl.quantities
    for i in range(3):
        terms = [n for n in q if n.startswith(f"w{i}.G")]
        if i in pl.mirrors:  # no products of its own: its base's column sums
            base = pl.mirrors[i]["from"]
            assert terms == [] and q[f"w{i}.L"].bound == q[f"w{base}.L"].bound
            assert q[f"w{i}.L"].bits == q[f"w{base}.L"].bits
            continue
        assert len(terms) == sum(1 for g in d.fixed.lqr[i] if g != 0)
        if terms:
            assert q[f"w{i}.L"].bound == sum(q[n].bound for n in terms)
            assert {q[n].bits for n in terms} == {q[f"w{i}.L"].bits}
        if f"w{i}.L.same" in q:
            assert q[f"w{i}.L"].bound == q[f"w{i}.L.same"].bound + q[f"w{i}.L.opposite"].bound
    for chain, parts in (("P", ("pv*v_ref", "pw*omega")), ("inc", ("iv*v_ref", "iw*omega")),
                         ("drive", ("dv*dv_ref", "dw*domega"))):
        present = [p for p in parts if p in q]
        assert (chain in q) == bool(present)
        if present:
            assert q[chain].bound == sum(q[p].bound for p in present)


def test_zero_gains_are_exactly_the_zero_coefficients_and_have_no_products(case):
    d, pl = case
    fx = d.fixed
    zeros = {f"G[{i}][{j}]" for i in range(3) for j in range(4) if fx.lqr[i][j] == 0}
    zeros |= {k for k in ("pv", "pw", "iv", "iw", "dv", "dw", "a") if fx.pid[k] == 0}
    assert set(pl.zero_gains) == zeros
    for i in range(3):
        for j in range(4):
            assert (f"w{i}.G{i}{j}*{STATES[j]}" in pl.quantities) == (fx.lqr[i][j] != 0 and i not in pl.mirrors)


def test_a_mirror_is_a_wheel_whose_gains_are_anothers_up_to_the_sign_of_each_column(case):
    d, pl = case
    G = d.fixed.lqr
    for k, m in pl.mirrors.items():
        i = m["from"]
        assert m["same"] and m["opposite"] and i < k
        assert all(G[k][j] == G[i][j] for j in m["same"]) and all(G[k][j] == -G[i][j] for j in m["opposite"])
        assert sorted(m["same"] + m["opposite"]) == [j for j in range(4) if G[k][j] != 0]
        assert all(G[k][j] == G[i][j] == 0 for j in range(4) if j not in m["same"] + m["opposite"])


def test_clamps_are_dropped_only_where_the_bound_proves_they_never_act(case):
    d, pl = case
    p = d.fixed.pid
    q = pl.quantities
    assert pl.clamps["derivative"]["acts"] == (q["decay+drive"].bound > p["d_limit"])
    assert pl.clamps["integrator"]["acts"] == ("inc" in q)
    assert pl.clamps["torque"]["acts"] == (max(q[f"w{i}.out"].bound for i in range(3)) > p["tau_limit"])


def test_the_plan_refines_the_designers_worst_case(case):
    """Per intermediate no looser than fixedpoint.worst_case, which chose the formats."""
    d, pl = case
    wc = d.fixed.bounds
    q = pl.quantities
    assert max(q[f"w{i}.L"].bound for i in range(3) if f"w{i}.L" in q) == wc["lqr_sum"]
    assert q["P"].bound == wc["proportional"] if "P" in q else wc["proportional"] == 0
    assert q["decay+drive"].bound <= wc["derivative_sum"]
    assert max(q[f"w{i}.total"].bound for i in range(3)) <= wc["output_sum"]
    if "I+inc" in q:
        assert q["I+inc"].bound == wc["integrator_before_clamp"]


def test_design_json_records_the_plan(case):
    d, pl = case
    recorded = d.doc["fixed_point"]["specialised_step"]
    assert recorded == json.loads(json.dumps(pl.as_dict()))
    assert recorded["evaluation_order"] == list(recorded["intermediates"])
    assert all(set(v) == {"bound", "bits", "why"} for v in recorded["intermediates"].values())


def test_paper_plan_is_what_the_issue_expects(paper_design):
    """The preset: 64-bit LQR and output sums, the rest int32 but the filter product, the D clamp dropped."""
    pl = plan(paper_design.fixed)
    bits = {n: q.bits for n, q in pl.quantities.items()}
    assert {bits[f"w{i}.L"] for i in range(3)} == {64} and {bits[f"w{i}.total"] for i in range(3)} == {64}
    assert bits["P"] == bits["inc"] == bits["drive"] == bits["decay+drive"] == 32
    assert bits["A*D"] == 64 and {bits[f"w{i}.I+D"] for i in range(3)} == {32}
    assert not pl.clamps["derivative"]["acts"] and pl.clamps["integrator"]["acts"]
    assert set(pl.zero_gains) == {"G[0][0]", "G[0][1]", "dv"}
    assert pl.mirrors == {2: {"from": 1, "same": [2, 3], "opposite": [0, 1]}}  # wheel 3 mirrors wheel 2
    assert fixedpoint.STATE_WORD_MAX == INT32_MAX
