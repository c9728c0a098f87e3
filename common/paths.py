"""Where pipebot writes by default, relative to the working directory.

``build/pipebot/``: under the ``build/`` that users already ignore, but in a folder that setuptools
never writes (it uses ``build/lib``, ``build/bdist.*``, ``build/temp.*`` and ``build/scripts-*``), so a
``pip install .`` from the source tree and a ``pipebot design`` beside it cannot touch each other's
files, and clearing one leaves the other (tests/test_default_paths.py).
"""
from __future__ import annotations

from pathlib import Path

DEFAULT_BUILD_DIR = Path("build") / "pipebot"
"""design.json, generated/ and the firmware builds, unless a command is given another folder."""

DEFAULT_DESIGN = DEFAULT_BUILD_DIR / "design.json"
"""What `pipebot design` writes and `generate`, `build` and `hil` read by default."""

DEFAULT_GENERATED = DEFAULT_BUILD_DIR / "generated"
"""What `pipebot generate` writes by default."""
