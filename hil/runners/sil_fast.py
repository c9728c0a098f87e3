"""``pipebot hil --transport sil`` in lockstep through the batched C loop: the Python loop's run, 50x faster.

A sil run without ``[[faults]]`` is one robot of the batched engine (hil/batch/engine.py:
the same firmware application, sensors' quantization, noise streams and plant, in C)
with its frame capture on. From what it returns this module writes the run
folder the Python lockstep loop (hil/runners/lockstep.py) writes: every row, every
frame in the order the loop books them (a step's frames sent, then those
received), and the same :class:`~pipebot.hil.contract.outcome.RunOutcome`, the firmware's
STATUS, COUNTERS, REJECTS and SEQUENCE read back from the captured frames as the
loop reads them. tests/test_sil_fast.py holds the two run folders equal.

Anything the C loop does not reproduce goes to the Python loop, which stays the
reference: a run that stops early (a diverged plant, a silent firmware), a
firmware of another design, a missing batch library (no compiler). The C loop
runs before anything is recorded, so such a run starts from a clean recorder.
Difference: the rows are written when the C loop is done (it runs 2,000 steps
in a few milliseconds), not as each step goes, so a SIGKILL during the C loop
loses the steps it ran (the Python loop loses at most FLUSH_EVERY_ROWS).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from pipebot.designer.design_file import short_hash
from pipebot.common.errors import UserError
from pipebot.designer.firmware_build import Artifacts
from pipebot.designer.wire import REASONS, STATES
from pipebot.hil.links.sil_library import load_library
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.frame_lines import FrameBlock
from pipebot.hil.results.recorder import NUMERIC_COLUMNS, Recorder
from pipebot.hil.robot.scenario import Scenario
from pipebot.hil.contract.outcome import RunOutcome

_engines: dict[tuple[str, str], Any] = {}


def _engine(doc: dict[str, Any], art: Artifacts) -> Any:
    """The batch engine of this design and build, made (and its library built) once per process.

    Parallel processes (``pipebot reproduce``'s workers) building in one folder take turns:
    hil/batch/clib.py holds the build folder's lock around make.
    """
    from pipebot.hil.batch.engine import BatchEngine  # the batch layer loads only for a sil run

    key = (doc["design_hash"], str(art.generated.resolve()))
    if key not in _engines:
        _engines[key] = BatchEngine(doc, art)
    return _engines[key]


def booked_order(frames: np.ndarray) -> np.ndarray:
    """Indices of captured frames in the order the Python loop books them.

    The capture has them in the order they crossed (the SIL application answers a frame at once); the loop
    sends all of a step's frames, then reads the answers: per step (the handshake first), the sent frames,
    then the received ones, each in capture order.
    """
    if not len(frames):
        return np.zeros(0, dtype=np.intp)
    key = frames["step"].astype(np.int64) * 2 + (1 - frames["handshake"].astype(np.int64))
    group = np.concatenate(([0], np.cumsum(key[1:] != key[:-1])))  # contiguous runs of one step
    return np.lexsort((np.arange(len(frames)), 1 - frames["tx"].astype(np.int64), group))


def run_sil_batch(doc: dict[str, Any], scenario: Scenario, art: Artifacts, wire: Wire, recorder: Recorder,
                  out: RunOutcome) -> bool:
    """Run ``scenario`` through the C loop and record it as the lockstep loop would; False: it did not run.

    False (nothing recorded, ``out`` untouched) for what only the Python loop reproduces: ``[[faults]]``,
    no batch library, a firmware reporting another design, a run that stopped before its end.
    """
    if scenario.faults:
        return False
    want = short_hash(doc["design_hash"])
    try:
        # the firmware the Python loop would run (the SIL library built by `pipebot build`) must be this
        # design's, as the batch library is: else the Python loop refuses it (or runs it, allowed) in its words
        if load_library(art.sil_library).pb_sil_design_hash32() != want:
            return False
        engine = _engine(doc, art)
    except (UserError, OSError):  # no compiler, a library of another design: the Python loop says what it says
        return False
    if engine.lib.design_hash32 != want:
        return False
    t0 = time.monotonic()
    run = engine.run([scenario], capture=0, metrics=False)[0]
    if run.error is not None or run.steps != run.steps_planned:
        return False
    ordered = run.frames[booked_order(run.frames)]
    ts = engine.const.period_s
    hs = ordered["handshake"].astype(bool)
    steps = ordered["step"]
    block = FrameBlock(t=np.where(hs, 0.0, steps * ts).tolist(),  # k * ts, as the loop's t (the handshake's 0.0)
                       can_id=ordered["can_id"].tolist(), length=ordered["len"].tolist(),
                       tx=ordered["tx"].astype(bool).tolist(), data=ordered["data"].tobytes(),
                       before_row=steps.tolist())
    # what the loop decodes: every frame received but the TORQUE answers (the C loop acted on them: Hold, and
    # counted the late ones); the handshake's STATUS is the handshake's, not noted
    torque = wire.by_name["TORQUE"]
    answers = np.flatnonzero((ordered["tx"] == 0) & ~((ordered["can_id"] == torque.can_id)
                                                      & (ordered["len"] == torque.dlc) & ~hs))
    status: dict[str, int] | None = None
    booked = RunOutcome()
    for j in answers.tolist():
        frame = block.data[8 * j: 8 * j + block.length[j]]
        decoded = wire.decode_answer(block.can_id[j], frame)
        if decoded is None:
            booked.foreign_frames += 1
        elif hs[j]:
            if decoded[0] == "STATUS" and status is None:
                status = decoded[1]  # handshake(): the STATUS answering the set-point
        else:
            booked.note(*decoded)
    if status is None:
        return False
    if status["DESIGN_HASH"] != want:
        return False  # the Python loop refuses it in its words
    codes = run.firmware_state.astype(np.int64) * 256 + run.firmware_reason
    named = {c: (STATES[c // 256], REASONS[c % 256]) for c in np.unique(codes).tolist()}
    names = [named[c] for c in codes.tolist()]
    a = run.arrays
    values = np.column_stack([a[c] for c in NUMERIC_COLUMNS])
    recorder.rows(values, names, block)
    out.status = booked.status or status
    out.firmware_hash32 = status["DESIGN_HASH"]
    out.counters, out.rejects, out.sequence = booked.counters, booked.rejects, booked.sequence
    out.other_messages = booked.other_messages  # GUARDS (and any newer firmware message), as the loop books them
    out.states_seen = booked.states_seen
    out.foreign_frames = booked.foreign_frames
    out.missed_steps, out.late_answers = run.missed_steps, run.late_answers
    out.steps_done = run.steps
    out.fault_metrics = {}
    out.wall_s = time.monotonic() - t0
    return True
