"""A Cortex-M test image in QEMU with UART0 on pipes: send a line, read a line, every wait bounded.

For the images that speak the line console of
firmware/ports/cortex-m-selftest/pb_cmst_console.h: the self-test
(tests/test_cortex_m_selftest.py) and the CMSIS-DSP comparison image
(benchmarks/bench_cmsis_compare.py). Not the product image, whose UART
carries frames (hil/links/pil/).

QEMU runs ``-M mps2-an385`` (Cortex-M3) or ``mps2-an386`` (Cortex-M4) with
``-serial stdio`` on this process's pipes and ``-icount shift=7``, so that
SysTick ticks convert to instructions exactly as the PIL link converts them
(``instructions = round(ticks * 40 / 128)``). The CMSDK UART model takes a
byte only when the guest can receive it, but the image's RX interrupt moves
every byte it sees into a ring of ``RX_RING_BYTES`` and drops what finds
the ring full (firmware/ports/cortex-m/pb_cm_uart.h). How fast QEMU's I/O
thread feeds the UART against how fast the vCPU consumes is up to the host's
scheduler, so a caller keeps at most ``RX_WINDOW_BYTES`` unanswered bytes in
flight (``max_steps_in_flight``): then no byte can be lost, whatever the load.
"""
from __future__ import annotations

import os
import select
import shutil
import subprocess
import time
from pathlib import Path

from pipebot.hil.links.firmware_proc import terminate

QEMU = "qemu-system-arm"
MACHINES = {"cortex-m3": "mps2-an385", "cortex-m4": "mps2-an386"}
ICOUNT_SHIFT = 7
BOOT_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 2.0
RX_RING_BYTES = 256      # PB_CM_UART_RX_RING (tests/test_cmsis_compare.py holds them equal)
RX_WINDOW_BYTES = 192    # a quarter of the ring spare for a command line sent ahead


def max_steps_in_flight(header_bytes: int, bytes_per_item: int) -> int:
    """How many ``bytes_per_item`` records may follow a header unanswered within ``RX_WINDOW_BYTES``."""
    return max(1, (RX_WINDOW_BYTES - header_bytes) // bytes_per_item)


class ConsoleError(RuntimeError):
    """QEMU is missing, exited, or the image did not answer in time."""


class QemuConsole:
    """``with QemuConsole(elf, core) as q: q.ready; q.ask("E")``.

    Parameters
    ----------
    elf : path
        A test image built for ``core``.
    core : str
        ``"cortex-m3"`` or ``"cortex-m4"``.
    boot_timeout : float
        Longest wait for the image's first line (``ready``).
    """

    def __init__(self, elf: str | Path, core: str, boot_timeout: float = BOOT_TIMEOUT_S) -> None:
        if core not in MACHINES:
            raise ConsoleError(f"core {core!r}: choose one of {', '.join(MACHINES)}")
        self.cmd = [QEMU, "-M", MACHINES[core], "-nographic", "-monitor", "none", "-serial", "stdio",
                    "-icount", f"shift={ICOUNT_SHIFT}", "-kernel", str(elf)]
        self.boot_timeout = boot_timeout
        self.proc: subprocess.Popen | None = None
        self.ready = ""
        self._buf = b""

    def __enter__(self) -> "QemuConsole":
        if shutil.which(QEMU) is None:
            raise ConsoleError(f"{QEMU} is not installed")
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL)
        try:
            self.ready = self.readline(self.boot_timeout)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> int | None:
        """Close the pipes and end QEMU (SIGTERM, then SIGKILL); its exit status."""
        if self.proc is None:
            return None
        proc, self.proc = self.proc, None
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        return terminate(proc, STOP_TIMEOUT_S)

    def readline(self, timeout: float) -> str:
        """The next line the image sends (stripped), within ``timeout`` seconds."""
        assert self.proc is not None and self.proc.stdout is not None
        deadline = time.monotonic() + timeout
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ConsoleError(f"no line from the image within {timeout:g} s (so far: {self._buf[-200:]!r})")
            ready, _, _ = select.select([fd], [], [], left)
            if ready:
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise ConsoleError(f"{QEMU} exited (status {self.proc.poll()}); got {self._buf[-200:]!r}")
                self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return line.decode(errors="replace").strip()

    def send(self, lines: list[str]) -> None:
        """Write command lines (the pipe and QEMU hold what the image has not read yet)."""
        self.send_bytes("".join(f"{ln}\n" for ln in lines).encode())

    def send_bytes(self, data: bytes) -> None:
        """Write raw bytes (after a command that announced them)."""
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(data)
        self.proc.stdin.flush()

    def ask(self, line: str, timeout: float) -> str:
        """One command, its one-line answer."""
        self.send([line])
        return self.readline(timeout)
