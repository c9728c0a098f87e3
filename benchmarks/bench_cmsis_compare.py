"""What CMSIS-DSP's arm_mat_vec_mult_q31 + arm_pid_q31 would cost for pipebot's step, and what they would compute.

    python benchmarks/bench_cmsis_compare.py [--build DIR] [--run DIR] [--cores cortex-m3,cortex-m4] [--json]

Measured, not quoted:

1. builds the comparison image (benchmarks/cmsis_dsp/cl_bench_main.c) for
   each core with the product's compiler and flags (``make -s
   cortex-mN-flags`` / ``cortex-m-ldflags`` in firmware/): the CMSIS-style
   step (benchmarks/cmsis_dsp/cl_ctrl.h: one q31 matrix-vector product for
   u = -K x_s, three q31 PIDs on the wheel velocity errors, summed and
   saturated; the CMSIS functions re-implemented from their documented
   algorithms), pipebot's generic ``pb_ctrl_step_q`` and its step
   specialised to the design ``pb_ctrl_step_design_q``, side by side;
2. records paper-3 over sil (``pipebot hil --scenario paper-3 --transport
   sil -o RUN``; or ``--run`` names a run folder) and reads the raw inputs
   and pipebot's torques back from its ``can.log``;
3. runs the image in QEMU (``-icount shift=7``) on those inputs: every step
   of every variant is timed with SysTick as the PIL link times the product
   (instructions = round(ticks * 40 / 128)), and its torques returned;
4. checks that pipebot's two steps give exactly the recorded torques and
   that the CMSIS-style torques are those of its bit-true model
   (benchmarks/cmsis_dsp/cmsis_like.py), then measures how far the
   CMSIS-style torques are from pipebot's and splits each difference into
   its sources (stabilizer product, P, I, D, truncation drift, rounding);
5. runs two stress inputs: a stalled wheel (error held, the integral winds
   up and wraps) and a stall released (wind-up).

Prints the tables (``--json``: the figures). Exit 2 with one line when a
tool is missing or a step fails.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import statistics
import struct
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
HERE = REPO / "benchmarks" / "cmsis_dsp"
FIRMWARE = REPO / "firmware"
ARM_CC = "arm-none-eabi-gcc"
NM = "arm-none-eabi-nm"
CORES = ("cortex-m3", "cortex-m4")
TOOL_TIMEOUT_S = 120.0
RUN_TIMEOUT_S = 300.0
STEP_TIMEOUT_S = 10.0
STEP_BYTES = 16          # a step of `B`: 8 int16 (cl_bench_main.c)
SOURCES = [HERE / "cl_bench_main.c", HERE / "cl_ctrl.c", HERE / "cl_mat_vec_mult_q31.c",
           FIRMWARE / "core" / "pb_control.c", FIRMWARE / "ports" / "cortex-m-selftest" / "pb_cmst_console.c",
           *(FIRMWARE / "ports" / "cortex-m" / f for f in ("pb_cm_startup.c", "pb_cm_uart.c", "pb_cm_time.c"))]
VARIANTS = ("cmsis", "generic", "design")
LABELS = {"cmsis": "CMSIS-style (mat-vec + 3 PIDs)", "generic": "pipebot generic pb_ctrl_step_q",
          "design": "pipebot specialised pb_ctrl_step_design_q"}
FUNCTIONS = {"cmsis": ("cl_ctrl_step_q31", "cl_mat_vec_mult_q31"), "generic": ("pb_ctrl_step_q",),
             "design": ("pb_ctrl_step_design_q",)}
STALL_V_REF_MPS = 1.5
STALL_STEPS = 1200
WINDUP_STALL, WINDUP_RELEASE = 200, 300
AFTER_STEP = 100


class BenchError(Exception):
    """A tool is missing or a stage failed: one line for the user."""


def _load(name: str, path: Path):
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


from pipebot.common.errors import UserError  # noqa: E402 - after the sys.path line above

cmsis_like = _load("pipebot_cmsis_like", HERE / "cmsis_like.py")
qemu_console = _load("pipebot_qemu_console", HERE / "qemu_console.py")


def _run(cmd: list[str], what: str, timeout: float = TOOL_TIMEOUT_S, ok: tuple[int, ...] = (0,), **kw) -> str:
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired:
        raise BenchError(f"{what} took longer than {timeout:g} s") from None
    if res.returncode not in ok:
        tail = " | ".join((res.stderr or res.stdout).strip().splitlines()[-4:])
        raise BenchError(f"{what} failed: {tail}")
    return res.stdout


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}


# ---- build ---------------------------------------------------------------------

@dataclass
class Image:
    core: str
    elf: Path
    flash: dict[str, int]  # variant -> bytes of its functions
    stack: dict[str, int]  # variant -> bytes of stack (static, -fstack-usage; nested calls added)


def _symbol_sizes(elf: Path) -> dict[str, int]:
    out = {}
    for line in _run([NM, "-S", str(elf)], "arm-none-eabi-nm").splitlines():
        parts = line.split()
        if len(parts) == 4:
            out[parts[3]] = int(parts[1], 16)
    return out


def _stack_usage(objdir: Path) -> dict[str, int]:
    """Function -> bytes, from gcc's -fstack-usage files (``file:line:col:name  bytes  static``)."""
    out = {}
    for su in objdir.glob("*.su"):
        for line in su.read_text().splitlines():
            loc, nbytes, _kind = line.rsplit(None, 2)
            out[loc.rsplit(":", 1)[-1]] = int(nbytes)
    return out


