"""Processor-in-the-loop: the Cortex-M firmware image in QEMU, on a serial port.

:class:`QemuFirmware` boots ``pipebot-fw-cortex-m3.elf`` on ``-M mps2-an385``
(or the M4 image on ``mps2-an386``) with UART0 on a TCP socket, and opens it
with pyserial (``socket://127.0.0.1:PORT``), so the harness talks to the
microcontroller build exactly as to the host program: wrap the port in
:class:`hil.links.SerialLink`::

    with QemuFirmware(art.elf, "cortex-m3") as qemu:
        link = SerialLink(qemu.port, ids, folder / "serial_frames.log")
        ...
        qemu.cycles          # [(STEP, SysTick ticks), ...]
        qemu.instructions()  # [(STEP, instructions), ...]

The TCP port has TCP_NODELAY on both ends (QEMU's ``nodelay=on``, and
:func:`_no_delay` on pyserial's socket): without it a lockstep step takes
~48 ms, not under 1 ms. QEMU's UART passes the guest's bytes on one at a
time, so an answer arrives in pieces; the port is read with
:func:`hil.links.serial_link.read_available` (every byte already there in one ``recv``), not
pyserial's ``read(max(1, in_waiting))``, which on ``socket://`` wakes once
per byte (benchmarks/bench_pil_link.py: the harness beside a minimal loop
on the same link). QEMU is given ``tcp:127.0.0.1:PORT,server=on,wait=off`` with a
PORT that the OS just handed out (a socket bound to port 0, then closed), so
runs in parallel get different ports; if another process takes the port in the
instant between, QEMU exits at once with "Address already in use" and the start
is retried with a new port (:data:`PORT_ATTEMPTS`). A unix socket chardev
would avoid that window, but pyserial opens only ``socket://HOST:PORT`` URLs,
and a URL is what the rest of the harness passes around.

The port's own frames (firmware/ports/cortex-m/pb_cm_pil.h), in the serial
framing but with ids the DBC does not use, which the harness ignores:

- ``0x7F PIL_HELLO``: the start handshake. :meth:`QemuFirmware.start` sends
  it with the run mode; the firmware starts a session in that mode and
  answers with the design hash (32 bits), the mode, the core (3 or 4) and its
  stack high-water mark. No answer within :data:`HELLO_TIMEOUT_S` is one clear
  error, and so is QEMU exiting.
- ``0x7E PIL_CYCLES``: before each TORQUE of a period that ran the
  controller, u32 LE = SysTick ticks (the CPU clock) from the read just before
  the control step (``PB_CTRL_STEP``: ``pb_ctrl_step_design_q``, or
  ``pb_ctrl_step_q`` in a CTRL=generic build) to the read just after it,
  interrupts masked in between.
  QEMU runs with ``-icount shift=N`` (N = :data:`ICOUNT_SHIFT`): every
  instruction advances the virtual clock by exactly 2^N ns, and the SysTick
  counts that clock at 25 MHz (40 ns a tick), so ``instructions =
  round(ticks * 40 / 2^N)`` (:func:`ticks_to_instructions`; exact, because a
  tick is shorter than an instruction: 2^7 ns = 3.2 ticks, and the
  rounding error of a tick count is below one tick). The count covers the
  instructions from the first SysTick read to the second: the step
  itself plus 4 of the wrapper (the first read, reloading and storing the
  5th argument, the call); tests/test_pil.py checks it against an
  instruction trace. Each count is paired with its own step's TORQUE
  however the bytes are cut into reads. Between two runs of the same
  inputs, about one step in 2,000 differs by one instruction: QEMU's
  virtual clock then gains 2-3 ticks inside that step (seen in the raw
  tick counts, in the harness and in the minimal loop alike), a property of
  its ``-icount`` clock, not of the reading.
- ``0x7D PIL_FAULT`` / ``0x7C PIL_UNEXPECTED``: the firmware faulted and
  stopped; reading them raises :class:`FirmwareFault` (a
  :class:`hil.links.LinkError`, so a run records it and keeps its results).

:class:`CyclePort` is the pyserial port seen through a tap that picks these
frames out of the received bytes (and passes every byte on unchanged);
:func:`cycles_from_frame_log` does the same from a frame log written with
``frame_log=`` (``t_s dir hex`` lines, as :func:`hil.links.read_frame_log`
reads them).

QEMU runs on one CPU (:func:`claim_cpu`) when it can have one to itself.
Its cost is not the guest's ~240 instructions a step but the hand-over of
each UART byte (one a time, 60 a step) between its I/O thread and its CPU
thread: ~107 context switches a step, most of them wake-ups across cores.
On one core they are cheaper: for 2,000 lockstep steps of paper-1 QEMU's
CPU time fell from 3.4 to 2.7 s and the loop from 3.2 to 3.0 s (2 cores,
shared). Two QEMUs on one core would take twice as long, so each CPU is
held with a lock file while QEMU runs, and a QEMU that finds every CPU held
is not pinned. The guest does not see it: ``-icount`` counts instructions,
not host time.

Every wait is bounded; :meth:`QemuFirmware.stop` always ends QEMU (SIGTERM,
then SIGKILL) with a bounded wait.
"""
from __future__ import annotations

