"""The firmware under test, built once per session per compiler and per target.

It is built by :func:`pipebot.designer.firmware_build.build_firmware`, exactly as ``pipebot build`` and
``pipebot hil`` build it (firmware/Makefile), into one build folder: the host program and SIL library per
compiler in ``fw-gcc/``, ``fw-clang/``, the Cortex-M image per core in ``fw-cortex-m3/``. Each is made on
first use, so a session over sil never waits for the ARM toolchain.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pipebot.designer.firmware_build import CORTEX_M_TARGETS, Artifacts, build_firmware
from pipebot.hil.contract import transports

def pil_missing() -> str | None:
    """Why pil cannot run here (the tools not on PATH, and the apt line that installs them), or None.

    The one test of ``pipebot reproduce`` and ``pipebot faults`` too (hil/contract/transports.py
    ``pil_missing``), which imports nothing more into a test session.
    """
    why = transports.pil_missing()
    return None if why is None else f"pil cannot run here: {why}"


@dataclass
class Firmware:
    """The firmware of one design, for the session's tests.

    Parameters
    ----------
    doc : dict
        design.json of the design (its hash is what the firmware reports).
    build_dir : Path
        The build folder (``generated/`` and one folder per compiler or target in it).
    cc : str
        The default host compiler (``--pipebot-cc``).
    """

    doc: dict[str, Any]
    build_dir: Path
    cc: str = "gcc"
    _built: dict[str, Artifacts] = field(default_factory=dict, repr=False)

    @property
    def design_hash(self) -> str:
        """The hash of the design it is built from."""
        return self.doc["design_hash"]

    @property
    def generated(self) -> Path:
        """The generated headers, C codec and DBC (``pipebot.dbc``) it is built from."""
        return self.build_dir / "generated"

    def host(self, cc: str | None = None) -> Artifacts:
        """The host program and SIL library built with ``cc`` (default: the session's), once per compiler.

        Raises
        ------
        designer.errors.UserError
            The compiler is missing or the build failed (one line with the compiler's last lines).
        """
        cc = cc or self.cc
        if cc not in self._built:
            self._built[cc] = build_firmware(self.doc, self.build_dir, cc)
        return self._built[cc]

    def image(self, core: str = "cortex-m3") -> Path:
        """The Cortex-M image (ELF) for QEMU's ``core`` board, built once per core.

        Raises
        ------
        designer.errors.UserError
            An unknown core, the ARM toolchain missing, or the build failed.
        """
        if core not in self._built:
            if core not in CORTEX_M_TARGETS:  # build_firmware says so as --target; here it is a core
                from pipebot.common.errors import UserError

                raise UserError(f"core {core!r}: choose one of {', '.join(CORTEX_M_TARGETS)}")
            self._built[core] = build_firmware(self.doc, self.build_dir, target=core)
        elf = self._built[core].elf
        assert elf is not None  # a Cortex-M build always names its image
        return elf

    def artifacts(self, transport: str, core: str = "cortex-m3", cc: str | None = None) -> Artifacts:
        """What ``transport`` runs: the host build, with the ``core`` image for pil."""
        art = self.host(cc)
        return replace(art, elf=self.image(core)) if transport == "pil" else art