def _cmsis_dsp_sources(root: Path) -> list[Path]:
    """The CMSIS-DSP files the cross-check compiles, from a checkout (refused if one is missing)."""
    files = [root / "Source" / "MatrixFunctions" / "arm_mat_vec_mult_q31.c",
             root / "Source" / "ControllerFunctions" / "arm_pid_init_q31.c",
             root / "Include" / "dsp" / "controller_functions.h"]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise BenchError(f"--cmsis-dsp {root}: not a CMSIS-DSP checkout (no {missing[0]})")
    return files[:2]


def build(doc: dict[str, Any], build_dir: Path, core: str, cmsis_dsp: Path | None = None) -> Image:
    """The comparison image for ``core`` in ``build_dir/cmsis_dsp/CORE/``, from design document ``doc``.

    With ``cmsis_dsp`` (a CMSIS-DSP checkout) the CMSIS-style step is built on
    the library itself (cl_ctrl_cmsis_dsp.c and the library's two sources,
    ``-D__GNUC_PYTHON__``: its portable C path; without -Werror, which the
    library's headers do not pass) into ``.../CORE-cmsis-dsp/``.
    """
    from pipebot.designer.codegen import generate

    if shutil.which(ARM_CC) is None or shutil.which(NM) is None:
        raise BenchError(f"{ARM_CC} is not installed; `apt-get install --no-install-recommends gcc-arm-none-eabi "
                         "libnewlib-arm-none-eabi`")
    gen = build_dir / "generated"
    generate(doc, gen)
    if not (gen / "pb_ctrl_step_design.c").is_file():
        raise BenchError(f"{gen}: no pb_ctrl_step_design.c; this pipebot does not generate the design step")
    out = build_dir / "cmsis_dsp" / (core if cmsis_dsp is None else f"{core}-cmsis-dsp")
    obj = out / "obj"
    obj.mkdir(parents=True, exist_ok=True)
    (out / "cl_design.h").write_text(cmsis_like.render_header(doc))
    make = ["make", "-s", "-C", str(FIRMWARE)]
    flags = _run([*make, f"{core}-flags"], "make cortex-m flags", env=_clean_env()).split()
    ldflags, libs = (ln.split() for ln in
                     _run([*make, "cortex-m-ldflags"], "make cortex-m-ldflags", env=_clean_env()).splitlines())
    incs = [f"-I{d}" for d in (HERE, out, FIRMWARE / "core", gen, FIRMWARE / "ports" / "cortex-m",
                                FIRMWARE / "ports" / "cortex-m-selftest")]
    ours = [*SOURCES, gen / "pb_ctrl_step_design.c"]
    library: list[Path] = []
    if cmsis_dsp is not None:
        ours = [f for f in ours if f.name not in ("cl_ctrl.c", "cl_mat_vec_mult_q31.c")]
        library = [HERE / "cl_ctrl_cmsis_dsp.c", *_cmsis_dsp_sources(cmsis_dsp)]
    lib_flags = [f for f in flags if f != "-Werror"] + ["-D__GNUC_PYTHON__", f"-I{cmsis_dsp}/Include",
                                                       f"-I{cmsis_dsp}/PrivateInclude"]
    objs = []
    for src in ours + library:
        o = obj / (src.stem + ".o")
        _run([ARM_CC, *incs, *(lib_flags if src in library else flags), "-fstack-usage", "-c", "-o", str(o),
              str(src)], f"{ARM_CC} {src.name}")
        objs.append(str(o))
    elf = out / f"cl-bench-{core}.elf"
    _run([ARM_CC, *flags, *ldflags, f"-Wl,-Map={out / 'cl-bench.map'}", "-o", str(elf), *objs, *libs],
         f"linking {elf.name}")
    sizes, stack = _symbol_sizes(elf), _stack_usage(obj)
    fns = dict(FUNCTIONS, cmsis=("cl_ctrl_step_q31", "arm_mat_vec_mult_q31" if cmsis_dsp else "cl_mat_vec_mult_q31"))
    return Image(core, elf, {v: sum(sizes.get(f, 0) for f in fs) for v, fs in fns.items()},
                 {v: sum(stack.get(f, 0) for f in fs) for v, fs in fns.items()})


