"""Building the firmware: regenerate when the design changed, then make.

Used by ``pipebot build``, the tests and the HIL harness, so that all of
them compile exactly the same way (firmware/Makefile).
"""
from __future__ import annotations

import importlib.resources
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipebot.common.errors import UserError
from pipebot.common.paths import DEFAULT_BUILD_DIR

MAKE_TIMEOUT_S = 300.0
CORTEX_M_TARGETS = ("cortex-m3", "cortex-m4")
"""Microcontroller targets: the firmware image (ELF) for QEMU mps2-an385 / mps2-an386."""
CTRL_STEPS = ("design", "generic")
"""The control step the application calls: specialised to the design (default) or generic (make CTRL=generic)."""
ARM_CC = "arm-none-eabi-gcc"
ARM_INSTALL = "apt-get install --no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi"
_HASH_LINE = re.compile(r'#define PB_DESIGN_HASH "([0-9a-f]{64})"')


@dataclass(frozen=True)
class Artifacts:
    """What a build produced."""

    host_program: Path
    sil_library: Path
    generated: Path
    regenerated: bool
    elf: Path | None = None
    """The microcontroller image (``target`` cortex-m3/cortex-m4), else None."""


def firmware_dir() -> Path:
    """The firmware sources (installed as ``pipebot_firmware``)."""
    return Path(str(importlib.resources.files("pipebot.firmware")))


def generated_hash(gen_dir: Path) -> str | None:
    """The design hash that the generated header in ``gen_dir`` was rendered from."""
    try:
        match = _HASH_LINE.search((gen_dir / "pb_design.h").read_text())
    except OSError:
        return None
    return match.group(1) if match else None


def build_firmware(doc: dict[str, Any], build_dir: str | Path = DEFAULT_BUILD_DIR, cc: str = "gcc",
                   targets: tuple[str, ...] = ("host", "sil"), target: str = "host",
                   ctrl: str = "design") -> Artifacts:
    """Regenerate ``build_dir/generated`` if it is not from ``doc``, then run make.

    ``target`` "host" (the default) builds ``targets`` with ``cc`` into
    ``build_dir/fw-CC``; "cortex-m3" or "cortex-m4" builds the
    microcontroller image with arm-none-eabi-gcc into
    ``build_dir/fw-cortex-mN/pipebot-fw-cortex-mN.elf`` (``Artifacts.elf``;
    ``cc`` and ``targets`` are then not used, and ``host_program`` and
    ``sil_library`` name where a host build would put them).

    ``ctrl`` "design" (the default) makes the application call the step
    specialised to the design, ``pb_ctrl_step_design_q``; "generic" builds
    with ``CTRL=generic`` (the application calls ``pb_ctrl_step_q``) into
    folders ending in ``-generic``. Both steps are in every build (the SIL
    library exposes both).

    Raises
    ------
    UserError
        When the compiler is missing or the build fails (the message carries
        the compiler's last lines).
    """
    if target != "host" and target not in CORTEX_M_TARGETS:
        raise UserError(f"--target {target}: choose one of host, {', '.join(CORTEX_M_TARGETS)}")
    if ctrl not in CTRL_STEPS:
        raise UserError(f"control step {ctrl!r}: choose one of {', '.join(CTRL_STEPS)}")
    suffix, ctrl_args = ("-generic", ["CTRL=generic"]) if ctrl == "generic" else ("", [])
    build = Path(build_dir).resolve()
    gen = build / "generated"
    regenerated = generated_hash(gen) != doc["design_hash"]
    if regenerated:
        from pipebot.designer.codegen import generate  # jinja2 and the templates: only when rendering

        generate(doc, gen)
    if target in CORTEX_M_TARGETS:
        return _build_cortex_m(build, gen, regenerated, target, cc, suffix, ctrl_args)
    if shutil.which(cc) is None:
        raise UserError(f"--cc {cc}: no such compiler on PATH; install it or choose gcc/clang")
    out = build / f"fw-{Path(cc).name}{suffix}"
    _make(build, gen, out, [f"CC={cc}", *ctrl_args, *targets], f"with {cc}")
    return Artifacts(out / "pipebot-fw", out / "libpipebot_sil.so", gen, regenerated)


