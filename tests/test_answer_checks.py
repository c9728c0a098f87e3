"""The harness checks every answer of the firmware against the design before it acts on it (issue 17 §2).

Before: a valid-CRC STATUS with STATE = 200 or REASON = 99 crashed the run (IndexError in RunOutcome.note and
in the loop's STATES/REASONS look-up: exit 1, no metrics.json, no junit.xml); a TORQUE of raw +-32767 (16 N*m,
beyond the design's 15 N*m) was applied to the plant; a STATUS with another design's hash mid-run was taken
silently. Now each is refused (a refused TORQUE is a missing answer: the wheels get the hold rule's command)
and counted by reason in ``refused_answers``.

The firmware is the real one (the SIL library, and the host program over a pty); what it sends is rewritten
on its way to the harness by a stranger in the middle: the harness is what is under test.
"""
from __future__ import annotations

import csv
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import serial

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.contract.answers import FOREIGN_HASH, AnswerGuard
from pipebot.hil.links.framing import FrameParser, encode_frame
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.lockstep import run_lockstep

STATUS_ID, TORQUE_ID = 0x121, 0x120


@pytest.fixture(scope="module")
def fw(paper_design, tmp_path_factory):
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    return art, Wire(art.generated / "pipebot.dbc"), load_library(art.sil_library)


class Rewriting:
    """A SilLink whose answers pass through ``rewrite(n, can_id, data) -> data`` (n: answers so far of that id)."""

    def __init__(self, link: SilLink, rewrite) -> None:
        self.link, self.rewrite, self.seen = link, rewrite, {}

    def send(self, can_id: int, data: bytes) -> None:
        self.link.send(can_id, data)

    def recv(self, timeout: float):
        m = self.link.recv(timeout)
        if m is None:
            return None
        n = self.seen[m[0]] = self.seen.get(m[0], 0) + 1
        return m[0], self.rewrite(n, m[0], m[1])

    def close(self) -> None:
        self.link.close()


def status_with(data: bytes, state=None, reason=None, hash32=None) -> bytes:
    b = bytearray(data)
    if state is not None:
        b[0] = state
    if reason is not None:
        b[1] = reason
    if hash32 is not None:
        b[4:8] = struct.pack("<I", hash32)
    return bytes(b)


def run_rewritten(doc, fw, folder: Path, rewrite, duration_s: float = 0.3):
    _, wire, lib = fw
    sc = replace(scenarios.load("paper-3"), duration_s=duration_s)
    rec = Recorder(folder, "vcan0")
    try:
        out = run_lockstep(doc, sc, Rewriting(SilLink(SilApp(lib)), rewrite), wire, rec)
    finally:
        rec.close()
    return out


def torques(folder: Path) -> list[tuple[float, float, float]]:
    with open(folder / "trajectories.csv") as f:
        return [tuple(float(x) for x in row[6:9]) for row in list(csv.reader(f))[1:]]


def test_the_guard_takes_its_bounds_from_the_wire(fw):
    _, wire, _ = fw
    g = AnswerGuard.of(wire)
    keys = {key for b in g.bounds.values() for *_, key in b}
    assert {"STATUS.STATE", "STATUS.REASON", "TORQUE.TAU1", "TORQUE.TAU2", "TORQUE.TAU3"} <= keys
    assert not any(k.endswith(".STEP") or k.startswith(("COUNTERS.", "REJECTS.")) for k in keys)  # full words
    tau = wire.by_name["TORQUE"]
    limit = tau.raw_max[tau.signals.index("TAU1")]
    assert limit * wire.scale("TORQUE", "TAU1") <= 15.0 < 32767 * wire.scale("TORQUE", "TAU1")  # 15 N*m in LSBs
    ok = tau.unpack(tau.encode({"TAU1": limit, "TAU2": -limit, "TAU3": 0, "STEP": 7}))
    assert g.check(TORQUE_ID, ok) is None
    assert g.check(TORQUE_ID, (limit + 1, 0, 0, 7)) == "TORQUE.TAU1"
    assert g.check(TORQUE_ID, (0, 0, -32767, 7)) == "TORQUE.TAU3"
    st = wire.by_name["STATUS"]
    assert g.check(STATUS_ID, st.unpack(status_with(bytes(8), state=200))) == "STATUS.STATE"
    assert g.check(STATUS_ID, st.unpack(status_with(bytes(8), state=1, reason=99))) == "STATUS.REASON"
    g.hash32 = 0x5E954FDB
    assert g.check(STATUS_ID, st.unpack(status_with(bytes(8), state=1, hash32=0x12345678))) == FOREIGN_HASH
    assert g.check(STATUS_ID, st.unpack(status_with(bytes(8), state=1, hash32=0x5E954FDB))) is None


