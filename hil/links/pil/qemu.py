"""The Cortex-M firmware image in QEMU, its UART0 on a local TCP port: start, handshake, stop.

:class:`QemuFirmware` boots ``pipebot-fw-cortex-m3.elf`` on ``-M mps2-an385``
(or the M4 image on ``mps2-an386``) with UART0 on a TCP socket, and opens it
with pyserial (``socket://127.0.0.1:PORT``), so the harness talks to the
microcontroller build exactly as to the host program: wrap its port (a
:class:`pipebot.hil.links.pil.cycle_port.CyclePort`) in :class:`pipebot.hil.links.serial_link.SerialLink`.

The TCP port has TCP_NODELAY on both ends (QEMU's ``nodelay=on``, and
:func:`_no_delay` on pyserial's socket): without it a lockstep step takes
~48 ms, not under 1 ms. QEMU is given ``tcp:127.0.0.1:PORT,server=on,wait=off`` with a
PORT that the OS just handed out (a socket bound to port 0, then closed), so
runs in parallel get different ports; if another process takes the port in the
instant between, QEMU exits at once with "Address already in use" and the start
is retried with a new port (:data:`PORT_ATTEMPTS`). A unix socket chardev
would avoid that window, but pyserial opens only ``socket://HOST:PORT`` URLs,
and a URL is what the rest of the harness passes around.

No answer to PIL_HELLO within :data:`HELLO_TIMEOUT_S` is one clear error, and
so is QEMU exiting. Every wait is bounded; :meth:`QemuFirmware.stop` always
ends QEMU (SIGTERM, then SIGKILL) with a bounded wait.
"""
from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import IO

from pipebot.common.child_process import die_with_parent
from pipebot.common.errors import UserError
from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.links.firmware_proc import terminate
from pipebot.hil.links.framing import FrameParser, encode_frame
from pipebot.hil.links.pil.cpu_claim import claim_cpu, popen_on_cpu
from pipebot.hil.links.pil.cycle_port import CyclePort
from pipebot.hil.links.pil.frames import (ICOUNT_SHIFT, MODES, PIL_FAULT_ID, PIL_HELLO_ID, PIL_UNEXPECTED_ID, Hello,
                                          fault_message, ticks_to_instructions)
from pipebot.hil.links.serial_link import read_available

QEMU = "qemu-system-arm"
MACHINES = {"cortex-m3": "mps2-an385", "cortex-m4": "mps2-an386"}
"""QEMU board of each core: the MPS2 FPGA images AN385 (M3) and AN386 (M4)."""
CORE_NUMBER = {"cortex-m3": 3, "cortex-m4": 4}

START_TIMEOUT_S = 3.0
"""Longest wait for QEMU's TCP port to accept."""
HELLO_TIMEOUT_S = 3.0
"""Longest wait for the firmware's answer to PIL_HELLO."""
STOP_TIMEOUT_S = 2.0
PORT_ATTEMPTS = 3

INSTALL_HINT = "apt-get install --no-install-recommends qemu-system-arm"


class PilError(UserError):
    """QEMU or the firmware in it could not be started or did not answer."""


class QemuMissing(PilError):
    """qemu-system-arm is not installed."""


