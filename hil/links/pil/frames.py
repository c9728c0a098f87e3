"""The PIL port's own frames, and what the harness reads from them: the handshake, cycle counts, faults.

The Cortex-M port (firmware/ports/cortex-m/pb_cm_pil.h) sends them in the serial
framing but with ids the DBC does not use, which the harness ignores:

- ``0x7F PIL_HELLO``: the start handshake. The harness sends it with the run
  mode (:data:`MODES`); the firmware starts a session in that mode and answers
  with the design hash (32 bits), the mode, the core (3 or 4) and its stack
  high-water mark (:class:`Hello`).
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
  however the bytes are cut into reads (:class:`CycleCollector`). Between two
  runs of the same inputs, about one step in 2,000 differs by one instruction:
  QEMU's virtual clock then gains 2-3 ticks inside that step (seen in the raw
  tick counts, in the harness and in the minimal loop alike), a property of
  its ``-icount`` clock, not of the reading.
- ``0x7D PIL_FAULT`` / ``0x7C PIL_UNEXPECTED``: the firmware faulted and
  stopped; reading them raises :class:`FirmwareFault` (a
  :class:`pipebot.hil.contract.run_errors.LinkError`, so a run records it and keeps its results).

:func:`cycles_from_frame_log` reads the counts from a frame log written with
``frame_log=`` (``t_s dir hex`` lines, as :func:`pipebot.hil.links.serial_link.read_frame_log`
reads them).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterable

from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.links.framing import Frame, FrameParser
from pipebot.hil.links.serial_link import read_frame_log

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
"""The run mode's byte in PIL_HELLO."""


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


def torque_decoder(wire) -> tuple[int | None, Any]:
    if wire is None:
        return None, None
    torque = wire.by_name["TORQUE"]

    def step_of(data: bytes) -> int:
        return int(torque.decode(data)["STEP"])

    return torque.can_id & 0xFF, step_of


def cycles_from_frames(frames: Iterable[Frame], wire=None) -> list[tuple[int, int]]:
    """``(STEP, ticks)`` of every PIL_CYCLES in received frames (STEP -1 without ``wire``)."""
    tid, step_of = torque_decoder(wire)
    c = CycleCollector(tid, step_of)
    for f in frames:
        c.frame(f)
    return c.cycles


def cycles_from_frame_log(path: str | Path, wire=None) -> list[tuple[int, int]]:
    """``(STEP, ticks)`` from the received frames of a frame log (``t_s dir hex`` lines).

    The log must hold the PIL frames: :class:`CyclePort`'s ``frame_log`` does;
    :class:`pipebot.hil.links.SerialLink`'s keeps only the DBC's messages.
    """
    parser = FrameParser()
    frames: list[Frame] = []
    for _, direction, raw in read_frame_log(path):
        if direction == "rx":
            frames.extend(parser.feed(raw))
    return cycles_from_frames(frames, wire)
