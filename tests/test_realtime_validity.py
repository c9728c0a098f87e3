"""A realtime run on a busy host says that the host, not the firmware, missed its deadlines (exit 3).

The harness measures its own lateness (each period's sends against their
schedule) beside the firmware's figures; :func:`pipebot.hil.runners.realtime.validity`
turns it into a verdict. The end-to-end test loads the host for real: the
harness and its firmware pinned to one CPU with two busy loops.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.runners.realtime import LATE_FRACTION_MAX, validity

TS = 1e-3


def test_a_run_that_kept_its_schedule_is_valid():
    assert validity(0, 2000, 1.2 * TS, TS, 1) is None
    assert validity(int(LATE_FRACTION_MAX * 2000), 2000, 1.9 * TS, TS, 1) is None


def test_too_many_late_periods_make_the_run_not_valid_and_say_it_was_the_host():
    why = validity(int(LATE_FRACTION_MAX * 2000) + 1, 2000, 1.5 * TS, TS, 5)
    assert why is not None and "21 of 2000 periods" in why and "the host, not the firmware" in why


def test_a_gap_as_long_as_the_watchdog_makes_the_run_not_valid():
    assert validity(0, 2000, 1.99 * TS, TS, 1) is None
    why = validity(0, 2000, 2.0 * TS, TS, 1)
    assert why is not None and "past the firmware's watchdog (2 periods)" in why
    assert validity(0, 2000, 5.0 * TS, TS, 5) is None  # a 5-period watchdog tolerates it


@pytest.fixture(scope="module")
def built(paper_design, tmp_path_factory):
    root = tmp_path_factory.mktemp("rt")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    build_firmware(paper_design.doc, root, "gcc")
    return root


@pytest.mark.skipif(shutil.which("taskset") is None, reason="taskset (util-linux) is not installed")
@pytest.mark.alone
def test_a_realtime_run_on_a_loaded_cpu_is_reported_not_valid_with_exit_3(built, tmp_path):
    hogs = [subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        proc = subprocess.run(["taskset", "-c", "0", sys.executable, "-m", "pipebot.cli", "hil", "--mode", "realtime",
                               "--transport", "serial", "--plots", "none", "--design", str(built / "design.json"),
                               "--build-dir", str(built), "-o", str(tmp_path / "run")],
                              capture_output=True, text=True, timeout=120)
    finally:
        for h in hogs:
            h.kill()
            h.wait(5)
    assert proc.returncode == 3, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "realtime run not valid" in proc.stderr and "the host, not the firmware" in proc.stderr
    assert "harness:  its sends late by" in proc.stdout and "checks not judged" in proc.stdout
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["realtime_not_valid"] and m["timing"]["harness_late_periods"] > 0
    assert m["timing"]["harness_lateness"]["max_ms"] > 0.5
    suite = ET.parse(tmp_path / "run" / "junit.xml").getroot()
    (case,) = [c for c in suite if c.get("name") == "host kept the real-time schedule"]
    assert case.find("error") is not None and suite.get("failures") == "0"