def _no_delay(port) -> None:
    """TCP_NODELAY on a pyserial ``socket://`` port (pyserial does not set it).

    The harness writes each step as three small frames (IMU, WHEELS, SYNC); with
    Nagle's algorithm the second waits for the ACK of the first, which the
    peer delays by up to 40 ms: a lockstep step then takes ~48 ms instead of
    under 1 ms.
    """
    sock = getattr(port, "_socket", None)
    if sock is not None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class QemuFirmware:
    """The Cortex-M firmware image running in QEMU, UART0 on a local TCP port.

    Parameters
    ----------
    elf : path
        ``pipebot-fw-cortex-m3.elf`` or ``-m4.elf`` (``pipebot build --target``).
    core : str
        ``"cortex-m3"`` (mps2-an385) or ``"cortex-m4"`` (mps2-an386).
    mode : str
        ``"lockstep"`` or ``"realtime"``: sent in PIL_HELLO at start.
    wire : hil.links.wire_codec.Wire, optional
        Lets the tap pair each cycle count with its TORQUE's STEP.
    icount_shift : int
        ``-icount shift=N`` (deterministic virtual time, 2^N ns per instruction).
    trace_log : path, optional
        Also log every executed instruction (``-singlestep -d exec,nochain -D
        trace_log``): slow and large; for a few steps only.
    frame_log : path, optional
        Passed to :class:`CyclePort`.

    :meth:`start` returns the :class:`CyclePort` (a pyserial port, tapped);
    ``with QemuFirmware(...) as q`` starts it and gives the QemuFirmware,
    whose ``port`` is that CyclePort, ``raw_port`` the pyserial object
    itself, ``hello`` the firmware's PIL_HELLO answer and ``url`` the
    pyserial URL. :meth:`stop` (or leaving the ``with``) always ends QEMU.
    """

    def __init__(self, elf: str | Path, core: str = "cortex-m3", mode: str = "lockstep", wire=None,
                 icount_shift: int = ICOUNT_SHIFT, trace_log: str | Path | None = None,
                 frame_log: str | Path | None = None, start_timeout: float = START_TIMEOUT_S,
                 hello_timeout: float = HELLO_TIMEOUT_S) -> None:
        if core not in MACHINES:
            raise PilError(f"core {core!r}: choose one of {', '.join(MACHINES)}")
        if mode not in MODES:
            raise PilError(f"mode {mode!r}: choose lockstep or realtime")
        self.elf = Path(elf)
        self.core = core
        self.machine = MACHINES[core]
        self.mode = mode
        self.wire = wire
        self.icount_shift = icount_shift
        self.trace_log = Path(trace_log) if trace_log else None
        self.frame_log = Path(frame_log) if frame_log else None
        self.start_timeout = start_timeout
        self.hello_timeout = hello_timeout
        self.proc: subprocess.Popen | None = None
        self.raw_port = None
        self.port: CyclePort | None = None
        self.hello: Hello | None = None
        self.url: str | None = None
        self._stderr = None
        self.cpu: int | None = None
        self._cpu_lock: IO | None = None

    # ---- start
    def command(self, tcp_port: int) -> list[str]:
        cmd = [QEMU, "-M", self.machine, "-nographic", "-kernel", str(self.elf),
               "-serial", f"tcp:127.0.0.1:{tcp_port},server=on,wait=off,nodelay=on",
               "-monitor", "none", "-icount", f"shift={self.icount_shift}"]
        if self.trace_log:
            cmd += ["-singlestep", "-d", "exec,nochain", "-D", str(self.trace_log)]
        return cmd

    def _stderr_tail(self) -> str:
        if self._stderr is None:
            return ""
        try:
            self._stderr.seek(0)
            lines = self._stderr.read().decode(errors="replace").strip().splitlines()
        except (OSError, ValueError):
            return ""
        return lines[-1].strip() if lines else ""

    def _launch(self) -> int:
        """QEMU started and its port accepting; the port number. Retries a taken port."""
        import serial

        if self._cpu_lock is None:
            self.cpu, self._cpu_lock = claim_cpu()
        for _ in range(PORT_ATTEMPTS):
            tcp_port = _free_port()
            self._stderr = tempfile.TemporaryFile()
            # QEMU dies with this process, even one killed by SIGKILL (common/child_process.py)
            self.proc = popen_on_cpu(self.command(tcp_port), self.cpu, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=self._stderr, preexec_fn=die_with_parent())
            deadline = time.monotonic() + self.start_timeout
            url = f"socket://127.0.0.1:{tcp_port}"
            while True:
                code = self.proc.poll()
                if code is not None:
                    tail = self._stderr_tail()
                    if "in use" in tail.lower():
                        break  # someone took the port in between: another one
                    raise PilError(f"{QEMU} -M {self.machine} exited with status {code} at start"
                                   + (f": {tail}" if tail else ""))
                try:
                    self.raw_port = serial.serial_for_url(url, timeout=0.05, write_timeout=2.0)
                    self.url = url
                    _no_delay(self.raw_port)
                    return tcp_port
                except (serial.SerialException, OSError):
                    pass
                if time.monotonic() > deadline:
                    raise PilError(f"{QEMU} -M {self.machine} did not open its serial port "
                                   f"127.0.0.1:{tcp_port} within {self.start_timeout:g} s")
                time.sleep(0.02)
        raise PilError(f"{QEMU}: no free TCP port after {PORT_ATTEMPTS} attempts")

    def _handshake(self) -> Hello:
        assert self.raw_port is not None and self.proc is not None
        parser = FrameParser()
        hello = encode_frame(PIL_HELLO_ID, 0, bytes([MODES[self.mode]]))
        deadline = time.monotonic() + self.hello_timeout
        next_send = 0.0
        while True:
            now = time.monotonic()
            if self.proc.poll() is not None:
                tail = self._stderr_tail()
                raise PilError(f"{QEMU} -M {self.machine} exited with status {self.proc.returncode} before the "
                               f"firmware answered" + (f": {tail}" if tail else ""))
            if now > deadline:
                raise PilError(f"the firmware in {QEMU} -M {self.machine} ({self.elf.name}) did not answer on "
                               f"its UART within {self.hello_timeout:g} s (not a pipebot {self.core} image?)")
            if now >= next_send:  # the first bytes may reach QEMU before the guest enabled its UART
                self.raw_port.write(hello)
                next_send = now + 0.5
            try:
                got = read_available(self.raw_port, min(0.05, max(0.0, deadline - now)))
            except (LinkError, OSError) as exc:
                tail = self._stderr_tail()
                raise PilError(f"{QEMU} -M {self.machine} closed its serial port before the firmware answered "
                               f"({exc})" + (f": {tail}" if tail else "")) from None
            for f in parser.feed(got):
                if f.msg_id == PIL_HELLO_ID and len(f.data) == 8:
                    return Hello.decode(bytes(f.data))
                if f.msg_id in (PIL_FAULT_ID, PIL_UNEXPECTED_ID):
                    raise PilError(fault_message(f))

    def start(self) -> CyclePort:
        """Boot QEMU, connect, handshake; the tapped pyserial port (also ``self.port``).

        Raises
        ------
        QemuMissing
            qemu-system-arm is not on PATH.
        PilError
            No image, QEMU exited or did not open its port, the firmware did
            not answer, or it is not the expected core. QEMU is stopped first.
        """
        if shutil.which(QEMU) is None:
            raise QemuMissing(f"{QEMU} is not installed; `{INSTALL_HINT}`")
        if not self.elf.is_file():
            raise PilError(f"{self.elf}: no firmware image; run `pipebot build --target {self.core}` first")
        try:
            self._launch()
            self.hello = self._handshake()
            if self.hello.core != CORE_NUMBER[self.core]:
                raise PilError(f"{self.elf.name} is a Cortex-M{self.hello.core} image, not {self.core}")
            self.port = CyclePort(self.raw_port, self.wire, self.frame_log)
            return self.port
        except BaseException:
            self.stop()
            raise

    # ---- results
    @property
    def cycles(self) -> list[tuple[int, int]]:
        """``(STEP, SysTick ticks)`` of every controller step seen so far."""
        return self.port.cycles if self.port else []

    def instructions(self) -> list[tuple[int, int]]:
        """``(STEP, instructions)``: :attr:`cycles` decoded with :func:`ticks_to_instructions`."""
        return [(k, ticks_to_instructions(t, self.icount_shift)) for k, t in self.cycles]

    def query(self, timeout: float = HELLO_TIMEOUT_S) -> Hello:
        """Ask the firmware for a PIL_HELLO without resetting it (stack high-water mark)."""
        assert self.port is not None
        n = len(self.port.collector.hellos)
        self.port.write(encode_frame(PIL_HELLO_ID, 0, b""))
        deadline = time.monotonic() + timeout
        while len(self.port.collector.hellos) == n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise PilError(f"no PIL_HELLO answer within {timeout:g} s")
            self.port.read_available(min(left, 0.05))
        return self.port.collector.hellos[-1]

    # ---- stop
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> int | None:
        """Close the port and end QEMU (SIGTERM, SIGKILL after STOP_TIMEOUT_S); its exit status."""
        for p in (self.port, self.raw_port):
            if p is not None:
                try:
                    p.close()
                except Exception:  # noqa: BLE001 - closing must not hide the real error
                    pass
        self.port = self.raw_port = None
        code = None
        if self.proc is not None:
            code = terminate(self.proc, STOP_TIMEOUT_S)
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        if self._cpu_lock is not None:
            self._cpu_lock.close()  # after QEMU ended: the CPU is free again
            self._cpu_lock, self.cpu = None, None
        return code

    def __enter__(self) -> "QemuFirmware":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
