"""The comparison image (cl_bench_main.c) for one core, built with the product's compiler and flags.

The CMSIS-style step (cl_ctrl.h: one q31 matrix-vector product for u = -K x_s,
three q31 PIDs on the wheel velocity errors, summed and saturated; the CMSIS
functions re-implemented from their documented algorithms), pipebot's generic
``pb_ctrl_step_q`` and its step specialised to the design
``pb_ctrl_step_design_q``, side by side in one image, with each step's flash
(``arm-none-eabi-nm -S``) and static stack (``-fstack-usage``).
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cmsis_dsp import cmsis_like
from cmsis_dsp.cl_tools import FIRMWARE, HERE, BenchError, clean_env, run_tool

ARM_CC = "arm-none-eabi-gcc"
NM = "arm-none-eabi-nm"
SOURCES = [HERE / "cl_bench_main.c", HERE / "cl_ctrl.c", HERE / "cl_mat_vec_mult_q31.c",
           FIRMWARE / "core" / "pb_control.c", FIRMWARE / "ports" / "cortex-m-selftest" / "pb_cmst_console.c",
           *(FIRMWARE / "ports" / "cortex-m" / f for f in ("pb_cm_startup.c", "pb_cm_uart.c", "pb_cm_time.c"))]
FUNCTIONS = {"cmsis": ("cl_ctrl_step_q31", "cl_mat_vec_mult_q31"), "generic": ("pb_ctrl_step_q",),
             "design": ("pb_ctrl_step_design_q",)}
"""The functions that make each variant's step (their flash and stack are the step's)."""


@dataclass
class Image:
    """The comparison image of one core, and each variant's step flash and stack."""

    core: str
    elf: Path
    flash: dict[str, int]  # variant -> bytes of its functions
    stack: dict[str, int]  # variant -> bytes of stack (static, -fstack-usage; nested calls added)


def _symbol_sizes(elf: Path) -> dict[str, int]:
    out = {}
    for line in run_tool([NM, "-S", str(elf)], "arm-none-eabi-nm").splitlines():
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
    flags = run_tool([*make, f"{core}-flags"], "make cortex-m flags", env=clean_env()).split()
    ldflags, libs = (ln.split() for ln in
                     run_tool([*make, "cortex-m-ldflags"], "make cortex-m-ldflags", env=clean_env()).splitlines())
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
        run_tool([ARM_CC, *incs, *(lib_flags if src in library else flags), "-fstack-usage", "-c", "-o", str(o),
              str(src)], f"{ARM_CC} {src.name}")
        objs.append(str(o))
    elf = out / f"cl-bench-{core}.elf"
    run_tool([ARM_CC, *flags, *ldflags, f"-Wl,-Map={out / 'cl-bench.map'}", "-o", str(elf), *objs, *libs],
         f"linking {elf.name}")
    sizes, stack = _symbol_sizes(elf), _stack_usage(obj)
    fns = dict(FUNCTIONS, cmsis=("cl_ctrl_step_q31", "arm_mat_vec_mult_q31" if cmsis_dsp else "cl_mat_vec_mult_q31"))
    return Image(core, elf, {v: sum(sizes.get(f, 0) for f in fs) for v, fs in fns.items()},
                 {v: sum(stack.get(f, 0) for f in fs) for v, fs in fns.items()})
