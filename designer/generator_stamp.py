"""Which generator rendered a ``generated/`` folder: a hash of the templates and the designer's modules.

The design hash alone does not say that a generated folder is current. After an upgrade of pipebot (a new
message in designer/wire.py, a changed template) a build folder rendered by the old generator has the same
design hash and stale headers, and the next build compiles them. :func:`pipebot.designer.codegen.generate`
stamps every folder it writes with :func:`fingerprint`; :func:`pipebot.designer.firmware_build.ensure_generated`
renders again when the stamp is missing or another. Reading the ~40 sources costs about a millisecond and
imports nothing (no jinja2 on the build's fast path).
"""
from __future__ import annotations

import hashlib
import importlib.resources
from pathlib import Path

STAMP = ".generator"
"""The stamp's file name inside the generated folder (hidden: not one of the generated sources)."""

_SOURCES = ("pipebot.templates", "pipebot.designer")


def fingerprint() -> str:
    """SHA-256 over the name and bytes of every ``*.j2`` template and ``*.py`` module of the designer."""
    h = hashlib.sha256()
    for package in _SOURCES:
        for entry in sorted(importlib.resources.files(package).iterdir(), key=lambda e: e.name):
            if entry.name.endswith((".j2", ".py")):
                h.update(entry.name.encode() + b"\0" + entry.read_bytes() + b"\0")
    return h.hexdigest()


def current(gen_dir: Path) -> bool:
    """True when ``gen_dir`` was stamped by this generator."""
    try:
        return (Path(gen_dir) / STAMP).read_text() == fingerprint()
    except OSError:
        return False


def stamp(gen_dir: Path) -> None:
    """Stamp ``gen_dir`` with this generator's :func:`fingerprint` (through a temporary file and a rename)."""
    from pipebot.common.fileio import write_atomic

    write_atomic(Path(gen_dir) / STAMP, fingerprint())
