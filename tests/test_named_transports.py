"""A transport the user named and that cannot run is an error; only the default set shrinks (issue 17).

Before: ``pipebot faults --transports sil,pil`` without QEMU left pil out with a note and exited 0, so a CI
job that asked for pil went green without it; ``pipebot reproduce`` the same. The commands here run with a
PATH that holds every program of this machine's PATH but qemu-system-arm.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipebot.common.errors import UserError
from pipebot.hil.contract import transports

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 600.0


@pytest.fixture
def no_qemu_path(tmp_path: Path) -> str:
    """A PATH of one folder: a link to every program on this PATH except qemu-system-arm."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for folder in [str(Path(sys.executable).parent), *os.environ.get("PATH", "").split(os.pathsep)]:
        if not folder or not Path(folder).is_dir():
            continue
        for prog in Path(folder).iterdir():
            link = bin_dir / prog.name
            if prog.name.startswith("qemu-system-arm") or link.exists() or link.is_symlink():
                continue
            link.symlink_to(prog)
    return str(bin_dir)


def pipebot(path: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], env={**os.environ, "PATH": path}, cwd=cwd, capture_output=True,
                          text=True, timeout=TIMEOUT_S)


def test_choose_refuses_a_named_transport_that_cannot_run_and_shrinks_the_default():
    def why_not(t: str) -> str | None:
        return "qemu-system-arm is not installed (apt-get install qemu-system-arm)" if t == "pil" else None

    assert transports.choose(None, ["sil", "pil"], why_not) == (
        ["sil"], ["pil column left out: qemu-system-arm is not installed (apt-get install qemu-system-arm)"])
    assert transports.choose(["sil", "serial"], ["sil", "pil"], why_not) == (["sil", "serial"], [])
    with pytest.raises(UserError, match=r"^--transports sil,pil: pil cannot run here: qemu-system-arm is not "
                                        r"installed \(apt-get install qemu-system-arm\); install it, or leave pil out$"):
        transports.choose(["sil", "pil"], ["sil"], why_not)


def test_pil_missing_names_every_missing_tool_in_one_apt_line(no_qemu_path, monkeypatch):
    monkeypatch.setenv("PATH", no_qemu_path)
    assert transports.pil_missing() == ("qemu-system-arm is not installed "
                                        "(apt-get install --no-install-recommends qemu-system-arm)")
    monkeypatch.setenv("PATH", str(Path(no_qemu_path).parent))  # nothing at all
    assert transports.pil_missing() == ("qemu-system-arm and arm-none-eabi-gcc are not installed (apt-get install "
                                        "--no-install-recommends qemu-system-arm gcc-arm-none-eabi libnewlib-arm-none-eabi)")


@pytest.mark.parametrize("command", ["faults", "reproduce"])
def test_a_named_transport_that_cannot_run_is_exit_2_in_one_line(command, no_qemu_path, tmp_path):
    out = tmp_path / "out"
    proc = pipebot(no_qemu_path, command, "--transports", "sil,pil", "-o", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stderr == (f"pipebot {command}: --transports sil,pil: pil cannot run here: qemu-system-arm is not "
                           "installed (apt-get install --no-install-recommends qemu-system-arm); install it, or "
                           "leave pil out\n")
    assert not (out / "build").exists()  # refused before anything was designed or built


def test_the_default_set_shrinks_with_a_note(no_qemu_path, tmp_path):
    out = tmp_path / "out"
    proc = pipebot(no_qemu_path, "faults", "--scenarios", "imu-loss", "--json", "-o", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "pil column left out: qemu-system-arm is not installed" in proc.stderr
    table = json.loads(proc.stdout)
    assert table["transports"] == ["sil", "serial", "can"] and any("pil column left out" in n for n in table["notes"])