import fcntl
import math
import os
import shutil
import socket
import statistics
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import IO, Any, Iterable

from pipebot.common.errors import UserError
from pipebot.hil.links.firmware_proc import terminate
from pipebot.hil.links.framing import Frame, FrameParser, encode_frame
from pipebot.hil.links.link import LinkError
from pipebot.hil.links.serial_link import read_available, read_frame_log, write_all

QEMU = "qemu-system-arm"
MACHINES = {"cortex-m3": "mps2-an385", "cortex-m4": "mps2-an386"}
"""QEMU board of each core: the MPS2 FPGA images AN385 (M3) and AN386 (M4)."""
CORE_NUMBER = {"cortex-m3": 3, "cortex-m4": 4}

PIL_UNEXPECTED_ID = 0x7C
PIL_FAULT_ID = 0x7D
PIL_CYCLES_ID = 0x7E
PIL_HELLO_ID = 0x7F
PIL_IDS = (PIL_UNEXPECTED_ID, PIL_FAULT_ID, PIL_CYCLES_ID, PIL_HELLO_ID)

CPU_HZ = 25_000_000
"""The MPS2 SYSCLK: the CPU clock and the SysTick's (PB_CM_CPU_HZ)."""
ICOUNT_SHIFT = 7
"""``-icount shift=7``: 2^7 = 128 ns of virtual time per instruction."""
MODES = {"lockstep": 0, "realtime": 1}

START_TIMEOUT_S = 3.0
"""Longest wait for QEMU's TCP port to accept."""
HELLO_TIMEOUT_S = 3.0
"""Longest wait for the firmware's answer to PIL_HELLO."""
STOP_TIMEOUT_S = 2.0
PORT_ATTEMPTS = 3

INSTALL_HINT = "apt-get install --no-install-recommends qemu-system-arm"
CPU_LOCK_NAME = "pipebot-qemu-cpu{}.lock"
"""Lock file (in the temp folder) held by the QEMU pinned to that CPU (:func:`claim_cpu`)."""


class PilError(UserError):
    """QEMU or the firmware in it could not be started or did not answer."""


class QemuMissing(PilError):
    """qemu-system-arm is not installed."""


class FirmwareFault(LinkError):
    """The firmware reported a fault (PIL_FAULT or PIL_UNEXPECTED) and stopped."""


@dataclass(frozen=True)
class Hello:
    """The firmware's answer to PIL_HELLO."""

    design_hash32: int
    mode: str
    core: int
    stack_used: int

    @classmethod
    def decode(cls, data: bytes) -> "Hello":
        h, mode, core, stack = struct.unpack("<IBBH", data)
        return cls(h, "realtime" if mode == 1 else "lockstep", core, stack)


def ticks_to_instructions(ticks: int, shift: int = ICOUNT_SHIFT, cpu_hz: int = CPU_HZ) -> int:
    """Instructions in a SysTick interval under ``-icount shift=N``.

    One SysTick tick is 1e9/cpu_hz ns of virtual time, one instruction 2^N ns:
    instructions = round(ticks * 1e9 / (cpu_hz * 2^N)), halves rounded up.
    Exact integer arithmetic (no float rounding).
    """
    return math.floor(Fraction(ticks * 1_000_000_000, cpu_hz * (1 << shift)) + Fraction(1, 2))