def build_batch_library(doc: dict[str, Any], plant_dir: str | Path, plant_cflags: tuple[str, ...] | list[str],
                        build_dir: str | Path = DEFAULT_BUILD_DIR, cc: str = "gcc", ctrl: str = "design") -> Path:
    """The batched engine's library, ``build_dir/fw-CC/libpipebot_batch.so`` (make's ``batch`` target).

    The SIL library's sources (core, codec, ``ports/sil/pb_sil.c``) plus
    ``ports/sil/pb_sil_batch.c`` and the plant model ``plant_dir/pb_plant_model.c``,
    compiled with ``plant_cflags``. The caller writes that folder
    (hil/batch/clib.py, with hil/robot/plant_c.py: the designer does not know
    the plant). Regenerates ``build_dir/generated`` when it is not from
    ``doc``; make rebuilds only what changed, like the SIL library.

    Raises
    ------
    UserError
        When the compiler is missing or the build fails.
    """
    if ctrl not in CTRL_STEPS:
        raise UserError(f"control step {ctrl!r}: choose one of {', '.join(CTRL_STEPS)}")
    suffix, ctrl_args = ("-generic", ["CTRL=generic"]) if ctrl == "generic" else ("", [])
    build = Path(build_dir).resolve()
    gen = build / "generated"
    if generated_hash(gen) != doc["design_hash"]:
        from pipebot.designer.codegen import generate  # jinja2 and the templates: only when rendering

        generate(doc, gen)
    if shutil.which(cc) is None:
        raise UserError(f"--cc {cc}: no such compiler on PATH; install it or choose gcc/clang")
    out = build / f"fw-{Path(cc).name}{suffix}"
    _make(build, gen, out, [f"CC={cc}", *ctrl_args, f"PLANT={Path(plant_dir).resolve()}",
                            "PLANT_CFLAGS=" + " ".join(plant_cflags), "batch"], f"(batch library) with {cc}")
    return out / "libpipebot_batch.so"


def _make(build: Path, gen: Path, out: Path, args: list[str], what: str) -> None:
    """Run firmware/Makefile, bounded; a failure is one line with the compiler's last lines.

    CFLAGS and friends from the environment are dropped: the Makefile's
    strict flags are the contract (pass CFLAGS to make by hand to change them).
    """
    if shutil.which("make") is None:
        raise UserError("make is not installed; `apt-get install make`")
    env = {k: v for k, v in os.environ.items() if k not in ("CFLAGS", "CPPFLAGS", "CM_CFLAGS")}
    cmd = ["make", "-s", "-C", str(firmware_dir()), f"BUILD={build}", f"GEN={gen}", f"OUT={out}", *args]
    try:
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=MAKE_TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired:
        raise UserError(f"the firmware build took longer than {MAKE_TIMEOUT_S:g} s and was stopped") from None
    if result.returncode != 0:
        tail = " | ".join((result.stderr or result.stdout).strip().splitlines()[-3:])
        raise UserError(f"the firmware build failed {what}: {tail}")


def _build_cortex_m(build: Path, gen: Path, regenerated: bool, target: str, cc: str, suffix: str,
                    ctrl_args: list[str]) -> Artifacts:
    """make cortex-m3|cortex-m4 (firmware/Makefile's cortex-m section)."""
    if shutil.which(ARM_CC) is None:
        raise UserError(f"--target {target} needs {ARM_CC}, which is not installed; `{ARM_INSTALL}`")
    out = build / f"fw-{target}{suffix}"
    _make(build, gen, out, [*ctrl_args, target], f"for {target}")
    host = build / f"fw-{Path(cc).name}{suffix}"
    return Artifacts(host / "pipebot-fw", host / "libpipebot_sil.so", gen, regenerated,
                     elf=out / f"pipebot-fw-{target}.elf")
