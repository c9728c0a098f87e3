"""Link faults: frames lost, late, duplicated, reordered, cut or corrupted on their way.

A direction's faults form a pipeline (:class:`Pipeline`), in the order they
are declared; each stage takes the step's frames in order and returns the
frames that go on. Every random decision is drawn from
``numpy.random.default_rng([seed, fault index, step])``, drawn in frame
order (:class:`Draws`): the same scenario makes the same decisions on every
transport, whatever the wall clock does.

- ``drop`` (probability): the frame is lost.
- ``can_corrupt`` (probability): a CAN frame with corrupted bits; the bus's
  CRC makes every receiver discard it (and the sender retransmit, which is
  not modelled), so it is a lost frame, counted apart.
- ``duplicate`` (probability): the frame arrives twice in a row (a second
  reception, as after a CAN error frame).
- ``reorder`` (probability): the frame is swapped with the next frame of the
  direction, in this step or a later one.
- ``delay`` (periods, extra_periods): the frame arrives ``periods`` plus a
  uniform ``0..extra_periods`` steps later, before that step's own frames.
- ``cut``: no frame in either direction for the interval.
- ``payload_error`` (ber): bits of the payload flip and nothing on the link
  notices (an undetected error): only the firmware's own range checks can.
- ``serial_ber`` (ber): bits of the framed byte stream flip (COBS + CRC-16,
  hil/links/framing.py), so the CRC is what must catch them. This is the
  serial link's own fault: :class:`SerialBer` marks the frames, and the
  injector flips the bytes actually written on serial and pil
  (``SerialLink.tx_frame_hook``) and models it on sil and can with
  :class:`ByteStreamModel` (the same bits flipped with the same generator,
  one persistent deframer), so all four deliver the same messages.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipebot.hil.contract.fault_schema import Fault
from pipebot.hil.links.framing import FrameParser, encode_frame


@dataclass
class Frame:
    """One wire message on its way, and what the faults did to it."""

    name: str
    can_id: int
    data: bytes
    intact: bool = True                 # False: its bits were changed on the way
    ber: Fault | None = None            # serial_ber: flip the framed bytes at the physical layer
    step: int = 0                       # the step it was sent in (a delayed frame arrives later)
    hostile: bool = False               # made or changed by a hostile kind (hil/faults/hostile_faults.py)


class Draws:
    """The random generators of one run's faults: one per fault and step, seeded ``[seed, fault index, k]``.

    A step's generator is made at its first draw and drawn from in frame order, so a fault's decisions
    in a step depend only on its seed, the step and the frames it sees then, which are the same on every
    transport. Each run has its own :class:`Draws` (nothing is kept between runs).
    """

    def __init__(self) -> None:
        self._by_fault: dict[int, tuple[int, np.random.Generator]] = {}

    def __call__(self, f: Fault, k: int) -> np.random.Generator:
        got = self._by_fault.get(f.index)
        if got is None or got[0] != k:
            got = (k, np.random.default_rng([f.seed, f.index, k]))
            self._by_fault[f.index] = got
        return got[1]


def flip_bits(data: bytes, ber: float, g: np.random.Generator) -> tuple[bytes, int]:
    """``data`` with each bit flipped independently with probability ``ber``; also the number flipped.

    The count is drawn first (binomial), then which bits (uniform, without repeats): the same law as
    one Bernoulli draw per bit, with one draw in the common case of no error.
    """
    n = 8 * len(data)
    count = int(g.binomial(n, ber)) if n else 0
    if count == 0:
        return data, 0
    out = bytearray(data)
    for b in g.choice(n, size=count, replace=False):
        out[b // 8] ^= 1 << (b % 8)
    return bytes(out), count


@dataclass
class Stats:
    """What the faults of one direction did, by kind."""

    dropped: int = 0
    corrupted_can: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    cut: int = 0
    payload_flipped: int = 0
    bits_flipped: int = 0
    ber_frames: int = 0              # serial_ber: frames with at least one bit flipped
    crc_rejected: int = 0            # serial_ber: frames the deframer dropped
    hostile: int = 0                 # frames a hostile kind made or changed (hil/faults/hostile_faults.py)


class Stage:
    """One fault in a direction's pipeline."""

    def __init__(self, f: Fault, k0: int, k1: int, stats: Stats, draws: Draws) -> None:
        self.f, self.k0, self.k1, self.stats, self.draws = f, k0, k1, stats, draws

    def active(self, k: int) -> bool:
        return self.k0 <= k < self.k1

    def process(self, k: int, frames: list[Frame]) -> list[Frame]:
        """The frames that go on from step ``k``'s ``frames``."""
        if not self.active(k):
            return frames
        out: list[Frame] = []
        for j, fr in enumerate(frames):
            out.extend(self.one(k, j, fr) if self.f.acts_on(fr.name) else [fr])
        return out

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        return [fr]


