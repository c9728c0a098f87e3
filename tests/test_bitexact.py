"""The compiled core (through the SIL library) against the designer's bit-true model: zero mismatches.

Both control steps, the generic ``pb_ctrl_step_q`` and ``pb_ctrl_step_design_q``
(specialised to the design the library was built from), on 100,000 random
states (inputs anywhere in their words, controller memory anywhere in its
proven range), every combination of input extremes and long random
trajectories; the specialised step's flags equal the generic step's. A
second design (floor rounding, derivative on the error) loaded into the same
library at run time runs on the generic step. Every design of
tests/variants.py gets a SIL library of its own, whose specialised step is
held against that design's bit-true model, and a UBSan build comparing both
steps on every extreme combination in C. Planted changes in the generated
step are caught.
"""
from __future__ import annotations

import ctypes
import itertools
import shutil

import numpy as np
import pytest

import ctools
import variants
from pipebot.designer import bittrue
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.sil_library import Coeffs, SilController, load_library

STATES = ("phi", "phidot", "psi", "psidot")
RANDOM_STATES = 100_000
STEPS = ("generic", "design")
OTHER_VARIANTS = [n for n in variants.VARIANTS if n != "paper"]


@pytest.fixture(scope="module")
def sil_lib(paper_design, tmp_path_factory):
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc", targets=("sil",))
    return load_library(art.sil_library)


@pytest.fixture(scope="module", params=OTHER_VARIANTS)
def variant_lib(request, tmp_path_factory):
    """(design, SIL library built from it) for each design variant."""
    d = variants.design(request.param)
    art = build_firmware(d.doc, tmp_path_factory.mktemp(request.param), "gcc", targets=("sil",))
    return d, load_library(art.sil_library)


class Pair:
    """The step under test, and (for the specialised step) the generic one beside it for the flags."""

    def __init__(self, lib, step: str, coeffs: Coeffs | None = None) -> None:
        self.sil = SilController(lib, coeffs, step=step)
        self.ref = SilController(lib) if step == "design" else None

    def step(self, x, omega, v_ref) -> list[int]:
        tau = self.sil.step(x, omega, v_ref)
        if self.ref is not None:
            assert self.ref.step(x, omega, v_ref) == tau
            assert self.sil.flags == self.ref.flags, "the specialised step's flags differ from pb_ctrl_step_q's"
        return tau

    def set_wheel(self, i, *w) -> None:
        self.sil.set_wheel(i, *w)
        if self.ref is not None:
            self.ref.set_wheel(i, *w)

    def get_wheel(self, i):
        return self.sil.get_wheel(i)


def one_step_both(fx, sil: Pair, x, omega, v_ref, wheels):
    """Load the same memory into both, step once, return (C torques, model torques, C memory, model memory)."""
    state = bittrue.ControllerState([bittrue.WheelState(*w) for w in wheels], primed=True)
    for i, w in enumerate(wheels):
        sil.set_wheel(i, *w)
    tau_c = sil.step(x, omega, v_ref)
    tau_py = bittrue.step(fx, state, list(x), list(omega), v_ref)
    mem_py = [(w.integ, w.deriv, w.omega_prev, w.v_ref_prev, w.sat_prev) for w in state.wheels]
    return tau_c, tau_py, [sil.get_wheel(i) for i in range(3)], mem_py


def random_cases(fx, n, seed):
    rng = np.random.default_rng(seed)
    f = fx.formats
    lo = np.array([f[s].raw_min for s in STATES])
    hi = np.array([f[s].raw_max for s in STATES])
    xs = rng.integers(lo, hi + 1, size=(n, 4))
    ws = rng.integers(f["omega"].raw_min, f["omega"].raw_max + 1, size=(n, 3))
    vs = rng.integers(f["v_ref"].raw_min, f["v_ref"].raw_max + 1, size=n)
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    mem = np.stack([rng.integers(-il, il + 1, size=(n, 3)), rng.integers(-dl, dl + 1, size=(n, 3)),
                    rng.integers(f["omega"].raw_min, f["omega"].raw_max + 1, size=(n, 3)),
                    rng.integers(f["v_ref"].raw_min, f["v_ref"].raw_max + 1, size=(n, 3)),
                    rng.integers(-1, 2, size=(n, 3))], axis=-1)
    for k in range(n):
        yield ([int(v) for v in xs[k]], [int(v) for v in ws[k]], int(vs[k]),
               [tuple(int(v) for v in mem[k, i]) for i in range(3)])


def random_mismatches(fx, sil: Pair, n: int, seed: int) -> list:
    out, count = [], 0
    for x, omega, v_ref, wheels in random_cases(fx, n, seed):
        tau_c, tau_py, mem_c, mem_py = one_step_both(fx, sil, x, omega, v_ref, wheels)
        count += 1
        if tau_c != tau_py or mem_c != mem_py:
            out.append((x, omega, v_ref, wheels, tau_c, tau_py))
    assert count == n
    return out


