"""pipebot: from the LQR+PID controller of an under-actuated in-pipe robot to tested fixed-point firmware.

The one import name of the project (DESIGN.md, "Layout"). Its floors, from the bottom
(docs/architecture.md):

- ``pipebot.common``: errors, files and paths, the TOML checks that designer and hil share;
- ``pipebot.designer``: config, model, LQR, PID, fixed point, bit-true model, codegen;
- ``pipebot.hil``: the harness, in floors of its own, its run contract at the bottom;
- ``pipebot.cli``, ``pipebot.commands``, ``pipebot.pytest_plugin``: the command line and the plug-in.

``pipebot.templates`` and ``pipebot.firmware`` are package data (the Jinja2 templates and the C sources).
This module itself imports nothing of the project, so every floor may import it.
"""
from pathlib import Path as _Path

__version__ = "0.1.0"
__all__ = ["__version__"]

# Installed, the sub-packages lie inside this folder. In a checkout they stand beside it, at the top
# of the repository (designer/, hil/, templates/, firmware/, common/), where the README's layout shows them;
# searching the repository's top too lets ``python -m pipebot`` and the benchmarks run from a checkout.
_HERE = _Path(__file__).resolve().parent
if not (_HERE / "designer").is_dir() and (_HERE.parent / "designer" / "__init__.py").is_file():
    __path__.append(str(_HERE.parent))  # noqa: F821 - a package's own __path__
