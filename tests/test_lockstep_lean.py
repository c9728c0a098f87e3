"""The one lockstep loop gives the run of a plain reference loop: same files, same outcome.

The reference (:func:`reference_run`, below) is the loop as hil/runners/lockstep.py's docstring tells it,
written the general way: the step's messages as dicts (hil/contract/step_messages.py), ``Wire.encode``,
``Wire.decode_answer``, the hold rule and the silence that ends a run. The loop under test packs with the
DBC's structs (hil/runners/plain_port.py) and decodes without dicts. Both drive the real SIL firmware; over a
link that loses, repeats and adds frames (seeded), the missed, late and foreign counts agree too.
"""
from __future__ import annotations

import collections
import random
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebot.designer.firmware_build import build_firmware
from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.contract.answers import AnswerGuard
from pipebot.hil.contract.run_errors import HilError
from pipebot.hil.contract.hold import Hold
from pipebot.hil.contract.outcome import RunOutcome, guarded
from pipebot.hil.contract.step_messages import setpoint_message, step_messages
from pipebot.hil.contract.waits import MAX_SILENCE_S
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.links.step_frames import collect, send_message
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.sensors import EncoderSettings, ImuSettings, SensorSettings
from pipebot.hil.runners.handshake import handshake
from pipebot.hil.runners.lockstep import run_lockstep
from pipebot.hil.runners.rig import rig

FILES = ("trajectories.csv", "can.log", "can.asc")


@pytest.fixture(scope="module")
def fw(paper_design, tmp_path_factory):
    art = build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")
    return Wire(art.generated / "pipebot.dbc"), load_library(art.sil_library)


class Unreliable:
    """A SilLink whose answers are lost, repeated or joined by frames of another node, from a seeded stream."""

    def __init__(self, link: SilLink, seed: int, lose: float, repeat: float, foreign: float) -> None:
        self.link, self.rng = link, random.Random(seed)
        self.lose, self.repeat, self.foreign = lose, repeat, foreign
        self.queue: collections.deque = collections.deque()

    def send(self, can_id: int, data: bytes) -> None:
        self.link.send(can_id, data)
        while (m := self.link.recv(0.0)) is not None:
            r = self.rng.random()
            if r < self.lose:
                continue
            self.queue.append(m)
            if r < self.lose + self.repeat:
                self.queue.append(m)  # a late answer on the next step, or a duplicate now
            if self.rng.random() < self.foreign:
                self.queue.append(self.rng.choice([(0x7F0, b"\x01\x02"), (m[0], m[1][:3]), (0x110, bytes(8))]))

    def recv(self, timeout: float):
        return self.queue.popleft() if self.queue else None

    def close(self) -> None:
        self.link.close()


def reference_run(doc, sc, link, wire: Wire, rec: Recorder, answer_timeout_s: float) -> RunOutcome:
    """A run without faults, one message dict at a time (see the module docstring)."""
    r = rig(doc, sc, wire)
    out = RunOutcome()
    v_raw = r.setpoint_raw(sc.setpoint(0.0))
    hold = Hold(sc.faults.hold_periods)
    max_silence = max(MAX_SILENCE_S, 2 * answer_timeout_s)
    torque_id = wire.by_name["TORQUE"].can_id
    guard = AnswerGuard.of(wire)
    with guarded(out):
        out.status = handshake(link, wire, doc, v_raw, False, rec, guard, out.refuse)
        out.firmware_hash32 = guard.hash32 = out.status["DESIGN_HASH"]
        in_row, alive_at = 0, time.monotonic()
        for k in range(r.n_steps):
            t = k * r.ts
            want_raw = r.setpoint_raw(sc.setpoint(t))
            msgs = []
            if want_raw != v_raw:
                v_raw = want_raw
                msgs.append(setpoint_message(v_raw))
            frame = r.sensors.sample(r.plant)
            for name, raw in msgs + step_messages(wire, k, frame.imu, frame.omega):
                send_message(link, wire, rec, t, name, raw)
            torque = None
            for can_id, data in collect(link, rec, t, k, torque_id, True, None, answer_timeout_s):
                decoded = wire.decode_answer(can_id, data)
                if decoded is None:
                    out.foreign_frames += 1
                elif (why := guard.check_named(can_id, decoded[1], wire.by_id[can_id].signals)) is not None:
                    out.refuse(why)
                elif decoded[0] == "TORQUE":
                    if decoded[1]["STEP"] == k & 0xFFFF and torque is None:
                        torque = decoded[1]
                    else:
                        out.late_answers += 1
                else:
                    out.note(*decoded)
            if torque is None:
                out.missed_steps += 1
                in_row += 1
                if time.monotonic() - alive_at >= max_silence:  # silence is time since the last answer
                    raise HilError(f"the firmware did not answer for {time.monotonic() - alive_at:.2f} s: {in_row} "
                                   f"steps in a row, from step {k - in_row + 1} (t = {(k - in_row + 1) * r.ts:.3f} s)")
            else:
                in_row, alive_at = 0, time.monotonic()
            tau = hold.apply(None if torque is None else
                             np.array([torque["TAU1"], torque["TAU2"], torque["TAU3"]], dtype=float) * r.tau_lsb)
            state = STATES[out.status.get("STATE", 0)] if out.status else "INIT"
            reason = REASONS[out.status.get("REASON", 0)] if out.status else ""
            rec.row(t, r.plant.state, tau, sc.setpoint(t), state, reason)
            r.plant.step(tau, r.ts)
            out.steps_done = k + 1
    return out


