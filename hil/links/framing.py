"""Serial link framing: the Python twin of ``firmware/codec/pb_serial_frame.c``.

Wire format (see the header of ``pb_serial_frame.h``; the two must agree)::

    payload = msg_id (u8) | seq (u8) | data (0..8 bytes) | crc16 (u16, little-endian)
    frame   = COBS(payload) | 0x00

``data`` is exactly the CAN frame's data field of that message, so serial and
CAN carry the same messages. The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init
0xFFFF, no reflection, xorout 0; check value 0x29B1) over msg_id, seq and
data, which is what :func:`binascii.crc_hqx` computes when started at 0xFFFF.
COBS is the basic method of Cheshire & Baker, from the ``cobs`` package.

:class:`FrameParser` has the semantics of ``pb_frame_parser_t`` byte for byte:
the same frames accepted, the same drops, counted under the same reasons.
The cross-check in ``tests/test_framing_py.py`` runs both on the same streams.
"""
from __future__ import annotations

import binascii
from dataclasses import dataclass, fields

from cobs import cobs

MAX_DATA = 8
"""Most data bytes in one message (a classic CAN data field)."""
OVERHEAD = 4
"""Payload bytes that are not data: msg_id, seq and two CRC bytes."""
MIN_PAYLOAD = OVERHEAD
"""Smallest valid payload (no data)."""
MAX_PAYLOAD = MAX_DATA + OVERHEAD
"""Largest valid payload: 12 bytes."""
MAX_ENCODED = MAX_PAYLOAD + 1
"""Largest COBS encoding of a payload: 13 bytes (one code byte, payload < 254)."""
MAX_WIRE = MAX_ENCODED + 1
"""Largest frame on the wire, delimiter included: 14 bytes."""
DELIMITER = 0x00

_COUNTER_MAX = 0xFFFF_FFFF  # the C counters are uint32_t and saturate


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of `data`.

    Parameters
    ----------
    data : bytes
        The bytes to check.

    Returns
    -------
    int
        The CRC, 0..0xFFFF; 0xFFFF for no bytes, 0x29B1 for ``b"123456789"``.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def seq_gap(prev: int, now: int) -> int:
    """Frames missed between sequence numbers `prev` and `now` (as ``pb_seq_gap``).

    The u8 modular difference ``now - prev`` minus 1: 0 for consecutive frames
    (including 255 -> 0), k for k frames lost, 255 for a repeated number
    (a duplicate looks like 255 losses; the caller decides).

    Parameters
    ----------
    prev, now : int
        Sequence numbers, 0..255.

    Returns
    -------
    int
        The gap, 0..255.

    Raises
    ------
    ValueError
        If either number is outside 0..255.
    """
    for name, value in (("prev", prev), ("now", now)):
        if not 0 <= value <= 0xFF:
            raise ValueError(f"{name} must be a u8 sequence number (0..255), got {value}")
    return (now - prev - 1) & 0xFF


def encode_frame(msg_id: int, seq: int, data: bytes) -> bytes:
    """Encode one message as a complete frame, delimiter included.

    Parameters
    ----------
    msg_id : int
        Message id, 0..255 (not checked against the message set here).
    seq : int
        The sender's sequence number, 0..255.
    data : bytes
        The message's CAN data field, 0..8 bytes.

    Returns
    -------
    bytes
        ``COBS(msg_id | seq | data | crc16_le) + b"\\x00"``, ``len(data) + 6``
        bytes, with no 0x00 before the last byte.

    Raises
    ------
    ValueError
        If `msg_id` or `seq` is not a u8, or `data` is longer than 8 bytes.
    """
    if not 0 <= msg_id <= 0xFF:
        raise ValueError(f"msg_id must be 0..255, got {msg_id}")
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"seq must be 0..255, got {seq}")
    data = bytes(data)
    if len(data) > MAX_DATA:
        raise ValueError(f"data must be at most {MAX_DATA} bytes (a CAN data field), got {len(data)}")
    body = bytes((msg_id, seq)) + data
    payload = body + crc16_ccitt_false(body).to_bytes(2, "little")
    return cobs.encode(payload) + bytes((DELIMITER,))


