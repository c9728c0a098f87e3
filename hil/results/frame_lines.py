"""The frame lines of a run's ``can.log`` (candump) and ``can.asc`` (Vector ASCII), as python-can writes them.

python-can's writers open and close both files (:mod:`pipebot.hil.results.recorder`); the lines of the frames are
formatted here, with the arithmetic and the formats of ``CanutilsLogWriter.on_message_received`` and
``ASCWriter.on_message_received`` / ``log_event`` (python-can 4), without a ``can.Message`` per frame: one
frame at a time (:meth:`FrameLines.lines`) or a C loop's capture at once (:class:`FrameBlock`,
:meth:`FrameLines.block_lines`). tests/test_recorder_fast.py compares the files with python-can's.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass

import can
import numpy as np


class FrameLines:
    """Frame lines of ``can.log`` and ``can.asc``, formatted as python-can 4's writers format a classic frame.

    ``CanutilsLogWriter.on_message_received``: ``(%f) CHANNEL ID#DATA R|T``, the time held at the first
    frame's when one comes earlier; ``ASCWriter.on_message_received`` + ``log_event``: the time relative to
    the writer's start, ``{: 9.6f} CH  ID  Rx|Tx d DLC DATA``. tests/test_recorder_fast.py compares both
    files with python-can's writers byte for byte.
    """

    def __init__(self, channel: str, asc_default_channel: int, asc_started: float) -> None:
        self.log_channel = f"can{channel}" if channel.isdigit() else channel
        number = can.util.channel2int(channel)
        self.asc_channel = asc_default_channel if number is None else number + 1  # ASC channels count from 1
        self.asc_started = asc_started
        self.log_first: float | None = None
        self._fixed: dict[tuple[int, bool, int], tuple[str, str, str]] = {}  # what depends on the id only
        self._stamps: dict[float, tuple[str, str]] = {}  # both times of a run time t
        self._templates: dict[tuple[tuple[int, ...], int], tuple[str, str]] = {}  # by pattern and repeats

    def _times(self, start_us: int, t: float) -> tuple[str, str]:
        """The candump time ``(%f)`` and the ASC time of run time ``t`` (python-can's writers' arithmetic)."""
        times = self._stamps.get(t)
        if times is None:
            if len(self._stamps) > 64:  # the messages of one row share their t: a few entries are enough
                self._stamps.clear()
            stamp = (start_us + round(t * 1e6)) / 1e6
            if self.log_first is None:
                self.log_first = stamp or 0.0
            rel = stamp - self.asc_started if stamp >= self.asc_started else stamp
            times = self._stamps[t] = (f"({self.log_first if stamp < self.log_first else stamp:f})", f"{rel: 9.6f} ")
        return times

    def _parts(self, can_id: int, tx: bool, n: int) -> tuple[str, str, str]:
        """What a line holds besides the time and the data: it depends on the id, the direction and the length."""
        parts = self._fixed.get((can_id, tx, n))
        if parts is None:
            parts = self._fixed[(can_id, tx, n)] = (
                f" {self.log_channel} {can_id:03X}#", " T\n" if tx else " R\n",
                f"{self.asc_channel}  {f'{can_id:X}':<15} {'Tx' if tx else 'Rx':<4} d {n:x} ")
        return parts

    def lines(self, start_us: int, pending: list[tuple[float, int, bytes, bool]]) -> tuple[str, str]:
        """The ``can.log`` and ``can.asc`` text of ``pending`` messages ``(t, can_id, data, tx)``."""
        log, asc = [], []
        for t, can_id, data, tx in pending:
            times = self._times(start_us, t)
            parts = self._parts(can_id, tx, len(data))
            log.append(times[0] + parts[0] + data.hex().upper() + parts[1])
            asc.append(times[1] + parts[2] + data.hex(" ").upper() + "\n")
        return "".join(log), "".join(asc)

    def block_lines(self, start_us: int, block: "FrameBlock", j0: int, j1: int) -> tuple[str, str]:
        """:meth:`lines` of frames ``j0 .. j1 - 1`` of ``block``, a few format calls for many steps.

        Frames sharing their time (a step's) form a group; consecutive groups of one pattern of (id,
        direction, length) are written with one template, filled with their times and each frame's data.
        """
        log, asc = [], []
        codes, starts, n = block.codes, block.group_starts, len(block.t)
        g = bisect.bisect_right(starts, j0) - 1
        a = j0
        while a < j1:
            b = min(j1, starts[g + 1] if g + 1 < len(starts) else n)
            key = codes[a:b]
            # the groups after it with the same pattern (and within j0 .. j1)
            times = [self._times(start_us, block.t[a])]
            c, h = b, g + 1
            while c < j1 and h < len(starts) and starts[h] == c:
                d = starts[h + 1] if h + 1 < len(starts) else n
                if d > j1 or d - c != b - a or codes[c:d] != key:
                    break
                times.append(self._times(start_us, block.t[c]))
                c, h = d, h + 1
            templates = self._templates.get((tuple(key), len(times)))
            if templates is None:
                templates = self._templates[(tuple(key), len(times))] = self._make_templates(block, a, b, len(times))
            log.append(templates[0].format(*[x[0] for x in times], *block.hexes[a:c]))
            asc.append(templates[1].format(*[x[1] for x in times], *block.hexes_spaced[a:c]))
            a, g = c, h
        return "".join(log), "".join(asc)

    def _make_templates(self, block: "FrameBlock", a: int, b: int, repeat: int) -> tuple[str, str]:
        """The lines of ``repeat`` groups like frames ``a .. b - 1``: ``{i}`` the i-th group's time, then the data."""
        if len(self._templates) > 256:  # patterns are few; lengths of runs vary: keep it bounded
            self._templates.clear()
        log, asc = [], []
        width = b - a
        for r in range(repeat):
            for i, q in enumerate(range(a, b)):
                parts = self._parts(block.can_id[q], block.tx[q], block.length[q])
                esc = [x.replace("{", "{{").replace("}", "}}") for x in parts]
                data = "{%d}" % (repeat + r * width + i)
                log.append("{%d}" % r + esc[0] + data + esc[1])
                asc.append("{%d}" % r + esc[2] + data + "\n")
        return "".join(log), "".join(asc)


@dataclass
class FrameBlock:
    """Many wire messages for :meth:`Recorder.rows`, as columns (what a C loop's capture gives).

    ``data`` holds 8 bytes per frame (its first ``length[j]`` are the frame's); ``before_row[j]``: the row the
    message is booked before (non-decreasing; the number of rows: after the last one).
    """

    t: list[float]
    can_id: list[int]
    length: list[int]
    tx: list[bool]
    data: bytes
    before_row: list[int]

    def __post_init__(self) -> None:
        hx, hs = self.data.hex().upper(), self.data.hex(" ").upper() + " "  # hs: 3 characters a byte
        self.hexes = [hx[16 * q: 16 * q + 2 * n] for q, n in enumerate(self.length)]
        self.hexes_spaced = [hs[24 * q: 24 * q + 3 * n - 1] if n else "" for q, n in enumerate(self.length)]
        ids, tx, n = np.asarray(self.can_id, dtype=np.int64), np.asarray(self.tx, dtype=np.int64), np.asarray(
            self.length, dtype=np.int64)
        self.codes = ((ids << 5) | (tx << 4) | n).tolist()  # (id, direction, length): a line's pattern
        t = np.asarray(self.t, dtype=float)
        self.group_starts = np.flatnonzero(np.concatenate(([True], t[1:] != t[:-1]))).tolist() if len(t) else []

    def __len__(self) -> int:
        return len(self.t)
