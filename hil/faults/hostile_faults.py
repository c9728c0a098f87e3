"""Hostile faults: a stranger's well-formed frames, to the firmware and as the firmware's answers.

Each is a stage of a direction's pipeline (:class:`pipebot.hil.faults.link_faults.Pipeline`), drawn from the
fault's seed per step and frame like every link fault, and marks what it made (``Frame.hostile``) so the
fault metrics can tell whether the receiver acted on it:

- ``future_step`` (to the firmware): before the step's SYNC or WHEELS, a stranger's copy of it with
  STEP = k + ``offset`` (modulo 2^16). The firmware must reject a stamp that far ahead and answer the
  next real step (firmware/app/pb_app.h, "Stamps"); the frame is not intact (the model fed only intact
  frames never sees it), so a firmware that acts on it counts in ``fault_corrupt_accepted``.
- ``absurd_status`` (from the firmware): a STATUS whose STATE and REASON are ``state`` and ``reason``
  (200 and 99 by default: outside their tables).
- ``torque_beyond`` (from the firmware): a TORQUE whose TAU1, TAU2, TAU3 are +raw, -raw, +raw, raw the
  LSBs of ``torque_Nm`` (by default the raw word's top, 32767 LSB: beyond the design's torque limit).
- ``foreign_hash`` (from the firmware): a STATUS whose DESIGN_HASH is another design's (every bit of the
  firmware's flipped).

The three on the way back keep the frame's length and, on a byte stream, are framed with a valid CRC:
only the harness's check of each answer against the design (hil/contract/answers.py) can refuse them.
"""
from __future__ import annotations

import struct
from dataclasses import replace

from pipebot.hil.contract.fault_schema import Fault
from pipebot.hil.faults.link_faults import Draws, Frame, Stage, Stats

_STEP_AT = {"SYNC": 0, "WHEELS": 6}
"""The byte of each stamped message's STEP (designer/wire.py)."""


class FutureStep(Stage):
    """A stranger's SYNC or WHEELS stamped ``offset`` steps ahead, sent before the step's own."""

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        at = _STEP_AT.get(fr.name)
        if at is None or self.draws(self.f, k).random() >= self.f.probability:
            return [fr]
        data = bytearray(fr.data)
        data[at:at + 2] = ((k + self.f.offset) & 0xFFFF).to_bytes(2, "little")
        self.stats.hostile += 1
        return [replace(fr, data=bytes(data), intact=False, hostile=True), fr]


class AbsurdStatus(Stage):
    """A STATUS with STATE and REASON set (outside their tables by default)."""

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        if fr.name != "STATUS" or self.draws(self.f, k).random() >= self.f.probability:
            return [fr]
        data = bytearray(fr.data)
        data[0], data[1] = self.f.state, self.f.reason
        self.stats.hostile += 1
        return [replace(fr, data=bytes(data), hostile=True)]


class TorqueBeyond(Stage):
    """A TORQUE whose three torques are beyond the limit (+raw, -raw, +raw)."""

    def __init__(self, f: Fault, k0: int, k1: int, stats: Stats, draws: Draws, tau_lsb: float) -> None:
        super().__init__(f, k0, k1, stats, draws)
        top = (1 << 15) - 1
        self.raw = top if f.torque_Nm is None else max(-top, min(top, int(round(f.torque_Nm / tau_lsb))))

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        if fr.name != "TORQUE" or self.draws(self.f, k).random() >= self.f.probability:
            return [fr]
        self.stats.hostile += 1
        data = struct.pack("<hhh", self.raw, -self.raw, self.raw) + fr.data[6:]  # STEP kept: it answers step k
        return [replace(fr, data=data, hostile=True)]


class ForeignHash(Stage):
    """A STATUS carrying another design's hash (the firmware's, every bit flipped)."""

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        if fr.name != "STATUS" or self.draws(self.f, k).random() >= self.f.probability:
            return [fr]
        data = bytearray(fr.data)
        data[4:8] = (int.from_bytes(data[4:8], "little") ^ 0xFFFFFFFF).to_bytes(4, "little")
        self.stats.hostile += 1
        return [replace(fr, data=bytes(data), hostile=True)]


def hostile_stages(tau_lsb: float) -> dict[str, type[Stage] | object]:
    """The hostile kinds' stages for :class:`pipebot.hil.faults.link_faults.Pipeline` (``tau_lsb``: N*m per LSB)."""
    return {"future_step": FutureStep, "absurd_status": AbsurdStatus, "foreign_hash": ForeignHash,
            "torque_beyond": lambda f, k0, k1, stats, draws: TorqueBeyond(f, k0, k1, stats, draws, tau_lsb)}
