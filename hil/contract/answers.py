"""Every answer of the firmware checked against the design before the harness acts on it (:class:`AnswerGuard`).

A frame with a valid CRC (or a CAN frame the bus accepted) is not yet a good answer: a firmware with a bug,
another node on a shared bus, or a stranger speaking as the firmware can send a STATUS whose STATE is not
one of the supervisor's states, a TORQUE beyond the design's torque limit, or a STATUS carrying another
design's hash in the middle of a run. The harness refuses such an answer (it is not applied to the plant:
a refused TORQUE is a missing answer, so the wheels get :class:`pipebot.hil.contract.hold.Hold`'s
command) and counts it by what was wrong (:attr:`pipebot.hil.contract.outcome.RunOutcome.refused_answers`,
metrics.json's ``refused_answers``).

The rule is the wire's own: every signal of a firmware message whose ``[min|max]`` in the DBC is narrower
than its raw word is checked against it (STATUS.STATE and STATUS.REASON against their value tables,
TORQUE.TAU1..3 against +-``control.torque_limit_Nm`` in raw LSBs); every other signal fills its word and
cannot be out of range. A message the firmware adds later (a new counter message) is checked by the same
rule without a line here. The checks are integer compares on the raw values, precomputed from the Wire.

Refusal reasons (the keys of ``refused_answers``):

- ``"<MESSAGE>.<SIGNAL>"``: the raw value lies outside that signal's ``[min|max]``;
- ``"STATUS.DESIGN_HASH"``: a STATUS after the handshake carries another design's hash than the one the
  handshake accepted (a stranger on the bus, or a firmware swapped mid-run).
"""
from __future__ import annotations

import struct
from typing import Any, Iterable

FOREIGN_HASH = "STATUS.DESIGN_HASH"
"""The refusal reason of a STATUS with another design's hash after the handshake."""

_WORD = {"b": (-(1 << 7), (1 << 7) - 1), "B": (0, (1 << 8) - 1), "h": (-(1 << 15), (1 << 15) - 1),
         "H": (0, (1 << 16) - 1), "i": (-(1 << 31), (1 << 31) - 1), "I": (0, (1 << 32) - 1)}
"""The raw range of each struct code the wire codec uses (hil/links/wire_codec.py)."""


def _words(packer: struct.Struct) -> str:
    return packer.format.lstrip("<>=!@")


class AnswerGuard:
    """The design's bounds on what the firmware may send, and the check of one answer against them.

    Parameters
    ----------
    codecs : iterable
        The firmware's messages: objects with ``name``, ``can_id``, ``signals``, ``raw_min``, ``raw_max`` and
        ``packer`` (:class:`pipebot.hil.links.wire_codec.MessageCodec`, from ``Wire.by_id`` restricted to
        ``Wire.firmware_ids``).
    hash32 : int, optional
        The design hash a STATUS must carry (set after the handshake: :attr:`hash32`); None checks none.
    """

    def __init__(self, codecs: Iterable[Any], hash32: int | None = None) -> None:
        self.bounds: dict[int, tuple[tuple[int, int, int, str], ...]] = {}
        self.status_id: int | None = None
        self.hash_index = -1
        self.hash32 = hash32
        for c in codecs:
            words = _words(c.packer)
            self.bounds[c.can_id] = tuple(
                (i, lo, hi, f"{c.name}.{s}") for i, (s, lo, hi, w) in enumerate(zip(c.signals, c.raw_min, c.raw_max,
                                                                                      words))
                if (lo, hi) != _WORD[w])  # a signal that fills its word cannot be out of range
            if c.name == "STATUS" and "DESIGN_HASH" in c.signals:
                self.status_id, self.hash_index = c.can_id, c.signals.index("DESIGN_HASH")

    @classmethod
    def of(cls, wire: Any, hash32: int | None = None) -> AnswerGuard:
        """The guard of every firmware message of ``wire`` (:class:`pipebot.hil.links.wire_codec.Wire`)."""
        return cls((wire.by_id[i] for i in sorted(wire.firmware_ids) if i in wire.by_id), hash32)

    def check(self, can_id: int, raw: tuple[int, ...]) -> str | None:
        """Why the answer ``raw`` (raw values in the message's signal order) is refused, or None when it is good."""
        for i, lo, hi, key in self.bounds.get(can_id, ()):
            if not lo <= raw[i] <= hi:
                return key
        if can_id == self.status_id and self.hash32 is not None and raw[self.hash_index] != self.hash32:
            return FOREIGN_HASH
        return None

    def check_named(self, can_id: int, raw: dict[str, int], signals: tuple[str, ...]) -> str | None:
        """:meth:`check` of a decoded answer (a dict by signal name; ``signals`` in the message's order)."""
        return self.check(can_id, tuple(raw[s] for s in signals))
