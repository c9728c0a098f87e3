"""Cutting a client's byte stream into the bodies of its ``<`` ... ``>`` elements, whatever the ``recv`` boundaries.

One small stateful scanner (:class:`ElementReader`); what an element says is
:mod:`pipebot.hil.links.can_hub.protocol`'s business. Its bounds are what keep a
hostile client from costing the hub memory or time: at most
:data:`MAX_COMMAND` bytes kept between two reads, linear work per read.
"""
from __future__ import annotations

from collections.abc import Iterator

MAX_COMMAND = 1024
"""Bytes from a ``<`` after which an element without its ``>`` is overlong.

An element whose ``<`` and body reach this many bytes is not a command: the
hub closes its sender's connection (counted). The longest valid command,
``fdsend`` with 64 data bytes, is about 230 bytes.
"""


class Overlong(str):
    """The reader's report of an element too long to be a command (the hub drops its sender)."""


OVERLONG = Overlong(f"element longer than {MAX_COMMAND - 1} bytes between '<' and '>'")
"""The one :class:`Overlong` report :class:`ElementReader` gives."""


class ElementReader:
    """Cut a byte stream into element bodies, whatever the ``recv`` boundaries.

    Bytes outside ``<`` ... ``>`` that are not white space are reported as
    garbage. A ``<`` followed by :data:`MAX_COMMAND` bytes or more that hold
    neither ``<`` nor ``>`` is an overlong element: it is reported once, as
    :data:`OVERLONG`, and the rest of it (up to the next ``<``, or through the
    next ``>``) is skipped without another report.

    The bodies found, and the overlong reports, are the same however the
    stream is cut into chunks (tests/test_fuzz_python.py checks it); garbage
    reports may be split or merged differently. At most :data:`MAX_COMMAND`
    bytes are kept between two :meth:`feed` calls, and the work of a call is
    linear in the bytes it is given.
    """

    __slots__ = ("_buf", "_skipping")

    def __init__(self) -> None:
        self._buf = bytearray()  # empty, or a '<' and fewer than MAX_COMMAND bytes after it
        self._skipping = False   # inside an overlong element: drop up to the next '<' or '>'

    @property
    def pending(self) -> int:
        """Bytes of an unfinished element held until its ``>`` comes (at most :data:`MAX_COMMAND`)."""
        return len(self._buf)

    def feed(self, chunk: bytes) -> list[bytes | str]:
        """Take the next bytes of the stream.

        Parameters
        ----------
        chunk : bytes
            What one ``recv`` returned.

        Returns
        -------
        list of bytes or str
            In stream order: the body (between ``<`` and ``>``) of each
            complete element as bytes, and a str saying what was wrong for
            each piece dropped (:data:`OVERLONG`, an :class:`Overlong`, for
            an overlong element).
        """
        return list(self.items(chunk))

    def items(self, chunk: bytes) -> Iterator[bytes | str]:
        """What :meth:`feed` returns, one item at a time: the caller may stop early.

        A caller that stops before the end (the hub, once it has closed the
        connection) must not feed this reader again: the state is brought up
        to date only when the last item has been taken.

        Parameters
        ----------
        chunk : bytes
            What one ``recv`` returned.

        Yields
        ------
        bytes or str
            As in :meth:`feed`.
        """
        out: list[bytes | str] = []  # what _junk reports, handed on at once
        buf = self._buf + chunk
        pos = 0
        if self._skipping:  # the rest of an overlong element, already reported
            lt, gt = buf.find(b"<"), buf.find(b">")
            if lt < 0 and gt < 0:
                self._buf = bytearray()
                return
            self._skipping = False
            pos = lt if gt < 0 or 0 <= lt < gt else gt + 1
        while True:
            end = buf.find(b">", pos)
            if end < 0:
                break
            start = buf.rfind(b"<", pos, end)
            if start < 0:
                yield _garbage(buf[pos:end + 1])
            else:
                _junk(buf[pos:start], out)
                yield from out
                out.clear()
                yield OVERLONG if end - start > MAX_COMMAND else bytes(buf[start + 1:end])
            pos = end + 1
        rest = buf[pos:]  # holds no '>'
        start = rest.rfind(b"<")
        _junk(rest if start < 0 else rest[:start], out)
        self._buf = bytearray() if start < 0 else rest[start:]
        if len(self._buf) > MAX_COMMAND:
            out.append(OVERLONG)
            self._buf = bytearray()
            self._skipping = True
        yield from out


def _garbage(junk: bytes | bytearray) -> str:
    return f"garbage {bytes(junk[:40])!r}"


def _junk(junk: bytes | bytearray, out: list[bytes | str]) -> None:
    """Report bytes found between elements (they hold no ``>``): garbage, or an overlong element.

    ``junk`` ends where a new ``<`` begins, so each ``<`` in it started an
    element that another ``<`` cut short; one that ran for MAX_COMMAND bytes
    or more was overlong, which the report must say whatever the chunking.
    """
    if not junk.strip():
        return
    overlong = 0
    if len(junk) > MAX_COMMAND:
        overlong = sum(len(run) >= MAX_COMMAND for run in junk.split(b"<")[1:])
    out.extend([OVERLONG] * overlong if overlong else [_garbage(junk)])
