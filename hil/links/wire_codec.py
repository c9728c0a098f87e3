"""The harness side of the wire: messages encoded and decoded from the DBC.

The DBC that ``pipebot generate`` renders is loaded with cantools, and every
message's layout (start bit, length, signedness, range) is taken from it. All
pipebot signals are byte-aligned little-endian integers, so each message
becomes one :class:`struct.Struct`; that is ~10x faster than
``cantools.Database.encode_message`` on the lockstep hot path and is checked
against it (tests/test_wire_codec.py). Encoding saturates to the signal's
range, like the firmware's generated encoder. The lockstep loop packs and
unpacks with :meth:`MessageCodec.encoder_for` and :meth:`MessageCodec.unpack`:
the same struct and clamps without a dict per message.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import cantools

from pipebot.common.errors import UserError

class EncodeError(UserError, ValueError):
    """A value the harness was to send cannot be put on the wire (NaN, inf, not a number)."""


def _integral(v: object) -> bool:
    try:
        int(v)  # type: ignore[call-overload]
    except (ValueError, OverflowError, TypeError):
        return False
    return True


_FORMATS = {(8, False): "B", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i"}


@dataclass(frozen=True)
class MessageCodec:
    """One message: its id, name, signal names and a struct for its bytes."""

    name: str
    can_id: int
    dlc: int
    signals: tuple[str, ...]
    raw_min: tuple[int, ...]
    raw_max: tuple[int, ...]
    packer: struct.Struct

    def encode(self, raw: dict[str, int]) -> bytes:
        """Bytes of the message; each raw value saturates to its signal's range.

        Raises
        ------
        EncodeError
            A value that is not a number, or is NaN or infinite (``int()`` of it fails): one line naming the
            signal, instead of ``ValueError: cannot convert float NaN to integer`` from deep in a run.
        """
        try:  # the check costs nothing on the hot path until a value is bad
            vals = [min(hi, max(lo, int(raw.get(n, 0)))) for n, lo, hi in zip(self.signals, self.raw_min, self.raw_max)]
        except (ValueError, OverflowError, TypeError):
            bad = next(n for n in self.signals if not _integral(raw.get(n, 0)))
            raise EncodeError(f"{self.name}.{bad}: cannot encode {raw.get(bad)!r}: the value is not a finite "
                              "number") from None
        return self.packer.pack(*vals)

    def encoder_for(self, names: Sequence[str]) -> Callable[..., bytes]:
        """:meth:`encode` of values given in the order of ``names`` (signals not named are 0), without a dict.

        ``encoder_for(names)(*values) == encode(dict(zip(names, values)))``, errors included (tests/test_wire_fast.py).

        Raises
        ------
        ValueError
            A name that is no signal of this message.
        """
        unknown = [n for n in names if n not in self.signals]
        if unknown:
            raise ValueError(f"{self.name}: no signal {', '.join(unknown)}")
        names = tuple(names)
        where = {n: i for i, n in enumerate(names)}
        limits = tuple((where.get(s, -1), lo, hi) for s, lo, hi in zip(self.signals, self.raw_min, self.raw_max))
        pack = self.packer.pack

        def encode(*values: int) -> bytes:
            try:
                return pack(*[min(hi, max(lo, int(values[i]) if i >= 0 else 0)) for i, lo, hi in limits])
            except (ValueError, OverflowError, TypeError):
                return self.encode(dict(zip(names, values)))  # the one-line EncodeError of a bad value
        return encode

    def unpack(self, data: bytes) -> tuple[int, ...]:
        """The raw values in :attr:`signals` order (:meth:`decode` without the dict); ValueError on a wrong length."""
        if len(data) != self.dlc:
            raise ValueError(f"{self.name}: {len(data)} bytes, expected {self.dlc}")
        return self.packer.unpack(data)

    def decode(self, data: bytes) -> dict[str, int]:
        """Raw values by signal name; raises ValueError on a wrong length."""
        if len(data) != self.dlc:
            raise ValueError(f"{self.name}: {len(data)} bytes, expected {self.dlc}")
        return dict(zip(self.signals, self.packer.unpack(data)))


class Wire:
    """All messages of a DBC, by name and by CAN id.

    Parameters
    ----------
    dbc_path : path
        ``pipebot.dbc`` as rendered by ``pipebot generate``.
    """

    def __init__(self, dbc_path: str | Path) -> None:
        try:
            self.db = cantools.database.load_file(str(dbc_path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise UserError(f"{dbc_path}: cannot load the CAN database ({exc.__class__.__name__})") from None
        self.by_name: dict[str, MessageCodec] = {}
        self.by_id: dict[int, MessageCodec] = {}
        self.firmware_ids: frozenset[int] = frozenset(m.frame_id for m in self.db.messages if "FIRMWARE" in m.senders)
        for m in self.db.messages:
            codec = self._codec(m)
            self.by_name[m.name] = codec
            self.by_id[m.frame_id] = codec

    @staticmethod
    def _codec(m: cantools.database.Message) -> MessageCodec:
        sigs = sorted(m.signals, key=lambda s: s.start)
        fmt, pos = "<", 0
        for s in sigs:
            if s.byte_order != "little_endian" or s.start % 8 or s.start != pos:
                raise UserError(f"{m.name}.{s.name}: not a byte-aligned little-endian signal; "
                                "regenerate the DBC with `pipebot generate`")
            fmt += _FORMATS[(s.length, s.is_signed)]
            pos += s.length
        if pos != 8 * m.length:
            raise UserError(f"{m.name}: signals do not fill its {m.length} bytes")
        lo = tuple(round(s.minimum / s.scale) for s in sigs)
        hi = tuple(round(s.maximum / s.scale) for s in sigs)
        return MessageCodec(m.name, m.frame_id, m.length, tuple(s.name for s in sigs), lo, hi, struct.Struct(fmt))

    def encode(self, name: str, raw: dict[str, int]) -> tuple[int, bytes]:
        """``(can_id, data)`` of message ``name`` with raw signal values."""
        c = self.by_name[name]
        return c.can_id, c.encode(raw)

    def decode(self, can_id: int, data: bytes) -> tuple[str, dict[str, int]] | None:
        """``(name, raw values)``, or None for an id not in the database."""
        c = self.by_id.get(can_id)
        return None if c is None else (c.name, c.decode(data))

    def decode_answer(self, can_id: int, data: bytes) -> tuple[str, dict[str, int]] | None:
        """``(name, raw values)`` of a message the firmware sends, else None.

        On a shared bus (SocketCAN) the harness also receives what other nodes
        send: a frame with one of the harness's own ids, an unknown id, or a
        firmware id with the wrong length is not an answer (the caller counts
        it as foreign), never an exception.
        """
        c = self.by_id.get(can_id)
        if c is None or can_id not in self.firmware_ids or len(data) != c.dlc:
            return None
        return c.name, c.decode(data)

    def scale(self, message: str, signal: str) -> float:
        """Physical units per raw LSB of a signal."""
        return float(self.db.get_message_by_name(message).get_signal_by_name(signal).scale)
