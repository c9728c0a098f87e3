"""The paper's set-up, shared by ``pipebot reproduce`` and ``pipebot faults``: its design built, once.

The ``paper`` preset designed, generated and built into ``out/build`` (the host program, the SIL library
and, where QEMU and the ARM toolchain are, the Cortex-M image), with the transports that can run here.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Callable

from pipebot.common.fileio import write_atomic
from pipebot.designer import config
from pipebot.designer.codegen import generate
from pipebot.designer.design import Design, make_design
from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.contract import transports as transports_
from pipebot.hil.runners import socketcan_runs
from pipebot.hil.runners.run_folders import shown_path

PAPER_SCENARIOS = ("paper-1", "paper-2", "paper-3")
"""The paper's three experiments (Section 5), as built-in scenarios (hil/robot/scenarios/paper-*.toml)."""
PIL_CORE = "cortex-m3"
"""The microcontroller of the pil column."""


def pil_missing() -> str | None:
    """Why the pil column cannot run here, or None when it can (hil/contract/transports.py ``pil_missing``)."""
    return transports_.pil_missing()


def why_not(transport: str, progress: Callable[[str], None] = lambda s: None) -> str | None:
    """Why ``transport`` cannot run here (pil: QEMU or the ARM toolchain; socketcan: neither SocketCAN nor
    the vcan box), or None; says how socketcan will run when it can."""
    if transport == "pil":
        return pil_missing()
    if transport == socketcan_runs.TRANSPORT:
        how, why = socketcan_runs.way()
        if how is not None:
            progress(f"socketcan column: {why}")
        return why if how is None else None
    return None


def prepare(out: Path, transports: list[str], cc: str, progress: Callable[[str], None],
            while_compiling: Callable[[Design], None] | None = None,
            named: bool = True) -> tuple[Design, list[str], list[str], Artifacts]:
    """Design the ``paper`` preset, generate and build into ``out/build``: what ``reproduce`` and ``faults`` share.

    Parameters
    ----------
    out : Path
        The command's output folder; the design and firmware go to ``out/build``.
    transports : list of str
        The transports asked for, in order.
    cc : str
        The host compiler.
    progress : callable
        Receives one line per stage.
    while_compiling : callable, optional
        ``while_compiling(design)`` runs while the compilers do.
    named : bool
        Whether the user named ``transports`` (``--transports``): then one that cannot run here is an
        error (:func:`pipebot.hil.contract.transports.choose`); False for the command's default set,
        which shrinks with a note.

    Returns
    -------
    tuple
        The design, the transports that can run (of the default set, pil is left out, with a note, where its
        toolchain or QEMU is missing; socketcan where there is neither SocketCAN nor the vcan box), the notes,
        and the firmware.

    Raises
    ------
    UserError
        A transport the user named cannot run here (before anything is designed or built).
    """
    transports, notes = transports_.choose(transports if named else None, transports,
                                           lambda t: why_not(t, progress))
    for note in notes:
        progress(note)
    progress("designing the paper preset (LQR, PID, fixed point)...")
    design = make_design(config.load(preset="paper"))
    write_atomic(out / "build" / "design.json", canonical_json(design.doc))
    smp = design.doc["sampled"]
    progress(f"design {design.hash[:16]}: K computed; loops sampled at {smp['rate_hz']:g} Hz have spectral radius "
             f"{smp['stabilizer']['spectral_radius']:.4f} (stabilizer) and {smp['velocity']['spectral_radius']:.4f} (velocity)")
    generate(design.doc, out / "build" / "generated")
    progress(f"building the firmware for {', '.join(transports) or 'no transport'} ({cc}"
             + (f"; the {PIL_CORE} image with arm-none-eabi-gcc" if "pil" in transports else "")
             + ")" + (", the float model meanwhile" if while_compiling is not None else "") + "...")
    # three make runs at once, each waiting on its compiler: the host program and the SIL library are one
    # compiler call each into fw-CC/ (firmware/Makefile: no object shared between them), the image its own folder
    with ThreadPoolExecutor(3) as ex:
        host = [ex.submit(build_firmware, design.doc, out / "build", cc, (t,)) for t in ("host", "sil")]
        elf = ex.submit(build_firmware, design.doc, out / "build", target=PIL_CORE) if "pil" in transports else None
        if while_compiling is not None:
            while_compiling(design)
        art = [f.result() for f in host][0]  # fw-CC/ holds both the host program and the SIL library
        art = replace(art, elf=elf.result().elf) if elf else art
    progress(f"firmware built with {cc}: {shown_path(art.host_program)}")
    if art.elf is not None:
        progress(f"{PIL_CORE} image built: {shown_path(art.elf)}")
    return design, transports, notes, art
