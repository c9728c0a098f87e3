"""``pipebot hil --transport sil`` through the C loop writes the run folder of the Python lockstep loop.

Both runs use the real firmware (the SIL library and the batch library built by gcc here). The folders are
compared file by file; only what depends on the wall clock is taken out: the CAN logs' absolute dates (their
times are compared relative to the run's start), the wall time and its rate in metrics.json and junit.xml.
"""
from __future__ import annotations

import json
import re
from dataclasses import replace
from decimal import Decimal
from pathlib import Path

import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.sensors import EncoderSettings, ImuSettings, SensorSettings
from pipebot.hil.contract.run_errors import HashMismatch
from pipebot.hil.contract.outcome import RunOutcome
from pipebot.hil.runners.session import TransportOptions, run
from pipebot.hil.runners.sil_fast import run_sil_batch


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    return build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")


def candump(folder: Path) -> list[str]:
    """can.log with each time made relative to the first frame's (the run's start: the handshake at t = 0)."""
    lines = (folder / "can.log").read_text().splitlines()
    t0 = Decimal(lines[0][1:lines[0].index(")")])
    return [f"({Decimal(ln[1:ln.index(')')]) - t0}){ln[ln.index(')') + 1:]}" for ln in lines]


def asc(folder: Path) -> list[str]:
    return [ln for ln in (folder / "can.asc").read_text().splitlines()
            if not ln.startswith(("date ", "Begin Triggerblock"))]


def metrics(folder: Path) -> dict:
    m = json.loads((folder / "metrics.json").read_text())
    assert m["wall_s"] > 0
    del m["wall_s"], m["steps_per_s"]
    m.pop("answer_wait", None)  # the Python loop's measured answer times (hil/contract/waits.py): clocks, like wall_s
    return m


def junit(folder: Path) -> str:
    return re.sub(r'time="[^"]*"', 'time=""', (folder / "junit.xml").read_text())


NOISY = SensorSettings(ImuSettings((0.01, 0.05, 0.01, 0.05), (0.001, -0.002, 0.0, 0.003), 2),
                       EncoderSettings(1024, 0.2, 0.05, 1), seed=11)
VARIANTS = {
    "paper-3": lambda sc: sc,
    "paper-1": lambda sc: replace(scenarios.load("paper-1"), duration_s=0.3),
    "noise, bias, latency, counts, a set-point profile":
        lambda sc: replace(sc, sensors=NOISY, profile=((0.0, 0.2), (0.1, 0.6), (0.2, -0.3))),
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_the_c_loop_writes_the_python_loops_run_folder(paper_design, art, tmp_path, variant):
    sc = VARIANTS[variant](replace(scenarios.load("paper-3"), duration_s=0.3))
    c = run(paper_design.doc, sc, art, TransportOptions("sil"), tmp_path / "c")
    py = run(paper_design.doc, sc, art, TransportOptions("sil", sil_python_loop=True), tmp_path / "py")
    assert c.outcome.steps_done == py.outcome.steps_done == 300 and c.outcome.error is None
    for name in ("trajectories.csv", "fig4.png"):
        assert (tmp_path / "c" / name).read_bytes() == (tmp_path / "py" / name).read_bytes(), name
    assert candump(tmp_path / "c") == candump(tmp_path / "py")
    assert asc(tmp_path / "c") == asc(tmp_path / "py")
    assert metrics(tmp_path / "c") == metrics(tmp_path / "py")
    assert junit(tmp_path / "c") == junit(tmp_path / "py")
    # and the C loop did run (a fallback to the Python loop would pass the comparisons above vacuously)
    rec = Recorder(tmp_path / "direct")
    try:
        assert run_sil_batch(paper_design.doc, sc, art, Wire(art.generated / "pipebot.dbc"), rec, RunOutcome())
    finally:
        rec.close()


def test_a_scenario_with_faults_stays_on_the_python_loop(paper_design, art, tmp_path):
    sc = replace(scenarios.load("imu-loss"), duration_s=0.3)
    rec = Recorder(tmp_path / "direct")
    try:
        assert not run_sil_batch(paper_design.doc, sc, art, Wire(art.generated / "pipebot.dbc"), rec, RunOutcome())
        assert rec.steps == 0
    finally:
        rec.close()


def test_a_firmware_of_another_design_is_refused_by_the_python_loops_words(paper_design, art, tmp_path):
    """The batch library would be built from the design given; the firmware built is another's: refused."""
    other = dict(paper_design.doc, design_hash="0" * 64)
    sc = replace(scenarios.load("paper-3"), duration_s=0.1)
    rec = Recorder(tmp_path / "direct")
    try:
        assert not run_sil_batch(other, sc, art, Wire(art.generated / "pipebot.dbc"), rec, RunOutcome())
    finally:
        rec.close()
    with pytest.raises(HashMismatch, match="the firmware reports design"):
        run(other, sc, art, TransportOptions("sil"), tmp_path / "run")
