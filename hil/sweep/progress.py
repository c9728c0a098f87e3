"""A sweep's progress on a terminal: runs done, rate, ETA, failures so far; nothing when stderr is piped."""
from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """One status line on ``stream``, redrawn at most every ``every_s`` seconds.

    Parameters
    ----------
    total : int
        Runs in the sweep.
    stream : file, optional
        Standard error by default.
    enabled : bool, optional
        Default: only when ``stream`` is a terminal (a log or a pipe gets no carriage returns).
    """

    def __init__(self, total: int, stream: TextIO | None = None, enabled: bool | None = None,
                 every_s: float = 0.2) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(self.stream.isatty()) if enabled is None else enabled
        self.every_s = every_s
        self.done = 0
        self.failed = 0
        self._start = time.monotonic()
        self._last = -1e9

    def update(self, runs: int, failed: int) -> None:
        """``runs`` more runs finished, ``failed`` of them failed."""
        self.done += runs
        self.failed += failed
        now = time.monotonic()
        if self.enabled and (now - self._last >= self.every_s or self.done >= self.total):
            self._last = now
            self.stream.write("\r" + self.line(now - self._start) + "\033[K")
            self.stream.flush()

    def line(self, elapsed_s: float) -> str:
        """The status text after ``elapsed_s`` seconds."""
        rate = self.done / elapsed_s if elapsed_s > 0 else 0.0
        left = self.total - self.done
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        return (f"sweep: {self.done}/{self.total} runs, {rate:.1f} runs/s, ETA {eta}, "
                f"{self.failed} failed so far")

    def close(self) -> None:
        """End the line (a terminal only)."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