# ---- inputs: a recorded run ------------------------------------------------------

@dataclass
class Recording:
    x: list[list[int]]
    omega: list[list[int]]
    v_ref: list[int]
    tau: list[list[int]]  # pipebot's torques, from the log


def record_paper3(doc: dict[str, Any], build_dir: Path, out: Path) -> Path:
    """``pipebot hil --scenario paper-3 --transport sil -o out`` for design ``doc``; the run folder.

    The design goes to ``build_dir/design.json`` and the firmware is built in
    ``build_dir`` (``--design``, ``--build-dir``); no figure is drawn. Exit
    status 1 (a paper claim does not hold: paper-3's torque settling time,
    README) is a complete run.
    """
    from pipebot.designer.design_file import canonical_json

    build_dir.mkdir(parents=True, exist_ok=True)
    design = build_dir / "design.json"
    design.write_text(canonical_json(doc))
    _run([sys.executable, "-m", "pipebot", "hil", "--scenario", "paper-3", "--transport", "sil", "-o", str(out),
          "--design", str(design), "--build-dir", str(build_dir), "--plots", "none"],
         "pipebot hil --scenario paper-3 --transport sil", timeout=RUN_TIMEOUT_S, ok=(0, 1), cwd=REPO)
    if not (out / "can.log").is_file():
        raise BenchError(f"pipebot hil wrote no {out / 'can.log'}")
    return out


def read_recording(run: Path, dbc: Path) -> Recording:
    """Per control step: the raw IMU, wheel speeds and set-point the firmware stepped on, and its torques.

    From the run's candump log: every WHEELS (STEP k) completes step k with
    the latest IMU and SETPOINT before it; the TORQUE with STEP k is the
    answer. A step the firmware did not run (not in RUN) has no place here:
    such a run is refused.
    """
    import can

    from pipebot.hil.links.wire_codec import Wire

    wire = Wire(dbc)
    imu = sp = None
    rec = Recording([], [], [], [])
    torques: dict[int, list[int]] = {}
    steps: list[int] = []
    for msg in can.CanutilsLogReader(str(run / "can.log")):
        got = wire.decode(msg.arbitration_id, bytes(msg.data))
        if got is None:
            continue
        name, raw = got
        if name == "IMU":
            imu = [raw["PHI"], raw["PHIDOT"], raw["PSI"], raw["PSIDOT"]]
        elif name == "SETPOINT":
            sp = raw["V_REF"]
        elif name == "WHEELS":
            if imu is None or sp is None:
                raise BenchError(f"{run}/can.log: WHEELS before IMU and SETPOINT")
            rec.x.append(imu)
            rec.omega.append([raw["OMEGA1"], raw["OMEGA2"], raw["OMEGA3"]])
            rec.v_ref.append(sp)
            steps.append(raw["STEP"])
        elif name == "TORQUE":
            torques[raw["STEP"]] = [raw["TAU1"], raw["TAU2"], raw["TAU3"]]
        elif name == "STATUS" and raw["STATE"] not in (0, 1):  # INIT, RUN
            raise BenchError(f"{run}: the firmware left RUN (state {raw['STATE']}); take a nominal run")
    if not steps or steps != list(range(len(steps))):
        raise BenchError(f"{run}/can.log: steps are not 0, 1, 2, ...")
    rec.tau = [torques[k] for k in steps]
    return rec


