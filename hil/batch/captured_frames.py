"""The frames the batch captured for one robot, in the order the lockstep runner books them into its recorder."""
from __future__ import annotations

import numpy as np


def frame_messages(frames: np.ndarray, period_s: float) -> list[tuple[float, int, bytes, bool]]:
    """The captured frames as the lockstep runner books them into its recorder: ``(t, can_id, data, tx)``.

    The capture keeps the order the frames crossed (the SIL application
    answers a SETPOINT at once); the runner sends all of a step's messages and
    then reads the answers (``PlainPort.exchange``), so its recorder books a
    step's frames sent first, then those received, each in order. This gives
    that order: the handshake's at t = 0.0, step k's at ``k * period_s``
    (lockstep.py's ``t``).
    """
    out: list[tuple[float, int, bytes, bool]] = []
    rx: list[tuple[float, int, bytes, bool]] = []
    group = None
    for f in frames:
        here = (bool(f["handshake"]), int(f["step"]))
        if here != group:
            out += rx
            rx, group = [], here
        m = (0.0 if f["handshake"] else int(f["step"]) * period_s, int(f["can_id"]), bytes(f["data"][:int(f["len"])]),
             bool(f["tx"]))
        (out if m[3] else rx).append(m)
    return out + rx
