"""Starting and stopping the host firmware program, with every wait bounded."""
from __future__ import annotations

import os
import selectors
import subprocess
import time
from pathlib import Path

from pipebot.common.child_process import die_with_parent
from pipebot.common.errors import UserError

START_TIMEOUT_S = 2.0
STOP_TIMEOUT_S = 2.0
PARENT_ENV = "PIPEBOT_PARENT_PID"
"""The host program's parent, for the program itself to check: it exits when its parent is gone
(firmware/ports/posix/pb_host_main.c, on Linux), also if the parent died before it could ask to be told."""


def terminate(proc: subprocess.Popen, timeout: float = STOP_TIMEOUT_S) -> int | None:
    """SIGTERM, then SIGKILL after ``timeout``; returns the exit status (every wait bounded)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
    return proc.returncode


class FirmwareError(UserError):
    """The firmware did not start, died, or never announced its port."""


class FirmwareProcess:
    """``pipebot-fw`` as a child process.

    Parameters
    ----------
    program : path
        The host program (``pipebot build`` prints where).
    args : list of str
        Its arguments (``--mode``, ``--can-*``, ...).
    announce : str or None
        The first word of the line it prints when ready (``PTY`` for the
        pseudo-terminal); None to not wait for a line.
    """

    def __init__(self, program: str | Path, args: list[str], announce: str | None = "PTY") -> None:
        self.program = Path(program)
        if not self.program.is_file():
            raise FirmwareError(f"{self.program}: no firmware program; run `pipebot build` first")
        # its own session: a Ctrl-C at the terminal reaches the harness only, which stops this program
        # after the run is written (hil/contract/interrupt.py), instead of both racing to end the run; and
        # it dies with this process, even one killed by SIGKILL (common/child_process.py)
        self.proc = subprocess.Popen([str(self.program), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=die_with_parent(),
                                     env={**os.environ, PARENT_ENV: str(os.getpid())})
        self.announced: str | None = None
        if announce is not None:
            try:
                self.announced = self._read_announcement(announce)
            except BaseException:  # a stop signal while waiting: the caller never gets the object to stop
                self.stop()
                raise

    def _read_announcement(self, word: str) -> str:
        """The rest of the first stdout line starting with ``word``, within START_TIMEOUT_S."""
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        os.set_blocking(fd, False)
        buf = b""
        deadline = time.monotonic() + START_TIMEOUT_S
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while time.monotonic() < deadline:
                if sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    chunk = os.read(fd, 4096)
                    if not chunk:
                        break
                    buf += chunk
                    for line in buf.decode(errors="replace").splitlines():
                        if line.startswith(word + " "):
                            return line[len(word) + 1:].strip()
        try:  # a closed stdout usually means it exited: give it a moment to be reaped
            code = self.proc.wait(0.5)
        except subprocess.TimeoutExpired:
            code = None
        err = self._stderr_tail()
        self.stop()
        if code is not None:
            raise FirmwareError(f"{self.program.name} exited with status {code} before announcing its port{err}")
        raise FirmwareError(f"{self.program.name} did not announce its port within {START_TIMEOUT_S:g} s{err}")

    def _stderr_tail(self) -> str:
        if self.proc.poll() is None or self.proc.stderr is None:
            return ""
        text = self.proc.stderr.read().decode(errors="replace").strip()
        return f": {text.splitlines()[-1]}" if text else ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after STOP_TIMEOUT_S; returns the exit status."""
        terminate(self.proc)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream:
                stream.close()
        return self.proc.returncode

    def __enter__(self) -> "FirmwareProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
