"""Everything a run writes into its folder, streamed to disk as the run goes.

A run that is killed, interrupted or cut short by its firmware keeps what it
did: each row and each wire message is written when it comes (through the
file's buffer), and the files are flushed to the kernel every
:data:`FLUSH_EVERY_ROWS` steps, so a SIGKILL of the harness loses at most
that many steps; :meth:`Recorder.close` (always called, also when a run
fails) writes the rest. Memory does not grow with the wire traffic: only the
numeric columns stay, as packed doubles, for :meth:`Recorder.arrays`.

- ``trajectories.csv``: one row per control step, SI units, the firmware's
  state and its reason (from the last STATUS);
- ``can.log`` (candump) and ``can.asc`` (Vector ASCII): python-can's own
  writers open and close them (headers, trailer) and the frame lines are
  formatted here exactly as their ``on_message_received`` formats them
  (:mod:`pipebot.hil.results.frame_lines`: building a ``can.Message`` per frame cost
  a third of a sil step; a test holds the files byte-equal to python-can's,
  tests/test_recorder_fast.py),
  so any CAN tool opens them. Their timestamps
  are wall-clock: the run's start (Unix seconds, whole milliseconds) plus
  the run's own time (simulated in lockstep), which ``trajectories.csv``
  keeps as ``t_s`` from 0. Tools expect a log that starts at a date:
  can-utils' ``log2asc`` (2020.11, Debian 12) takes a frame whose seconds
  are 0 for the first one and repeats its header before each frame of a
  log's first second (issue 10); an ASC file's ``date`` is the run's start;
- ``metrics.json`` and ``junit.xml``: see :mod:`pipebot.hil.results.result_files`.
"""
from __future__ import annotations

import array
import csv
import io
import locale
import time
from datetime import datetime
from pathlib import Path
from typing import Sequence, TextIO

import can
import numpy as np

from pipebot.common.fileio import cannot_write, open_new, writable_folder
from pipebot.hil.results.frame_lines import FrameBlock, FrameLines
from pipebot.hil.contract import interrupt

COLUMNS = ("t_s", "v_mps", "phi_rad", "phidot_radps", "psi_rad", "psidot_radps",
           "tau1_Nm", "tau2_Nm", "tau3_Nm", "v_ref_mps", "firmware_state", "firmware_reason")
NUMERIC_COLUMNS = COLUMNS[:10]
"""The columns :meth:`Recorder.arrays` returns (the others are names: STATES and REASONS of designer/wire.py)."""

FLUSH_EVERY_ROWS = 100
"""Rows between flushes to the kernel: the most a SIGKILL of the harness can lose (0.1 s at 1 kHz)."""


def read_numeric_columns(path: str | Path) -> dict[str, np.ndarray]:
    """The :data:`NUMERIC_COLUMNS` of a trajectories.csv this module wrote, one float array each.

    The file holds ``%.9g``: nine significant digits, not the recorded doubles (those are
    :meth:`Recorder.arrays` while the run is open).
    """
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    return {h: np.array([float(r[i]) for r in body]) for i, h in enumerate(head) if h in NUMERIC_COLUMNS}


class _RunASCWriter(can.io.ASCWriter):
    """python-can's ASC writer, its header dated with the run's start instead of the moment it opened."""

    def __init__(self, file: Path | TextIO, start: datetime, channel: int = 1) -> None:
        self._start = start  # before super().__init__, which writes the header
        super().__init__(file, channel=channel)

    def _format_header_datetime(self, dt: datetime) -> str:
        # the ``date`` line (what readers take the start from); ``Begin Triggerblock`` has it too. A
        # python-can without this hook dates the file when it opened, a few ms off: the tests would say so
        # (tests/test_can_log_tools.py). The milliseconds in three digits: python-can 4.6 writes 42 ms as
        # ".42", which its own ASCReader (strptime's %f) reads back as 420 ms: one run in ten (a start whose
        # milliseconds are below 100) had an ASC date 0.1 to 0.9 s late
        start = self._start
        return start.strftime(f"%a %b %d %H:%M:%S.{start.microsecond // 1000 % 1000:03d} %Y")


_ROW_FORMAT = ",".join(["%.9g"] * len(NUMERIC_COLUMNS)) + ","


def _csv_tail(fw_state: str, fw_reason: str) -> str:
    """The end of a trajectories.csv row, the two names as ``csv.writer`` writes them (quoted if they must be)."""
    buf = io.StringIO()
    csv.writer(buf).writerow(["0", fw_state, fw_reason])
    return buf.getvalue()[2:]


