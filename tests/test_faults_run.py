"""Fault injection end to end, with the real firmware: the SIL library, the host program over a real pty and a
real socketcand hub on loopback, and the Cortex-M image in QEMU."""
from __future__ import annotations

import csv
import random
import socket
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import serial

from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.faults.link_faults import flip_bits
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.fault_runs import fault_scenarios
from pipebot.hil.contract.hold import Hold

LOSSY_TIMEOUT_S = 0.1  # --answer-timeout over a link known to lose frames
from pipebot.hil.runners.paper_build import PIL_CORE, pil_missing
from pipebot.hil.runners.session import TransportOptions, run

STEADY = """
name = "{name}"
duration_s = {duration}
[setpoint]
profile = [[0.0, 0.5]]
[initial]
phi_deg = -23.0
psi_deg = -25.0
"""


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    a = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    if pil_missing() is None:
        a = replace(a, elf=build_firmware(paper_design.doc, tmp_path_factory.mktemp("m3"), target=PIL_CORE).elf)
    return a


def torques(folder: Path) -> list[list[str]]:
    with open(folder / "trajectories.csv") as f:
        return [row[6:9] for row in csv.reader(f)][1:]


def run_on(doc, sc, art, transport, folder, **opts):
    return run(doc, sc, art, TransportOptions(transport=transport, **opts), folder, plot=False, progress=False)


@pytest.mark.parametrize("name", fault_scenarios())
def test_every_built_in_fault_scenario_holds_its_checks_on_sil(name, paper_design, art, tmp_path):
    r = run_on(paper_design.doc, scenarios.load(name), art, "sil", tmp_path)
    assert r.outcome.error is None and r.outcome.steps_done == 1000
    assert r.passed, [(c.name, c.measured) for c in r.checks if not c.passed]
    assert r.metrics["fault_model_mismatch"] == 0.0  # the firmware did what its own compiled app does


@pytest.mark.parametrize("name", ["can-loss-10pct", "duplicate-frames", "reordered-frames", "delayed-frames",
                                  "serial-ber-1e-3", "imu-loss", "firmware-restart"])
def test_a_fault_scenario_gives_the_same_torques_bit_for_bit_on_every_transport(name, paper_design, art, tmp_path):
    sc = replace(scenarios.load(name), duration_s=0.7)  # every fault of these starts at 0.5 s
    transports = ["sil", "serial", "can"] + (["pil"] if art.elf is not None else [])
    got = {}
    for t in transports:
        r = run_on(paper_design.doc, sc, art, t, tmp_path / t)
        assert r.outcome.error is None and r.outcome.steps_done == 700, (t, r.outcome.error)
        assert r.metrics["fault_model_mismatch"] == 0.0, t
        got[t] = (torques(r.folder), r.metrics["fault_missed_steps"], r.metrics["fault_periods_to_safe"])
    ref = got["sil"]
    assert {t for row in ref[0] for t in row} != {"0"}
    for t, g in got.items():
        assert g == ref, f"{name}: {t} differs from sil"
    if art.elf is None:
        pytest.skip(f"pil not compared: {pil_missing()}")


def test_the_python_deframer_agrees_with_the_firmware_over_20000_steps_at_ber_1e_3(paper_design, art, tmp_path):
    """Issue 9's figure: corrupted frames accepted in a 20,000-step run at BER 1e-3 over serial (the goal: 0).

    Also the harness's model of the firmware's deframer: every answer of the firmware (real bytes flipped, its
    C deframer) equals its compiled app's fed what the Python deframer accepted from the same bytes
    (fault_model_mismatch 0), and the firmware's own BAD_FRAME count is the model's CRC drops.
    ~12 s of CPU; about 45 s of wall time on the project's loaded 2-core machine."""
    text = STEADY.format(name="ber-20k", duration=20.0) + """
[[faults]]
kind = "serial_ber"
ber = 1e-3
seed = 11
[[faults]]
kind = "serial_ber"
ber = 1e-3
direction = "from_firmware"
seed = 12
"""
    sc = scenarios.parse(text, "ber-20k")
    t0 = time.monotonic()
    r = run_on(paper_design.doc, sc, art, "serial", tmp_path / "serial")
    wall = time.monotonic() - t0
    m = r.metrics
    assert r.outcome.error is None and r.outcome.steps_done == 20000
    assert m["fault_corrupt_accepted"] == 0.0
    assert m["fault_model_mismatch"] == 0.0
    assert m["fault_frames_crc_rejected"] > 5000  # ~11 % of ~80,000 frames
    assert m["fault_rejects_bad_frame"] > 1000    # the firmware's own deframer counted its share
    print(f"20,000 steps at BER 1e-3 over serial: {wall:.1f} s, {m['fault_frames_crc_rejected']:g} frames lost to "
          f"the CRC, {m['fault_corrupt_accepted']:g} corrupt frames accepted")


