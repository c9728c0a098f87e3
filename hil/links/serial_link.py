"""The serial link: wire messages in COBS/CRC frames over any pyserial port or URL."""
from __future__ import annotations

import collections
import os
import select
import socket
import time
from pathlib import Path
from typing import Callable

from pipebot.common.fileio import open_new
from pipebot.hil.links.framing import FrameParser, encode_frame
from pipebot.hil.contract.run_errors import LinkError
from pipebot.hil.contract.port import Msg

RECV_SIZE = 1 << 16
"""Most bytes taken from a socket in one ``recv``: far more than a step's answer."""


def _plain_socket(port) -> socket.socket | None:
    """The TCP socket under a pyserial ``socket://`` port; None for any other port.

    Only pyserial's plain socket handler: an ``rfc2217://`` port also keeps a
    ``_socket``, but its reader thread owns it (telnet negotiation).
    """
    if type(port).__module__ != "serial.urlhandler.protocol_socket":
        return None
    sock = getattr(port, "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def _posix_fd(port) -> int | None:
    """The file descriptor under a pyserial POSIX port (a tty or a pty), open; None for any other port.

    pyserial opens it non-blocking (``O_NONBLOCK``); its ``read`` is a ``select`` and an ``os.read``
    on it, but setting ``port.timeout`` before each read re-applies the whole termios set-up
    (``_reconfigure_port``: tcgetattr, tcsetattr and ioctls, ~30 us a step on this project's machine).
    """
    if type(port).__module__ != "serial.serialposix" or not getattr(port, "is_open", False):
        return None
    fd = getattr(port, "fd", None)
    return fd if isinstance(fd, int) else None


def _read_fd(fd: int, timeout: float) -> bytes:
    """What has arrived on a tty ``fd``: one bounded ``select`` for the first byte, then one ``read``.

    pyserial sets VMIN = VTIME = 0, so a ``read`` with nothing there returns b"" at once: the
    ``select`` tells waiting from arrived, and readable-but-empty means the other end is gone.
    """
    if not select.select([fd], [], [], max(0.0, timeout))[0]:
        return b""
    data = os.read(fd, RECV_SIZE)
    if not data:  # as pyserial's read says it
        raise LinkError("the device reports readiness to read but returned no data (the other end closed)")
    return data


def read_available(port, timeout: float) -> bytes:
    """Every byte that has arrived on ``port``, waiting up to ``timeout`` s for the first.

    A peer that writes byte by byte (QEMU's CMSDK UART hands its chardev one
    byte per guest store) delivers a step's answer in pieces. pyserial's
    ``socket://`` cannot take "what is there": its
    ``in_waiting`` is a ``select`` that says 0 or 1, and ``read(n)`` returns
    only at n bytes or at the timeout, so ``read(max(1, in_waiting))`` wakes
    once per byte (three system calls each; ~26 reads a step). Here, on the
    socket pyserial keeps (``_socket``, non-blocking since it connected): one
    ``recv`` of everything already there, else one bounded ``select`` and one
    ``recv``. A tty or pty (pyserial's POSIX port) is read the same way on its
    descriptor (:func:`_posix_fd`: no ``port.timeout`` set per read). Any other
    port (rfc2217://, a wrapper such as :class:`pipebot.hil.links.pil.cycle_port.CyclePort`) is
    read with ``read(max(1, in_waiting))``.

    Parameters
    ----------
    port : serial.Serial or compatible
        A pyserial port; ``socket://`` ones take the fast path.
    timeout : float
        Longest wait for the first byte, in seconds (0: do not wait).

    Returns
    -------
    bytes
        b"" when nothing came within ``timeout``.

    Raises
    ------
    LinkError
        The peer (QEMU, a serial server) closed the connection.
    OSError
        The socket failed (as pyserial's ``SerialException``, an OSError).
    """
    sock = _plain_socket(port)
    if sock is None:
        fd = _posix_fd(port)
        if fd is not None:
            return _read_fd(fd, timeout)
        port.timeout = max(0.0, timeout)
        return port.read(max(1, port.in_waiting))
    deadline = time.monotonic() + timeout
    while True:
        try:
            data = sock.recv(RECV_SIZE)
            break
        except BlockingIOError:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([sock], [], [], left)[0]:
                return b""
    if not data:
        raise LinkError("the other end closed the serial connection (socket://)")
    return data


def write_all(port, data: bytes) -> None:
    """Write ``data`` to ``port``: one ``send`` on a ``socket://`` port, pyserial's write otherwise.

    pyserial's socket ``write`` follows every ``send`` with a ``select`` for
    writability even when all was sent; a step's 28 bytes always fit the
    socket's buffer, so one ``send`` is the whole write. Whatever a ``send``
    leaves (a full buffer) goes through pyserial's write, bounded by its
    ``write_timeout``.
    """
    sock = _plain_socket(port)
    sent = 0
    if sock is not None:
        try:
            sent = sock.send(data)
        except BlockingIOError:
            sent = 0
    if sent < len(data):
        port.write(data[sent:])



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
        # A wrapper that taps what it reads (hil.links.pil.cycle_port.CyclePort) reads in its own way;
        # any other port through read_available (whole bursts on socket://)
        self._read_available = getattr(port, "read_available", None) or (lambda t: read_available(port, t))
        self._ids = can_id_of_serial
        self._parser = FrameParser()
        self._rx: collections.deque[Msg] = collections.deque()
        self._seq = 0
        self._rx_seq: int | None = None  # the firmware's last sequence number: a repeat is dropped
        self.duplicates = 0  # frames from the firmware dropped as repeats
        self._out = bytearray()  # frames wait here until the next recv: one write per step
        # hil/faults (serial_ber): bytes of each encoded frame -> the bytes actually written (bits flipped)
        self.tx_frame_hook: Callable[[bytes], bytes] | None = None
        self._t0 = time.monotonic()
        # created new (common/fileio.py): a link placed at the name in the run folder is replaced, not written through
        self._log = open_new(frame_log, "w", buffering=1 << 16) if frame_log else None

    def _note(self, direction: str, frame: bytes) -> None:
        if self._log:
            self._log.write(f"{time.monotonic() - self._t0:.6f} {direction} {frame.hex()}\n")

    def send(self, can_id: int, data: bytes) -> None:
        frame = encode_frame(can_id & 0xFF, self._seq, data)
        if self.tx_frame_hook is not None:
            frame = self.tx_frame_hook(frame)
        self._seq = (self._seq + 1) & 0xFF
        self._note("tx", frame)
        self._out += frame

    def flush(self) -> None:
        """Write the frames sent since the last flush in one write (one system call)."""
        if self._out:
            data, self._out = bytes(self._out), bytearray()
            try:
                write_all(self._port, data)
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
                chunk = self._read_available(left)
            except OSError as exc:
                raise LinkError(f"serial read failed: {exc}") from None
            if not chunk:
                return None
            for frame in self._parser.feed(chunk):
                if frame.seq == self._rx_seq:  # the same frame twice (a link that repeats): delivered once
                    self.duplicates += 1
                    continue
                self._rx_seq = frame.seq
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
