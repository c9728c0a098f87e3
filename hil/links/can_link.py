"""The can link: wire messages as classic CAN frames on any python-can bus."""
from __future__ import annotations

import time

import can

from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.contract.port import Msg


def one_line(exc: BaseException) -> str:
    """What went wrong, in one line: python-can's socketcand interface pastes a whole
    traceback into its CanError ("Failed to receive: X  Traceback (most recent call last): ...").

    Parameters
    ----------
    exc : BaseException
        The error python-can (or the socket under it) raised.

    Returns
    -------
    str
        Its message up to the pasted traceback, on one line.
    """
    text = str(exc).split("Traceback (most recent call last)")[0]
    return " ".join(text.split()) or type(exc).__name__


class CanLink:
    """Wire messages as classic CAN frames (11-bit ids) on a python-can bus."""

    name = "can"

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus

    def send(self, can_id: int, data: bytes) -> None:
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False), timeout=1.0)
        except (can.CanError, OSError) as exc:  # socketcand's send lets the socket's OSError through
            raise LinkError(f"CAN send failed: {one_line(exc)}") from None

    def recv(self, timeout: float) -> Msg | None:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                msg = self._bus.recv(timeout=left)
            except (can.CanError, OSError) as exc:
                raise LinkError(f"CAN receive failed: {one_line(exc)}") from None
            if msg is None:
                return None
            if not msg.is_error_frame and not msg.is_remote_frame:
                return msg.arbitration_id, bytes(msg.data)

    def close(self) -> None:
        self._bus.shutdown()
