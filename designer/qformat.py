"""Signed fixed-point number formats and the two integer primitives the core uses."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class QFormat:
    """A signed two's-complement format: ``value = raw * 2**-frac_bits``.

    Attributes
    ----------
    word_bits : int
        Total bits including the sign.
    frac_bits : int
        Fraction bits (>= 0).
    """

    word_bits: int
    frac_bits: int

    @property
    def raw_max(self) -> int:
        return (1 << (self.word_bits - 1)) - 1

    @property
    def raw_min(self) -> int:
        return -(1 << (self.word_bits - 1))

    @property
    def lsb(self) -> float:
        return 2.0 ** -self.frac_bits

    @property
    def max_value(self) -> float:
        return self.raw_max * self.lsb

    @property
    def name(self) -> str:
        """``Qm.n`` with m integer bits (sign excluded) and n fraction bits."""
        return f"Q{self.word_bits - 1 - self.frac_bits}.{self.frac_bits}"

    def to_raw(self, value: float) -> int:
        """Round to nearest (half away from zero) and saturate to the word."""
        raw = math.floor(abs(value) * (1 << self.frac_bits) + 0.5)
        raw = raw if value >= 0 else -raw
        return max(self.raw_min, min(self.raw_max, raw))

    def to_real(self, raw: int) -> float:
        return raw * self.lsb

    def as_dict(self) -> dict[str, object]:
        return {"word_bits": self.word_bits, "frac_bits": self.frac_bits, "name": self.name,
                "lsb": self.lsb, "max": self.max_value}


def format_for_range(range_abs: float, word_bits: int) -> QFormat:
    """The format with the most fraction bits whose maximum covers ``range_abs``.

    Raises
    ------
    ValueError
        If even zero fraction bits cannot hold the range.
    """
    int_bits = max(0, math.floor(math.log2(range_abs)) + 1)
    frac = word_bits - 1 - int_bits
    while frac >= 0 and QFormat(word_bits, frac).max_value < range_abs:
        frac -= 1
    if frac < 0:
        raise ValueError(f"{range_abs:g} does not fit a {word_bits}-bit word")
    return QFormat(word_bits, frac)


def shift_round(x: int, shift: int, rounding: str) -> int:
    """``x * 2**-shift`` to an integer: the core's only right shift.

    ``nearest`` adds half an output LSB and floors (ties go towards +inf);
    ``floor`` floors. Python's ``>>`` floors on negative numbers, which is
    what the C core computes with its two's-complement-safe shift.
    """
    if shift <= 0:
        return x << -shift
    if rounding == "nearest":
        return (x + (1 << (shift - 1))) >> shift
    return x >> shift


def saturate(x: int, limit: int) -> int:
    """Clamp ``x`` to ``[-limit, limit]``."""
    return -limit if x < -limit else limit if x > limit else x