# ---- running the image ---------------------------------------------------------------

@dataclass
class Trace:
    tau: dict[str, list[list[int]]]   # variant -> per step
    ticks: dict[str, list[int]]


def run_inputs(q, x, omega, v_ref, prime: bool, chunk: int | None = None) -> Trace:
    """Reset (primed or not), then the steps in binary (``B n``), ``chunk`` at a time; the answers.

    ``chunk`` defaults to what the image's RX ring holds with room to spare
    (qemu_console.max_steps_in_flight): each chunk is answered before the
    next is sent, so no byte can find the ring full.
    """
    chunk = chunk or qemu_console.max_steps_in_flight(len(b"B 99\n"), STEP_BYTES)
    if q.ask(f"Z {int(prime)}", STEP_TIMEOUT_S) != "Z":
        raise BenchError("the comparison image did not take Z")
    steps = [struct.pack("<8h", *xi, *wi, vi) for xi, wi, vi in zip(x, omega, v_ref)]
    answers: list[str] = []
    for k in range(0, len(steps), chunk):
        part = steps[k:k + chunk]
        q.send_bytes(f"B {len(part)}\n".encode() + b"".join(part))
        try:
            answers += [q.readline(STEP_TIMEOUT_S) for _ in part]
        except qemu_console.ConsoleError as exc:
            raise type(exc)(f"{exc}; at step {len(answers)} of {len(steps)}: {diagnose_silence(q, chunk)}") from exc
    tr = Trace({v: [] for v in VARIANTS}, {v: [] for v in VARIANTS})
    for ans in answers:
        f = ans.split()
        if f[0] != "S" or len(f) != 13:
            raise BenchError(f"the comparison image answered {ans!r}")
        n = [int(a) for a in f[1:]]
        for k, v in enumerate(VARIANTS):
            tr.tau[v].append(n[3 * k:3 * k + 3])
            tr.ticks[v].append(n[9 + k])
    return tr


def diagnose_silence(q, chunk: int) -> str:
    """After a timeout: complete any half-read ``B`` with zero bytes, then ask ``D``; what it says."""
    try:
        q.send_bytes(bytes(STEP_BYTES * chunk) + b"\nD\n")
        deadline = time.monotonic() + 2.0
        while (left := deadline - time.monotonic()) > 0:
            line = q.readline(left)
            if line.startswith("D "):
                dropped = int(line.split()[1])
                return (f"the image's RX ring dropped {dropped} bytes" if dropped
                        else "the image lost no byte and answers again: the wait was on QEMU or the host")
    except (qemu_console.ConsoleError, ValueError) as exc:
        return f"the image does not answer D either ({exc})"
    return "the image does not answer D within 2 s"


# ---- analysis --------------------------------------------------------------------------

def pipebot_terms(fx, state, x, omega, v_ref) -> tuple[list[int], list[dict[str, int]]]:
    """bittrue.step, and per wheel the terms it summed (Q(f_a))."""
    from pipebot.designer import bittrue

    p = fx.pid
    taus = bittrue.step(fx, state, x, omega, v_ref)
    terms = [{"lqr": sum(g * xj for g, xj in zip(fx.lqr[i], x)), "prop": p["pv"] * v_ref - p["pw"] * omega[i],
              "integ": w.integ, "deriv": w.deriv} for i, w in enumerate(state.wheels)]
    return taus, terms


@dataclass
class Difference:
    steps: int
    max_lsb: int
    at_step: int
    at_wheel: int
    nonzero_steps: int
    max_after: int                    # max |d tau| from step AFTER_STEP on
    median_abs: float
    sources_at_max: dict[str, float]  # LSB
    sources_max: dict[str, float]     # max |.| over the run, LSB
    sources_max_after: dict[str, float]  # max |.| from step AFTER_STEP on, LSB


