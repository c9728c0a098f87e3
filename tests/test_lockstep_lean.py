"""The lean lockstep loop (runs without faults) gives the run of the general loop: same files, same outcome.

Both loops drive the real SIL firmware; the general one (``reference_loop=True``) is the loop the fault layer
uses. Over a link that loses, repeats and adds frames (seeded), the missed, late and foreign counts agree too.
"""
from __future__ import annotations

import collections
import random
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebot.designer.firmware_build import build_firmware
from pipebot.hil.links.sil_library import SilApp, load_library
from pipebot.hil.links.sil_link import SilLink
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder
from pipebot.hil.robot import scenario as scenarios
from pipebot.hil.robot.sensors import EncoderSettings, ImuSettings, SensorSettings
from pipebot.hil.runners.lockstep import HilError, run_lockstep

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


def one_run(doc, sc, fw, folder: Path, reference: bool, wrap=None, timeout: float = 1.0):
    wire, lib = fw
    link = SilLink(SilApp(lib))
    rec = Recorder(folder, "vcan0", start_unix_s=1_700_000_000.5)
    error = None
    try:
        out = run_lockstep(doc, sc, wrap(link) if wrap else link, wire, rec, answer_timeout_s=timeout,
                           reference_loop=reference)
    except HilError as exc:
        out, error = None, str(exc)
    finally:
        rec.close()
    return ({k: v for k, v in vars(out).items() if k != "wall_s"} if out else error,
            {name: (folder / name).read_bytes() for name in FILES})


NOISY = SensorSettings(ImuSettings((0.01, 0.05, 0.01, 0.05), (0.001, -0.002, 0.0, 0.003), 2),
                       EncoderSettings(1024, 0.2, 0.05, 1), seed=11)


@pytest.mark.parametrize("variant", ["paper-3", "noisy, counting, late sensors; a set-point profile"])
def test_the_lean_loop_writes_the_general_loops_run(paper_design, fw, tmp_path, variant):
    sc = replace(scenarios.load("paper-3"), duration_s=0.4)
    if variant != "paper-3":
        sc = replace(sc, sensors=NOISY, profile=((0.0, 0.2), (0.1, 0.6), (0.25, -0.3)))
    ref = one_run(paper_design.doc, sc, fw, tmp_path / "ref", True)
    lean = one_run(paper_design.doc, sc, fw, tmp_path / "lean", False)
    assert ref[0]["steps_done"] == 400 and ref[0]["missed_steps"] == 0
    assert lean == ref


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**32), lose=st.sampled_from([0.05, 0.3, 0.97]), repeat=st.sampled_from([0.0, 0.2]),
       foreign=st.sampled_from([0.0, 0.1]))
def test_over_a_lossy_link_both_loops_count_the_same_misses(paper_design, fw, tmp_path_factory, seed, lose, repeat,
                                                            foreign):
    """Missed steps (Hold), late answers, foreign frames, and the end of a run that stays silent."""
    sc = replace(scenarios.load("paper-3"), duration_s=0.25)
    base = tmp_path_factory.mktemp("lossy")
    runs = [one_run(paper_design.doc, sc, fw, base / name, ref, lambda link: Unreliable(link, seed, lose, repeat,
                                                                                         foreign), timeout=0.05)
            for name, ref in (("ref", True), ("lean", False))]
    assert runs[0] == runs[1]
    if isinstance(runs[0][0], dict):
        assert runs[0][0]["missed_steps"] > 0
