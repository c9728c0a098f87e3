"""A step's frames on a link: one message sent and booked (:func:`send_message`), the answers read (:func:`collect`).

Every frame is handed to the run's log (the recorder) as it goes on or comes off the link, so a run
that stops early keeps every frame it moved.
"""
from __future__ import annotations

import time

from pipebot.hil.contract.port import Link, MessageLog, Msg
from pipebot.hil.contract.waits import ANSWER_TIMEOUT_S
from pipebot.hil.links.wire_codec import Wire


def send_message(link: Link, wire: Wire, log: MessageLog, t: float, name: str, raw: dict[str, int]) -> None:
    """Encode message ``name`` with raw values ``raw``, book it at simulated time ``t`` and send it."""
    can_id, data = wire.encode(name, raw)
    log.message(can_id, data, True, t)
    link.send(can_id, data)


def collect(link: Link, log: MessageLog, t: float, k: int, torque_id: int, until_answer: bool,
            count: int | None, timeout: float = ANSWER_TIMEOUT_S) -> list[Msg]:
    """What the firmware sends for step k, read within ``timeout``.

    Reads until the TORQUE answering step k when ``until_answer``, else until
    ``count`` messages came (0: reads nothing). A message that does not come
    in time is simply not there: the caller books the step as missed.
    """
    got: list[Msg] = []
    if not until_answer and not count:
        return got
    step = (k & 0xFFFF).to_bytes(2, "little")
    monotonic, recv, message = time.monotonic, link.recv, log.message
    deadline = monotonic() + timeout
    while True:
        left = deadline - monotonic()
        m = recv(left) if left > 0 else None
        if m is None:
            return got
        message(m[0], m[1], False, t)
        got.append(m)
        if until_answer:
            if m[0] == torque_id and m[1][6:8] == step:  # TORQUE.STEP: bytes 6..7 (designer/wire.py)
                return got
        elif len(got) >= count:  # type: ignore[operator]
            return got