@pytest.mark.parametrize("state, reason, key", [(200, None, "STATUS.STATE"), (None, 99, "STATUS.REASON"),
                                                (255, 255, "STATUS.STATE")])
def test_an_absurd_status_mid_run_is_refused_and_counted_not_a_crash(paper_design, fw, tmp_path, state, reason,
                                                                      key):
    """Before: IndexError (tuple index out of range) at the first such STATUS, the run lost."""
    def rewrite(n, can_id, data):
        return status_with(data, state, reason) if can_id == STATUS_ID and n >= 5 else data
    out = run_rewritten(paper_design.doc, fw, tmp_path, rewrite)
    assert out.error is None and out.steps_done == 300
    statuses = 300 // 10  # one STATUS every 10 periods (firmware/app/pb_app_period.c), the 1st answered the handshake
    assert out.refused_answers == {key: statuses + 1 - 4}
    assert out.states_seen == ["RUN"] and out.status["STATE"] == 1  # the last good STATUS stands
    assert out.missed_steps == 0  # a STATUS is no answer to a step: nothing else changes


def test_a_torque_beyond_the_limit_is_never_applied_the_wheels_hold(paper_design, fw, tmp_path):
    """Before: raw 32767 (16 N*m) reached the plant; now the step is a missing answer (Hold) and counted."""
    bad = range(100, 104)

    def rewrite(n, can_id, data):
        if can_id == TORQUE_ID and n - 1 in bad:  # the n-th TORQUE answers step n - 1
            return struct.pack("<hhh", 32767, -32767, 32767) + data[6:]
        return data
    out = run_rewritten(paper_design.doc, fw, tmp_path, rewrite)
    ref = run_rewritten(paper_design.doc, fw, tmp_path / "ref", lambda n, c, d: d)
    assert out.error is None and out.steps_done == 300 and ref.refused_answers == {}
    assert out.refused_answers == {"TORQUE.TAU1": 4}
    assert out.missed_steps == 4 and out.late_answers == 0
    tau, tau_ref = torques(tmp_path), torques(tmp_path / "ref")
    assert max(abs(x) for row in tau for x in row) <= 15.0
    assert tau[:100] == tau_ref[:100]
    assert tau[100] == tau[101] == tau_ref[99]  # hold_periods = 2: the last command kept two periods
    assert tau[102] == tau[103] == (0.0, 0.0, 0.0)  # then zero