def extreme_combinations(fx, sil: Pair) -> list[set[int]]:
    """Every input at min, 0, max (omega[2] = omega[0]) from three memories; returns the torques seen per wheel."""
    f = fx.formats
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    ends = {n: (f[n].raw_min, 0, f[n].raw_max) for n in (*STATES, "omega", "v_ref")}
    memories = [(0, 0, 0, 0, 0), (il, dl, f["omega"].raw_max, f["v_ref"].raw_max, 1),
                (-il, -dl, f["omega"].raw_min, f["v_ref"].raw_min, -1)]
    seen: list[set[int]] = [set() for _ in range(3)]
    n = 0
    for combo in itertools.product(*(ends[s] for s in STATES), ends["omega"], ends["omega"], ends["v_ref"]):
        x, omega, v_ref = list(combo[:4]), [combo[4], combo[5], combo[4]], combo[6]
        for mem in memories:
            tau_c, tau_py, mem_c, mem_py = one_step_both(fx, sil, x, omega, v_ref, [mem] * 3)
            assert (tau_c, mem_c) == (tau_py, mem_py), (combo, mem)
            for i in range(3):
                seen[i].add(tau_c[i])
            n += 1
    assert n == 3 ** 7 * 3
    return seen


def trajectories(fx, make_sil, runs: int, steps: int, seed: int) -> None:
    """State carried across `runs` x `steps` random-walk steps, from a fresh (unprimed) controller."""
    rng = np.random.default_rng(seed)
    f = fx.formats
    lo, hi = f["phi"].raw_min, f["phi"].raw_max  # every input shares the signal word
    for run in range(runs):
        sil = make_sil()
        state = bittrue.ControllerState()
        x = np.zeros(4, dtype=np.int64)
        w = np.zeros(3, dtype=np.int64)
        v = 0
        sx, sw, sv = (max(1, s * (hi + 1) // 32768) for s in (800, 300, 500))  # per step, scaled to the word
        for k in range(steps):
            x = np.clip(x + rng.integers(-sx, sx + 1, size=4), lo, hi)
            w = np.clip(w + rng.integers(-sw, sw + 1, size=3), lo, hi)
            v = int(np.clip(v + rng.integers(-sv, sv + 1), lo, hi))
            xi, wi = [int(a) for a in x], [int(a) for a in w]
            assert sil.step(xi, wi, v) == bittrue.step(fx, state, xi, wi, v), (run, k)


@pytest.mark.parametrize("step", STEPS)
def test_100k_random_states_match_bit_for_bit(paper_design, sil_lib, step):
    assert random_mismatches(paper_design.fixed, Pair(sil_lib, step), RANDOM_STATES, seed=20261212) == []


@pytest.mark.parametrize("step", STEPS)
def test_every_extreme_combination_matches_and_saturates_every_output(paper_design, sil_lib, step):
    fx = paper_design.fixed
    seen = extreme_combinations(fx, Pair(sil_lib, step))
    limit = fx.pid["tau_limit"]
    assert all(limit in s and -limit in s for s in seen)


@pytest.mark.parametrize("step", STEPS)
def test_long_trajectories_match_step_by_step(paper_design, sil_lib, step):
    """20 x 2,000 steps of random-walk inputs, from a fresh (unprimed) controller."""
    trajectories(paper_design.fixed, lambda: Pair(sil_lib, step), runs=20, steps=2000, seed=7)


def test_a_second_design_loaded_at_run_time_matches(sil_lib):
    d = variants.design("floor_error")
    fx = d.fixed
    assert fx.rounding == "floor" and not fx.derivative_on_measurement
    sil = Pair(sil_lib, "generic", Coeffs.from_design(fx))
    for x, omega, v_ref, wheels in random_cases(fx, 20_000, seed=5):
        tau_c, tau_py, mem_c, mem_py = one_step_both(fx, sil, x, omega, v_ref, wheels)
        assert (tau_c, mem_c) == (tau_py, mem_py), (x, omega, v_ref, wheels)


def test_the_specialised_step_ignores_the_instance_coefficients(paper_design, sil_lib):
    """Loaded with another design's coefficients, pb_ctrl_step_design_q still computes its own design."""
    other = Coeffs.from_design(variants.design("floor_error").fixed)
    mem = ctypes.create_string_buffer(sil_lib.pb_sil_ctrl_size())
    sil_lib.pb_sil_ctrl_init_coeffs(mem, ctypes.byref(other))
    state = bittrue.ControllerState()
    x, w, tau = (ctypes.c_int16 * 4)(), (ctypes.c_int16 * 3)(), (ctypes.c_int16 * 3)()
    for xi, wi, v in ((([9000, -300, -7000, 200]), [100, -200, 300], 4000), ([-20000, 900, 15000, -800], [5000, 0, -7000], -9000)):
        x[:], w[:] = xi, wi
        sil_lib.pb_sil_ctrl_step_design(mem, x, w, v, tau)
        assert list(tau) == bittrue.step(paper_design.fixed, state, xi, wi, v)


def test_each_designs_specialised_step_matches_its_own_bit_true_model(variant_lib):
    """Rounding, derivative on error, narrow words, zero gains, other widths: each library with its own design."""
    d, lib = variant_lib
    fx = d.fixed
    assert lib.pb_sil_design_hash32() == int(d.hash[:8], 16)
    for step in STEPS:
        assert random_mismatches(fx, Pair(lib, step), 20_000, seed=11) == [], step
    extreme_combinations(fx, Pair(lib, "design"))
    trajectories(fx, lambda: Pair(lib, "design"), runs=4, steps=1000, seed=3)


@pytest.mark.parametrize("name", list(variants.VARIANTS))
def test_both_steps_agree_on_every_extreme_under_ubsan(name, tmp_path):
    """tests/c/step_extremes.c: both steps in C, every extreme input from the ends of the state, no UB."""
    cc = (ctools.available_compilers() or pytest.skip("no C compiler"))[0]
    ctools.require_sanitizers(cc, tmp_path)
    d = variants.design(name)
    gen = build_firmware(d.doc, tmp_path, cc, targets=()).generated
    fw = ctools.REPO / "firmware" / "core"
    ws = d.fixed.formats["phi"].word_bits
    exe = ctools.compile_c([ctools.TESTS_C / "step_extremes.c", fw / "pb_control.c", gen / "pb_ctrl_step_design.c"],
                           tmp_path / "step_extremes", cc=cc, include_dirs=(fw, gen),
                           extra_flags=(*ctools.SANITIZE_FLAGS, "-O1", f"-DPB_TEST_WORD_BITS={ws}"))
    proc = ctools.run(exe, timeout=120.0)
    out = proc.stdout.decode() + proc.stderr.decode()
    assert proc.returncode == 0 and out.startswith("10935 cases, 0 mismatches"), out


# Plausible slips in the generated step (first occurrence of each text, so one wheel at most);
# the random states, the extremes and a trajectory must catch every one.
PLANTED = [
    ("rounding half dropped", "#define OUT_BIAS UINT64_C({offset_and_half})", "#define OUT_BIAS UINT64_C({offset})"),
    ("integration condition", "(w->sat_prev < 0 && inc < 0)", "(w->sat_prev < 0 && inc > 0)"),
    ("a gain dropped", "(int64_t)PB_LQR_G12 * psi + ", ""),
    ("a mirrored column not negated", "lqr1_same - lqr1_opposite", "lqr1_same + lqr1_opposite"),
    ("integrator clamp flag lost", "                sum = -PB_PID_I_LIMIT;\n                flags |= PB_CTRL_FLAG_INTEGRATOR_CLAMPED;\n",
     "                sum = -PB_PID_I_LIMIT;\n"),
    ("no priming", "    if (!S->primed) {", "    if (S->primed == 2u) {"),
    ("previous speed not kept", "        w->omega_prev = (int16_t)om1;", "        w->omega_prev = (int16_t)vr;"),
]


@pytest.mark.parametrize("what, old, new", PLANTED, ids=[p[0] for p in PLANTED])
def test_a_planted_change_in_the_specialised_step_is_caught(paper_design, tmp_path, what, old, new):
    fx = paper_design.fixed
    k, s = paper_design.doc["fixed_point"]["specialised_step"]["out_offset_log2"], fx.out_shift
    old, new = (t.replace("{offset_and_half}", str((1 << k) + (1 << (s - 1)))).replace("{offset}", str(1 << k))
                for t in (old, new))
    build = tmp_path / "build"
    art = build_firmware(paper_design.doc, build, "gcc", targets=())
    src = art.generated / "pb_ctrl_step_design.c"
    text = src.read_text()
    assert old in text, f"planting site not found: {old!r}"
    src.write_text(text.replace(old, new, 1))  # same design hash: build_firmware keeps the planted file
    lib = load_library(build_firmware(paper_design.doc, build, "gcc", targets=("sil",)).sil_library)
    caught = []
    try:
        caught += random_mismatches(fx, Pair(lib, "design"), 2_000, seed=1)
    except AssertionError as exc:  # the flags differ from the generic step's
        caught.append(str(exc))
    for check in (lambda: extreme_combinations(fx, Pair(lib, "design")),
                  lambda: trajectories(fx, lambda: Pair(lib, "design"), runs=1, steps=300, seed=3)):
        try:
            check()
        except AssertionError as exc:
            caught.append(str(exc))
    assert caught, f"{what}: nothing caught it"
    shutil.rmtree(build, ignore_errors=True)


def test_library_reports_the_design_hash(paper_design, sil_lib):
    assert sil_lib.pb_sil_design_hash32() == int(paper_design.hash[:8], 16)