def fault_message(frame: Frame) -> str:
    """One line for a PIL_FAULT or PIL_UNEXPECTED frame."""
    a, b = struct.unpack("<II", bytes(frame.data[:8]).ljust(8, b"\0"))
    if frame.msg_id == PIL_FAULT_ID:
        return f"the firmware took a HardFault at pc=0x{a:08x} (CFSR=0x{b:08x}) and stopped"
    return f"the firmware took unexpected exception {a & 0x1FF} at pc=0x{b:08x} and stopped"


class CycleCollector:
    """Pairs each PIL_CYCLES with the TORQUE that follows it.

    Parameters
    ----------
    torque_serial_id : int or None
        The serial msg_id of TORQUE (``wire.by_name["TORQUE"].can_id & 0xFF``).
    step_of : callable or None
        TORQUE data -> its STEP; None records the step as -1.
    """

    def __init__(self, torque_serial_id: int | None = None, step_of=None) -> None:
        self.torque_serial_id = torque_serial_id
        self.step_of = step_of
        self.cycles: list[tuple[int, int]] = []
        self.hellos: list[Hello] = []
        self.fault: str | None = None
        self._pending: int | None = None

    def frame(self, f: Frame) -> None:
        if f.msg_id == PIL_CYCLES_ID and len(f.data) == 4:
            self._pending = struct.unpack("<I", bytes(f.data))[0]
        elif f.msg_id == PIL_HELLO_ID and len(f.data) == 8:
            self.hellos.append(Hello.decode(bytes(f.data)))
        elif f.msg_id in (PIL_FAULT_ID, PIL_UNEXPECTED_ID):
            self.fault = fault_message(f)
        elif self._pending is not None:
            if self.torque_serial_id is None or f.msg_id == self.torque_serial_id:
                step = self.step_of(bytes(f.data)) if self.step_of else -1
                self.cycles.append((step, self._pending))
            self._pending = None  # PIL_CYCLES is always right before TORQUE


def _torque_decoder(wire) -> tuple[int | None, Any]:
    if wire is None:
        return None, None
    torque = wire.by_name["TORQUE"]

    def step_of(data: bytes) -> int:
        return int(torque.decode(data)["STEP"])

    return torque.can_id & 0xFF, step_of


class CyclePort:
    """A pyserial port with a tap on what it receives: the PIL frames are picked out.

    Every byte read is returned unchanged (the caller's own frame parser sees
    the same stream); the tap parses it too and collects PIL_CYCLES (paired
    with the following TORQUE's STEP when ``wire`` is given), PIL_HELLO
    answers, and raises :class:`FirmwareFault` on a fault frame. Everything
    else a pyserial port has is passed through.

    :meth:`read_available` is what :class:`hil.links.SerialLink` reads with
    when the port has it: whole bursts from the socket (:func:`read_available`),
    not a byte per wake-up. :attr:`reads` counts the reads that returned bytes
    (fewer than the bytes: what tests/test_pil.py bounds).

    Parameters
    ----------
    port : serial.Serial
    wire : hil.links.wire_codec.Wire, optional
        To find TORQUE and read its STEP.
    frame_log : path, optional
        Every received frame, PIL frames included, as ``t_s rx hex`` lines.
    """

    def __init__(self, port, wire=None, frame_log: Path | None = None) -> None:
        self._port = port
        self.reads = 0
        self._parser = FrameParser()
        tid, step_of = _torque_decoder(wire)
        self.collector = CycleCollector(tid, step_of)
        self._t0 = time.monotonic()
        self._log = open(frame_log, "w", buffering=1 << 16) if frame_log else None

    # -- the tap
    def _tap(self, data: bytes) -> None:
        if not data:
            return
        for f in self._parser.feed(data):
            if self._log:
                self._log.write(f"{time.monotonic() - self._t0:.6f} rx {encode_frame(f.msg_id, f.seq, f.data).hex()}\n")
            self.collector.frame(f)
        if self.collector.fault:
            raise FirmwareFault(self.collector.fault)

    # -- what SerialLink and the tests use
    def read(self, size: int = 1) -> bytes:
        data = self._port.read(size)
        self.reads += bool(data)
        self._tap(data)
        return data

    def read_available(self, timeout: float) -> bytes:
        """Every byte that has arrived, waiting up to ``timeout`` s for the first (:func:`read_available`)."""
        data = read_available(self._port, timeout)
        self.reads += bool(data)
        self._tap(data)
        return data

    def write(self, data: bytes) -> int:
        write_all(self._port, data)
        return len(data)

    @property
    def timeout(self):
        return self._port.timeout

    @timeout.setter
    def timeout(self, value) -> None:
        self._port.timeout = value

    @property
    def in_waiting(self) -> int:
        return self._port.in_waiting

    def close(self) -> None:
        try:
            self._port.close()
        finally:
            if self._log:
                self._log.close()
                self._log = None

    def __getattr__(self, name: str):
        return getattr(self._port, name)

    @property
    def cycles(self) -> list[tuple[int, int]]:
        return self.collector.cycles