class Drop(Stage):
    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        if self.draws(self.f, k).random() < self.f.probability:
            if self.f.kind == "can_corrupt":
                self.stats.corrupted_can += 1
            else:
                self.stats.dropped += 1
            return []
        return [fr]


class Duplicate(Stage):
    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        if self.draws(self.f, k).random() < self.f.probability:
            self.stats.duplicated += 1
            return [fr, replace(fr)]
        return [fr]


class Cut(Stage):
    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        self.stats.cut += 1
        return []


class PayloadBitFlip(Stage):
    """``payload_error``: bits of a frame's payload flip where no check on the link sees it (the frame stays whole)."""

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        data, n = flip_bits(fr.data, self.f.ber, self.draws(self.f, k))
        if n:
            self.stats.payload_flipped += 1
            self.stats.bits_flipped += n
            return [replace(fr, data=data, intact=False)]
        return [fr]


class SerialBer(Stage):
    """Marks the frames whose framed bytes the physical layer corrupts (see the module docstring)."""

    def one(self, k: int, j: int, fr: Frame) -> list[Frame]:
        return [replace(fr, ber=self.f)]


class Reorder(Stage):
    """A chosen frame waits for the next frame of the direction and goes right after it."""

    def __init__(self, f: Fault, k0: int, k1: int, stats: Stats, draws: Draws) -> None:
        super().__init__(f, k0, k1, stats, draws)
        self.held: Frame | None = None

    def process(self, k: int, frames: list[Frame]) -> list[Frame]:
        out: list[Frame] = []
        for j, fr in enumerate(frames):
            if self.held is not None:
                out += [fr, self.held]
                self.held = None
                continue
            if self.active(k) and self.f.acts_on(fr.name) and self.draws(self.f, k).random() < self.f.probability:
                self.held = fr
                self.stats.reordered += 1
                continue
            out.append(fr)
        return out


class Delay(Stage):
    """A chosen frame goes out ``periods + U{0..extra_periods}`` steps later, before that step's frames."""

    def __init__(self, f: Fault, k0: int, k1: int, stats: Stats, draws: Draws) -> None:
        super().__init__(f, k0, k1, stats, draws)
        self.due: dict[int, list[Frame]] = collections.defaultdict(list)

    def process(self, k: int, frames: list[Frame]) -> list[Frame]:
        out = self.due.pop(k, [])
        for j, fr in enumerate(frames):
            if self.active(k) and self.f.acts_on(fr.name):
                g = self.draws(self.f, k)
                d = self.f.periods + (int(g.integers(0, self.f.extra_periods + 1)) if self.f.extra_periods else 0)
                if d > 0:
                    self.due[k + d].append(fr)
                    self.stats.delayed += 1
                    continue
            out.append(fr)
        return out


STAGES: dict[str, type[Stage]] = {"drop": Drop, "can_corrupt": Drop, "duplicate": Duplicate, "reorder": Reorder,
                                  "delay": Delay, "cut": Cut, "payload_error": PayloadBitFlip,
                                  "serial_ber": SerialBer}


