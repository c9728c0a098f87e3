"""The CMSIS-DSP comparison (benchmarks/bench_cmsis_compare.py): its C builds and its steps run.

The comparison image is built for the Cortex-M3 with the product's flags and
run in QEMU on a short input sequence (a random walk, then stalled wheels
long enough for the CMSIS-style integral to wrap): pipebot's two steps in it
must give the bit-true model's torques, the CMSIS-style step those of its
own bit-true model (benchmarks/cmsis_dsp/cmsis_like.py), every call must
come back with an instruction count. The scales, the recording reader and
the torque breakdown are checked on their own. Skipped, saying why, without
arm-none-eabi-gcc, qemu-system-arm or make (the model tests need neither).
"""
from __future__ import annotations

import copy
import random
import re
import shutil
import warnings

import pytest

import ctools
from pipebot.designer import bittrue


def _bench():
    return ctools.benchmark_module("bench_cmsis_compare.py", "pipebot_bench_cmsis_compare")


def _need_tools() -> None:
    for tool, hint in (("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi"),
                       ("qemu-system-arm", "qemu-system-arm"), ("make", "make")):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (apt-get install --no-install-recommends {hint})")


def walk_inputs(n: int, seed: int) -> tuple[list, list, list]:
    """A random walk of the raw inputs (the robot's kind of signal, now and then a jump)."""
    rng = random.Random(seed)
    x, w, v = [0] * 4, [0] * 3, 8192
    xs, ws, vs = [], [], []
    for _ in range(n):
        jump = rng.random() < 0.05
        x = [max(-32768, min(32767, a + rng.randint(-3000, 3000) * (8 if jump else 1))) for a in x]
        w = [max(-32768, min(32767, a + rng.randint(-400, 400) * (8 if jump else 1))) for a in w]
        v = max(-24576, min(24576, v + (rng.randint(-4000, 4000) if jump else 0)))
        xs.append(x)
        ws.append(w)
        vs.append(v)
    return xs, ws, vs


@pytest.fixture(scope="module")
def image(paper_design, tmp_path_factory):
    _need_tools()
    return _bench().cl_image.build(paper_design.doc, tmp_path_factory.mktemp("cmsis"), "cortex-m3")


@pytest.fixture(scope="module")
def runs(image, paper_design):
    """(inputs, trace) of the walk from zero, the walk primed, and a stall, on the M3."""
    b = _bench()
    walk = walk_inputs(300, seed=11)
    stall = b.cl_inputs.stall_inputs(paper_design.doc, 600, 0)

    def walks():
        with b.qemu_console.QemuConsole(image.elf, "cortex-m3") as q:
            assert q.ready == f"CLB READY core=3 design={paper_design.hash[:8]}", q.ready
            overhead = int(q.ask("N", 5.0).split()[1])
            out = {"zero": (walk, b.cl_run.run_inputs(q, *walk, prime=False)),
                   "primed": (walk, b.cl_run.run_inputs(q, *walk, prime=True)),
                   "stall": (stall, b.cl_run.run_inputs(q, *stall, prime=True))}
            dropped = int(q.ask("D", 5.0).split()[1])
        return out, overhead, dropped

    try:
        return walks()
    except b.qemu_console.ConsoleError as exc:
        # Before the host kept its chunks within the image's RX ring (qemu_console.RX_WINDOW_BYTES), 64-step
        # chunks (1,028 bytes into a 256-byte ring) went silent in four CI runs, never alone. The message now
        # says whether the ring dropped bytes; one retry, said as a warning, not hidden.
        warnings.warn(f"QEMU console went silent, retried once with a new QEMU: {exc}", stacklevel=1)
        return walks()


@pytest.mark.alone
def test_no_received_byte_found_the_images_ring_full(runs):
    assert runs[2] == 0


def test_the_hosts_window_fits_the_images_rx_ring():
    header = (ctools.REPO / "firmware" / "ports" / "cortex-m" / "pb_cm_uart.h").read_text()
    ring = int(re.search(r"#define PB_CM_UART_RX_RING (\d+)u", header).group(1))
    qc = _bench().qemu_console
    assert qc.RX_RING_BYTES == ring
    assert qc.RX_WINDOW_BYTES < ring
    steps = qc.max_steps_in_flight(len(b"B 99\n"), _bench().cl_run.STEP_BYTES)
    assert len(b"B 99\n") + steps * 16 <= qc.RX_WINDOW_BYTES < len(b"B 99\n") + (steps + 1) * 16


@pytest.mark.parametrize("name", ["zero", "primed", "stall"])
@pytest.mark.alone
def test_pipebot_steps_in_the_image_are_bit_true(runs, paper_design, name):
    (x, w, v), tr = runs[0][name]
    state = bittrue.ControllerState()
    expected = [bittrue.step(paper_design.fixed, state, *step) for step in zip(x, w, v)]
    assert tr.tau["generic"] == expected
    assert tr.tau["design"] == expected


