"""Both control steps bit-exact on the emulated Cortex-M3 and M4 (issue #8).

The self-test image (firmware/ports/cortex-m-selftest, ``make
cortex-mN-selftest``) runs the generic ``pb_ctrl_step_q`` and the step
specialised to the design, ``pb_ctrl_step_design_q``, side by side on
inputs it generates itself from a seed the test sends: the same three sets
as tests/test_bitexact.py runs on x86 (100,000 random states with memory
anywhere in its proven range, every combination of input extremes with
three memories, random-walk trajectories carrying the memory from a reset).
On the target it counts the steps where the two differ (torques, memory,
flags) and reports a CRC-32 of each step's torques and memory words. Here
the same inputs are generated in Python, stepped through designer/bittrue.py
and digested the same way: the target's two CRCs must both equal the
model's, and the on-target mismatches must be zero.

QEMU (``-M mps2-an385`` / ``mps2-an386``, ``-icount shift=7``) has UART0 on
its stdin/stdout pipes (``-serial stdio``, benchmarks/cmsis_dsp/qemu_console.py);
every read has a deadline and QEMU is always stopped. Skipped, saying why, without arm-none-eabi-gcc,
qemu-system-arm or make.
"""
from __future__ import annotations

import itertools
import os
import shutil
import struct
import subprocess
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

import ctools
from pipebot.designer import bittrue
from pipebot.designer.codegen import generate
from pipebot.hil.links.pil.frames import ticks_to_instructions

FIRMWARE = ctools.REPO / "firmware"
CORES = ("cortex-m3", "cortex-m4")
RANDOM_SEED = 20261212
RANDOM_STATES = 100_000
TRAJ_SEED = 7
TRAJ_RUNS, TRAJ_STEPS = 20, 2000
WORD = (-32768, 32767)
MAKE_TIMEOUT_S = 120.0
BOOT_TIMEOUT_S = 10.0
RUN_TIMEOUT_S = 60.0
"""Longest wait for one command's answer (100,000 random states take ~2 s)."""
MASK32 = 0xFFFFFFFF


def _need(tool: str, hint: str) -> None:
    if shutil.which(tool) is None:
        pytest.skip(f"{tool} is not installed ({hint})")


# ---- the inputs, as the target generates them (pb_cmst_cases.h) --------------

class Xorshift32:
    """Marsaglia's xorshift32 (13, 17, 5) and the draw of pb_cmst_rng.h."""

    def __init__(self, seed: int) -> None:
        assert seed != 0
        self.s = seed & MASK32

    def next(self) -> int:
        x = self.s
        x ^= (x << 13) & MASK32
        x ^= x >> 17
        x ^= (x << 5) & MASK32
        self.s = x
        return x

    def draw(self, lo: int, hi: int) -> int:
        return lo + self.next() % (hi - lo + 1)


Memory = tuple[int, int, int, int, int]  # integ, deriv, omega_prev, v_ref_prev, sat_prev


def random_states(fx, seed: int, n: int) -> Iterator[tuple[list[int], list[int], int, list[Memory]]]:
    """pb_cmst_random: inputs, then each wheel's memory, per step."""
    r = Xorshift32(seed)
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    for _ in range(n):
        x = [r.draw(*WORD) for _ in range(4)]
        omega = [r.draw(*WORD) for _ in range(3)]
        v_ref = r.draw(*WORD)
        mem = [(r.draw(-il, il), r.draw(-dl, dl), r.draw(*WORD), r.draw(*WORD), r.draw(-1, 1)) for _ in range(3)]
        yield x, omega, v_ref, mem


def extremes(fx) -> Iterator[tuple[list[int], list[int], int, list[Memory]]]:
    """pb_cmst_extremes: tests/test_bitexact.py's combinations, in the same order."""
    il, dl = fx.pid["i_limit"], fx.pid["d_limit"]
    ends = (WORD[0], 0, WORD[1])
    memories = [(0, 0, 0, 0, 0), (il, dl, WORD[1], WORD[1], 1), (-il, -dl, WORD[0], WORD[0], -1)]
    for c in itertools.product(ends, repeat=7):
        for m in memories:
            yield list(c[:4]), [c[4], c[5], c[4]], c[6], [m] * 3


def trajectories(seed: int, runs: int, steps: int) -> Iterator[tuple[int, list[int], list[int], int]]:
    """pb_cmst_trajectories: (step within the run, x, omega, v_ref); step 0 starts from a reset."""
    r = Xorshift32(seed)

    def walk(v: int, step: int) -> int:
        return max(WORD[0], min(WORD[1], v + r.draw(-step, step)))

    for _ in range(runs):
        x, omega, v = [0] * 4, [0] * 3, 0
        for k in range(steps):
            x = [walk(a, 800) for a in x]
            omega = [walk(a, 300) for a in omega]
            v = walk(v, 500)
            yield k, x, omega, v