class Pipeline:
    """The link faults of one direction (``to_firmware`` or ``from_firmware``), in declared order.

    ``serial_ber`` stages go last whatever their place: they act on the bytes
    of the frames that the message-level faults let through.
    """

    def __init__(self, faults: Any, direction: str, period_s: float, n_steps: int,
                 more: dict[str, Any] | None = None) -> None:
        self.stats = Stats()
        self.draws = Draws()
        stages = {**STAGES, **(more or {})}  # more: the hostile kinds' (hil/faults/hostile_faults.py)
        chosen = [f for f in faults if f.kind in stages and (f.kind == "cut" or f.direction == direction)]
        chosen.sort(key=lambda f: f.kind == "serial_ber")  # stable: the physical layer last
        self.stages = [stages[f.kind](f, *f.steps(period_s, n_steps), self.stats, self.draws) for f in chosen]

    def process(self, k: int, frames: list[Frame]) -> list[Frame]:
        """Step k's frames after every stage."""
        for stage in self.stages:
            frames = stage.process(k, frames)
        return frames

    @property
    def has_ber(self) -> bool:
        return any(isinstance(s, SerialBer) for s in self.stages)


class ByteStreamModel:
    """The serial byte stream of one direction: frames framed, bits flipped, one persistent deframer.

    Used where there are no bytes to corrupt (sil, can; and the harness's own
    receive side everywhere), and, on serial and pil, as the prediction of
    what the firmware's deframer accepts from the corrupted bytes written
    (the same algorithm: tests/test_framing_py.py holds them equal).
    """

    def __init__(self, ids: dict[int, int], stats: Stats, draws: Draws) -> None:
        self.draws = draws
        self.parser = FrameParser()
        self.ids = ids  # serial msg_id -> can_id
        self.seq = 0
        self.stats = stats
        self._bad_before = 0

    def corrupt(self, frame_bytes: bytes, fr: Frame, k: int, j: int) -> bytes:
        """Flip ``frame_bytes`` (one encoded frame and its delimiter) for frame ``fr`` (fault ``fr.ber``)."""
        if fr.ber is None:
            return frame_bytes
        out, n = flip_bits(frame_bytes, fr.ber.ber, self.draws(fr.ber, k))
        self.stats.bits_flipped += n
        self.stats.ber_frames += 1 if n else 0
        return out

    def feed(self, wire_bytes: bytes, original: Frame, clean: bool = False) -> list[Frame]:
        """What the deframer accepts from ``wire_bytes``: frames, marked intact when equal to ``original``.

        ``clean``: ``wire_bytes`` is ``original``'s frame as encoded, unchanged; with the deframer idle
        it is accepted as it is (what parsing it would give, without the byte loop).
        """
        if clean and self.idle:
            self.parser.counters.frames_ok += 1
            return [original]
        got = []
        for pf in self.parser.feed(wire_bytes):
            can_id = self.ids.get(pf.msg_id)
            if can_id is None:
                continue
            data = bytes(pf.data)
            same = can_id == original.can_id and data == original.data
            got.append(Frame(original.name if same else "?", can_id, data, same and original.intact, step=original.step,
                             hostile=same and original.hostile))
        bad = self.parser.counters.dropped
        self.stats.crc_rejected += bad - self._bad_before
        self._bad_before = bad
        return got

    def frame(self, fr: Frame, k: int, j: int) -> list[Frame]:
        """Model one frame end to end: frame it with the next sequence number, corrupt it, deframe it."""
        raw = encode_frame(fr.can_id & 0xFF, self.seq, fr.data)
        self.seq = (self.seq + 1) & 0xFF
        out = self.corrupt(raw, fr, k, j)
        return self.feed(out, fr, clean=out == raw)

    @property
    def idle(self) -> bool:
        """No partial frame pending: a clean frame now is read as it is."""
        return self.parser.pending == 0 and not self.parser.discarding
