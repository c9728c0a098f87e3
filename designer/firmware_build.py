"""Building the firmware: regenerate when the design changed, then make.

Used by ``pipebot build``, the tests and the HIL harness, so that all of
them compile exactly the same way (firmware/Makefile). The harness's own
library on the firmware's sources, the batched engine's, is built by
hil/batch/build.py through :func:`run_make`.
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
from pipebot.designer import generator_stamp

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
    """The firmware sources and their Makefile (package data of ``pipebot.firmware``)."""
    return Path(str(importlib.resources.files("pipebot.firmware")))


def generated_hash(gen_dir: Path) -> str | None:
    """The design hash that the generated header in ``gen_dir`` was rendered from."""
    try:
        match = _HASH_LINE.search((gen_dir / "pb_design.h").read_text())
    except OSError:
        return None
    return match.group(1) if match else None


def ctrl_make_args(ctrl: str) -> tuple[str, list[str]]:
    """The output folders' suffix and make's arguments for control step ``ctrl``.

    Parameters
    ----------
    ctrl : str
        "design" (the step specialised to the design: ``("", [])``) or "generic"
        (``("-generic", ["CTRL=generic"])``).

    Raises
    ------
    UserError
        For any other step.
    """
    if ctrl not in CTRL_STEPS:
        raise UserError(f"control step {ctrl!r}: choose one of {', '.join(CTRL_STEPS)}")
    return ("-generic", ["CTRL=generic"]) if ctrl == "generic" else ("", [])


def ensure_generated(doc: dict[str, Any], build: Path) -> tuple[Path, bool]:
    """``build/generated`` rendered from ``doc``, unless it already is.

    Rendered only when the design hash in its pb_design.h is not ``doc``'s or another generator rendered it
    (:mod:`pipebot.designer.generator_stamp`), so make's timestamps hold and only what
    changed is rebuilt.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    build : Path
        The build folder.

    Returns
    -------
    tuple of (Path, bool)
        The generated folder, and whether it was rendered now.
    """
    gen = build / "generated"
    regenerated = generated_hash(gen) != doc["design_hash"] or not generator_stamp.current(gen)
    if regenerated:
        from pipebot.designer.codegen import generate  # jinja2 and the templates: only when rendering

        generate(doc, gen)  # it stamps the folder with its generator
    return gen, regenerated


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
    suffix, ctrl_args = ctrl_make_args(ctrl)
    build = Path(build_dir).resolve()
    gen, regenerated = ensure_generated(doc, build)
    if target in CORTEX_M_TARGETS:
        return _build_cortex_m(build, gen, regenerated, target, cc, suffix, ctrl_args)
    if shutil.which(cc) is None:
        raise UserError(f"--cc {cc}: no such compiler on PATH; install it or choose gcc/clang")
    out = build / f"fw-{Path(cc).name}{suffix}"
    run_make(build, gen, out, [f"CC={cc}", *ctrl_args, *targets], f"with {cc}")
    return Artifacts(out / "pipebot-fw", out / "libpipebot_sil.so", gen, regenerated)


def run_make(build: Path, gen: Path, out: Path, args: list[str], what: str) -> None:
    """Run firmware/Makefile, bounded; a failure is one line with the compiler's last lines.

    CFLAGS and friends from the environment are dropped: the Makefile's
    strict flags are the contract (pass CFLAGS to make by hand to change them).

    Parameters
    ----------
    build, gen, out : Path
        make's ``BUILD``, ``GEN`` (the generated sources) and ``OUT`` (where the outputs go).
    args : list of str
        More variables and the targets, e.g. ``["CC=gcc", "host"]``.
    what : str
        Said in the error, after "the firmware build failed".

    Raises
    ------
    UserError
        make is missing, took longer than MAKE_TIMEOUT_S, or failed.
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
    run_make(build, gen, out, [*ctrl_args, target], f"for {target}")
    host = build / f"fw-{Path(cc).name}{suffix}"
    return Artifacts(host / "pipebot-fw", host / "libpipebot_sil.so", gen, regenerated,
                     elf=out / f"pipebot-fw-{target}.elf")