def _record(taus: list[int], state: bittrue.ControllerState) -> bytes:
    """pb_cmst_pair.h's record: per wheel tau, integ, deriv, omega_prev, v_ref_prev, sat_prev, LE."""
    return b"".join(struct.pack("<hiihhb", t, w.integ, w.deriv, w.omega_prev, w.v_ref_prev, w.sat_prev)
                    for t, w in zip(taus, state.wheels))


@dataclass(frozen=True)
class Expected:
    steps: int
    crc: int


def model_loaded(fx, cases) -> Expected:
    """The bit-true model on cases that each load a memory (primed) and step once."""
    crc, n = 0, 0
    for x, omega, v_ref, mem in cases:
        state = bittrue.ControllerState([bittrue.WheelState(*m) for m in mem], primed=True)
        taus = bittrue.step(fx, state, x, omega, v_ref)
        crc = zlib.crc32(_record(taus, state), crc)
        n += 1
    return Expected(n, crc)


def model_trajectories(fx, seed: int, runs: int, steps: int) -> Expected:
    crc, n, state = 0, 0, bittrue.ControllerState()
    for k, x, omega, v_ref in trajectories(seed, runs, steps):
        if k == 0:
            state = bittrue.ControllerState()  # pb_ctrl_reset_q: unprimed, memory zero
        taus = bittrue.step(fx, state, x, omega, v_ref)
        crc = zlib.crc32(_record(taus, state), crc)
        n += 1
    return Expected(n, crc)


# ---- the image in QEMU, UART0 on pipes ----------------------------------------

def _console_module():
    return ctools.benchmark_module("cmsis_dsp/qemu_console.py", "pipebot_qemu_console")


class SelfTest:
    """The self-test image in QEMU (UART0 on pipes); :meth:`ask` returns an answer's fields."""

    def __init__(self, elf: Path, core: str) -> None:
        self.console = _console_module().QemuConsole(elf, core, BOOT_TIMEOUT_S)

    def __enter__(self) -> "SelfTest":
        self.console.__enter__()
        self.ready = self.console.ready
        return self

    def __exit__(self, *exc: object) -> None:
        self.console.close()

    def ask_line(self, command: str, timeout: float = RUN_TIMEOUT_S) -> str:
        return self.console.ask(command, timeout)

    def ask(self, command: str, timeout: float = RUN_TIMEOUT_S) -> dict[str, str]:
        line = self.ask_line(command, timeout)
        assert line.startswith(command[0] + " "), line
        return dict(f.split("=", 1) for f in line.split()[1:])


def _ticks(field: str) -> tuple[int, int, int]:
    lo, total, hi = (int(v) for v in field.split("/"))
    return lo, total, hi


# ---- fixtures --------------------------------------------------------------------

def _make(build: Path, gen: Path, *targets: str) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}
    cmd = ["make", "-s", "-C", str(FIRMWARE), f"BUILD={build}", f"GEN={gen}", *targets]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=MAKE_TIMEOUT_S, env=env)
    assert res.returncode == 0, f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}"


@pytest.fixture(scope="module")
def images(paper_design, tmp_path_factory) -> dict[str, Path]:
    """core -> the self-test ELF, built from the paper design's generated files."""
    _need("arm-none-eabi-gcc", "apt-get install --no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi")
    _need("qemu-system-arm", "apt-get install --no-install-recommends qemu-system-arm")
    _need("make", "apt-get install make")
    build = tmp_path_factory.mktemp("selftest")
    generate(paper_design.doc, build / "generated")
    _make(build, build / "generated", *(f"{c}-selftest" for c in CORES))
    return {c: build / f"selftest-{c}" / f"pipebot-selftest-{c}.elf" for c in CORES}


@pytest.fixture(scope="module")
def expected(paper_design) -> dict[str, Expected]:
    """The bit-true model's CRC of each set (the same for both cores)."""
    fx = paper_design.fixed
    for name in ("phi", "phidot", "psi", "psidot", "omega", "v_ref"):
        f = fx.formats[name]
        assert (f.raw_min, f.raw_max) == WORD, f"{name}: the self-test draws full int16 words"
    return {"R": model_loaded(fx, random_states(fx, RANDOM_SEED, RANDOM_STATES)),
            "E": model_loaded(fx, extremes(fx)),
            "T": model_trajectories(fx, TRAJ_SEED, TRAJ_RUNS, TRAJ_STEPS)}


COMMANDS = {"R": f"R {RANDOM_SEED} {RANDOM_STATES}", "E": "E", "T": f"T {TRAJ_SEED} {TRAJ_RUNS} {TRAJ_STEPS}"}
NAMES = {"R": "100,000 random states", "E": "every extreme combination", "T": "20 x 2,000-step trajectories"}


def _report(capsys, line: str) -> None:
    with capsys.disabled():
        print(f"\n{line}")


# ---- tests -------------------------------------------------------------------------

