"""Building the batched engine's library: the firmware's SIL sources, the batch loop and the plant, in one .so.

The batch loop's C (plant, sensors, lockstep loop: harness code) lives beside this module in
hil/batch/c/ and is package data of ``pipebot.hil.batch``, so an installed pipebot builds the
library too. It is compiled by firmware/Makefile's ``batch`` target, with the firmware's own
sources and flags, given that folder as ``BATCH_DIR`` (the firmware includes none of it).
"""
from __future__ import annotations

import importlib.resources
import shutil
from pathlib import Path
from typing import Any

from pipebot.common.errors import UserError
from pipebot.common.paths import DEFAULT_BUILD_DIR
from pipebot.designer.firmware_build import ctrl_make_args, ensure_generated, run_make

LIBRARY = "libpipebot_batch.so"


def batch_sources_dir() -> Path:
    """The batch loop's C sources (hil/batch/c; package data of ``pipebot.hil.batch``)."""
    return Path(str(importlib.resources.files("pipebot.hil.batch") / "c"))


def build_batch_library(doc: dict[str, Any], plant_dir: str | Path, plant_cflags: tuple[str, ...] | list[str],
                        build_dir: str | Path = DEFAULT_BUILD_DIR, cc: str = "gcc", ctrl: str = "design") -> Path:
    """The batched engine's library, ``build_dir/fw-CC/libpipebot_batch.so`` (make's ``batch`` target).

    The SIL library's sources (firmware core, app, codec, ``ports/sil/pb_sil.c``) plus the batch
    loop (:func:`batch_sources_dir`) and the plant model ``plant_dir/pb_plant_model.c``, compiled
    with ``plant_cflags``. The caller writes that folder (hil/batch/clib.py, with
    hil/robot/plant_c.py). Regenerates ``build_dir/generated`` when it is not from ``doc``; make
    rebuilds only what changed, like the SIL library.

    Parameters
    ----------
    doc : dict
        ``design.json`` as a dict.
    plant_dir : str or Path
        The folder with the generated pb_plant_model.c and .h.
    plant_cflags : sequence of str
        The plant's compile flags (hil/robot/plant_c.py CFLAGS_PLANT).
    build_dir : str or Path
        The build folder (``pipebot build``'s ``--build-dir``).
    cc : str
        The compiler.
    ctrl : str
        The control step the application calls: "design" (default) or "generic".

    Returns
    -------
    Path
        The library.

    Raises
    ------
    UserError
        When the compiler is missing or the build fails.
    """
    suffix, ctrl_args = ctrl_make_args(ctrl)
    build = Path(build_dir).resolve()
    gen, _ = ensure_generated(doc, build)
    if shutil.which(cc) is None:
        raise UserError(f"--cc {cc}: no such compiler on PATH; install it or choose gcc/clang")
    out = build / f"fw-{Path(cc).name}{suffix}"
    run_make(build, gen, out, [f"CC={cc}", *ctrl_args, f"BATCH_DIR={batch_sources_dir().resolve()}",
                               f"PLANT={Path(plant_dir).resolve()}", "PLANT_CFLAGS=" + " ".join(plant_cflags),
                               "batch"], f"(batch library) with {cc}")
    return out / LIBRARY
