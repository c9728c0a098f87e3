"""Nothing pipebot starts outlives it, even when pipebot is killed with SIGKILL (no handler, no ``finally``).

Each test starts a real command in a subprocess (``pipebot hil`` over serial and pil, ``pipebot reproduce``
and ``pipebot sweep`` with a pool of workers, ``pipebot vcan`` with its user-mode Linux box), waits until the
child it is about (the host firmware and the figure process, QEMU, a worker's firmware, the box's kernel)
exists, found by the parent pid in /proc/<pid>/stat, notes every descendant, SIGKILLs the command and asserts
that every one of them is gone within :data:`GONE_WITHIN_S`. Before common/child_process.py, the host
firmware (in a session of its own) and QEMU ran on for ever, and so did a pool's workers, the figure process
and the box's helper processes.

The host program also ties itself to the parent named in PIPEBOT_PARENT_PID (its own prctl, for the case
where it is started without Python's help): tested with a shell as that parent.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import build_firmware

GONE_WITHIN_S = 5.0
"""How long the descendants may take to go after the SIGKILL (the kernel's death signal is immediate; the
box's group watcher looks every 0.2 s)."""
START_TIMEOUT_S = 240.0
"""The longest wait for the child to appear (reproduce designs and builds first, on a loaded machine)."""


def _stat(pid: int) -> tuple[int, str] | None:
    """(ppid, state) of ``pid``, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = text.rsplit(")", 1)[1].split()
    return int(fields[1]), fields[0]


def _exe(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/exe").resolve().name
    except OSError:
        return ""


def descendants(root: int) -> dict[int, str]:
    """Every live process under ``root`` (by parent pid, read from /proc), with its executable's name."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[1] != "Z":
                parents.setdefault(st[0], []).append(int(entry))
    out: dict[int, str] = {}
    todo = [root]
    while todo:
        for child in parents.get(todo.pop(), []):
            if child not in out:
                out[child] = _exe(child)
                todo.append(child)
    return out


def alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[1] != "Z"


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pipebot", *args], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def wait_for(proc: subprocess.Popen, want, what: str) -> dict[int, str]:
    """The descendants of ``proc`` once ``want(descendants)`` holds (bounded)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            said = proc.stderr.read().decode()[-2000:] if proc.stderr is not None else ""
            raise AssertionError(f"the command ended (status {proc.returncode}) before {what} appeared: {said}")
        found = descendants(proc.pid)
        if want(found):
            return found
        time.sleep(0.02)
    proc.kill()
    proc.wait(10)
    raise AssertionError(f"no {what} within {START_TIMEOUT_S:g} s")


def kill_and_check(proc: subprocess.Popen, found: dict[int, str]) -> None:
    """SIGKILL ``proc``; every descendant noted (and any born meanwhile) is gone within GONE_WITHIN_S."""
    found = {**found, **descendants(proc.pid)}
    proc.kill()
    proc.wait(10)
    if proc.stderr is not None:
        proc.stderr.close()
    deadline = time.monotonic() + GONE_WITHIN_S
    left = found
    while time.monotonic() < deadline:
        left = {p: n for p, n in found.items() if alive(p)}
        if not left:
            return
        time.sleep(0.05)
    for pid in left:  # leave nothing behind for the other tests, then fail
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    raise AssertionError(f"alive {GONE_WITHIN_S:g} s after pipebot was killed: {left}")


@pytest.fixture(scope="module")
def built(paper_design, tmp_path_factory):
    root = tmp_path_factory.mktemp("die-with-parent")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    art = build_firmware(paper_design.doc, root / "build", "gcc")
    text = (Path(__file__).parents[1] / "hil/robot/scenarios/paper-3.toml").read_text()
    (root / "long.toml").write_text(text.replace('name = "paper-3"', 'name = "long"')
                                    .replace("duration_s = 2.0", "duration_s = 60.0"))
    return root, art


def hil_args(root: Path, transport: str, plots: str = "none") -> list[str]:
    return ["hil", "--design", str(root / "design.json"), "--build-dir", str(root / "build"), "--scenario",
            str(root / "long.toml"), "--transport", transport, "--plots", plots, "-o", str(root / f"run-{transport}")]


def test_the_serial_host_firmware_and_the_figure_process_die_with_a_killed_hil(built):
    root, _ = built
    proc = start(hil_args(root, "serial", plots="all"), root)
    # the host firmware, and the figure process (a forked python) that draws once the run ends
    found = wait_for(proc, lambda d: "pipebot-fw" in d.values()
                     and any(n.startswith("python") for n in d.values()), "host firmware and figure process")
    kill_and_check(proc, found)


@pytest.mark.skipif(shutil.which("qemu-system-arm") is None or shutil.which("arm-none-eabi-gcc") is None,
                    reason="pil needs qemu-system-arm and gcc-arm-none-eabi")
def test_qemu_dies_with_a_killed_hil(built, paper_design):
    root, _ = built
    build_firmware(paper_design.doc, root / "build", target="cortex-m3")
    proc = start(hil_args(root, "pil"), root)
    found = wait_for(proc, lambda d: "qemu-system-arm" in d.values(), "QEMU")
    kill_and_check(proc, found)


def test_the_pool_workers_and_their_firmware_die_with_a_killed_reproduce(tmp_path):
    proc = start(["reproduce", "--transports", "serial,sil", "-j", "2", "--plots", "none", "-o",
                  str(tmp_path / "rep")], tmp_path)
    # a worker (a python child) running a firmware of its own (a grandchild)
    found = wait_for(proc, lambda d: "pipebot-fw" in d.values() and
                     sum(1 for n in d.values() if n.startswith("python")) >= 2, "worker with a firmware")
    kill_and_check(proc, found)


def test_the_sweep_workers_and_their_firmware_die_with_a_killed_sweep(tmp_path):
    proc = start(["sweep", "monte-carlo", "--workers", "2", "--engine", "serial", "--plots", "none", "-o",
                  str(tmp_path / "sweep")], tmp_path)
    found = wait_for(proc, lambda d: "pipebot-fw" in d.values() and
                     sum(1 for n in d.values() if n.startswith("python")) >= 2, "worker with a firmware")
    kill_and_check(proc, found)


@pytest.mark.skipif(shutil.which("linux") is None, reason="the vcan box needs user-mode-linux")
def test_the_vcan_box_and_its_helpers_die_with_a_killed_vcan(tmp_path):
    ready = tmp_path / "inside"
    proc = start(["vcan", "--mode", "box", "--", "sh", "-c", f'touch "{ready}"; sleep 120'], tmp_path)
    # the kernel and the helper processes it makes (all linux.uml on the host, as are the processes inside),
    # once the command inside runs (the box sees the host's files: hostfs)
    found = wait_for(proc, lambda d: ready.exists() and sum(1 for n in d.values() if n.startswith("linux")) >= 3,
                     "box running the command")
    kill_and_check(proc, found)


def test_the_host_program_ties_itself_to_the_parent_it_is_given(built):
    """Without Python's preexec: a shell starts the program naming itself as the parent, and is killed."""
    root, art = built
    shell = subprocess.Popen(["sh", "-c", f'PIPEBOT_PARENT_PID=$$ "{art.host_program}" & wait'],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    found = wait_for(shell, lambda d: "pipebot-fw" in d.values(), "host firmware")
    kill_and_check(shell, found)


def test_the_host_program_exits_at_once_when_its_parent_is_already_gone(built):
    """The race the prctl alone misses: the parent died before the program asked (a pid that is not its
    parent stands for it); it exits 3 with one line instead of serving for ever."""
    _, art = built
    env = {**os.environ, "PIPEBOT_PARENT_PID": "1"}
    done = subprocess.run([str(art.host_program)], env=env, capture_output=True, text=True, timeout=10)
    assert done.returncode == 3, done
    assert done.stderr.strip() == "pipebot-fw: the harness that started it (PIPEBOT_PARENT_PID) is gone"
    assert done.stdout == ""
