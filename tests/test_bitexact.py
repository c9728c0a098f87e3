"""The compiled core (through the SIL library) against the designer's bit-true model: zero mismatches.

100,000 random states (inputs anywhere in their words, controller memory
anywhere in its proven range), every combination of input extremes, long
random trajectories, and a second design (floor rounding, derivative on the
error) loaded into the same library at run time.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from designer import bittrue, config
from designer.design import make_design
from designer.firmware_build import build_firmware
from hil.links.sil_library import Coeffs, SilController, load_library

STATES = ("phi", "phidot", "psi", "psidot")
RANDOM_STATES = 100_000


@pytest.fixture(scope="module")
def sil_lib(paper_design, tmp_path_factory):
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc", targets=("sil",))
    return load_library(art.sil_library)


@pytest.fixture(scope="module")
def floor_design():
    cfg = config.load(preset="paper")
    raw = {s: dict(v) for s, v in cfg.values.items()}
    raw["fixed_point"]["rounding"] = "floor"
    raw["pid"]["derivative_on"] = "error"
    return make_design(config.validate(raw, "floor"))


def one_step_both(fx, sil: SilController, x, omega, v_ref, wheels):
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


def test_100k_random_states_match_bit_for_bit(paper_design, sil_lib):
    fx = paper_design.fixed
    sil = SilController(sil_lib)
    mismatches, count = [], 0
    for x, omega, v_ref, wheels in random_cases(fx, RANDOM_STATES, seed=20261212):
        tau_c, tau_py, mem_c, mem_py = one_step_both(fx, sil, x, omega, v_ref, wheels)
        count += 1
        if tau_c != tau_py or mem_c != mem_py:
            mismatches.append((x, omega, v_ref, wheels, tau_c, tau_py))
    assert count == RANDOM_STATES
    assert mismatches == []


def test_every_extreme_combination_matches_and_saturates_every_output(paper_design, sil_lib):
    fx = paper_design.fixed
    f = fx.formats
    sil = SilController(sil_lib)
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    ends = {n: (f[n].raw_min, 0, f[n].raw_max) for n in (*STATES, "omega", "v_ref")}
    memories = [(0, 0, 0, 0, 0), (il, dl, f["omega"].raw_max, f["v_ref"].raw_max, 1),
                (-il, -dl, f["omega"].raw_min, f["v_ref"].raw_min, -1)]
    seen = [set() for _ in range(3)]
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
    limit = fx.pid["tau_limit"]
    assert all(limit in s and -limit in s for s in seen)


def test_long_trajectories_match_step_by_step(paper_design, sil_lib):
    """State carried across 20 x 2,000 steps of random-walk inputs, from a fresh (unprimed) controller."""
    fx = paper_design.fixed
    rng = np.random.default_rng(7)
    for run in range(20):
        sil = SilController(sil_lib)
        state = bittrue.ControllerState()
        x = np.zeros(4, dtype=np.int64)
        w = np.zeros(3, dtype=np.int64)
        v = 0
        for k in range(2000):
            x = np.clip(x + rng.integers(-800, 801, size=4), -32768, 32767)
            w = np.clip(w + rng.integers(-300, 301, size=3), -32768, 32767)
            v = int(np.clip(v + rng.integers(-500, 501), -32768, 32767))
            xi, wi = [int(a) for a in x], [int(a) for a in w]
            assert sil.step(xi, wi, v) == bittrue.step(fx, state, xi, wi, v), (run, k)


def test_a_second_design_loaded_at_run_time_matches(floor_design, sil_lib):
    fx = floor_design.fixed
    assert fx.rounding == "floor" and not fx.derivative_on_measurement
    sil = SilController(sil_lib, Coeffs.from_design(fx))
    for x, omega, v_ref, wheels in random_cases(fx, 20_000, seed=5):
        tau_c, tau_py, mem_c, mem_py = one_step_both(fx, sil, x, omega, v_ref, wheels)
        assert (tau_c, mem_c) == (tau_py, mem_py), (x, omega, v_ref, wheels)


def test_library_reports_the_design_hash(paper_design, sil_lib):
    assert sil_lib.pb_sil_design_hash32() == int(paper_design.hash[:8], 16)
