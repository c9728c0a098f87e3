"""HIL runs end to end: the same torques over every transport, the run folder, bounded failures."""
from __future__ import annotations

import csv
import json
import time
import xml.etree.ElementTree as ET

import can
import pytest

from pipebot.designer import config
from pipebot.designer.design import make_design
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links import link_budget
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.links.firmware_proc import FirmwareError, FirmwareProcess
from pipebot.hil.links.serial_link import SerialLink
from pipebot.hil.contract.run_errors import HashMismatch, HilError
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S
from pipebot.hil.runners.lockstep import run_lockstep
from pipebot.hil.results.recorder import COLUMNS, Recorder
from pipebot.hil.runners.session import TransportOptions, run
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.wire_codec import Wire

import serial


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    return build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")


@pytest.fixture(scope="module")
def short_scenario():
    sc = scenarios.load("paper-3")
    from dataclasses import replace
    return replace(sc, duration_s=0.3)


def torques(folder):
    with open(folder / "trajectories.csv") as f:
        return [row[6:9] for row in csv.reader(f)][1:]


@pytest.fixture(scope="module")
def runs(paper_design, art, short_scenario, tmp_path_factory):
    out = {}
    for transport in ("sil", "serial", "can"):
        folder = tmp_path_factory.mktemp(transport)
        out[transport] = run(paper_design.doc, short_scenario, art, TransportOptions(transport=transport), folder)
    return out


def test_sil_serial_and_can_give_the_same_torques_bit_for_bit(runs):
    a, b, c = (torques(runs[t].folder) for t in ("sil", "serial", "can"))
    assert len(a) == 300 and a == b == c
    assert {t for row in a for t in row} != {"0"}  # the controller did act


def test_run_folder_has_every_result(runs, paper_design):
    r = runs["serial"]
    f = r.folder
    with open(f / "trajectories.csv") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == COLUMNS
    m = json.loads((f / "metrics.json").read_text())
    assert m["design_hash"] == paper_design.hash and m["steps"] == 300 and m["error"] is None
    assert m["firmware_design_hash32"] == int(paper_design.hash[:8], 16)
    assert "v_settle_s" in m["metrics"] and len(m["checks"]) == len(r.checks) > 0
    suite = ET.parse(f / "junit.xml").getroot()
    assert int(suite.get("tests")) == len(r.checks)
    assert (f / "fig4.png").stat().st_size > 10_000
    frames = list(can.LogReader(str(f / "can.log")))
    assert sum(1 for m in frames if m.arbitration_id == 0x120) == 300
    asc = list(can.LogReader(str(f / "can.asc")))
    assert len(asc) == len(frames)
    from pipebot.hil.links.serial_link import read_frame_log
    log = read_frame_log(f / "serial_frames.log")
    assert sum(1 for _, d, _ in log if d == "rx") >= 300


def test_a_firmware_of_another_design_is_refused(paper_design, art, short_scenario, tmp_path):
    other = make_design(config.load(preset="paper").with_rate(1500.0))
    with pytest.raises(HashMismatch, match="rebuild it with `pipebot build`, or pass --allow-hash-mismatch"):
        run(other.doc, short_scenario, art, TransportOptions("sil"), tmp_path / "a")
    r = run(other.doc, short_scenario, art, TransportOptions("sil"), tmp_path / "b", allow_hash_mismatch=True)
    assert r.outcome.steps_done == int(round(0.3 * 1500))


@pytest.mark.alone
def test_a_firmware_that_dies_is_reported_within_a_bound_and_the_run_is_kept(paper_design, art, short_scenario, tmp_path):
    wire = Wire(art.generated / "pipebot.dbc")
    fw = FirmwareProcess(art.host_program, ["--mode", "lockstep"])
    port = serial.serial_for_url(fw.announced, timeout=0.1)
    link = SerialLink(port, {m.can_id & 0xFF: m.can_id for m in wire.by_name.values()})
    rec = Recorder(tmp_path)

    def kill_at_100(k, n):
        if k == 100:
            fw.proc.kill()
    t0 = time.monotonic()
    try:
        with pytest.raises(HilError, match="step 100"):
            run_lockstep(paper_design.doc, short_scenario, link, wire, rec, progress=kill_at_100)
    finally:
        elapsed = time.monotonic() - t0
        rec.close()
        link.close()
        fw.stop()
    assert elapsed < 0.3 * 10 + ANSWER_TIMEOUT_S + 1.0
    assert len(torques(tmp_path)) == 100