class Recorder:
    """Streams one run's trajectory and wire traffic into its folder.

    Parameters
    ----------
    folder : path
        The run folder (created).
    channel : str
        Channel name written into the CAN logs.
    start_unix_s : float, optional
        The run's start, Unix seconds (default: now), rounded to whole
        milliseconds (the resolution of an ASC file's date, so that both logs
        give every frame the same absolute time). A message at run time ``t``
        is logged at ``start_unix_s + t``.
    """

    def __init__(self, folder: str | Path, channel: str = "vcan0", start_unix_s: float | None = None) -> None:
        self.folder = writable_folder(Path(folder))  # a folder that cannot be written: one line (UserError)
        self.channel = channel
        # integer microseconds: start + t then prints (candump's %f) as exactly round(t * 1e6) after the start
        self._start_us = 1000 * round((time.time() if start_unix_s is None else start_unix_s) * 1e3)
        self._data = array.array("d")  # the numeric columns, row after row (one extend per row)
        self._pending: list[tuple[float, int, bytes, bool]] = []  # messages since the last row
        self._since_flush = 0
        self._closed = False
        # each file created new (common/fileio.py open_new): a link placed at its name is replaced, not written
        # through; the CAN logs in the encoding python-can would open them with
        enc = locale.getpreferredencoding(False)
        files = []
        try:
            files.append(open_new(self.folder / "trajectories.csv", "w", newline=""))
            files += [open_new(self.folder / name, "w", encoding=enc) for name in ("can.log", "can.asc")]
        except OSError as exc:
            for f in files:
                f.close()
            raise cannot_write(self.folder, exc) from None
        self._csv_file, logs = files[0], files[1:]
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(COLUMNS)
        self._writers = [can.io.CanutilsLogWriter(logs[0], channel=self.channel),
                         _RunASCWriter(logs[1], datetime.fromtimestamp(self.start_unix_s))]
        # the ASC file's times count from its first event: make that the run's start, not the first frame
        self._writers[1].log_event("pipebot run start", self.start_unix_s)
        self._frame_lines = FrameLines(self.channel, self._writers[1].channel, self._writers[1].started)
        self._log_file, self._asc_file = self._writers[0].file, self._writers[1].file
        self._row_tails: dict[tuple[str, str], str] = {}
        self._csv_file.flush()

    @property
    def start_unix_s(self) -> float:
        """The run's start, Unix seconds (whole milliseconds): the CAN logs' time of run time 0."""
        return self._start_us / 1e6

    @property
    def steps(self) -> int:
        """Rows recorded so far."""
        return len(self._data) // len(NUMERIC_COLUMNS)

    def row(self, t: float, state: Sequence[float], tau: Sequence[float], v_ref: float, fw_state: str,
            fw_reason: str = "") -> None:
        """One control step: the plant state at ``t``, the torques applied from ``t`` on, the firmware's
        state and reason (``""`` when unknown)."""
        _, v, phi, phidot, psi, psidot = state
        values = (t, v, phi, phidot, psi, psidot, tau[0], tau[1], tau[2], v_ref)
        # "%.9g" is f"{x:.9g}" (the same float repr routine); the two names go through csv once per pair
        tail = self._row_tails.get((fw_state, fw_reason))
        if tail is None:
            tail = self._row_tails[(fw_state, fw_reason)] = _csv_tail(fw_state, fw_reason)
        line = _ROW_FORMAT % values + tail
        interrupt.hold()  # a stop signal waits for the whole row: the arrays and the file stay equal
        try:
            self._data.extend(values)
            self._csv_file.write(line)
            self._write_messages()
            self._since_flush += 1
            if self._since_flush >= FLUSH_EVERY_ROWS:
                self.flush()
        finally:
            interrupt.release()

    def rows(self, values: np.ndarray, names: Sequence[tuple[str, str]], frames: FrameBlock) -> None:
        """Many steps at once: the files :meth:`row` and :meth:`message`, called one by one, would write.

        Parameters
        ----------
        values : ndarray (rows, 10)
            The numeric columns of each row (``NUMERIC_COLUMNS``: t, state without x, torques, set-point).
        names : sequence of (str, str)
            Each row's firmware state and reason.
        frames : FrameBlock
            The wire messages in the order they are booked, each before its ``before_row``.

        Written in chunks that end where :meth:`row` flushes (every :data:`FLUSH_EVERY_ROWS` rows).
        """
        table = np.asarray(values, dtype=float).reshape(-1, len(NUMERIC_COLUMNS))
        j, n_msgs, before = 0, len(frames), frames.before_row
        self._write_messages()  # what was booked one by one comes first
        a = 0
        while a < len(table) or j < n_msgs:
            b = min(len(table), a + FLUSH_EVERY_ROWS - self._since_flush)
            lines = []
            for (fw_state, fw_reason), row in zip(names[a:b], table[a:b].tolist()):
                tail = self._row_tails.get((fw_state, fw_reason))
                if tail is None:
                    tail = self._row_tails[(fw_state, fw_reason)] = _csv_tail(fw_state, fw_reason)
                lines.append(_ROW_FORMAT % tuple(row) + tail)
            j0 = j
            while j < n_msgs and (before[j] < b or a >= len(table)):
                j += 1
            log, asc = self._frame_lines.block_lines(self._start_us, frames, j0, j) if j > j0 else ("", "")
            interrupt.hold()  # as row(): the arrays and the files stay equal
            try:
                self._data.frombytes(np.ascontiguousarray(table[a:b]).tobytes())
                self._csv_file.write("".join(lines))
                self._log_file.write(log)
                self._asc_file.write(asc)
                self._since_flush += b - a
                if self._since_flush >= FLUSH_EVERY_ROWS:
                    self.flush()
            finally:
                interrupt.release()
            a = b

    def message(self, can_id: int, data: bytes, tx: bool, t: float) -> None:
        """One wire message; ``tx`` is harness-to-firmware (written with the next row, or at close)."""
        self._pending.append((t, can_id, data, tx))

    def _write_messages(self) -> None:
        if not self._pending:
            return
        log, asc = self._frame_lines.lines(self._start_us, self._pending)
        self._log_file.write(log)
        self._asc_file.write(asc)
        self._pending.clear()

    def flush(self) -> None:
        """Hand everything recorded so far to the kernel (it survives the harness being killed)."""
        if self._closed:
            return
        self._write_messages()
        self._csv_file.flush()
        for w in self._writers:
            w.file.flush()
        self._since_flush = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The trajectory as one array per column (numeric columns only)."""
        table = np.frombuffer(self._data, dtype=float).reshape(-1, len(NUMERIC_COLUMNS))
        return {c: table[:, i].copy() for i, c in enumerate(NUMERIC_COLUMNS)}

    def close(self) -> None:
        """Write what is left and close the files (once)."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            try:
                for w in self._writers:
                    w.stop()
            finally:
                self._csv_file.close()