@pytest.mark.parametrize("core", CORES)
def test_both_steps_match_the_bit_true_model_on_the_target(images, expected, paper_design, core, capsys):
    lines = []
    with SelfTest(images[core], core) as st:
        assert st.ready == f"PBST READY core={core[-1]} design={paper_design.hash[:8]}", st.ready
        for kind, command in COMMANDS.items():
            t0 = time.monotonic()
            got = st.ask(command)
            seconds = time.monotonic() - t0
            exp = expected[kind]
            assert int(got["steps"]) == exp.steps, (kind, got)
            assert (got["mismatches"], got["first"]) == ("0", "-"), (kind, got)
            assert int(got["crc_generic"], 16) == exp.crc, (kind, "generic step != bit-true model", got)
            assert int(got["crc_design"], 16) == exp.crc, (kind, "design step != bit-true model", got)
            assert 0 < int(got["stack"]) < 1024, got
            cost = []
            for v in ("generic", "design"):
                lo, total, hi = _ticks(got[f"ticks_{v}"])
                cost.append(f"{v} {ticks_to_instructions(lo)}/{ticks_to_instructions(round(total / exp.steps))}/"
                            f"{ticks_to_instructions(hi)}")
            lines.append(f"  {NAMES[kind]}: {exp.steps} steps, 0 mismatches, CRC-32 {exp.crc:08x} = model, "
                         f"{seconds:.2f} s; instructions min/mean/max (call included): {', '.join(cost)}")
    _report(capsys, f"{core} self-test:\n" + "\n".join(lines))


def test_a_design_step_that_differs_once_is_caught_at_its_step(paper_design, tmp_path):
    """A deliberately wrong design step (tau[0] off by one when x[0] is the word's maximum) must be caught."""
    _need("arm-none-eabi-gcc", "apt-get install --no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi")
    _need("qemu-system-arm", "apt-get install --no-install-recommends qemu-system-arm")
    gen = tmp_path / "generated"
    generate(paper_design.doc, gen)
    (gen / "pb_ctrl_step_design.c").write_text(
        '#include "pb_control.h"\n'
        "void pb_ctrl_step_design_q(pb_ctrl_q_t *S, const int16_t x[PB_STATES], const int16_t omega[PB_WHEELS],\n"
        "                           int16_t v_ref, int16_t tau[PB_WHEELS])\n"
        "{\n"
        "    pb_ctrl_step_q(S, x, omega, v_ref, tau);\n"
        "    if (x[0] == 32767) {\n"
        "        tau[0] = (int16_t)(tau[0] ^ 1);\n"
        "    }\n"
        "}\n")
    _make(tmp_path, gen, "cortex-m3-selftest")
    fx = paper_design.fixed
    first = next(i for i, (x, *_rest) in enumerate(extremes(fx)) if x[0] == 32767)
    model = model_loaded(fx, extremes(fx))
    with SelfTest(tmp_path / "selftest-cortex-m3" / "pipebot-selftest-cortex-m3.elf", "cortex-m3") as st:
        got = st.ask("E")
    assert int(got["first"]) == first and int(got["mismatches"]) == 3 ** 7 * 3 // 3, got
    assert int(got["crc_generic"], 16) == model.crc and int(got["crc_design"], 16) != model.crc, got


def test_the_digest_sees_a_one_lsb_change(paper_design):
    """The CRC of the model's records changes when one torque of one step changes by one LSB."""
    fx = paper_design.fixed
    cases = list(random_states(fx, 3, 50))
    base = model_loaded(fx, cases)
    x, omega, v_ref, mem = cases[17]
    state = bittrue.ControllerState([bittrue.WheelState(*m) for m in mem], primed=True)
    taus = bittrue.step(fx, state, x, omega, v_ref)
    crc = 0
    for i, case in enumerate(cases):
        s = bittrue.ControllerState([bittrue.WheelState(*m) for m in case[3]], primed=True)
        t = bittrue.step(fx, s, *case[:3])
        if i == 17:
            assert t == taus
            t = [t[0] + 1, *t[1:]]
        crc = zlib.crc32(_record(t, s), crc)
    assert crc != base.crc


@pytest.mark.parametrize("line", ["R 0 10", "R 5", "Q", "E 1", "T 1 2"])
def test_a_bad_command_is_one_error_line_and_the_image_goes_on(images, line):
    with SelfTest(images["cortex-m3"], "cortex-m3") as st:
        assert st.ask_line(line, 5.0).startswith("ERR "), line
        got = st.ask("R 1 10", 5.0)
        assert got["steps"] == "10" and got["mismatches"] == "0"


def test_the_generator_is_xorshift32():
    """Marsaglia's xorshift32 (13, 17, 5) from seed 1: the first values, worked out by hand from the definition."""
    r = Xorshift32(1)
    # 1 -> 1 ^ 1<<13 = 8193 -> 8193 ^ 8193>>17 = 8193 -> 8193 ^ 8193<<5 = 270369
    assert r.next() == 270369
    # the next two, from the same definition in numpy uint32 arithmetic (wrapping shifts)
    assert [r.next(), r.next()] == [67634689, 2647435461]