def test_the_same_seed_gives_the_same_run_and_another_seed_another(paper_design, art, tmp_path):
    base = scenarios.load("can-loss-10pct")
    a = run_on(paper_design.doc, base, art, "sil", tmp_path / "a")
    b = run_on(paper_design.doc, base, art, "sil", tmp_path / "b")
    other = replace(base, faults=replace(base.faults, faults=tuple(replace(f, seed=f.seed + 100)
                                                                  for f in base.faults.faults)))
    c = run_on(paper_design.doc, other, art, "sil", tmp_path / "c")
    assert torques(a.folder) == torques(b.folder) != torques(c.folder)


def test_a_lost_clock_is_a_missed_step_the_wheels_hold_then_zero(paper_design, art, tmp_path):
    text = STEADY.format(name="sync-lost", duration=0.3) + """
[actuators]
hold_periods = 3
[[faults]]
kind = "drop"
messages = ["SYNC"]
start_step = 100
end_step = 110
"""
    r = run_on(paper_design.doc, scenarios.parse(text, "sync-lost"), art, "serial", tmp_path)
    assert r.outcome.error is None and r.outcome.steps_done == 300
    assert r.metrics["fault_missed_steps"] == 10.0 and r.outcome.missed_steps == 10
    tau = np.array(torques(r.folder), dtype=float)
    assert np.array_equal(tau[100:103], np.repeat(tau[99:100], 3, axis=0))  # held for hold_periods
    assert np.all(tau[103:110] == 0.0)                                      # then zero
    # the first SYNC after the gap finds 10 periods without fresh data: SAFE and zero torque (a gap beyond the
    # watchdog), RUN again at the next
    assert np.all(tau[110] == 0.0) and np.any(tau[111] != 0.0)
    states = [row[10] for row in csv.reader(open(r.folder / "trajectories.csv"))][1:]
    assert states[110] == "SAFE" and states[111] == "RUN"
    assert r.metrics["fault_periods_to_zero_torque"] == 4.0


def test_hold_keeps_the_last_command_for_its_periods():
    h = Hold(2)
    one = np.array([1.0, 2.0, 3.0])
    assert h.apply(one) is one
    assert list(h.apply(None)) == [1, 2, 3] and list(h.apply(None)) == [1, 2, 3]
    assert list(h.apply(None)) == [0, 0, 0]
    assert list(h.apply(one)) == [1, 2, 3]
    assert list(Hold(0).apply(None)) == [0, 0, 0]


def test_flip_bits_flips_at_the_rate_given():
    g = np.random.default_rng(0)
    data = bytes(10_000)
    out, n = flip_bits(data, 0.01, g)
    assert n == sum(bin(b).count("1") for b in out) and 600 < n < 1000
    assert flip_bits(b"\x12\x34", 0.0, g) == (b"\x12\x34", 0)


def test_a_fault_naming_a_message_the_design_lacks_is_one_line(paper_design, art, tmp_path):
    text = STEADY.format(name="bad", duration=0.1) + '[[faults]]\nkind = "drop"\nmessages = ["GPS"]\n'
    r = run_on(paper_design.doc, scenarios.parse(text, "bad"), art, "sil", tmp_path)
    assert "faults[0] (drop).messages: 'GPS' is not a message of this design" in r.outcome.error


def test_killing_a_firmware_pipebot_did_not_start_is_refused_in_one_line(paper_design, art, tmp_path):
    sc = replace(scenarios.load("firmware-kill"), duration_s=0.1)
    with FirmwareProcess(art.host_program, ["--mode", "lockstep"]) as fw:
        r = run_on(paper_design.doc, sc, art, "serial", tmp_path, port=fw.announced)
    assert "only a firmware that pipebot starts itself can be killed" in r.outcome.error


