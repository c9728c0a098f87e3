"""A lost answer is cheap on a lossy link, a slow answer on a lossless one is still waited for (issue 17 §2).

Before: over a link losing 10 % of its frames each way, `pipebot hil` at default settings ended the run
(serial: at step 72 of 2,000, "did not answer 2 steps in a row", 1 s each); with `--answer-timeout 0.25`
it completed in 100 s for a 2 s run. The rule now (hil/contract/waits.py, ``AnswerClock``): the whole
``--answer-timeout`` until an answer was lost, then TCP's srtt + 4 rttvar of the measured answer times,
clamped to [5 ms, --answer-timeout]; and silence that ends a run is wall time since the last answer (2 s),
not a count of misses.
"""
from __future__ import annotations

import csv
import time
from dataclasses import replace
from pathlib import Path

import pytest

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.contract.run_errors import HilError
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_FLOOR_S, MAX_SILENCE_S, AnswerClock
from pipebot.hil.links.firmware_proc import FirmwareProcess
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.runners.lockstep import Patience, run_lockstep
from pipebot.hil.runners.session import TransportOptions, run
from test_faults_run import LossyProxy


@pytest.fixture(scope="module")
def art(paper_design, tmp_path_factory):
    return build_firmware(paper_design.doc, tmp_path_factory.mktemp("build"), "gcc")


def test_the_clock_waits_the_ceiling_until_an_answer_is_lost_then_adapts():
    c = AnswerClock(1.0)
    for _ in range(50):
        c.answered(0.0002)
    assert c.timeout == 1.0 and not c.lossy  # a slow answer on a link that loses nothing is waited for
    c.lost()
    assert c.lossy and c.timeout == ANSWER_TIMEOUT_FLOOR_S  # srtt + 4 rttvar = 0.2 ms: the floor
    for rtt in (0.010, 0.012, 0.008, 0.011):
        c.answered(rtt)
    assert ANSWER_TIMEOUT_FLOOR_S < c.timeout == pytest.approx(c.srtt + 4 * c.rttvar)
    before = c.timeout
    c.slow(0.3)  # an answer came after its wait ran out: it was slow, the wait grows at once
    assert c.timeout > before + 0.1 and c.slow_count == 1
    for _ in range(5):
        c.slow(5.0)
    assert c.timeout == 1.0  # never past the ceiling


def test_the_handshake_seeds_the_clock_and_one_lost_answer_never_ends_a_run():
    c = AnswerClock(1.0, first_rtt_s=0.002)
    c.lost()
    assert c.timeout == pytest.approx(0.002 + 4 * 0.001)
    assert Patience.of(1.0).max_silence_s == MAX_SILENCE_S == 2.0
    assert Patience.of(5.0).max_silence_s == 10.0  # two full waits at least


class SlowSil:
    """A SilLink whose answers to some steps come ``delay_s`` late: a loaded host, a link that loses nothing."""

    def __init__(self, link: SilLink, slow_steps: set[int], delay_s: float) -> None:
        self.link, self.slow, self.delay = link, slow_steps, delay_s
        self.sent_syncs = 0

    def send(self, can_id: int, data: bytes) -> None:
        self.link.send(can_id, data)
        if can_id == 0x113:  # SYNC: one step
            self.sent_syncs += 1

    def recv(self, timeout: float):
        if self.sent_syncs - 1 in self.slow:
            self.slow.discard(self.sent_syncs - 1)
            time.sleep(min(self.delay, timeout))
        return self.link.recv(timeout)

    def close(self) -> None:
        self.link.close()


def torques(folder: Path) -> list[list[str]]:
    with open(folder / "trajectories.csv") as f:
        return [row[6:9] for row in csv.reader(f)][1:]


def test_slow_answers_on_a_link_that_loses_nothing_are_waited_for_and_change_nothing(paper_design, art, tmp_path):
    wire, lib = Wire(art.generated / "pipebot.dbc"), load_library(art.sil_library)
    sc = replace(scenarios.load("paper-3"), duration_s=0.2)
    outs = []
    for name, wrap in (("plain", lambda link: link), ("slow", lambda link: SlowSil(link, {20, 80, 150}, 0.15))):
        rec = Recorder(tmp_path / name, "vcan0")
        try:
            outs.append(run_lockstep(paper_design.doc, sc, wrap(SilLink(SilApp(lib))), wire, rec))
        finally:
            rec.close()
    assert [o.missed_steps for o in outs] == [0, 0]
    assert outs[1].answer_wait["adaptive"] is False and outs[1].answer_wait["waits_ran_out"] == 0
    assert torques(tmp_path / "plain") == torques(tmp_path / "slow")


@pytest.mark.alone
def test_over_a_link_losing_10pct_of_its_frames_the_run_completes_at_default_settings(paper_design, art, tmp_path):
    """Before: ended at the second missed step in a row (1 s each); now a lost answer costs the adaptive wait."""
    sc = replace(scenarios.load("paper-3"), duration_s=0.5)
    with FirmwareProcess(art.host_program, ["--mode", "lockstep"]) as fw:
        proxy = LossyProxy(fw.announced, drop=0.1, seed=3)
        try:
            r = run(paper_design.doc, sc, art, TransportOptions(transport="serial", port=proxy.url), tmp_path,
                    plot=False, progress=False)
        finally:
            proxy.close()
    o = r.outcome
    assert o.error is None, o.error
    assert o.steps_done == 500 and 0 < o.missed_steps < 250
    assert o.answer_wait["adaptive"] is True and o.answer_wait["last_wait_s"] < 1.0
    wall = o.wall_s  # the handshake and the steps (not the plant's compilation or the folder's files)
    # the first loss waits the ceiling (1 s); after it a miss costs the adaptive wait, far below the 0.25 s a
    # fixed --answer-timeout 0.25 costs (a bound loose enough for a loaded machine: the wait is measured there)
    assert wall < 1.0 + 5.0 + o.missed_steps * 0.25
    assert (wall - 1.0) / o.missed_steps < 0.25


@pytest.mark.alone
def test_a_dead_firmware_still_ends_the_run_within_the_silence_and_one_wait(paper_design, art, tmp_path):
    wire = Wire(art.generated / "pipebot.dbc")
    lib = load_library(art.sil_library)
    sc = replace(scenarios.load("paper-3"), duration_s=1.0)

    class DiesAt:
        def __init__(self, link, k):
            self.link, self.k, self.syncs = link, k, 0

        def send(self, can_id, data):
            self.syncs += can_id == 0x113
            if self.syncs <= self.k:
                self.link.send(can_id, data)

        def recv(self, timeout):
            m = self.link.recv(timeout)
            if m is None:
                time.sleep(timeout)  # a real link waits out its timeout
            return m

        def close(self):
            self.link.close()
    rec = Recorder(tmp_path, "vcan0")
    t0 = time.monotonic()
    try:
        with pytest.raises(HilError, match=r"did not answer for 2\.\d\d s: \d+ steps in a row, from step 300"):
            run_lockstep(paper_design.doc, sc, DiesAt(SilLink(SilApp(lib)), 300), wire, rec)
    finally:
        rec.close()
    assert time.monotonic() - t0 < MAX_SILENCE_S + 1.0 + 2.0
