"""Where the SocketCAN tests run, and the firmware they run against.

Tests marked ``socketcan`` need a kernel with SocketCAN and ``vcan0`` up. On
a machine without them (this project's CI machines: ``socket(AF_CAN)`` fails
with errno 97) they are deselected from the host session (tests/conftest.py)
and run for real inside the user-mode Linux box by tests/test_vcan_box.py,
which builds the firmware on the host first: compiling inside the box is
slow (every system call of gcc is a ptrace round trip). That folder reaches
the tests in ``$PIPEBOT_PREBUILT``.
"""
from __future__ import annotations

import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipebot.designer.design_file import canonical_json, load_design
from pipebot.common.fileio import write_atomic
from pipebot.designer.firmware_build import Artifacts, build_firmware
from pipebot.hil.vcan import native

VCAN = os.environ.get("PIPEBOT_VCAN", "vcan0")
PREBUILT_ENV = "PIPEBOT_PREBUILT"
# What tests/test_socketcan_hil.py gives `pipebot hil`, and what the users' CI recipes
# (examples/ci, checked by tests/test_ci_examples.py) give it too.
HIL_SOCKETCAN_ARGS = ["--transport", "can", "--can-interface", "socketcan", "--can-channel", "vcan0"]
# How the recipes run the users' tests through the plug-in: tests/test_pytest_plugin.py runs examples/
# over sil and can here, tests/test_vcan_box.py over socketcan inside the box.
PLUGIN_EXAMPLES_ARGS = ["examples/", "--pipebot-transport", "sil,can,socketcan"]
BOX_PLUGIN_TRANSPORT = "socketcan"


def socketcan_missing() -> str | None:
    """Why the socketcan tests cannot run in this kernel, or None."""
    here = native.probe((VCAN,))
    if here.af_can_error:
        return here.af_can_error
    if here.missing:
        return f"no interface {VCAN} ({native.as_shell(native.commands_to_create((VCAN,)))}; or pipebot vcan)"
    return None


@dataclass(frozen=True)
class Prebuilt:
    """What the SocketCAN tests use of a design: its document, hash and integers (for the bit-true model)."""

    doc: dict[str, Any]
    hash: str
    fixed: Any  # designer.fixedpoint.FixedPointDesign
    art: Artifacts
    design_json: Path


def prebuild(design: Any, folder: Path) -> Prebuilt:
    """Write ``design.json`` and the fixed-point design, and build the host program and SIL library into ``folder``.

    The fixed-point design is pickled (designer.fixedpoint needs neither scipy
    nor control), so the box need not import the designer's LQR to check
    torques against the bit-true model.
    """
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / "design.json", canonical_json(design.doc))
    (folder / "fixed.pickle").write_bytes(pickle.dumps((design.hash, design.fixed)))
    art = build_firmware(design.doc, folder / "build", "gcc", ("host", "sil"))
    return Prebuilt(design.doc, design.hash, design.fixed, art, folder / "design.json")


def prebuilt() -> Prebuilt | None:
    """The design and firmware of ``$PIPEBOT_PREBUILT`` (make finds them up to date), or None when unset."""
    where = os.environ.get(PREBUILT_ENV)
    if not where:
        return None
    folder = Path(where)
    doc = load_design(folder / "design.json")
    digest, fixed = pickle.loads((folder / "fixed.pickle").read_bytes())
    return Prebuilt(doc, digest, fixed, build_firmware(doc, folder / "build", "gcc", ("host", "sil")),
                    folder / "design.json")


def prebuilt_or_build(folder: Path) -> Prebuilt:
    """``$PIPEBOT_PREBUILT``'s firmware, or the paper design built into ``folder`` (a kernel with SocketCAN)."""
    got = prebuilt()
    if got is not None:
        return got
    from pipebot.designer import config
    from pipebot.designer.design import make_design
    return prebuild(make_design(config.load(preset="paper")), folder)