def compare(doc, fx, inputs, c_tau: list[list[int]], prime: bool) -> Difference:
    """CMSIS-style torques (checked against its model) against pipebot's bit-true model, with sources."""
    from pipebot.designer import bittrue

    s = cmsis_like.scales(doc)
    model = cmsis_like.CmsisLikeController(s)
    state = bittrue.ControllerState()
    x_all, w_all, v_all = inputs
    worst = (-1, 0, 0)
    sources_at: dict[str, float] = {}
    smax: dict[str, float] = {}
    smax_after: dict[str, float] = {}
    diffs, nonzero = [], 0
    for k, (x, w, v) in enumerate(zip(x_all, w_all, v_all)):
        if k == 0 and prime:
            model.prime(w, v)
        m_tau, m_terms = model.step(x, w, v)
        if m_tau != c_tau[k]:
            raise BenchError(f"step {k}: the CMSIS-style C gave {c_tau[k]}, its model {m_tau}")
        p_tau, p_terms = pipebot_terms(fx, state, x, w, v)
        step_max = 0
        for i in range(3):
            d = c_tau[k][i] - p_tau[i]
            parts = cmsis_like.breakdown(s, c_tau[k][i], m_terms[i], p_tau[i], p_terms[i])
            for name, val in parts.items():
                smax[name] = max(smax.get(name, 0.0), abs(val))
                if k >= AFTER_STEP:
                    smax_after[name] = max(smax_after.get(name, 0.0), abs(val))
            if abs(d) > worst[0]:
                worst, sources_at = (abs(d), k, i), parts
            step_max = max(step_max, abs(d))
        diffs.append(step_max)
        nonzero += step_max != 0
    after = diffs[AFTER_STEP:] or [0]
    return Difference(len(diffs), worst[0], worst[1], worst[2], nonzero, max(after),
                      statistics.median(diffs), sources_at, smax, smax_after)


def instructions(ticks: list[int]) -> list[int]:
    from pipebot.hil.links.pil import ticks_to_instructions

    return [ticks_to_instructions(t) for t in ticks]


@dataclass
class LibraryCheck:
    """The CMSIS-style step on CMSIS-DSP itself (--cmsis-dsp), against the re-implementation."""

    source: str
    cost: tuple[int, float, int]
    flash: int
    stack: int
    equal: bool  # its torques == the re-implementation's on every step (paper-3 from zero and primed)


@dataclass
class CoreResult:
    core: str
    overhead: int                              # instructions of the timing around an empty call
    cost: dict[str, tuple[int, float, int]]    # variant -> min / median / max instructions
    flash: dict[str, int]
    stack: dict[str, int]
    pipebot_equal: bool                        # generic and design == the recorded torques
    diff_zero: Difference
    diff_primed: Difference
    stall_first_negative: int | None           # CMSIS-style: first step a torque < 0 under a stall
    stall_pipebot: list[int]                   # pipebot's torques at the end of the stall
    windup: dict[str, list[int]]               # variant -> torques at the end of the release
    library: LibraryCheck | None = None


def stall_inputs(doc, stall: int, release: int) -> tuple[list, list, list]:
    """x = 0; wheels stopped while V_d = STALL_V_REF_MPS for ``stall`` steps, then turning at V_d / R."""
    f = doc["fixed_point"]["formats"]
    radius = doc["inputs"]["config"]["robot"]["wheel_radius_m"]
    v = round(STALL_V_REF_MPS * 2 ** f["v_ref"]["frac_bits"])
    turning = round(STALL_V_REF_MPS / radius * 2 ** f["omega"]["frac_bits"]) if release else 0
    n = stall + release
    return ([[0, 0, 0, 0]] * n, [[0, 0, 0]] * stall + [[turning] * 3] * release, [v] * n)


def _cost(*ticks: list[int]) -> tuple[int, float, int]:
    ins = instructions([t for tk in ticks for t in tk])
    return min(ins), statistics.median(ins), max(ins)


def _open(doc, image: Image):
    q = qemu_console.QemuConsole(image.elf, image.core).__enter__()
    if not q.ready.startswith(f"CLB READY core={image.core[-1]} design={doc['design_hash'][:8]}"):
        q.close()
        raise BenchError(f"{image.elf.name}: unexpected greeting {q.ready!r}")
    return q


def library_check(doc, image: Image, rec: Recording, zero: Trace, primed: Trace, source: str) -> LibraryCheck:
    """The library image on paper-3 from zero and primed: cost, and torques equal to the re-implementation's."""
    q = _open(doc, image)
    try:
        inputs = (rec.x, rec.omega, rec.v_ref)
        lz, lp = run_inputs(q, *inputs, prime=False), run_inputs(q, *inputs, prime=True)
    finally:
        q.close()
    return LibraryCheck(source, _cost(lz.ticks["cmsis"], lp.ticks["cmsis"]), image.flash["cmsis"],
                        image.stack["cmsis"], lz.tau["cmsis"] == zero.tau["cmsis"] and lp.tau["cmsis"] == primed.tau["cmsis"])


