"""A run's CAN logs in the tools users open them with: can-utils' log2asc and asc2log, python-can's readers.

The logs carry wall-clock time (the run's start plus the run's time); with
the relative time they had before issue 10, log2asc (can-utils 2020.11,
Debian 12) wrote its header again before every frame of the first second.
asc2log takes the date from the ASC header only under a de_DE or en_US
locale (it says "Not able to determine original log file date. Using
current time." on a stock Debian 12), so its round trip is checked for the
frames and their times relative to the first one; the date is checked on
log2asc's header and on the run's own can.asc.
"""
from __future__ import annotations

import collections
import csv
import shutil
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import can
import cantools
import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.session import TransportOptions, run

TIMEOUT_S = 60.0
STEPS = 300


def _frames(messages) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in messages]


def _relative(messages) -> list[float]:
    t0 = messages[0].timestamp
    return [m.timestamp - t0 for m in messages]


def _tool(*args: str) -> subprocess.CompletedProcess[str]:
    if shutil.which(args[0]) is None:
        pytest.skip(f"{args[0]} is not installed (Debian: apt-get install can-utils)")
    proc = subprocess.run(list(args), capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    assert proc.returncode == 0, f"$ {' '.join(args)}\n{proc.stdout}{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def recorded(paper_design, tmp_path_factory):
    """A real 0.3 s run of paper-3 over sil: its folder and the wall-clock bounds of its start."""
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    folder = tmp_path_factory.mktemp("run")
    sc = replace(scenarios.load("paper-3"), duration_s=STEPS * 1e-3)
    before = time.time()
    r = run(paper_design.doc, sc, art, TransportOptions("sil"), folder, plot=False, progress=False)
    after = time.time()
    assert r.outcome.error is None and r.outcome.steps_done == STEPS
    return folder, before, after, art


@pytest.fixture(scope="module")
def can_log(recorded) -> list[can.Message]:
    return list(can.CanutilsLogReader(str(recorded[0] / "can.log")))


def test_the_can_log_is_stamped_from_the_runs_start_and_trajectories_stay_relative(recorded, can_log):
    folder, before, after, _ = recorded
    assert round(before, 3) - 1e-3 <= can_log[0].timestamp <= after  # the start, rounded to the ms
    start = can_log[0].timestamp  # the handshake's SETPOINT and STATUS come at run time 0
    torque = [m for m in can_log if m.arbitration_id == 0x120]
    assert len(torque) == STEPS
    # the answer of step k is logged at the start + k periods, to the microsecond candump prints
    assert [round((m.timestamp - start) * 1e6) for m in torque] == [1000 * k for k in range(STEPS)]
    with open(folder / "trajectories.csv", newline="") as f:
        t_s = [float(row["t_s"]) for row in csv.DictReader(f)]
    assert t_s[0] == 0.0 and t_s[-1] == pytest.approx((STEPS - 1) * 1e-3)


def test_the_logged_periods_are_the_dbcs_cycle_times(recorded, can_log):
    """What the firmware and the harness really sent, against GenMsgCycleTime (tests/test_dbc_attributes.py)."""
    _, _, _, art = recorded
    db = cantools.database.load_file(str(art.generated / "pipebot.dbc"))
    by_id = collections.defaultdict(list)
    for m in can_log:
        by_id[m.arbitration_id].append(m.timestamp)
    for msg in db.messages:
        times = by_id[msg.frame_id]
        if msg.cycle_time is None:  # SETPOINT: once, at the start (paper-3's set-point is constant)
            assert len(times) == 1, msg.name
            continue
        gaps = collections.Counter(round((b - a) * 1e3, 3) for a, b in zip(times, times[1:]))
        assert gaps.most_common(1)[0][0] == msg.cycle_time, (msg.name, gaps)


def test_log2asc_writes_one_header_dated_at_the_runs_start(recorded, can_log, tmp_path):
    folder = recorded[0]
    asc = tmp_path / "log2asc.asc"
    _tool("log2asc", "-I", str(folder / "can.log"), "-O", str(asc), "vcan0")
    lines = asc.read_text().splitlines()
    assert sum(ln.startswith("date ") for ln in lines) == 1
    assert sum(ln.startswith("base hex") for ln in lines) == 1
    # ctime of the first frame's second, in this process's time zone (log2asc inherits it)
    assert lines[0] == f"date {time.ctime(int(can_log[0].timestamp))}"
    back = list(can.ASCReader(str(asc)))
    assert _frames(back) == _frames(can_log)
    assert _relative(back) == pytest.approx(_relative(can_log), abs=1e-6)


def test_asc2log_gives_back_every_frame_of_both_asc_files(recorded, can_log, tmp_path):
    """log2asc then asc2log (the can-utils round trip), and asc2log of the run's own can.asc (python-can's)."""
    folder = recorded[0]
    asc = tmp_path / "log2asc.asc"
    _tool("log2asc", "-I", str(folder / "can.log"), "-O", str(asc), "vcan0")
    for source in (asc, folder / "can.asc"):
        out = tmp_path / f"{source.stem}.log"
        _tool("asc2log", "-I", str(source), "-O", str(out))
        back = list(can.CanutilsLogReader(str(out)))
        assert _frames(back) == _frames(can_log), source
        assert _relative(back) == pytest.approx(_relative(can_log), abs=1e-6), source


def test_python_can_reads_the_runs_asc_at_the_same_wall_clock_times_as_its_candump_log(recorded, can_log):
    """can.asc's date is the run's start (to the ms, the ASC date's resolution, to which the start is rounded)."""
    folder = recorded[0]
    asc = list(can.ASCReader(str(folder / "can.asc"), relative_timestamp=False))
    assert _frames(asc) == _frames(can_log)
    assert [m.timestamp for m in asc] == pytest.approx([m.timestamp for m in can_log], abs=1e-6)
    assert [m.is_rx for m in asc] == [m.is_rx for m in can_log]


def test_the_recorder_rounds_a_given_start_to_the_millisecond(tmp_path):
    rec = Recorder(tmp_path, start_unix_s=1766237000.1234567)
    assert rec.start_unix_s == 1766237000.123
    rec.message(0x110, bytes(8), tx=True, t=0.0005)
    rec.row(0.0, [0.0] * 6, [0.0] * 3, 0.0, "RUN")
    rec.close()
    assert Path(tmp_path / "can.log").read_text() == "(1766237000.123500) vcan0 110#0000000000000000 T\n"
    assert (tmp_path / "can.asc").read_text().startswith(
        f"date {time.strftime('%a %b %d %H:%M:%S', time.localtime(1766237000))}.123 2025\n")
