"""The serial link: wire messages in COBS/CRC frames over any pyserial port or URL."""
from __future__ import annotations

import collections
import time
from pathlib import Path

from hil.links.framing import FrameParser, encode_frame
from hil.links.link import LinkError, Msg


class SerialLink:
    """Wire messages in COBS/CRC frames over a pyserial port.

    Frames sent are written together at the next :meth:`recv` (or
    :meth:`flush`): one system call per lockstep step instead of one per frame.

    Parameters
    ----------
    port : serial.Serial
        An open port (``serial.serial_for_url`` accepts names and URLs).
    can_id_of_serial : dict
        ``msg_id -> can_id`` for the messages of the DBC.
    frame_log : path, optional
        Every frame sent and received is appended as ``t_s dir hex`` lines
        (:func:`read_frame_log` reads them back).
    """

    name = "serial"

    def __init__(self, port, can_id_of_serial: dict[int, int], frame_log: Path | None = None) -> None:
        self._port = port
        # A port that can hand over every byte already there (hil.links.pil.CyclePort) is read that
        # way; any other (tty, pty, socket://) with read(max(1, in_waiting)).
        self._read_available = getattr(port, "read_available", None)
        self._ids = can_id_of_serial
        self._parser = FrameParser()
        self._rx: collections.deque[Msg] = collections.deque()
        self._seq = 0
        self._out = bytearray()  # frames wait here until the next recv: one write per step
        self._t0 = time.monotonic()
        self._log = open(frame_log, "w", buffering=1 << 16) if frame_log else None

    def _note(self, direction: str, frame: bytes) -> None:
        if self._log:
            self._log.write(f"{time.monotonic() - self._t0:.6f} {direction} {frame.hex()}\n")

    def send(self, can_id: int, data: bytes) -> None:
        frame = encode_frame(can_id & 0xFF, self._seq, data)
        self._seq = (self._seq + 1) & 0xFF
        self._note("tx", frame)
        self._out += frame

    def flush(self) -> None:
        """Write the frames sent since the last flush in one write (one system call)."""
        if self._out:
            data, self._out = bytes(self._out), bytearray()
            try:
                self._port.write(data)
            except OSError as exc:
                raise LinkError(f"serial write failed: {exc}") from None

    def recv(self, timeout: float) -> Msg | None:
        self.flush()
        deadline = time.monotonic() + timeout
        while not self._rx:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                if self._read_available is not None:  # PIL's socket: whole bursts, not a byte per wake-up
                    chunk = self._read_available(left)
                else:
                    self._port.timeout = left
                    chunk = self._port.read(max(1, self._port.in_waiting))
            except OSError as exc:
                raise LinkError(f"serial read failed: {exc}") from None
            if not chunk:
                return None
            for frame in self._parser.feed(chunk):
                can_id = self._ids.get(frame.msg_id)
                if can_id is not None:
                    self._note("rx", encode_frame(frame.msg_id, frame.seq, frame.data))
                    self._rx.append((can_id, bytes(frame.data)))
        return self._rx.popleft()

    @property
    def dropped(self) -> dict[str, int]:
        """Frames from the firmware that the parser dropped, by reason."""
        return self._parser.counters.as_dict()

    def close(self) -> None:
        try:
            self.flush()
        except LinkError:
            pass
        try:
            self._port.close()
        finally:
            if self._log:
                self._log.close()


def read_frame_log(path: str | Path) -> list[tuple[float, str, bytes]]:
    """Read a serial frame log back: ``(t_s, "tx"|"rx", frame bytes)`` per line."""
    out = []
    for line in Path(path).read_text().splitlines():
        t, direction, hexdata = line.split()
        out.append((float(t), direction, bytes.fromhex(hexdata)))
    return out
