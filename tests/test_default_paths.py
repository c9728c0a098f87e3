"""pipebot's default output folder cannot collide with what `pip install .` writes into build/.

setuptools builds a source tree in its ``build/`` (``build/lib``, ``build/bdist.<platform>``,
``build/temp.<platform>-<version>``, ``build/scripts-<version>``); pipebot writes under
``build/pipebot/`` (common/paths.py), so either can be cleared, rebuilt or go stale without touching
the other.
"""
from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from pipebot.designer.design_file import canonical_json
from pipebot.common.fileio import write_atomic
from pipebot.designer.firmware_build import build_firmware
from pipebot.common.paths import DEFAULT_BUILD_DIR, DEFAULT_DESIGN, DEFAULT_GENERATED
from pipebot.cli import build_parser

REPO = Path(__file__).resolve().parent.parent
PIP_TIMEOUT_S = 300.0
RUN_TIMEOUT_S = 120.0
SETUPTOOLS_FOLDERS = re.compile(r"^(lib|lib\..*|bdist\..*|temp\..*|scripts-.*)$")
"""What setuptools (build, build_py, build_ext, build_scripts, bdist_wheel) writes under build/."""


def test_the_default_folder_is_inside_build_but_none_setuptools_writes():
    assert DEFAULT_BUILD_DIR.parts[0] == "build" and len(DEFAULT_BUILD_DIR.parts) == 2
    assert not SETUPTOOLS_FOLDERS.match(DEFAULT_BUILD_DIR.parts[1])
    assert DEFAULT_DESIGN.parent == DEFAULT_GENERATED.parent == DEFAULT_BUILD_DIR


def test_every_command_and_the_makefile_default_to_that_one_folder():
    parser = build_parser()
    design = parser.parse_args(["design"])
    generate = parser.parse_args(["generate"])
    build = parser.parse_args(["build"])
    hil = parser.parse_args(["hil"])
    assert design.output == build.output == hil.build_dir == str(DEFAULT_BUILD_DIR)
    assert generate.design == build.design == hil.design == str(DEFAULT_DESIGN)
    assert generate.output == str(DEFAULT_GENERATED)
    import inspect
    assert inspect.signature(build_firmware).parameters["build_dir"].default == DEFAULT_BUILD_DIR
    # `make -C firmware` with no BUILD= builds what `pipebot generate` wrote by default
    makefile = (REPO / "firmware" / "Makefile").read_text()
    assert re.search(r"^BUILD \?= (\S+)$", makefile, re.M).group(1) == f"../{DEFAULT_BUILD_DIR.as_posix()}"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _run(cmd: list[str], cwd: Path, timeout: float) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    assert proc.returncode == 0, f"$ {' '.join(cmd)}\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}"


def test_pip_wheel_from_the_source_tree_and_pipebot_design_beside_it_leave_each_other_intact(paper_design, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "runs", "__pycache__",
                                                             "*.egg-info"))
    # what `pipebot design && pipebot generate` write there, without computing the design again
    write_atomic(src / DEFAULT_DESIGN, canonical_json(paper_design.doc))
    _run([sys.executable, "-m", "pipebot.cli", "generate"], src, RUN_TIMEOUT_S)
    ours = _snapshot(src / DEFAULT_BUILD_DIR)
    assert "design.json" in ours and "generated/pb_design.h" in ours
    # --no-build-isolation needs the `wheel` package beside setuptools in this environment; else pip
    # fetches setuptools into an isolated environment as the README's `pip install .` does
    isolation = ["--no-build-isolation"] if importlib.util.find_spec("wheel") else []
    _run([sys.executable, "-m", "pip", "wheel", ".", "-w", str(tmp_path / "wheels"), "--no-deps", "-q",
          *isolation], src, PIP_TIMEOUT_S)
    built = {p.name for p in (src / "build").iterdir()}
    assert "lib" in built and built - {"pipebot"}  # setuptools did write into build/ ...
    assert all(SETUPTOOLS_FOLDERS.match(name) for name in built - {"pipebot"}), built
    assert _snapshot(src / DEFAULT_BUILD_DIR) == ours  # ... and left pipebot's files as they were
    wheel = next((tmp_path / "wheels").glob("pipebot-*.whl"))
    assert not [n for n in zipfile.ZipFile(wheel).namelist() if "design.json" in n or n.startswith("build/")]
