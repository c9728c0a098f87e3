"""A run that ends badly still ends well: stop signals, a firmware that dies, the link budget.

Every test drives the real ``pipebot hil`` (and ``pipebot reproduce``) in a
subprocess against the real host firmware on a real pseudo-terminal, and
sends real signals. What must hold whatever ends the run: one line on
stderr, no traceback, a documented exit status, no firmware process left
behind, and a complete run folder (trajectories so far, metrics.json with
the real step count and wall time, junit.xml with an ``<error>``, the plot).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links import link_budget
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import FLUSH_EVERY_ROWS, Recorder
from pipebot.hil.runners.session import TransportOptions, budget_lines

LONG_STEPS = 10_000
RUN_TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def built(paper_design, tmp_path_factory):
    """design.json, the built firmware, and a 10 s scenario (long enough to be stopped anywhere)."""
    root = tmp_path_factory.mktemp("lifecycle")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    art = build_firmware(paper_design.doc, root, "gcc")
    text = (Path(__file__).parents[1] / "hil/robot/scenarios/paper-3.toml").read_text()
    text = text.replace('name = "paper-3"', 'name = "long"').replace("duration_s = 2.0", "duration_s = 10.0")
    (root / "long.toml").write_text(text)
    return root, art


def start_hil(built, out: Path, *extra: str, group: bool = False) -> subprocess.Popen:
    """``pipebot hil`` in a subprocess (``group``: in its own process group, as at a terminal)."""
    root, _ = built
    cmd = [sys.executable, "-m", "pipebot.cli", "hil", "--design", str(root / "design.json"),
           "--build-dir", str(root), "-o", str(out), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=group)


def children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def firmware_child(proc: subprocess.Popen, deadline: float) -> int:
    """The pid of the host firmware the harness started."""
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the harness ended before it started a firmware: {proc.communicate()}"
        for pid in children(proc.pid):
            try:
                if Path(f"/proc/{pid}/exe").resolve().name == "pipebot-fw":
                    return pid
            except OSError:
                continue
        time.sleep(0.01)
    raise AssertionError("the harness started no firmware in time")


def rows_on_disk(folder: Path) -> int:
    try:
        with open(folder / "trajectories.csv") as f:
            return sum(1 for _ in f) - 1
    except FileNotFoundError:
        return -1


def wait_rows(proc: subprocess.Popen, folder: Path, n: int, deadline: float) -> None:
    """Until the run has streamed at least ``n`` rows to disk (before the fix nothing was there until the end)."""
    while rows_on_disk(folder) < n:
        assert proc.poll() is None, f"the run ended early: {proc.communicate()}"
        assert time.monotonic() < deadline, f"only {rows_on_disk(folder)} rows on disk in time"
        time.sleep(0.005)


def gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def check_folder(folder: Path, stdout: str, error_says: str) -> dict:
    """The run folder is complete and agrees with itself and with the summary line."""
    with open(folder / "trajectories.csv") as f:
        rows = list(csv.reader(f))[1:]
    m = json.loads((folder / "metrics.json").read_text())
    assert m["steps"] == len(rows), (m["steps"], len(rows))
    assert m["steps_planned"] == LONG_STEPS
    assert error_says in m["error"]
    if m["steps"]:
        assert m["wall_s"] > 0
        assert f"{m['steps']} of {LONG_STEPS} steps in {m['wall_s']:.2f} s" in stdout
    assert " 0 steps in 0.00 s" not in stdout or m["steps"] == 0
    suite = ET.parse(folder / "junit.xml").getroot()
    assert suite.get("errors") == "1" and suite.get("failures") == "0"
    (case,) = [c for c in suite if c.get("name") == "run completes"]
    assert error_says in case.find("error").get("message")
    assert all(c.find("failure") is None for c in suite)
    if m["steps"] > 1:
        assert (folder / "fig4.png").stat().st_size > 10_000
    return m


def one_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
@pytest.mark.alone
def test_a_stop_signal_stops_the_firmware_writes_the_run_and_exits_128_plus_the_signal(built, tmp_path, sig):
    out = tmp_path / "run"
    proc = start_hil(built, out, "--transport", "serial", "--scenario", str(built[0] / "long.toml"))
    deadline = time.monotonic() + RUN_TIMEOUT_S
    fw = firmware_child(proc, deadline)
    wait_rows(proc, out, FLUSH_EVERY_ROWS * 3, deadline)  # streamed while the run goes on
    proc.send_signal(sig)
    t0 = time.monotonic()
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    stopped_in = time.monotonic() - t0
    assert proc.returncode == 128 + sig, (proc.returncode, stderr)
    line = one_line(stderr)
    assert line.startswith(f"pipebot hil: interrupted by {sig.name} at step ") and str(out) in line
    assert gone(fw), "the firmware outlived the harness"
    m = check_folder(out, stdout, f"interrupted by {sig.name}")
    assert FLUSH_EVERY_ROWS * 3 <= m["steps"] < LONG_STEPS and m["interrupted_by"] == sig.name
    assert stopped_in < 5.0  # the run stops within a period; the rest is writing the folder and the figure


def test_ctrl_c_at_the_terminal_reaches_the_harness_not_the_firmware(built, tmp_path):
    """A Ctrl-C signals the whole foreground process group: the harness stops the firmware itself."""
    out = tmp_path / "run"
    proc = start_hil(built, out, "--transport", "serial", "--scenario", str(built[0] / "long.toml"),
                     group=True)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    wait_rows(proc, out, 200, deadline)
    os.killpg(proc.pid, signal.SIGINT)  # the harness, the figure's process and anything else in the group
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 130, stderr
    one_line(stderr)
    check_folder(out, stdout, "interrupted by SIGINT")


# Where the firmware is killed: rows already on disk (0: as soon as it exists, during the handshake)
# (12 points: a bug that shows in 1 run of 3 passes all of them with probability (2/3)^12 < 1 %)
KILL_AT = [0, 1, 2, 5, 20, 100, 200, 500, 1000, 2000, 3000, 4000]


def test_killing_the_firmware_anywhere_is_one_line_exit_2_and_a_complete_folder(built, tmp_path):
    """12 runs, the firmware SIGKILLed at a different point of each (the bug showed 1 run in 3).

    On a loaded machine the link can also break by itself first (a pty write that times out while the
    firmware is starved): that run must keep the same contract, and is counted.
    """
    seen = set()
    for i, at in enumerate(KILL_AT):
        out = tmp_path / f"run{i}"
        proc = start_hil(built, out, "--transport", "serial", "--scenario", str(built[0] / "long.toml"))
        deadline = time.monotonic() + RUN_TIMEOUT_S
        fw = firmware_child(proc, deadline)
        while at and rows_on_disk(out) < at and proc.poll() is None:
            assert time.monotonic() < deadline, f"only {rows_on_disk(out)} rows on disk in time"
            time.sleep(0.005)
        if proc.poll() is None:
            os.kill(fw, signal.SIGKILL)
        else:
            seen.add("ended by itself")
        stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
        assert proc.returncode == 2, (at, proc.returncode, stderr)
        line = one_line(stderr)
        assert line.startswith("pipebot hil: ") and str(out) in line, line
        m = check_folder(out, stdout, "")
        assert m["steps"] < LONG_STEPS
        seen.add(m["error"].split(":")[0])
    print("errors seen:", seen)


def test_a_signal_while_the_results_are_written_waits_for_them(built, tmp_path):
    """A stop signal right after the run (writing metrics, junit, the figure) leaves a whole folder."""
    out = tmp_path / "run"
    proc = start_hil(built, out, "--transport", "sil", "--scenario", "paper-3")
    deadline = time.monotonic() + RUN_TIMEOUT_S
    wait_rows(proc, out, 2000, deadline)  # the loop is over: the folder is being written
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert "Traceback" not in stderr
    assert proc.returncode in (1, 143), stderr  # done before the signal (1: paper-3 fails one check), or 143
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] == 2000
    ET.parse(out / "junit.xml")
    assert (out / "fig4.png").stat().st_size > 10_000


def test_a_full_duplex_uart_is_budgeted_each_way_and_an_overloaded_direction_is_refused(built, tmp_path):
    _, art = built
    wire = Wire(art.generated / "pipebot.dbc")
    b = link_budget.serial_budget(wire, 1000.0, 400_000)
    to_fw, from_fw = dict(b.directions)["to firmware"], dict(b.directions)["from firmware"]
    # IMU and WHEELS, 8 data bytes + 6 of frame, 10 bits a byte, 1000 times a second (+ SYNC where there is one)
    sync = (wire.by_name["SYNC"].dlc + 6) * 10 * 1000 if "SYNC" in wire.by_name else 0
    assert to_fw == 2 * 14 * 10 * 1000 + sync
    assert (to_fw + from_fw) / 400_000 > 1.0  # both directions summed (the old budget) would refuse it
    assert b.load == max(to_fw, from_fw) / 400_000 < 1.0  # each way fits
    assert "to firmware" in b.line() and "from firmware" in b.line()
    # a pseudo-terminal is refused too: the run stands for a UART of --baud
    from pipebot.common.errors import UserError
    with pytest.raises(UserError, match="do not fit the link: serial 150000 baud: to firmware"):
        budget_lines(TransportOptions("serial", baud=150_000), wire, 1000.0)
    line = budget_lines(TransportOptions("serial", baud=400_000), wire, 1000.0)[0]
    assert "each way" in line
    proc = start_hil(built, tmp_path / "refused", "--transport", "serial", "--baud", "150000")
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 2 and one_line(stderr).startswith("pipebot hil: the messages at the control rate")
    proc = start_hil(built, tmp_path / "zero", "--transport", "serial", "--baud", "0")
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 2 and "--baud 0" in one_line(stderr)


def test_the_recorder_streams_rows_and_messages_to_disk_before_it_closes(tmp_path):
    rec = Recorder(tmp_path)
    for k in range(FLUSH_EVERY_ROWS):
        rec.message(0x110, bytes(8), tx=True, t=k * 1e-3)
        rec.row(k * 1e-3, [0.0, 0.1, 0.2, 0.0, -0.1, 0.0], [1.0, 2.0, 3.0], 0.5, "RUN", "NONE")
    assert rows_on_disk(tmp_path) == FLUSH_EVERY_ROWS  # read by another file object, the recorder still open
    assert (tmp_path / "can.log").read_text().count("110#") == FLUSH_EVERY_ROWS
    with open(tmp_path / "trajectories.csv") as f:
        last = list(csv.reader(f))[-1]
    assert last[-2:] == ["RUN", "NONE"]
    assert len(rec.arrays()["t_s"]) == FLUSH_EVERY_ROWS
    rec.close()


def test_reproduce_stops_every_run_on_sigterm_and_exits_143(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "pipebot.cli", "reproduce", "--transports", "sil,serial",
                             "-o", str(out), "--plots", "none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while not list(out.glob("runs/*/trajectories.csv")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 143, stderr
    assert one_line(stderr).startswith("pipebot reproduce: interrupted by SIGTERM")
    for folder in out.glob("runs/*"):  # every run that started wrote its folder
        m = json.loads((folder / "metrics.json").read_text())
        assert m["steps"] == rows_on_disk(folder)
    # the table of what ran (hil/runners/run_stop.py): the runs the signal kept from the end say so
    assert json.loads((out / "reproduction.json").read_text())["interrupted_by"] == "SIGTERM"
    assert "interrupted by SIGTERM" in (out / "reproduction.md").read_text()