def test_realtime_refuses_a_fault_scenario(paper_design, art, tmp_path):
    with pytest.raises(UserError, match=r"\[\[faults\]\] run in lockstep only"):
        run(paper_design.doc, scenarios.load("imu-loss"), art, TransportOptions("serial", mode="realtime"), tmp_path)


# --- a real lossy link, without the fault layer: lockstep must not end -----------------------------

class LossyProxy:
    """A TCP server on loopback relaying to the host firmware's pty, losing or corrupting framed bytes.

    ``drop``: each frame (bytes up to a 0x00) is lost with this probability; ``ber``: each bit flips with
    this probability. Both ways. The harness connects with ``socket://``.
    """

    def __init__(self, pty: str, drop: float = 0.0, ber: float = 0.0, seed: int = 1) -> None:
        self.pty = serial.serial_for_url(pty, timeout=0)
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.srv.getsockname()[1]}"
        self.drop, self.ber, self.rng = drop, ber, random.Random(seed)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _mangle(self, buf: bytearray, data: bytes) -> bytes:
        out = bytearray()
        for b in data:
            if self.ber:
                for bit in range(8):
                    if self.rng.random() < self.ber:
                        b ^= 1 << bit
            buf.append(b)
            if b == 0:
                if self.rng.random() >= self.drop:
                    out += buf
                buf.clear()
        return bytes(out)

    def _serve(self) -> None:
        self.srv.settimeout(5.0)
        conn, _ = self.srv.accept()
        conn.setblocking(False)
        up, down = bytearray(), bytearray()
        while not self.stop.is_set():
            moved = False
            try:
                data = conn.recv(4096)
                if not data:
                    return
                self.pty.write(self._mangle(up, data))
                moved = True
            except BlockingIOError:
                pass
            data = self.pty.read(4096)
            if data:
                conn.sendall(self._mangle(down, data))
                moved = True
            if not moved:
                time.sleep(0.0002)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.srv.close()
        self.pty.close()


@pytest.mark.parametrize("drop, ber", [(0.1, 0.0), (0.0, 1e-3)], ids=["drop-10pct", "ber-1e-3"])
@pytest.mark.alone
def test_lockstep_over_a_real_lossy_link_counts_missed_steps_instead_of_ending(drop, ber, paper_design, art,
                                                                               tmp_path):
    """Issue 9: through a proxy losing 10 % of the frames, `pipebot hil --transport serial` stopped at step 3;
    at BER 1e-3 at step 8. Now a lost request or answer is a missed step, each costing at most the --answer-timeout given."""
    sc = replace(scenarios.load("paper-3"), duration_s=0.15)
    with FirmwareProcess(art.host_program, ["--mode", "lockstep"]) as fw:
        proxy = LossyProxy(fw.announced, drop=drop, ber=ber)
        try:
            t0 = time.monotonic()
            r = run_on(paper_design.doc, sc, art, "serial", tmp_path, port=proxy.url, answer_timeout_s=LOSSY_TIMEOUT_S)
            wall = time.monotonic() - t0
        finally:
            proxy.close()
    assert r.outcome.error is None, r.outcome.error
    assert r.outcome.steps_done == 150
    assert 0 < r.outcome.missed_steps < 75
    assert wall < 5.0 + r.outcome.missed_steps * (LOSSY_TIMEOUT_S + 0.05)


def test_can_corrupt_is_a_frame_lost_to_the_bus_crc(paper_design, art, tmp_path):
    text = STEADY.format(name="can-crc", duration=0.2) + """
[[faults]]
kind = "can_corrupt"
probability = 1.0
messages = ["SYNC"]
start_step = 50
end_step = 55
"""
    r = run_on(paper_design.doc, scenarios.parse(text, "can-crc"), art, "can", tmp_path)
    assert r.outcome.error is None and r.metrics["fault_missed_steps"] == 5.0
    assert r.metrics["fault_frames_lost"] == 5.0 and r.metrics["fault_corrupt_accepted"] == 0.0
