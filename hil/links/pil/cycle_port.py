"""The pyserial port of the PIL link, seen through a tap that picks the PIL frames out of what it receives.

QEMU's UART passes the guest's bytes on one at a time, so an answer arrives in
pieces; the port is read with :func:`pipebot.hil.links.serial_link.read_available`
(every byte already there in one ``recv``), not pyserial's
``read(max(1, in_waiting))``, which on ``socket://`` wakes once per byte
(benchmarks/bench_pil_link.py: the harness beside a minimal loop on the same link).
"""
from __future__ import annotations

import time
from pathlib import Path

from pipebot.common.fileio import open_new
from pipebot.hil.links.framing import FrameParser, encode_frame
from pipebot.hil.links.pil.frames import CycleCollector, FirmwareFault, torque_decoder
from pipebot.hil.links.serial_link import read_available, write_all


class CyclePort:
    """A pyserial port with a tap on what it receives: the PIL frames are picked out.

    Every byte read is returned unchanged (the caller's own frame parser sees
    the same stream); the tap parses it too and collects PIL_CYCLES (paired
    with the following TORQUE's STEP when ``wire`` is given), PIL_HELLO
    answers, and raises :class:`FirmwareFault` on a fault frame. Everything
    else a pyserial port has is passed through.

    :meth:`read_available` is what :class:`pipebot.hil.links.SerialLink` reads with
    when the port has it: whole bursts from the socket (:func:`read_available`),
    not a byte per wake-up. :attr:`reads` counts the reads that returned bytes
    (fewer than the bytes: what tests/test_pil.py bounds).

    Parameters
    ----------
    port : serial.Serial
    wire : hil.links.wire_codec.Wire, optional
        To find TORQUE and read its STEP.
    frame_log : path, optional
        Every received frame, PIL frames included, as ``t_s rx hex`` lines.
    """

    def __init__(self, port, wire=None, frame_log: Path | None = None) -> None:
        self._port = port
        self.reads = 0
        self._parser = FrameParser()
        tid, step_of = torque_decoder(wire)
        self.collector = CycleCollector(tid, step_of)
        self._t0 = time.monotonic()
        self._log = open_new(frame_log, "w", buffering=1 << 16) if frame_log else None  # never through a link

    # -- the tap
    def _tap(self, data: bytes) -> None:
        if not data:
            return
        for f in self._parser.feed(data):
            if self._log:
                self._log.write(f"{time.monotonic() - self._t0:.6f} rx {encode_frame(f.msg_id, f.seq, f.data).hex()}\n")
            self.collector.frame(f)
        if self.collector.fault:
            raise FirmwareFault(self.collector.fault)

    # -- what SerialLink and the tests use
    def read(self, size: int = 1) -> bytes:
        data = self._port.read(size)
        self.reads += bool(data)
        self._tap(data)
        return data

    def read_available(self, timeout: float) -> bytes:
        """Every byte that has arrived, waiting up to ``timeout`` s for the first (:func:`read_available`)."""
        data = read_available(self._port, timeout)
        self.reads += bool(data)
        self._tap(data)
        return data

    def write(self, data: bytes) -> int:
        write_all(self._port, data)
        return len(data)

    @property
    def timeout(self):
        return self._port.timeout

    @timeout.setter
    def timeout(self, value) -> None:
        self._port.timeout = value

    @property
    def in_waiting(self) -> int:
        return self._port.in_waiting

    def close(self) -> None:
        try:
            self._port.close()
        finally:
            if self._log:
                self._log.close()
                self._log = None

    def __getattr__(self, name: str):
        return getattr(self._port, name)

    @property
    def cycles(self) -> list[tuple[int, int]]:
        return self.collector.cycles
