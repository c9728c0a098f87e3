"""An output folder that cannot be written is one line and exit 2, for every command that runs (issue 17).

Before: ``pipebot hil``, ``reproduce``, ``sweep`` and ``faults`` printed a traceback and exited 1 (which CI
reads as "a check failed"). Root ignores permission bits, so the folders here are unwritable in ways that
hold for root too: a path under a regular file (ENOTDIR), and a read-only bind mount in a mount namespace of
the command's own (EROFS, ``unshare -m``: skipped, saying so, where this machine does not allow it).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipebot.designer.design_file import canonical_json

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 300.0


@pytest.fixture(scope="module")
def design_args(paper_design, tmp_path_factory) -> list[str]:
    folder = tmp_path_factory.mktemp("design")
    (folder / "design.json").write_text(canonical_json(paper_design.doc))
    return ["--design", str(folder / "design.json"), "--build-dir", str(folder / "build")]


def command(name: str, out: Path, design_args: list[str]) -> list[str]:
    """``pipebot NAME`` writing into ``out``: each as short as it can be (the folder is refused before it runs)."""
    return {
        "hil": ["hil", *design_args, "--plots", "none", "--set", "duration_s=0.05", "-o", str(out)],
        "reproduce": ["reproduce", "--transports", "sil", "-o", str(out)],
        "faults": ["faults", "--transports", "sil", "--scenarios", "imu-loss", "-o", str(out)],
        "sweep": ["sweep", "roa", "-o", str(out)],
    }[name]


def assert_one_line(proc: subprocess.CompletedProcess, name: str, out: Path, reason: str) -> None:
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-3000:]
    lines = proc.stderr.splitlines()
    assert "Traceback" not in proc.stderr and lines, proc.stderr
    # the error is the last line (sweep says its estimate first, on a line of its own)
    assert [line for line in lines if line.startswith("pipebot ")] == lines[-1:], proc.stderr
    assert lines[-1].startswith(f"pipebot {name}: cannot write the "), proc.stderr
    assert lines[-1].endswith(f" {out}: {reason}; choose another with -o"), proc.stderr


COMMANDS = ["hil", "reproduce", "faults", "sweep"]


@pytest.mark.parametrize("name", COMMANDS)
def test_an_output_under_a_file_is_one_line_and_exit_2(name, design_args, tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder\n")
    out = a_file / "out"
    proc = subprocess.run([*CLI, *command(name, out, design_args)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=TIMEOUT_S)
    assert_one_line(proc, name, out, "Not a directory")
    assert a_file.read_text() == "not a folder\n"


def _unshare_missing() -> str | None:
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return "unshare or mount is not installed (util-linux, mount)"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount --bind / /mnt 2>/dev/null || mount --bind /tmp /tmp"],
                           capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        return f"this machine allows no mount namespace here (unshare -m: {probe.stderr.strip()[:120]})"
    return None


@pytest.fixture(scope="module")
def read_only_mounts() -> None:
    why = _unshare_missing()
    if why is not None:
        pytest.skip(why)


def run_read_only(folder: Path, argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``argv`` with ``folder`` bind-mounted read-only in a mount namespace of its own (gone when it ends)."""
    script = ('mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" "$1" && shift && exec "$@"')
    return subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", str(folder), *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=TIMEOUT_S)


@pytest.mark.parametrize("name", COMMANDS)
def test_an_output_on_a_read_only_mount_is_one_line_and_exit_2(name, design_args, tmp_path, read_only_mounts):
    ro = tmp_path / "ro"
    ro.mkdir()
    out = ro / "out"
    proc = run_read_only(ro, [*CLI, *command(name, out, design_args)], tmp_path)
    assert_one_line(proc, name, out, "Read-only file system")


def test_an_existing_run_folder_on_a_read_only_mount_is_one_line_and_exit_2(design_args, tmp_path, read_only_mounts):
    ro = tmp_path / "ro"
    (ro / "run").mkdir(parents=True)
    (ro / "run" / "metrics.json").write_text("{}\n")  # an earlier run's: kept as it was
    proc = run_read_only(ro, [*CLI, *command("hil", ro / "run", design_args)], tmp_path)
    assert_one_line(proc, "hil", ro / "run", "Read-only file system")
    assert (ro / "run" / "metrics.json").read_text() == "{}\n"
    assert sorted(os.listdir(ro / "run")) == ["metrics.json"]
