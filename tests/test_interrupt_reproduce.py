"""Ctrl-C stops at once, in one line: ``pipebot reproduce``'s pool, any command while it imports, ``pipebot vcan``.

The signal is sent as a terminal sends it: SIGINT to the command's whole process group (the command runs
in a session of its own here). Before the fix, a Ctrl-C in ``pipebot reproduce`` let the workers start and
finish the runs still queued (12 of 14 ran after it; 130 came 50 s later) and wrote no table; a Ctrl-C while
the commands were imported, or in ``pipebot vcan``, printed a traceback.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_die_with_parent import alive, descendants

START_TIMEOUT_S = 300.0
"""Until the first run has started: reproduce designs and builds first, on a loaded machine."""
STOP_WITHIN_S = 10.0
"""From the Ctrl-C to the exit status (the issue asks for a second or two; CI machines are loaded)."""
NOT_RUN = "not run: interrupted"


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "pipebot", *args], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def ctrl_c(proc: subprocess.Popen) -> float:
    """SIGINT to the whole group, as a terminal's Ctrl-C; the time it was sent."""
    os.killpg(proc.pid, signal.SIGINT)
    return time.monotonic()


def run_folders(out: Path) -> set[str]:
    return {p.parent.name for p in (out / "runs").glob("*/trajectories.csv")}


@pytest.mark.alone
def test_ctrl_c_stops_reproduce_at_once_writes_the_table_of_what_ran_and_exits_130(tmp_path):
    out = tmp_path / "rep"
    proc = start(["reproduce", "--transports", "serial,sil", "-j", "2", "--plots", "none", "-o", str(out)], tmp_path)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not run_folders(out):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no run started in time"
        time.sleep(0.01)
    time.sleep(0.3)  # the runs under way, the rest queued
    before = run_folders(out)
    children = descendants(proc.pid)
    sent = ctrl_c(proc)
    stdout, stderr = proc.communicate(timeout=60)
    took = time.monotonic() - sent
    assert proc.returncode == 130, stderr
    assert took < STOP_WITHIN_S, f"exit {took:.1f} s after the Ctrl-C"
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("pipebot reproduce: interrupted by SIGINT") and "reproduction.md" in last, stderr
    # no run started after the Ctrl-C: a folder that was not there before it is one the signal stopped
    for name in run_folders(out) - before:
        m = json.loads((out / "runs" / name / "metrics.json").read_text())
        assert m["interrupted_by"] == "SIGINT", (name, m["error"])
    # the table of what ran
    table = json.loads((out / "reproduction.json").read_text())
    assert table["interrupted_by"] == "SIGINT"
    cells = [r["measured"].get(t) for r in table["rows"] for t in ("serial", "sil")]
    assert NOT_RUN in cells
    md = (out / "reproduction.md").read_text()
    assert NOT_RUN in md and "interrupted by SIGINT" in md
    assert not (out / "report.html").exists() or (out / "report.html").stat().st_mtime < sent
    for row in table["rows"]:
        ran = [t for t in ("serial", "sil") if row["measured"].get(t) not in (NOT_RUN, None)]
        if row["claim"].startswith("paper-") and not ran:
            assert row["verdict"] == NOT_RUN, row
    # every run that finished before the signal is in the table, with its figures
    finished = [n for n in run_folders(out)
                if json.loads((out / "runs" / n / "metrics.json").read_text())["error"] is None]
    for n in finished:
        scenario, transport = n.rsplit("-", 1)
        assert any(r["claim"].startswith(scenario + ":") and r["measured"][transport] != NOT_RUN
                   for r in table["rows"]), n
    time.sleep(0.5)
    assert not [p for p in children if alive(p)], "a process outlived the Ctrl-C"


@pytest.mark.parametrize("delay", [0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8])
def test_ctrl_c_while_a_command_starts_is_one_line_and_130(tmp_path, delay):
    """``pipebot design`` imports the designer's numerics (python-control, scipy: a second or more), during
    which the Ctrl-C falls: ``delay`` after ``pipebot.cli`` is imported (``-X importtime`` says when).

    Earlier, while the interpreter itself starts (its site module), nothing of pipebot runs yet: a Ctrl-C
    there is CPython's own (a fatal error), which no program can catch; the test starts after it.
    """
    proc = subprocess.Popen([sys.executable, "-X", "importtime", "-m", "pipebot", "design", "-o", str(tmp_path)],
                            cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    lines: list[str] = []
    deadline = time.monotonic() + 60
    for line in proc.stderr:  # the import lines come as each import ends
        lines.append(line)
        if line.rstrip().endswith("| pipebot.cli"):
            break
        assert time.monotonic() < deadline, "pipebot.cli not imported in time"
    time.sleep(delay)
    ctrl_c(proc)
    rest, _ = proc.communicate(timeout=60)[::-1]
    said = [ln for ln in "".join(lines).splitlines() + rest.splitlines() if not ln.startswith("import time:")]
    if proc.returncode == 0:
        pytest.skip(f"the command finished within {delay} s: nothing to interrupt")
    assert "Traceback" not in "\n".join(said), said
    assert proc.returncode == 130, (proc.returncode, said)
    assert said == ["pipebot: interrupted"] or said == ["pipebot design: interrupted"], said


@pytest.mark.skipif(shutil.which("linux") is None, reason="the vcan box needs user-mode-linux")
def test_ctrl_c_in_vcan_stops_the_box_in_one_line(tmp_path):
    ready = tmp_path / "inside"
    proc = start(["vcan", "--mode", "box", "--", "sh", "-c", f'touch "{ready}"; sleep 120'], tmp_path)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not ready.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the box did not run the command in time"
        time.sleep(0.05)
    children = descendants(proc.pid)
    sent = ctrl_c(proc)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert time.monotonic() - sent < STOP_WITHIN_S
    assert "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1] == "pipebot vcan: interrupted", stderr
    time.sleep(0.5)
    assert not [p for p in children if alive(p)], "a process of the box outlived the Ctrl-C"


def test_vcan_refuses_a_timeout_that_is_not_a_positive_number(tmp_path):
    for bad in ("nan", "inf", "-1", "0"):
        done = subprocess.run([sys.executable, "-m", "pipebot", "vcan", f"--timeout={bad}", "--", "true"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, (bad, done)
        assert done.stderr.strip().splitlines() == [
            f"pipebot vcan: --timeout {float(bad):g}: must be positive and finite (seconds, for example 600)"]
