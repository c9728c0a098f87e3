"""One connection to the hub: its socket, its place in the handshake, its buffers.

The handshake is a three-state machine (socketcand's own states)::

    nobus --open CH--> bcm --rawmode--> raw
                        ^                |
                        +----bcmmode-----+

``send``/``fdsend`` are valid in ``bcm`` and ``raw``; only a ``raw`` client
receives frames. ``echo`` is valid everywhere.
"""
from __future__ import annotations

import socket

from pipebot.hil.links.can_hub.element_reader import ElementReader
from pipebot.hil.links.can_hub.protocol import (NEEDS_OPEN, Bcmmode, Command, Malformed, Open, Rawmode,
                                                command_tokens, parse_command)

NOBUS, BCM, RAW = "nobus", "bcm", "raw"
"""The client's states: no channel open, open but not receiving, receiving frames."""


class Client:
    """One connection: its socket, protocol state and byte buffers.

    Parameters
    ----------
    sock : socket.socket
        The accepted socket, non-blocking.
    peer : tuple
        The client's address as ``accept`` gave it.
    number : int
        Its number, counting from 1 in order of connection (for its name).
    out_limit : int
        Most bytes kept queued for it; more are refused by :meth:`queue`.
    now : float
        When it connected (monotonic seconds): its handshake deadline counts from it.
    """

    __slots__ = ("sock", "peer", "name", "state", "channel", "reader", "out", "out_limit",
                 "hold_until", "want_write", "errors", "dropped", "connected_at", "last_active",
                 "_window", "_window_errors")

    def __init__(self, sock: socket.socket, peer: tuple, number: int, out_limit: int,
                 now: float = 0.0) -> None:
        self.sock = sock
        self.peer = peer
        self.name = f"client {number} ({peer[0]}:{peer[1]})"
        self.state = NOBUS
        self.channel: str | None = None
        self.reader = ElementReader()
        self.out = bytearray()
        self.out_limit = out_limit
        self.hold_until: float | None = None  # frames to it are held until then (monotonic s)
        self.want_write = False               # registered for EVENT_WRITE
        self.errors = 0
        self.dropped = 0                      # frames not queued to it: its queue was full
        self.connected_at = now
        self.last_active = now                # its latest well-formed command (monotonic s)
        self._window = now                    # start of the second its errors are counted in
        self._window_errors = 0

    def count_error(self, now: float) -> int:
        """Count one malformed element at ``now`` (monotonic s).

        Returns
        -------
        int
            The client's errors in the current one-second window, this one included.
        """
        self.errors += 1
        if now - self._window >= 1.0:
            self._window, self._window_errors = now, 0
        self._window_errors += 1
        return self._window_errors

    @property
    def closed(self) -> bool:
        """Whether its socket has been closed."""
        return self.sock.fileno() < 0

    def command(self, body: bytes) -> Command:
        """Parse one element body and advance the handshake by it.

        Parameters
        ----------
        body : bytes
            The bytes between ``<`` and ``>``.

        Returns
        -------
        Command
            The command, for the hub to carry out (reply, relay, join or
            leave the channel). :attr:`state` and :attr:`channel` already
            reflect it.

        Raises
        ------
        Malformed
            The element does not parse, or is not allowed in this state
            (``send`` before ``open``, a second ``open``); the message quotes it.
        """
        tokens = command_tokens(body)
        verb = tokens[0]
        try:
            if self.state == NOBUS and verb in NEEDS_OPEN:
                raise Malformed(f"{verb} before open")
            if self.state != NOBUS and verb == "open":
                raise Malformed("unknown command")
            cmd = parse_command(tokens)
        except Malformed as exc:
            raise Malformed(f"{exc}: '<{body.decode('ascii', 'replace')[:80]}>'") from None
        if isinstance(cmd, Open):
            self.channel = cmd.channel
            self.state = BCM
        elif isinstance(cmd, Rawmode):
            self.state = RAW
        elif isinstance(cmd, Bcmmode):
            self.state = BCM
        return cmd

    def queue(self, data: bytes) -> bool:
        """Append ``data`` to what is waiting to be sent, unless that passes the limit.

        Returns
        -------
        bool
            False (nothing queued) when ``out_limit`` would be exceeded.
        """
        if len(self.out) + len(data) > self.out_limit:
            return False
        self.out += data
        return True

    def write_some(self) -> None:
        """Send what the socket takes now without blocking; the rest stays queued.

        Raises
        ------
        OSError
            The connection is broken.
        """
        try:
            sent = self.sock.send(self.out)
        except (BlockingIOError, InterruptedError):
            sent = 0
        del self.out[:sent]
