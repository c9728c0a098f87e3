"""A sweep's progress on a terminal: runs done, rate, ETA, failures so far; nothing when stderr is piped.

"failed" is the run's outcome (hil/sweep/rows.py: the angles did not settle, or the run stopped), the word
the summary uses; "failed a check" counts the runs that failed one of the checks the spec chose, and is
shown only when it chose some.
"""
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
    checks : bool
        The runs are judged by checks (the spec chose some): count and show the runs that failed one.
    """

    def __init__(self, total: int, stream: TextIO | None = None, enabled: bool | None = None,
                 every_s: float = 0.2, checks: bool = False) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(self.stream.isatty()) if enabled is None else enabled
        self.every_s = every_s
        self.done = 0
        self.failed = 0
        self.checks = checks
        self.failed_checks = 0
        self._start = time.monotonic()
        self._last = -1e9

    def update(self, runs: int, failed: int, failed_checks: int = 0) -> None:
        """``runs`` more runs finished: ``failed`` of them with the outcome failed, ``failed_checks`` failed a check."""
        self.done += runs
        self.failed += failed
        self.failed_checks += failed_checks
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
        checks = f", {self.failed_checks} failed a check" if self.checks else ""
        return (f"sweep: {self.done}/{self.total} runs, {rate:.1f} runs/s, ETA {eta}, "
                f"{self.failed} failed{checks} so far")

    def close(self) -> None:
        """End the line (a terminal only)."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
