"""``pipebot faults``: the command as a user runs it (a real subprocess, the real firmware over sil)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipebot.hil.runners.fault_runs import fault_scenarios

CLI = [sys.executable, "-m", "pipebot.cli"]
TIMEOUT_S = 600


def pipebot(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=TIMEOUT_S, cwd=cwd)


def test_pipebot_faults_over_sil_exits_0_with_every_fault_in_its_table(tmp_path):
    r = pipebot("faults", "--transports", "sil", "-o", str(tmp_path / "f"), "-j", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("fault "))
    assert lines[head].split()[:3] == ["fault", "safe", "after"] and "corrupt" in lines[head]
    end = lines.index("", head)
    rows = {line.split()[0]: line for line in lines[head + 2:end]}
    assert set(fault_scenarios()) <= set(rows)
    assert all(" ok" in rows[n] for n in fault_scenarios())
    assert "2 IMU_TIMEOUT" in rows["imu-loss"] and "2 WHEELS_TIMEOUT" in rows["wheels-loss"]
    assert " ok* " in rows["serial-ber-1e-3"]  # the serial link's own fault, run as its model on sil
    # the table, its key and the notes (tests/test_report_looks.py); the last line names the folder, however long
    assert max(len(line) for line in lines[head:] if not line.startswith("report: ")) <= 100
    md = (tmp_path / "f" / "faults.md").read_text()
    assert md.startswith("# Faults") and "| imu-loss |" in md
    table = json.loads((tmp_path / "f" / "faults.json").read_text())
    assert table["all_hold"] and table["transports"] == ["sil"]
    assert (tmp_path / "f" / "runs" / "imu-loss-sil" / "metrics.json").is_file()


def test_pipebot_faults_json_and_one_scenario(tmp_path):
    r = pipebot("faults", "--transports", "sil", "--scenarios", "link-cut", "--json", "-o", str(tmp_path / "f"))
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout)
    assert [row["fault"] for row in table["rows"]] == ["link-cut"]
    assert table["rows"][0]["measured"]["periods to zero torque"] == "3"


@pytest.mark.parametrize("args, words", [
    (["--transports", "sil,usb"], "--transports: 'usb' is not one of sil, serial, can, pil"),
    (["--transports", ","], "--transports: name at least one of"),
    (["--scenarios", "paper-3"], "--scenarios: 'paper-3' is not a built-in fault scenario"),
])
def test_bad_arguments_are_one_line_and_exit_2(args, words, tmp_path):
    r = pipebot("faults", *args, "-o", str(tmp_path / "f"))
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().count("\n") == 0 and words in r.stderr