def measure_core(doc, fx, image: Image, rec: Recording, library: tuple[Image, str] | None = None) -> CoreResult:
    q = _open(doc, image)
    try:
        n = q.ask("N", STEP_TIMEOUT_S).split()
        overhead = instructions([int(n[1])])[0]
        inputs = (rec.x, rec.omega, rec.v_ref)
        zero = run_inputs(q, *inputs, prime=False)
        primed = run_inputs(q, *inputs, prime=True)
        stall = run_inputs(q, *stall_inputs(doc, STALL_STEPS, 0), prime=True)
        windup = run_inputs(q, *stall_inputs(doc, WINDUP_STALL, WINDUP_RELEASE), prime=True)
    finally:
        q.close()
    equal = zero.tau["generic"] == rec.tau and zero.tau["design"] == rec.tau
    cost = {v: _cost(zero.ticks[v], primed.ticks[v]) for v in VARIANTS}
    neg = next((k for k, t in enumerate(stall.tau["cmsis"]) if min(t) < 0), None)
    for tr, ins in ((stall, stall_inputs(doc, STALL_STEPS, 0)), (windup, stall_inputs(doc, WINDUP_STALL, WINDUP_RELEASE))):
        compare(doc, fx, ins, tr.tau["cmsis"], prime=True)  # the model agrees on the stress inputs too
    return CoreResult(image.core, overhead, cost, image.flash, image.stack, equal,
                      compare(doc, fx, inputs, zero.tau["cmsis"], prime=False),
                      compare(doc, fx, inputs, primed.tau["cmsis"], prime=True),
                      neg, stall.tau["generic"][-1], {v: windup.tau[v][-1] for v in VARIANTS},
                      library_check(doc, *library[:1], rec, zero, primed, library[1]) if library else None)


@dataclass
class Report:
    design: str
    run: str
    steps: int
    scales: dict[str, int]
    cores: list[CoreResult] = field(default_factory=list)


def _describe(root: Path) -> str:
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        commit = ""
    return f"{root}" + (f" at {commit}" if commit else "")


def measure(build_dir: Path, run_dir: Path | None, cores: tuple[str, ...] = CORES,
            config_path: str | None = None, cmsis_dsp: Path | None = None) -> Report:
    """Build, record (unless ``run_dir`` holds a run), run on every core; the figures.

    ``cmsis_dsp``: a CMSIS-DSP checkout, to run the same step on the library
    itself beside the re-implementation (:class:`LibraryCheck`).
    """
    from pipebot.designer import config
    from pipebot.designer.design import make_design

    cfg = config.load(path=config_path) if config_path else config.load(preset="paper")
    design = make_design(cfg)
    doc, fx = design.doc, design.fixed
    build_dir = build_dir.resolve()
    images = [build(doc, build_dir, c) for c in cores]
    libs = [(build(doc, build_dir, c, cmsis_dsp.resolve()), _describe(cmsis_dsp)) for c in cores] \
        if cmsis_dsp else [None] * len(cores)
    run = run_dir if run_dir is not None and (run_dir / "can.log").is_file() else \
        record_paper3(doc, build_dir, (run_dir or build_dir / "cmsis_dsp" / "paper-3").resolve())
    rec = read_recording(run, build_dir / "generated" / "pipebot.dbc")
    s = cmsis_like.scales(doc)
    rep = Report(design.hash[:16], str(run), len(rec.x),
                 {"u_full_scale_Nm": 1 << s.su, "e_full_scale_mps": 1 << s.se, "kp": s.kp, "ki": s.ki, "kd": s.kd})
    rep.cores = [measure_core(doc, fx, img, rec, lib) for img, lib in zip(images, libs)]
    return rep


# ---- output ------------------------------------------------------------------------------

def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]


def _fmt_sources(d: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:+.2f}" for k, v in d.items())