def test_a_status_with_another_designs_hash_mid_run_is_refused_and_counted(paper_design, fw, tmp_path):
    """Before: taken silently (out.status carried the stranger's hash). The handshake's hash is the one."""
    def rewrite(n, can_id, data):
        if can_id == STATUS_ID and n >= 10:
            return status_with(data, state=2, reason=3, hash32=0xDEADBEEF)  # a stranger in SAFE
        return data
    out = run_rewritten(paper_design.doc, fw, tmp_path, rewrite)
    assert out.error is None and out.steps_done == 300
    assert out.refused_answers == {FOREIGN_HASH: 300 // 10 + 1 - 9}
    assert out.status["DESIGN_HASH"] == out.firmware_hash32 != 0xDEADBEEF
    assert out.states_seen == ["RUN"]


def test_an_absurd_status_at_the_handshake_is_no_answer_the_next_good_one_is(paper_design, fw, tmp_path):
    def rewrite(n, can_id, data):
        return status_with(data, state=200) if can_id == STATUS_ID and n == 1 else data
    out = run_rewritten(paper_design.doc, fw, tmp_path, rewrite)
    assert out.error is None and out.steps_done == 300
    assert out.refused_answers == {"STATUS.STATE": 1}
    assert out.status["STATE"] in (0, 1)


def test_another_firmware_message_is_kept_by_name(paper_design, fw, tmp_path):
    """A message a newer firmware adds is booked by its name (RunOutcome.other_messages), never an error."""
    _, wire, _ = fw
    from pipebot.hil.contract.outcome import RunOutcome

    out = RunOutcome()
    out.note("GUARDS", {"FAR_STEP": 3})
    assert out.other_messages == {"GUARDS": {"FAR_STEP": 3}}
    extra = [n for n, c in wire.by_name.items()
             if c.can_id in wire.firmware_ids and n not in ("TORQUE", "STATUS", "COUNTERS", "REJECTS", "SEQUENCE")]
    if extra:  # the firmware of this tree sends one (issue 17: GUARDS): a run books it
        ref = run_rewritten(paper_design.doc, fw, tmp_path, lambda n, c, d: d)
        assert set(extra) <= set(ref.other_messages)


# --- the whole command, over a real pty: a stranger between the firmware and the harness -------------------

class RewritingProxy:
    """A TCP server on loopback relaying to the host firmware's pty; each STATUS frame from the firmware from the
    ``after``-th on gets STATE = ``state`` (a valid CRC: the frame is re-encoded). The harness uses ``socket://``."""

    def __init__(self, pty: str, state: int, after: int = 5) -> None:
        self.pty = serial.serial_for_url(pty, timeout=0)
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.srv.getsockname()[1]}"
        self.state, self.after, self.statuses = state, after, 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _down(self, parser: FrameParser, data: bytes) -> bytes:
        out = bytearray()
        for f in parser.feed(data):
            payload = bytes(f.data)
            if f.msg_id == STATUS_ID & 0xFF:
                self.statuses += 1
                if self.statuses >= self.after:
                    payload = status_with(payload, state=self.state)
            out += encode_frame(f.msg_id, f.seq, payload)
        return bytes(out)

    def _serve(self) -> None:
        self.srv.settimeout(5.0)
        conn, _ = self.srv.accept()
        conn.setblocking(False)
        parser = FrameParser()
        while not self.stop.is_set():
            moved = False
            try:
                data = conn.recv(4096)
                if not data:
                    return
                self.pty.write(data)
                moved = True
            except BlockingIOError:
                pass
            data = self.pty.read(4096)
            if data:
                conn.sendall(self._down(parser, data))
                moved = True
            if not moved:
                time.sleep(0.0002)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.srv.close()
        self.pty.close()


def test_pipebot_hil_over_serial_with_an_absurd_status_completes_and_writes_its_results(paper_design, fw, tmp_path):
    """Before: exit 1 with a 23-line IndexError traceback, no metrics.json, no junit.xml."""
    art, _, _ = fw
    design = tmp_path / "design.json"
    design.write_text(json.dumps(paper_design.doc))
    with FirmwareProcess(art.host_program, ["--mode", "lockstep"]) as proc:
        proxy = RewritingProxy(proc.announced, state=200)
        try:
            r = subprocess.run([sys.executable, "-m", "pipebot", "hil", "--design", str(design), "--build-dir",
                                str(art.generated.parent), "--transport", "serial", "--port", proxy.url,
                                "--external-firmware", "--set", "duration_s=0.3", "--plots", "none",
                                "-o", str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
        finally:
            proxy.close()
    assert "Traceback" not in r.stderr and "IndexError" not in r.stderr, r.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert (tmp_path / "run" / "junit.xml").is_file()
    assert m["error"] is None and m["steps"] == 300
    assert m["refused_answers"]["STATUS.STATE"] >= 20
    assert "refused" in r.stdout and "STATUS.STATE" in r.stdout


@pytest.mark.alone
def test_a_realtime_run_refuses_an_absurd_status_too(paper_design, fw, tmp_path):
    """Before: the realtime loop's STATES[...] look-up raised IndexError at the first such STATUS."""
    from pipebot.hil.runners.session import TransportOptions, run

    art, _, _ = fw
    sc = replace(scenarios.load("paper-3"), duration_s=0.3)
    with FirmwareProcess(art.host_program, ["--mode", "realtime"]) as proc:
        proxy = RewritingProxy(proc.announced, state=200)
        try:
            r = run(paper_design.doc, sc, art, TransportOptions("serial", mode="realtime", port=proxy.url,
                                                                start_firmware=False), tmp_path, plot=False,
                    progress=False)
        finally:
            proxy.close()
    assert r.outcome.error is None, r.outcome.error
    assert r.outcome.refused_answers.get("STATUS.STATE", 0) >= 10
    assert all(s in ("INIT", "RUN", "SAFE", "FAULT") for s in r.outcome.states_seen)
