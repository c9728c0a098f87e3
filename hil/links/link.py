"""What every link between the harness and the firmware is: sil, serial, can, pil.

Every link moves the same wire messages, ``(can_id, data)``; only the path
differs (DESIGN.md, "Transports"):

- :class:`hil.links.sil_link.SilLink`: the SIL library in this process, no link at all;
- :class:`hil.links.serial_link.SerialLink`: pyserial on any port name or URL, with the
  COBS/CRC framing of firmware/codec/pb_serial_frame.h (hil/links/framing.py);
- :class:`hil.links.can_link.CanLink`: any python-can bus (the socketcand hub,
  SocketCAN, a real adapter);
- :class:`hil.links.pil.PilLink`: the Cortex-M image in QEMU, over its UART.

``recv`` waits at most ``timeout`` seconds and returns None when nothing came:
no wait anywhere is unbounded.
"""
from __future__ import annotations

from typing import Protocol

Msg = tuple[int, bytes]


class Link(Protocol):
    """What the runner needs of a transport."""

    name: str

    def send(self, can_id: int, data: bytes) -> None: ...

    def recv(self, timeout: float) -> Msg | None: ...

    def close(self) -> None: ...


class LinkError(RuntimeError):
    """The link broke (port closed, bus error); the message says which."""
