"""The can link: wire messages as classic CAN frames on any python-can bus."""
from __future__ import annotations

import time

import can

from hil.links.link import LinkError, Msg


class CanLink:
    """Wire messages as classic CAN frames (11-bit ids) on a python-can bus."""

    name = "can"

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus

    def send(self, can_id: int, data: bytes) -> None:
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=1.0)
        except can.CanError as exc:
            raise LinkError(f"CAN send failed: {exc}") from None

    def recv(self, timeout: float) -> Msg | None:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                msg = self._bus.recv(timeout=left)
            except can.CanError as exc:
                raise LinkError(f"CAN receive failed: {exc}") from None
            if msg is None:
                return None
            if not msg.is_error_frame and not msg.is_remote_frame:
                return msg.arbitration_id, bytes(msg.data)

    def close(self) -> None:
        self._bus.shutdown()