def cycles_from_frames(frames: Iterable[Frame], wire=None) -> list[tuple[int, int]]:
    """``(STEP, ticks)`` of every PIL_CYCLES in received frames (STEP -1 without ``wire``)."""
    tid, step_of = _torque_decoder(wire)
    c = CycleCollector(tid, step_of)
    for f in frames:
        c.frame(f)
    return c.cycles


def cycles_from_frame_log(path: str | Path, wire=None) -> list[tuple[int, int]]:
    """``(STEP, ticks)`` from the received frames of a frame log (``t_s dir hex`` lines).

    The log must hold the PIL frames: :class:`CyclePort`'s ``frame_log`` does;
    :class:`hil.links.SerialLink`'s keeps only the DBC's messages.
    """
    parser = FrameParser()
    frames: list[Frame] = []
    for _, direction, raw in read_frame_log(path):
        if direction == "rx":
            frames.extend(parser.feed(raw))
    return cycles_from_frames(frames, wire)


def summarize(instructions: Iterable[int]) -> dict[str, float]:
    """min / median / max / n of a list of counts."""
    v = list(instructions)
    if not v:
        return {"n": 0}
    return {"n": len(v), "min": min(v), "median": statistics.median(v), "max": max(v)}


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


def claim_cpu(lock_dir: str | Path | None = None) -> tuple[int | None, IO | None]:
    """A CPU that no other pinned QEMU holds, and the open lock file that holds it.

    Each CPU this process may run on has a lock file; the first one whose
    ``flock`` is free is taken (non-blocking) and kept until the file is
    closed, or the process ends (the kernel drops the lock then).

    Parameters
    ----------
    lock_dir : path, optional
        Where the lock files are; the temp folder by default.

    Returns
    -------
    (int, file) or (None, None)
        (None, None) with fewer than 2 CPUs or every CPU held: do not pin.
    """
    if not hasattr(os, "sched_setaffinity"):  # Linux only
        return None, None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None, None
    folder = Path(lock_dir) if lock_dir else Path(tempfile.gettempdir())
    for cpu in cpus:
        try:
            f = open(folder / CPU_LOCK_NAME.format(cpu), "a")
        except OSError:
            return None, None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return cpu, f
        except OSError:
            f.close()
    return None, None


def _popen_on_cpu(cmd: list[str], cpu: int | None, **kw: Any) -> subprocess.Popen:
    """``Popen(cmd)`` with the child (and every thread it makes) on ``cpu`` (None: anywhere).

    The calling thread's affinity is set for the fork and put back: a child
    inherits its parent thread's mask (Linux: ``sched_setaffinity(0)`` is
    the calling thread only), and no ``preexec_fn`` is needed.
    """
    if cpu is None:
        return subprocess.Popen(cmd, **kw)
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})
    try:
        return subprocess.Popen(cmd, **kw)
    finally:
        os.sched_setaffinity(0, old)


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
            self.proc = _popen_on_cpu(self.command(tcp_port), self.cpu, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=self._stderr)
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
