"""Output read through a pipe (CI logs, ``| tee``) comes line by line, as it is printed, not at the end.

Before the fix, standard output was block-buffered when not a terminal: ``pipebot hil``'s summary appeared
only when the command ended, and ``pipebot reproduce`` said nothing while it designed and built (a minute
on a loaded machine). Now the command line makes both streams line-buffered (pipebot/cli.py), and reproduce
says what it is doing before each long step (hil/runners/paper_build.py).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pipebot.designer.design_file import canonical_json
from pipebot.designer.firmware_build import build_firmware

LINE_TIMEOUT_S = 300.0
"""The longest wait for a line (reproduce designs and builds on a loaded machine)."""
AS_A_USER = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
"""The environment as a user's shell or CI has it: PYTHONUNBUFFERED (set in some test environments) would
hide the buffering the test is about."""


class Lines:
    """The lines of a pipe as they arrive, each with the time it came (read on a thread: every wait bounded)."""

    def __init__(self, stream) -> None:
        self.got: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._cond:
                self.got.append((time.monotonic(), line.rstrip("\n")))
                self._cond.notify_all()
        with self._cond:
            self.got.append((time.monotonic(), None))
            self._cond.notify_all()

    def wait(self, n: int, timeout: float = LINE_TIMEOUT_S) -> list[str | None]:
        """The first ``n`` lines (None at the end of the stream), within ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while len(self.got) < n and (not self.got or self.got[-1][1] is not None):
                left = deadline - time.monotonic()
                assert left > 0, f"only {len(self.got)} lines within {timeout:g} s: {self.got}"
                self._cond.wait(left)
            return [line for _, line in self.got[:n]]


def test_reproduce_says_what_it_does_before_it_designs_and_builds(tmp_path):
    out = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "pipebot", "reproduce", "--transports", "sil", "--plots", "none",
                             "-o", str(out)], cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=AS_A_USER)
    try:
        lines = Lines(proc.stdout)
        first = lines.wait(1)[0]
        assert first is not None and first.startswith("designing the paper preset"), first
        assert proc.poll() is None  # read while it works, not at its end
        assert not (out / "build" / "design.json").exists()  # said before the design, not after
        # then the design, and the build announced while it goes on
        got = lines.wait(3)
        assert got[1] is not None and got[1].startswith("design ") and "K computed" in got[1], got
        assert got[2] is not None and got[2].startswith("building the firmware for sil (gcc)"), got
        assert proc.poll() is None
    finally:
        if proc.poll() is None:  # a Ctrl-C during the build (the compilers get it too, as at a terminal)
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    if proc.returncode == 130:  # stopped before any run: one line, no table
        assert err.strip().splitlines() == [
            "pipebot reproduce: interrupted by SIGINT before the runs started; no table was written"], err
        assert not (out / "reproduction.md").exists()
    else:  # it had finished the build (and the three short runs) by the time the signal went
        assert proc.returncode == 0, err


@pytest.fixture(scope="module")
def built(paper_design, tmp_path_factory):
    root = tmp_path_factory.mktemp("streamed")
    (root / "design.json").write_text(canonical_json(paper_design.doc))
    build_firmware(paper_design.doc, root / "build", "gcc")
    return root


@pytest.mark.alone
def test_a_piped_hil_prints_its_summary_before_it_writes_the_report(built):
    """The summary (print without flush) is in the pipe while the figure and the report are still drawn."""
    run = built / "run"
    proc = subprocess.Popen([sys.executable, "-m", "pipebot", "hil", "--design", str(built / "design.json"),
                             "--build-dir", str(built / "build"), "-o", str(run), "--plots", "all"], cwd=built,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=AS_A_USER)
    try:
        lines = Lines(proc.stdout)
        first = lines.wait(1)[0]
        assert first is not None, proc.stderr.read()
        assert not Path(run / "report.html").exists(), "the first line came only after the report was written"
    finally:
        proc.communicate(timeout=120)
    assert proc.returncode in (0, 1)  # paper-3's known deviation may or may not fail the run here
    assert (run / "report.html").exists()
