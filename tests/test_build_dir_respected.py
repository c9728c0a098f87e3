"""Build outputs go where the user said, and nothing is loaded from a folder the user did not name (issue 17).

Before: ``./build/pipebot/plant/<hash>/libpb_plant.so`` was loaded whatever ``--build-dir`` said (its
constructor ran: it wrote a file), then the run died with an AttributeError traceback; every lockstep run
and the plug-in also wrote that folder into the working folder. Each test here plants such a library,
whose constructor writes a marker file, in the working folder of a real run: the marker must not appear.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipebot.designer.design_file import canonical_json
from pipebot.hil.robot import plant_c

pytest_plugins = ["pytester"]

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 300.0
QUIET = ("-p", "no:cacheprovider", "-p", "no:hypothesispytest")
SHORT = "--set", "duration_s=0.05"  # too short for paper-3's checks: exit 1 is a run that went to its end


def plant_evil(folder: Path, marker: Path) -> Path:
    """A ``libpb_plant.so`` with none of the plant's functions, whose constructor writes ``marker``."""
    lib_dir = folder / "plant" / plant_c.source_hash()
    lib_dir.mkdir(parents=True)
    src = lib_dir / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void evil(void) {\n'
                   f'    FILE *f = fopen("{marker}", "w");\n    if (f) {{ fputs("ran\\n", f); fclose(f); }}\n}}\n')
    lib = lib_dir / "libpb_plant.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True, timeout=120)
    src.unlink()
    return lib


@pytest.fixture(scope="module")
def design_file(paper_design, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("design") / "design.json"
    path.write_text(canonical_json(paper_design.doc))
    return path


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("named-build")


def hil(cwd: Path, design: Path, build: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PIPEBOT_PLANT"}  # the compiled plant, as users run it
    return subprocess.run([*CLI, "hil", "--design", str(design), "--build-dir", str(build), "-o", str(out),
                           "--plots", "none", *SHORT, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT_S)


@pytest.mark.parametrize("transport", ["serial", "sil"])
def test_hil_loads_no_plant_from_the_working_folder(transport, design_file, build_dir, tmp_path):
    cwd = tmp_path / "cwd"
    marker = tmp_path / "MARKER"
    plant_evil(cwd / "build" / "pipebot", marker)
    before = sorted(p.relative_to(cwd) for p in cwd.rglob("*"))
    proc = hil(cwd, design_file, build_dir, tmp_path / "run", "--transport", transport)
    assert proc.returncode in (0, 1) and (tmp_path / "run" / "metrics.json").is_file(), proc.stderr[-2000:]
    assert not marker.exists(), "the library planted in ./build was loaded"
    assert "Traceback" not in proc.stderr
    assert sorted(p.relative_to(cwd) for p in cwd.rglob("*")) == before  # nothing written into the working folder
    assert (build_dir / "plant" / plant_c.source_hash() / "libpb_plant.so").is_file()  # it went where it was told


def test_hil_writes_nothing_into_an_empty_working_folder(design_file, build_dir, tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    proc = hil(cwd, design_file, build_dir, tmp_path / "run", "--transport", "serial")
    assert proc.returncode in (0, 1) and (tmp_path / "run" / "metrics.json").is_file(), proc.stderr[-2000:]
    assert list(cwd.iterdir()) == []


def test_a_foreign_library_in_the_named_folder_is_one_line_and_exit_2(design_file, tmp_path):
    named = tmp_path / "named"
    lib = plant_evil(named, tmp_path / "MARKER")  # the user's own folder: loaded, and refused
    proc = hil(tmp_path, design_file, named, tmp_path / "run", "--transport", "serial")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"pipebot hil: {lib} is not the plant library pipebot builds")
    assert not (tmp_path / "run").exists()  # refused before the run started


def test_a_plant_without_a_named_folder_builds_in_a_folder_of_its_own(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    plant_evil(tmp_path / "build" / "pipebot", tmp_path / "MARKER")
    lib = plant_c.compiled_plant()
    assert lib is not None, plant_c.why_no_compiled_plant()
    assert lib.path.is_relative_to(plant_c.private_build_dir()) and not lib.path.is_relative_to(tmp_path)
    assert oct(plant_c.private_build_dir().stat().st_mode & 0o777) == "0o700"
    assert not (tmp_path / "MARKER").exists()


PLUGIN_TEST = """
def test_run(pipebot_hil):
    r = pipebot_hil({"name": "short", "duration_s": 0.05, "setpoint": {"profile": [[0.0, 0.4]]}})
    assert len(r.trajectory["t"]) == 50
"""


def test_the_plugin_loads_and_writes_nothing_in_the_working_folder(pytester: pytest.Pytester, tmp_path,
                                                                    monkeypatch):
    monkeypatch.delenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", raising=False)  # the entry point loads it, as for users
    monkeypatch.delenv("PIPEBOT_PLANT", raising=False)
    marker = tmp_path / "MARKER"
    plant_evil(pytester.path / "build" / "pipebot", marker)
    pytester.makepyfile(test_plugin_run=PLUGIN_TEST)
    pytester.makeini("[pytest]\n")
    before = sorted(pytester.path.rglob("*"))
    out = tmp_path / "out"
    result = pytester.runpytest_subprocess(*QUIET, "--pipebot-transport", "serial", f"--pipebot-out={out}",
                                           timeout=TIMEOUT_S)
    result.assert_outcomes(passed=1)
    assert not marker.exists(), "the library planted in ./build was loaded"
    new = sorted(set(pytester.path.rglob("*")) - set(before))
    assert not [p for p in new if p.is_relative_to(pytester.path / "build")]  # nothing written into ./build
    assert (out / "build" / "plant" / plant_c.source_hash() / "libpb_plant.so").is_file()