@pytest.mark.parametrize("name", ["zero", "primed", "stall"])
@pytest.mark.alone
def test_the_cmsis_style_step_is_its_model_bit_for_bit(runs, paper_design, name):
    b = _bench()
    (x, w, v), tr = runs[0][name]
    model = b.cmsis_like.CmsisLikeController(b.cmsis_like.scales(paper_design.doc))
    for k, step in enumerate(zip(x, w, v)):
        if k == 0 and name != "zero":
            model.prime(step[1], step[2])
        assert model.step(*step)[0] == tr.tau["cmsis"][k], (name, k)


@pytest.mark.alone
def test_the_stall_wraps_the_cmsis_style_integral_and_not_pipebots(runs, paper_design):
    _, tr = runs[0]["stall"]
    limit = paper_design.fixed.pid["tau_limit"]
    assert tr.tau["generic"][-1] == [limit] * 3  # saturated, integrator clamped
    first_negative = next(k for k, t in enumerate(tr.tau["cmsis"]) if min(t) < 0)
    assert tr.tau["cmsis"][first_negative - 1] == [limit] * 3  # from +limit straight to negative: a wrap
    assert 300 < first_negative < 600


@pytest.mark.alone
def test_every_call_has_an_instruction_count(runs):
    b = _bench()
    out, overhead, _ = runs
    assert 0 < b.cl_run.instructions([overhead])[0] < 20
    for _, tr in out.values():
        for v in b.cl_run.VARIANTS:
            counts = b.cl_run.instructions(tr.ticks[v])
            assert len(counts) == len(tr.tau[v]) and all(100 < n < 2000 for n in counts), (v, min(counts))


def test_flash_and_stack_of_each_step_are_read(image):
    for v in _bench().cl_run.VARIANTS:
        assert image.flash[v] > 0 and image.stack[v] >= 0, (v, image.flash, image.stack)
    assert image.flash["cmsis"] > 100  # the step and the matrix-vector function


# ---- without the toolchain -------------------------------------------------------

def test_the_matrix_is_pipebots_quantized_gains_exactly(paper_design):
    cl = _bench().cmsis_like
    s = cl.scales(paper_design.doc)
    g = paper_design.doc["fixed_point"]["lqr_coefficients"]
    assert s.m_exact and s.m == [[v << (46 - s.f_a - s.su) for v in row] for row in g]
    assert (s.a[0], s.a[1], s.a[2]) == (s.kp + s.ki + s.kd, -(2 * s.kd + s.kp), s.kd)
    # no input words can make a row of M x leave q31, and the error cannot wrap
    assert max(sum(abs(m) for m in row) for row in s.m) < 1 << 31
    model = cl.CmsisLikeController(s)
    for v_ref in (-32768, 32767):
        for omega in (-32768, 32767):
            assert abs(model.error(omega, v_ref)) < 1 << 31
    assert "#define CL_OUT_SHIFT 12u" in cl.render_header(paper_design.doc)


def test_a_design_the_q31_scales_cannot_hold_is_one_clear_error(paper_design):
    cl = _bench().cmsis_like
    doc = copy.deepcopy(paper_design.doc)
    doc["inputs"]["config"]["pid"]["kd"] = 1.0  # K_d / T_s = 1000 N*m/(m/s): far beyond q31 at these scales
    with pytest.raises(ValueError, match="does not fit q31"):
        cl.scales(doc)


def test_the_wrap_is_cmsis_cast_and_the_truncation_floor():
    cl = _bench().cmsis_like
    assert cl.wrap32((1 << 31) + 5) == -(1 << 31) + 5 and cl.wrap32(-(1 << 31) - 1) == (1 << 31) - 1
    assert cl.clip31(1 << 40) == (1 << 31) - 1 and cl.clip31(-(1 << 40)) == -(1 << 31)
    assert (-3) >> 1 == -2  # the model's shifts floor, as GCC's arithmetic shift does


def test_the_breakdown_adds_up_and_names_the_derivative_kick(paper_design):
    """From zero, the first step's difference is the CMSIS-style derivative kick on the set-point step."""
    b = _bench()
    walk = walk_inputs(50, seed=3)
    model = b.cmsis_like.CmsisLikeController(b.cmsis_like.scales(paper_design.doc))
    c_tau = [model.step(*step)[0] for step in zip(*walk)]
    d = b.cl_compare.compare(paper_design.doc, paper_design.fixed, walk, c_tau, prime=False)
    assert d.steps == 50 and d.max_lsb > 0
    assert d.at_step == 0 and max(d.sources_at_max, key=lambda k: abs(d.sources_at_max[k])) == "D"


def test_the_recording_reader_gives_the_steps_the_firmware_ran(paper_design, tmp_path):
    """paper-3 over sil, read back from can.log: 2,000 steps whose torques the bit-true model reproduces."""
    from pipebot.designer.codegen import generate

    b = _bench()
    generate(paper_design.doc, tmp_path / "generated")
    run = b.cl_inputs.record_paper3(paper_design.doc, tmp_path, tmp_path / "run")
    rec = b.cl_inputs.read_recording(run, tmp_path / "generated" / "pipebot.dbc")
    assert len(rec.x) == len(rec.tau) == 2000
    state = bittrue.ControllerState()
    assert [bittrue.step(paper_design.fixed, state, *s) for s in zip(rec.x, rec.omega, rec.v_ref)] == rec.tau