@pytest.mark.alone
def test_a_firmware_that_never_announces_is_one_line_within_seconds(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(FirmwareError, match="did not announce its port within 2 s"):
        FirmwareProcess("/bin/sleep", ["30"])
    assert time.monotonic() - t0 < 4.0
    with pytest.raises(FirmwareError, match="exited with status 1"):
        FirmwareProcess("/bin/false", [])
    with pytest.raises(FirmwareError, match="pipebot build"):
        FirmwareProcess(tmp_path / "missing", [])


def test_the_firmware_sends_what_the_link_budget_counts(art, paper_design):
    """Over 1,000 steps: STATUS every 10th, COUNTERS and REJECTS every 100th, TORQUE every step."""
    wire = Wire(art.generated / "pipebot.dbc")
    app = SilApp(load_library(art.sil_library))
    app.on_message(*wire.encode("SETPOINT", {"V_REF": 0, "MODE": 0}))
    app.on_message(*wire.encode("IMU", {}))
    seen: dict[str, int] = {}
    for k in range(1000):
        app.on_message(*wire.encode("IMU", {}))
        assert app.on_message(*wire.encode("WHEELS", {"STEP": k})) == []  # data; SYNC is the period
        for can_id, _ in app.on_message(*wire.encode("SYNC", {"STEP": k})):
            name = wire.by_id[can_id].name
            seen[name] = seen.get(name, 0) + 1
    rates = link_budget.per_step(wire)
    for name in ("TORQUE", "COUNTERS", "REJECTS", "SEQUENCE", "GUARDS"):
        assert seen[name] == round(1000 * rates[name]), name
    assert seen["STATUS"] - round(1000 * rates["STATUS"]) in (0, 1)  # +1: the INIT -> RUN change


def test_can_budget_worst_case_frame_and_refusal(art):
    wire = Wire(art.generated / "pipebot.dbc")
    assert link_budget.can_frame_bits(8) == 135 and link_budget.can_frame_bits(0) == 55
    b500 = link_budget.can_budget(wire, 1000.0, 500_000)
    assert 0.9 < b500.load < 1.0  # IMU, WHEELS, SYNC and TORQUE every step at 1 kHz: 500 kbit/s is nearly full
    assert link_budget.check(link_budget.can_budget(wire, 1000.0, 1_000_000)).load < 0.5
    with pytest.raises(UserError, match="do not fit the link: CAN 500 kbit/s"):
        link_budget.check(link_budget.can_budget(wire, 2000.0, 500_000))
    with pytest.raises(UserError, match="serial 115200 baud"):
        link_budget.check(link_budget.serial_budget(wire, 1000.0, 115200))


@pytest.mark.alone
def test_realtime_over_serial_reports_latency_jitter_and_deadlines(paper_design, art, short_scenario, tmp_path):
    """The figures exist and are plausible; their values depend on the machine (benchmarks/ has them)."""
    r = run(paper_design.doc, short_scenario, art, TransportOptions("serial", mode="realtime"), tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["mode"] == "realtime" and r.outcome.error is None
    lat = m["timing"]["command_latency"]
    assert 0 < lat["median_ms"] <= lat["p99_ms"] <= lat["max_ms"] < 1000
    assert m["timing"]["torque_messages"] > 100  # the firmware ticks on its own clock
    assert m["timing"]["jitter_ms"]["std"] is not None
    assert m["timing"]["firmware_overruns"] is not None
    assert r.outcome.steps_done == 300


def test_realtime_needs_a_firmware_clock(paper_design, art, short_scenario, tmp_path):
    with pytest.raises(UserError, match="--mode realtime"):
        run(paper_design.doc, short_scenario, art, TransportOptions("sil", mode="realtime"), tmp_path)


@pytest.mark.alone
def test_python_can_logger_records_a_run_over_the_hub(paper_design, art, short_scenario, tmp_path):
    """python-can's own tool, on the same hub as harness and firmware, records the run's traffic."""
    import signal
    import subprocess
    import sys
    from pipebot.hil.links.can_hub.server import CanHub
    hub = CanHub("127.0.0.1", 0)
    hub.start()
    log = tmp_path / "logger.log"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0", "-f", str(log),
                               "--bus-kwargs", "host=127.0.0.1", f"port={hub.port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert hub.wait_for_listeners("vcan0", 1, timeout=10.0)
        opts = TransportOptions("can", can_interface="socketcand", can_options={"host": "127.0.0.1", "port": str(hub.port)})
        r = run(paper_design.doc, short_scenario, art, opts, tmp_path / "run")
        assert r.outcome.error is None and r.outcome.steps_done == 300
        time.sleep(0.5)  # let the logger drain its socket
    finally:
        logger.send_signal(signal.SIGINT)
        try:
            logger.wait(10)
        except subprocess.TimeoutExpired:
            logger.kill()
        hub.stop()
    frames = list(can.LogReader(str(log)))
    assert sum(1 for m in frames if m.arbitration_id == 0x120) == 300  # every TORQUE
    assert sum(1 for m in frames if m.arbitration_id == 0x111) == 300  # every WHEELS


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_pil_torques_equal_sil_bit_for_bit(paper_design, art, name, tmp_path):
    """The emulated Cortex-M3 (QEMU) answers every step of the paper's scenarios exactly as the SIL library."""
    from pipebot.hil.runners.paper_build import pil_missing
    missing = pil_missing()
    if missing:
        pytest.skip(missing)
    from dataclasses import replace
    art_m3 = replace(art, elf=build_firmware(paper_design.doc, art.generated.parent, target="cortex-m3").elf)
    sc = scenarios.load(name)
    run(paper_design.doc, sc, art_m3, TransportOptions("sil"), tmp_path / "sil", plot=False)
    pil = run(paper_design.doc, sc, art_m3, TransportOptions("pil"), tmp_path / "pil", plot=False)
    assert pil.outcome.error is None
    assert torques(tmp_path / "pil") == torques(tmp_path / "sil") and len(torques(tmp_path / "sil")) == 2000
    ins = pil.timing["instructions_per_step"]
    # Issue 8's aim, counted exactly (QEMU -icount), not timed: the step
    # specialised to the design costs at most 300 instructions on the M3.
    assert ins["steps"] == 2000 and 100 < ins["min"] <= ins["median"] <= ins["max"] <= 300


@pytest.mark.alone
def test_realtime_over_can_runs_on_the_firmware_clock(paper_design, art, short_scenario, tmp_path):
    r = run(paper_design.doc, short_scenario, art, TransportOptions("can", mode="realtime"), tmp_path)
    assert r.outcome.error is None and r.outcome.steps_done == 300
    t = r.timing
    assert t["torque_messages"] > 100 and t["command_latency"]["median_ms"] is not None
