"""One import name: an install of pipebot puts ``pipebot`` into site-packages and nothing else of ours.

The folders designer/, hil/, common/, templates/ and firmware/ stay at the top of the repository and
install as ``pipebot.designer`` and so on (pyproject.toml's package-dir). Found in issue 16: the wheel
installed five top-level names, ``designer`` among them, which is another distribution's import name.
Also found in issue 9: a package missing from the list (hil.faults) is missing from a non-editable install.
"""
from __future__ import annotations

import csv
import io
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import ctools

PYPROJECT = tomllib.loads((ctools.REPO / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
# the source folders a package name maps to (pyproject's package-dir; pipebot itself is ./pipebot)
FOLDERS = {"pipebot": "pipebot", **{name: folder for name, folder in SETUPTOOLS["package-dir"].items()}}
BUILD_TIMEOUT_S = 300.0


def tree_packages() -> set[str]:
    """Every Python package of the source tree, under its installed name."""
    found = set()
    for name, folder in FOLDERS.items():
        for init in (ctools.REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ctools.REPO / folder).parts
            found.add(".".join((name, *rel)))
    return found


def test_every_package_in_the_tree_is_installed_under_pipebot():
    listed = set(SETUPTOOLS["packages"])
    assert tree_packages() - listed == set(), "packages of the tree missing from pyproject.toml's list"
    assert {p.split(".")[0] for p in listed} == {"pipebot"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built as `pip install .` builds it (isolated), from a copy: a build writes build/ beside its sources."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", *FOLDERS.values()):
        here = ctools.REPO / name
        if here.is_dir():
            shutil.copytree(here, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(here, src / name)
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(out), str(src)], capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-2000:]
    (found,) = out.glob("pipebot-*.whl")
    return found


def test_the_wheel_holds_pipebot_and_its_dist_info_alone(wheel):
    with zipfile.ZipFile(wheel) as z:
        record = next(n for n in z.namelist() if n.endswith(".dist-info/RECORD"))
        paths = [row[0] for row in csv.reader(io.StringIO(z.read(record).decode()))]
    tops = {p.split("/")[0] for p in paths}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"pipebot"}
    # the package data the CLI needs from an install: templates, firmware sources, presets, scenarios
    for needed in ("pipebot/templates/pb_design.h.j2", "pipebot/firmware/core/pb_control.c",
                   "pipebot/firmware/Makefile", "pipebot/designer/presets/paper.toml",
                   "pipebot/hil/robot/scenarios/paper-3.toml", "pipebot/hil/sweep/specs/roa.toml",
                   "pipebot/firmware/app/pb_app.c"):
        assert needed in paths
    # the batch loop's C (hil/batch/build.py builds it from an install too), every file of it
    batch_c = sorted(f"pipebot/hil/batch/c/{p.name}" for p in (ctools.REPO / "hil" / "batch" / "c").glob("*.[ch]"))
    assert "pipebot/hil/batch/c/pb_sil_batch.c" in batch_c and set(batch_c) <= set(paths)


def test_a_fresh_venv_with_the_wheel_imports_pipebot_and_nothing_else_of_ours(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = subprocess.run([venv / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True, timeout=60).stdout.strip()
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--target", site,
                        str(wheel)], capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert r.returncode == 0, r.stderr[-2000:]
    probe = ("import importlib, sys\n"
             "for name in ('designer', 'hil', 'pipebot_templates', 'pipebot_firmware', 'common'):\n"
             "    try:\n        importlib.import_module(name)\n    except ImportError:\n        continue\n"
             "    sys.exit(f'{name} is importable')\n"
             "import pipebot.hil, pipebot.designer, pipebot.common, pipebot.templates, pipebot.firmware\n"
             "print(pipebot.designer.__file__)\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    r = subprocess.run([venv / "bin" / "python", "-c", probe], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert Path(r.stdout.strip()).is_relative_to(Path(site) / "pipebot")


def test_a_checkout_on_the_path_imports_its_own_folders_under_pipebot(tmp_path):
    """Not installed (``python -S``: no site-packages), a checkout's top on sys.path still gives pipebot.*:
    pipebot/__init__.py searches the repository's top for designer/, hil/, common/, templates/, firmware/."""
    probe = ("import sys; sys.path.insert(0, sys.argv[1])\n"
             "import pipebot.designer, pipebot.hil.contract.transports, pipebot.common.errors, pipebot.templates\n"
             "print(pipebot.designer.__file__); print(pipebot.templates.__file__)\n")
    r = subprocess.run([sys.executable, "-S", "-c", probe, str(ctools.REPO)], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    designer, templates = (Path(line) for line in r.stdout.split())
    assert designer == ctools.REPO / "designer" / "__init__.py"
    assert templates == ctools.REPO / "templates" / "__init__.py"