@dataclass(frozen=True)
class Frame:
    """One good frame.

    Attributes
    ----------
    msg_id : int
        Message id, 0..255 (unknown ids are the message codec's business).
    seq : int
        Sender's sequence number, 0..255.
    data : bytes
        The data field, 0..8 bytes.
    """

    msg_id: int
    seq: int
    data: bytes


@dataclass
class FrameCounters:
    """What a :class:`FrameParser` has seen, by outcome (``pb_frame_counters_t``).

    Every non-empty run of bytes ended by 0x00 adds one to exactly one
    counter; an oversized run is counted when its 14th non-zero byte
    arrives. Each counter saturates at 2**32 - 1, as in C.

    Attributes
    ----------
    frames_ok : int
        Good frames returned.
    oversized : int
        Runs of more than 13 bytes before a 0x00.
    cobs_error : int
        Invalid COBS encodings.
    too_short : int
        Payloads shorter than 4 bytes.
    bad_crc : int
        CRC mismatches.
    """

    frames_ok: int = 0
    oversized: int = 0
    cobs_error: int = 0
    too_short: int = 0
    bad_crc: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name, in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def dropped(self) -> int:
        """Total frames dropped, all reasons."""
        return self.oversized + self.cobs_error + self.too_short + self.bad_crc


class FrameParser:
    """Streaming frame parser with the semantics of ``pb_frame_parser_t``.

    Feed it received bytes in chunks of any size; it returns the good frames
    completed by each chunk. Malformed input is dropped and counted in
    :attr:`counters`:

    - an empty frame (a 0x00 with nothing before it) is ignored, uncounted;
    - a 14th non-zero byte before a 0x00 counts ``oversized``, and everything
      up to and including the next 0x00 is discarded;
    - at a 0x00, an invalid COBS encoding counts ``cobs_error``, a payload
      shorter than 4 bytes ``too_short``, a CRC mismatch ``bad_crc``,
      checked in that order.

    The first bytes are taken as the start of a frame, so a stream joined
    mid-frame costs one counted drop. Bytes after the last 0x00 wait in
    :attr:`pending` for the next call.
    """

    def __init__(self) -> None:
        self.counters = FrameCounters()
        self._buf = bytearray()
        self._discarding = False

    @property
    def pending(self) -> int:
        """Bytes of an unfinished frame held since the last 0x00 (0..13)."""
        return len(self._buf)

    @property
    def discarding(self) -> bool:
        """Whether the parser is skipping an oversized run up to the next 0x00."""
        return self._discarding

    def _count(self, name: str) -> None:
        value = getattr(self.counters, name)
        if value < _COUNTER_MAX:
            setattr(self.counters, name, value + 1)

    def _finish(self) -> Frame | None:
        try:
            payload = cobs.decode(bytes(self._buf))
        except cobs.DecodeError:
            self._count("cobs_error")
            return None
        if len(payload) < MIN_PAYLOAD:
            self._count("too_short")
            return None
        body, crc = payload[:-2], int.from_bytes(payload[-2:], "little")
        if crc16_ccitt_false(body) != crc:
            self._count("bad_crc")
            return None
        self._count("frames_ok")
        return Frame(msg_id=body[0], seq=body[1], data=bytes(body[2:]))

    def feed(self, data: bytes) -> list[Frame]:
        """Feed received bytes; return the good frames they complete, in order.

        Parameters
        ----------
        data : bytes
            Any bytes (bytes, bytearray or memoryview); any content is valid
            input and none of it raises.

        Returns
        -------
        list of Frame
            The frames whose delimiter is in `data` and that passed all
            checks; possibly empty.
        """
        frames: list[Frame] = []
        for byte in bytes(data):
            if byte != DELIMITER:
                if self._discarding:
                    continue
                if len(self._buf) >= MAX_ENCODED:
                    self._count("oversized")
                    self._discarding = True
                    self._buf.clear()
                    continue
                self._buf.append(byte)
                continue
            if not self._discarding and self._buf:
                frame = self._finish()
                if frame is not None:
                    frames.append(frame)
            self._discarding = False
            self._buf.clear()
        return frames