def one_run(doc, sc, fw, folder: Path, reference: bool, wrap=None, timeout: float = 1.0):
    wire, lib = fw
    link = SilLink(SilApp(lib))
    link = wrap(link) if wrap else link
    rec = Recorder(folder, "vcan0", start_unix_s=1_700_000_000.5)
    error = None
    try:
        if reference:
            out = reference_run(doc, sc, link, wire, rec, timeout)
        else:
            out = run_lockstep(doc, sc, link, wire, rec, answer_timeout_s=timeout)
    except HilError as exc:
        out, error = None, str(exc)
    finally:
        rec.close()
    return ({k: v for k, v in vars(out).items() if k not in ("wall_s", "answer_wait")} if out else error,  # clocks
            {name: (folder / name).read_bytes() for name in FILES})


NOISY = SensorSettings(ImuSettings((0.01, 0.05, 0.01, 0.05), (0.001, -0.002, 0.0, 0.003), 2),
                       EncoderSettings(1024, 0.2, 0.05, 1), seed=11)


@pytest.mark.parametrize("variant", ["paper-3", "noisy, counting, late sensors; a set-point profile"])
def test_the_loop_writes_the_reference_loops_run(paper_design, fw, tmp_path, variant):
    sc = replace(scenarios.load("paper-3"), duration_s=0.4)
    if variant != "paper-3":
        sc = replace(sc, sensors=NOISY, profile=((0.0, 0.2), (0.1, 0.6), (0.25, -0.3)))
    ref = one_run(paper_design.doc, sc, fw, tmp_path / "ref", True)
    loop = one_run(paper_design.doc, sc, fw, tmp_path / "loop", False)
    assert ref[0]["steps_done"] == 400 and ref[0]["missed_steps"] == 0
    assert loop == ref


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**32), lose=st.sampled_from([0.05, 0.3, 0.97]), repeat=st.sampled_from([0.0, 0.2]),
       foreign=st.sampled_from([0.0, 0.1]))
def test_over_a_lossy_link_the_loop_counts_the_reference_loops_misses(paper_design, fw, tmp_path_factory, seed, lose,
                                                                      repeat, foreign):
    """Missed steps (Hold), late answers, foreign frames, and the end of a run that stays silent."""
    sc = replace(scenarios.load("paper-3"), duration_s=0.25)
    base = tmp_path_factory.mktemp("lossy")
    runs = [one_run(paper_design.doc, sc, fw, base / name, ref, lambda link: Unreliable(link, seed, lose, repeat,
                                                                                         foreign), timeout=0.05)
            for name, ref in (("ref", True), ("loop", False))]
    assert runs[0] == runs[1]
    if isinstance(runs[0][0], dict):
        assert runs[0][0]["missed_steps"] > 0
