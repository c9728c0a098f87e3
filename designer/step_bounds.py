"""The bookkeeping of the specialised step's bounds proof: a ledger of quantities and the floor-shift rules.

designer/step_plan.py argues each intermediate's bound; this holds what the
argument is written in: :class:`Quantity` (a bound, the C width it earns,
and why), the :class:`Ledger` that records them in evaluation order and
widens a whole sum with its terms, and the arithmetic of a floor shift done
on a non-negative value (its offset and the bound of its result).
"""
from __future__ import annotations

from dataclasses import dataclass

INT32_MAX = (1 << 31) - 1
INT64_MAX = (1 << 63) - 1
UINT32_LIMIT = 1 << 32


@dataclass(frozen=True)
class Quantity:
    """One intermediate of the step: its proven magnitude bound and its C width."""

    bound: int
    bits: int
    why: str

    def as_dict(self) -> dict[str, object]:
        """``{"bound", "bits", "why"}``, as design.json records it."""
        return {"bound": self.bound, "bits": self.bits, "why": self.why}


def width(bound: int, name: str) -> int:
    """32 where ``|value| <= bound`` fits ``int32``, else 64.

    Raises
    ------
    AssertionError
        When the bound exceeds ``int64``: the fixed-point design is not proven.
    """
    if bound > INT64_MAX:
        raise AssertionError(f"{name}: bound {bound} exceeds int64; the fixed-point design is not proven")
    return 32 if bound <= INT32_MAX else 64


def biased_width(top: int) -> int:
    """The unsigned width of a biased value in ``[0, top]``: 32 below 2^32, else 64."""
    return 32 if top < UINT32_LIMIT else 64


def shift_offset(bound: int, half: int, shift: int) -> int:
    """``k`` with ``2**k > bound + half`` and ``k >= shift``: the offset that makes a floor shift unsigned.

    The biased value is below ``2**(k+1)``, so it must fit 64 bits: ``k <= 63``
    (a proven design's sums are below 2**63, so this holds).
    """
    k = max(shift, (bound + half).bit_length())
    if k > 63:
        raise AssertionError(f"a floor shift of |v| <= {bound} needs an offset of 2^{k}: beyond uint64")
    return k


def shifted_bound(bound: int, half: int, shift: int) -> int:
    """Largest ``|floor((v + half) / 2**shift)|`` over ``|v| <= bound``."""
    return max((bound + half) >> shift, -((-bound + half) >> shift))


class Ledger:
    """The quantities of the proof, in evaluation order (the order the plan records and the C evaluates)."""

    def __init__(self) -> None:
        self.q: dict[str, Quantity] = {}

    def add(self, name: str, bound: int, why: str, bits: int | None = None) -> Quantity:
        """Record ``name``; its width is the narrowest its bound allows unless ``bits`` is given."""
        q = Quantity(bound, width(bound, name) if bits is None else bits, why)
        self.q[name] = q
        return q

    def chain(self, name: str, terms: list[tuple[str, int, str]], why: str, bits: int | None = None) -> Quantity:
        """A sum of products evaluated left to right, int32 only if the whole sum fits (or ``bits``, wider).

        Each partial sum is bounded by the sum of its terms' bounds so far, at
        most the whole sum's bound, so one width serves the sum and its terms.
        """
        total = sum(b for _, b, _ in terms)
        bits = max(bits or 32, width(total, name))
        for tname, b, twhy in terms:
            self.add(tname, b, f"{twhy}; a term of {name}, so int{bits}", bits)
        return self.add(name, total, f"{why}: the sum of its terms' bounds", bits)