def render(rep: Report) -> str:
    out = [f"design {rep.design}; inputs: paper-3 over sil ({rep.steps} steps, {rep.run}/can.log); "
           f"CMSIS-style scales: u, y in q31 of {rep.scales['u_full_scale_Nm']} N*m, e in q31 of "
           f"{rep.scales['e_full_scale_mps']} m/s", ""]
    for c in rep.cores:
        out.append(f"{c.core} (QEMU {qemu_console.MACHINES[c.core]}, -icount shift={qemu_console.ICOUNT_SHIFT}): "
                   f"instructions per call, the call and the timing reads included (an empty function of the "
                   f"same signature measures {c.overhead})")
        rows = [("step", "instructions min", "median", "max", "flash B", "stack B")]
        for v in VARIANTS:
            lo, med, hi = c.cost[v]
            rows.append((LABELS[v], str(lo), f"{med:g}", str(hi), str(c.flash[v]), str(c.stack[v])))
        if c.library is not None:
            lo, med, hi = c.library.cost
            rows.insert(2, ("CMSIS-DSP itself (its arm_* functions)", str(lo), f"{med:g}", str(hi),
                            str(c.library.flash), str(c.library.stack)))
        out += _table(rows)
        if c.library is not None:
            out.append(f"CMSIS-DSP from {c.library.source}: its torques equal the re-implementation's on every "
                       f"step: {'yes' if c.library.equal else 'NO'}")
        out.append(f"pipebot's two steps on the recorded inputs give the recorded torques: "
                   f"{'yes' if c.pipebot_equal else 'NO'}")
        rows = [("CMSIS-style vs pipebot", "max |dtau| LSB", "at step", "steps != 0", f"max from step {AFTER_STEP}",
                 "median")]
        for name, d in (("state from zero (arm_pid_init_q31)", c.diff_zero), ("primed by hand", c.diff_primed)):
            rows.append((name, str(d.max_lsb), f"{d.at_step} (wheel {d.at_wheel + 1})", f"{d.nonzero_steps}/{d.steps}",
                         str(d.max_after), f"{d.median_abs:g}"))
        out += _table(rows)
        for name, d in (("from zero", c.diff_zero), ("primed", c.diff_primed)):
            out.append(f"  {name}: at the largest difference, LSB: {_fmt_sources(d.sources_at_max)}")
            out.append(f"  {name}: largest |term| over the run, LSB: "
                       + ", ".join(f"{k} {v:.2f}" for k, v in d.sources_max.items()))
            out.append(f"  {name}: largest |term| from step {AFTER_STEP} on, LSB: "
                       + ", ".join(f"{k} {v:.2f}" for k, v in d.sources_max_after.items()))
        neg = "never" if c.stall_first_negative is None else f"from step {c.stall_first_negative}"
        out.append(f"stalled wheels (V_d {STALL_V_REF_MPS} m/s, w = 0, {STALL_STEPS} steps): CMSIS-style torque "
                   f"negative {neg} (its integral y wraps); pipebot's stays {c.stall_pipebot}")
        out.append(f"stall {WINDUP_STALL} steps then turning at V_d/R for {WINDUP_RELEASE}: last torques "
                   + ", ".join(f"{v} {c.windup[v]}" for v in VARIANTS))
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default=str(REPO / "build"), help="build folder (default: build/)")
    ap.add_argument("--run", default=None, help="a paper-3 run folder with can.log (default: record one)")
    ap.add_argument("--cores", default=",".join(CORES), help="cortex-m3,cortex-m4 (default both)")
    ap.add_argument("--config", default=None, help="design TOML (default: the paper preset)")
    ap.add_argument("--cmsis-dsp", default=None, metavar="DIR",
                    help="a CMSIS-DSP checkout: also run the step on the library itself (never downloaded)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    cores = tuple(c for c in args.cores.split(",") if c)
    bad = [c for c in cores if c not in CORES]
    if bad:
        print(f"bench_cmsis_compare: --cores {','.join(bad)}: choose from {', '.join(CORES)}", file=sys.stderr)
        return 2
    try:
        rep = measure(Path(args.build), Path(args.run) if args.run else None, cores, args.config,
                      Path(args.cmsis_dsp) if args.cmsis_dsp else None)
    except (BenchError, qemu_console.ConsoleError, UserError) as exc:
        print(f"bench_cmsis_compare: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(asdict(rep), indent=2, sort_keys=True, default=str))
        return 0
    gcc = _run([ARM_CC, "--version"], ARM_CC).splitlines()[0]
    print(f"machine: {platform.machine()} {platform.system()} {platform.release()}; {gcc}")
    print(render(rep))
    return 0


if __name__ == "__main__":
    sys.exit(main())
