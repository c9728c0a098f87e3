"""The handshake before a run's first step: the set-point out, the STATUS that answers it, the design checked."""
from __future__ import annotations

import time
from typing import Any, Callable

from pipebot.designer.design_file import short_hash
from pipebot.hil.contract.answers import FOREIGN_HASH, AnswerGuard
from pipebot.hil.contract.run_errors import HashMismatch, HilError
from pipebot.hil.contract.port import Link
from pipebot.hil.contract.step_messages import setpoint_message
from pipebot.hil.contract.waits import HANDSHAKE_RETRY_S, HANDSHAKE_TIMEOUT_S
from pipebot.hil.links.step_frames import send_message
from pipebot.hil.links.wire_codec import Wire
from pipebot.hil.results.recorder import Recorder


def handshake(link: Link, wire: Wire, doc: dict[str, Any], v_ref_raw: int, allow_mismatch: bool,
              recorder: Recorder, guard: AnswerGuard | None = None,
              refused: Callable[[str], None] | None = None) -> dict[str, int]:
    """Send SETPOINT until a STATUS answers (bounded), and check the design hash.

    A STATUS that ``guard`` refuses (a STATE or REASON outside its table: hil/contract/answers.py) is no
    answer: it is counted through ``refused(reason)`` and the wait goes on.

    Raises
    ------
    HashMismatch
        The firmware reports another design (unless ``allow_mismatch``).
    HilError
        No STATUS within :data:`~pipebot.hil.contract.waits.HANDSHAKE_TIMEOUT_S`.
    """
    deadline = time.monotonic() + HANDSHAKE_TIMEOUT_S
    while time.monotonic() < deadline:
        send_message(link, wire, recorder, 0.0, *setpoint_message(v_ref_raw))
        retry = min(deadline, time.monotonic() + HANDSHAKE_RETRY_S)
        while time.monotonic() < retry:
            got = link.recv(retry - time.monotonic())
            if got is None:
                continue
            recorder.message(*got, tx=False, t=0.0)
            decoded = wire.decode_answer(*got)
            if decoded and decoded[0] == "STATUS":
                status = decoded[1]
                why = None if guard is None else guard.check_named(got[0], status, wire.by_id[got[0]].signals)
                if why is not None and why != FOREIGN_HASH:  # another design's hash is told below, in one line
                    if refused is not None:
                        refused(why)
                    continue
                want = short_hash(doc["design_hash"])
                if status["DESIGN_HASH"] != want and not allow_mismatch:
                    raise HashMismatch(f"the firmware reports design {status['DESIGN_HASH']:08x}, this design is "
                                       f"{want:08x}: rebuild it with `pipebot build`, or pass --allow-hash-mismatch")
                return status
    raise HilError(f"the firmware did not answer the set-point with a STATUS within {HANDSHAKE_TIMEOUT_S:g} s")
