"""A user-space virtual CAN bus that speaks the socketcand protocol (rawmode).

Where the kernel has no SocketCAN (``socket(AF_CAN)`` fails with errno 97, no
``vcan``), :class:`CanHub` stands in for a ``socketcand`` daemon serving a
``vcan`` bus: python-can's built-in ``socketcand`` interface connects to it
unchanged, the host firmware's CAN driver connects as another client, and every
frame one client sends reaches every *other* client on the same channel, in
order, as on a bus. Each channel name is its own bus; a channel exists while
somebody has it open.

Wire protocol (what the C driver must produce and parse)
--------------------------------------------------------
ASCII over one TCP connection. Every element is ``<`` ... ``>``: one space after
``<``, tokens separated by single spaces, one space before ``>``. There are no
newlines and no length prefixes: elements may arrive several in one ``recv``
or split across two, so the reader must scan for ``<`` and ``>``.

Handshake (hub -> client is marked ``S:``, client -> hub ``C:``)::

    S: < hi >                         on connect
    C: < open vcan0 >                 channel name: 1..64 printable characters
    S: < ok >
    C: < rawmode >
    S: < ok >                         from now on the client receives frames

A client may send ``< open vcan0 >< rawmode >`` in one write; it then gets
``< ok >< ok >``.

Sending a frame (client -> hub)::

    C: < send 123 2 1A FF >           standard id 0x123, DLC 2, data 1A FF
    C: < send 1ABCDEF0 3 01 02 03 >   extended id 0x1ABCDEF0 (29-bit)
    C: < send 7FF 0 >                 no data

- ``ID``: hexadecimal. Exactly 8 hex digits means an extended (29-bit) id,
  any other length a standard (11-bit) id -- socketcand's rule. Write standard
  ids as ``%03X`` and extended ids as ``%08X``.
- ``DLC``: decimal ``0`` .. ``8`` (socketcand reads it with ``%hhu``;
  python-can writes ``%X``, which is the same for 0..8).
- data: exactly DLC tokens of one or two hex digits each (``%02X`` is best;
  python-can writes ``%x``, e.g. ``1 f1``). Either case is accepted.

Receiving a frame (hub -> client), in rawmode only::

    S: < frame 123 1712345678.123456 1AFF >
    S: < frame 1ABCDEF0 1712345678.123789 010203 >
    S: < frame 7FF 1712345678.124000  >          (DLC 0: two spaces before >)

- ``ID``: ``%03X`` for a standard id, ``%08X`` for an extended id (python-can
  decides ``is_extended_id`` by "length is not 3").
- timestamp: ``SECONDS.USECONDS`` -- the hub's wall clock (Unix time) when the
  hub read the ``send``, microseconds always 6 digits.
- data: the bytes as contiguous upper-case hex pairs, no spaces (this is what
  socketcand's ``state_raw.c`` sends; its protocol.md example with spaces is
  not what the daemon does). DLC = number of hex digits / 2.

Other commands:

- ``< echo >`` is answered with ``< echo >`` (any state). python-can does not
  use it; a C driver may use it as a liveness check.
- ``< bcmmode >`` leaves rawmode (answered ``< ok >``; the client stops
  receiving frames but may still ``send``, as in socketcand's BCM mode).
- CAN FD, because it is trivial: ``< fdsend ID FLAGS LEN DATA... >`` (FLAGS hex,
  LEN decimal, one of 0..8, 12, 16, 20, 24, 32, 48, 64) is relayed as
  ``< fdframe ID FLAGS(%02X) SECONDS.USECONDS HEXDATA >``, as socketcand does.
  python-can 4.6 ignores ``fdframe`` lines (it logs a warning): it has no FD
  support over socketcand.

Behaviour, and where it differs from a real socketcand
------------------------------------------------------
- Own frames are not echoed. Real socketcand opens one ``CAN_RAW`` socket per
  client; SocketCAN's defaults (``CAN_RAW_LOOPBACK`` on,
  ``CAN_RAW_RECV_OWN_MSGS`` off) deliver a frame to every other socket on the
  interface but not back to the socket that sent it. The hub does the same.
- All receivers see all frames of a channel in one global order (the order in
  which the hub read them), as nodes on a real bus do.
- Malformed commands are dropped and counted (:attr:`HubStats.errors`,
  :attr:`HubStats.last_error`); nothing is sent back. socketcand answers an
  unknown command with ``< error unknown command >``, but python-can's parser
  takes every ``< error X ... >`` for an error frame, fails on
  ``int("unknown", 16)`` and raises ``CanError`` from ``recv()``, so a reply
  would break the client it was meant to inform. Syntax errors in ``send`` are
  silently dropped by socketcand too.
- Frames sent to a client in its first ``rawmode_grace`` seconds in rawmode
  are held (in order) and delivered when the grace ends, or as soon as that
  client sends anything. python-can's handshake reads the ``< ok >`` with a
  single ``recv(256)`` and requires it to be exactly ``< ok >``: a frame that
  arrives in the same read breaks its constructor. Real socketcand has that
  race; the hub closes it. It costs at most ``rawmode_grace`` once, at start.
- Bounded: at most ``max_clients`` connections (more are closed at once and
  counted in :attr:`HubStats.rejected`); an incomplete command longer than
  :data:`MAX_COMMAND` bytes is discarded and counted; a client that does not
  read loses frames once ``out_limit`` bytes are queued for it (counted in
  :attr:`HubStats.frames_dropped`, like a socket receive-queue overflow) and
  never slows the bus down for the others.
- Every accepted socket has ``TCP_NODELAY``. Clients should set it too
  (python-can: ``can.Bus(interface="socketcand", ..., tcp_tune=True)``; C:
  ``setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, ...)``).

Implementation
--------------
One thread runs a :mod:`selectors` loop over non-blocking sockets. It was
chosen over asyncio because the hub must not own or share an event loop with
its caller (the harness and python-can are blocking code), and because a frame
is forwarded in the same loop iteration that read it, with no task or
callback hop: read, parse, append to each receiver's buffer, ``send()`` at
once. One thread (rather than a thread per client) also gives the single
global frame order without locks. Stopping is a self-pipe wake-up and a
bounded join.
"""
from __future__ import annotations

import argparse
import logging
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from designer.errors import UserError

log = logging.getLogger(__name__)

MAX_COMMAND = 1024
"""Longest command the hub buffers while waiting for its ``>`` (bytes).

The longest valid command, ``fdsend`` with 64 data bytes, is about 230 bytes.
"""
MAX_CHANNEL_NAME = 64
"""Longest channel name accepted by ``< open NAME >``."""
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
"""The data lengths a CAN FD frame can have."""
CLASSIC_LENGTHS = frozenset(range(9))
"""The data lengths a classic CAN frame can have."""

_RECV_SIZE = 65536
_HEX = frozenset("0123456789abcdefABCDEF")
_SFF_MASK = 0x7FF
_EFF_MASK = 0x1FFFFFFF
_LOGGED_ERRORS_PER_CLIENT = 5

_NOBUS, _BCM, _RAW = "nobus", "bcm", "raw"


@dataclass(frozen=True)
class HubStats:
    """A snapshot of the hub's counters.

    Attributes
    ----------
    clients : int
        Connections open now.
    clients_total : int
        Connections accepted since start.
    listeners : dict[str, int]
        Clients in rawmode now, per channel.
    frames_received : int
        Valid ``send``/``fdsend`` commands read from clients.
    frames_relayed : int
        Frames queued to receivers (one frame sent to three others counts 3).
    frames_dropped : int
        Frames not queued because the receiver's buffer was full.
    errors : int
        Malformed commands and garbage dropped.
    rejected : int
        Connections refused because ``max_clients`` were open.
    last_error : str or None
        What the latest malformed input was, for diagnosis.
    """

    clients: int = 0
    clients_total: int = 0
    listeners: dict[str, int] = field(default_factory=dict)
    frames_received: int = 0
    frames_relayed: int = 0
    frames_dropped: int = 0
    errors: int = 0
    rejected: int = 0
    last_error: str | None = None


@dataclass(frozen=True)
class ClientInfo:
    """What the hub knows about one connection.

    Attributes
    ----------
    name : str
        ``client N (HOST:PORT)``, N counting from 1 in order of connection.
    peer : tuple[str, int]
        The client's address and port.
    mode : str
        ``"nobus"`` (before open), ``"bcm"`` (open, not receiving) or ``"raw"``.
    channel : str or None
        The channel opened, if any.
    queued : int
        Bytes waiting to be sent to the client.
    errors : int
        Malformed commands from this client.
    """

    name: str
    peer: tuple[str, int]
    mode: str
    channel: str | None
    queued: int
    errors: int


class _Client:
    """One connection: its socket, protocol state and byte buffers."""

    __slots__ = ("sock", "peer", "name", "state", "channel", "inbuf", "out",
                 "hold_until", "want_write", "errors", "skipping")

    def __init__(self, sock: socket.socket, peer: tuple, number: int) -> None:
        self.sock = sock
        self.peer = peer
        self.name = f"client {number} ({peer[0]}:{peer[1]})"
        self.state = _NOBUS
        self.channel: str | None = None
        self.inbuf = bytearray()
        self.out = bytearray()
        self.hold_until: float | None = None
        self.want_write = False
        self.errors = 0
        self.skipping = False  # inside an overlong command: drop up to its '>'


class _Malformed(ValueError):
    """A command the hub cannot accept; the message says why."""


def _parse_id(token: str) -> tuple[int, bool]:
    if not 1 <= len(token) <= 8 or not set(token) <= _HEX:
        raise _Malformed(f"bad CAN id {token!r}")
    can_id = int(token, 16)
    extended = len(token) == 8
    if extended and can_id > _EFF_MASK:
        raise _Malformed(f"extended id {token} > 1FFFFFFF")
    if not extended and can_id > _SFF_MASK:
        raise _Malformed(f"standard id {token} > 7FF (write extended ids with 8 digits)")
    return can_id, extended


def _parse_data(tokens: Sequence[str], length_token: str, allowed: frozenset[int]) -> bytes:
    if not length_token.isdigit() or len(length_token) > 2:
        raise _Malformed(f"bad length {length_token!r}")
    length = int(length_token)
    if length not in allowed:
        raise _Malformed(f"length {length} not allowed")
    if len(tokens) != length:
        raise _Malformed(f"length {length} but {len(tokens)} data bytes")
    for t in tokens:
        if not 1 <= len(t) <= 2 or not set(t) <= _HEX:
            raise _Malformed(f"bad data byte {t!r}")
    return bytes(int(t, 16) for t in tokens)


def _id_text(can_id: int, extended: bool) -> str:
    return f"{can_id:08X}" if extended else f"{can_id:03X}"


def _timestamp_text(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{(ns // 1000) % 1_000_000:06d}"


class CanHub:
    """A virtual CAN bus served over TCP with the socketcand protocol (rawmode).

    Parameters
    ----------
    host : str
        Address to listen on (default ``127.0.0.1``).
    port : int
        TCP port; ``0`` picks a free one (read it from :attr:`port`).
    max_clients : int
        Most connections open at once; more are closed on accept.
    out_limit : int
        Most bytes queued for one client before frames to it are dropped.
    rawmode_grace : float
        Seconds frames are held for a client that just entered rawmode (see
        the module notes); ``0`` disables the hold.

    Examples
    --------
    >>> with CanHub() as hub:                       # doctest: +SKIP
    ...     bus = can.Bus(interface="socketcand", host=hub.host,
    ...                   port=hub.port, channel="vcan0")
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, max_clients: int = 64,
                 out_limit: int = 1 << 20, rawmode_grace: float = 0.1) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range 0..65535")
        if max_clients < 1 or out_limit < 64 or rawmode_grace < 0:
            raise ValueError("max_clients >= 1, out_limit >= 64 and rawmode_grace >= 0 required")
        self._host = host
        self._req_port = port
        self._max_clients = max_clients
        self._out_limit = out_limit
        self._grace = rawmode_grace
        self._listener: socket.socket | None = None
        self._address: tuple[str, int] | None = None
        self._sel: selectors.BaseSelector | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._stopping = False
        self._stopped = False
        self._cond = threading.Condition()
        self._clients: dict[int, _Client] = {}          # by fileno
        self._channels: dict[str, list[_Client]] = {}   # rawmode receivers
        self._held: list[_Client] = []
        # counters: written by the loop thread only
        self._n_total = 0
        self._n_received = 0
        self._n_relayed = 0
        self._n_dropped = 0
        self._n_errors = 0
        self._n_rejected = 0
        self._last_error: str | None = None

    # ---- public ------------------------------------------------------------

    @property
    def host(self) -> str:
        """The address the hub listens on (after :meth:`start`)."""
        return self._address[0] if self._address else self._host

    @property
    def port(self) -> int:
        """The bound TCP port (after :meth:`start`; the ephemeral one if 0 was asked)."""
        if self._address is None:
            raise RuntimeError("CanHub not started")
        return self._address[1]

    @property
    def running(self) -> bool:
        """Whether the serving thread is up."""
        return self._running.is_set()

    def start(self, timeout: float = 5.0) -> None:
        """Bind, listen and start serving; return once the hub accepts clients.

        Parameters
        ----------
        timeout : float
            Longest wait, in seconds, for the serving thread to come up.

        Raises
        ------
        OSError
            The address cannot be bound (for example the port is in use).
        TimeoutError
            The serving thread did not start within ``timeout``.
        RuntimeError
            The hub was started before (a hub serves once).
        """
        if self._thread is not None or self._stopped:
            raise RuntimeError("a CanHub can be started once")
        listener = socket.create_server((self._host, self._req_port), backlog=64)
        try:
            listener.setblocking(False)
            self._address = listener.getsockname()[:2]
            self._wake_r, self._wake_w = socket.socketpair()
            self._wake_r.setblocking(False)
            self._wake_w.setblocking(False)
            self._sel = selectors.DefaultSelector()
            self._sel.register(listener, selectors.EVENT_READ, None)
            self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        except BaseException:
            listener.close()
            self._close_infrastructure()
            raise
        self._listener = listener
        self._thread = threading.Thread(target=self._serve, name=f"can-hub:{self._address[1]}",
                                        daemon=True)
        self._thread.start()
        if not self._running.wait(timeout):
            self.stop(timeout)
            raise TimeoutError(f"can-hub did not start within {timeout} s")
        log.info("can-hub listening on %s:%d", *self._address)

    def stop(self, timeout: float = 5.0) -> None:
        """Close every client and the listener, and join the serving thread.

        Idempotent. Frames still queued are given one non-blocking ``send``.

        Parameters
        ----------
        timeout : float
            Longest wait, in seconds, for the serving thread to finish.

        Raises
        ------
        TimeoutError
            The serving thread did not finish within ``timeout``.
        """
        self._stopping = True
        self._stopped = True
        thread = self._thread
        if thread is None:
            self._close_infrastructure()
            return
        self._wake()
        thread.join(timeout)
        if thread.is_alive():
            raise TimeoutError(f"can-hub did not stop within {timeout} s")

    def stats(self) -> HubStats:
        """Return a snapshot of the counters.

        Returns
        -------
        HubStats
            The counters now. Each field is exact; fields read while frames
            flow may be from slightly different instants.
        """
        listeners = {ch: len(rx) for ch, rx in list(self._channels.items()) if rx}
        return HubStats(clients=len(self._clients), clients_total=self._n_total,
                        listeners=listeners, frames_received=self._n_received,
                        frames_relayed=self._n_relayed, frames_dropped=self._n_dropped,
                        errors=self._n_errors, rejected=self._n_rejected,
                        last_error=self._last_error)

    def clients(self) -> list[ClientInfo]:
        """Return what the hub knows about each open connection, oldest first.

        Returns
        -------
        list of ClientInfo
            One entry per open connection.
        """
        return [ClientInfo(c.name, tuple(c.peer[:2]), c.state, c.channel, len(c.out), c.errors)
                for c in list(self._clients.values())]

    def wait_for_listeners(self, channel: str, count: int = 1, timeout: float = 5.0) -> bool:
        """Wait until at least ``count`` clients are in rawmode on ``channel``.

        Parameters
        ----------
        channel : str
            The channel (bus) name.
        count : int
            How many rawmode clients to wait for.
        timeout : float
            Longest wait in seconds.

        Returns
        -------
        bool
            True if the count was reached, False on timeout.
        """
        return self.wait_until(lambda s: s.listeners.get(channel, 0) >= count, timeout)

    def wait_until(self, predicate: Callable[[HubStats], object], timeout: float = 5.0) -> bool:
        """Wait until ``predicate(self.stats())`` is true, re-checked on every client event.

        Parameters
        ----------
        predicate : callable
            Takes a :class:`HubStats`, returns a truth value.
        timeout : float
            Longest wait in seconds.

        Returns
        -------
        bool
            True if the predicate held, False on timeout.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if predicate(self.stats()):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                # Frame counters change without a notify; re-check at least every 20 ms.
                self._cond.wait(min(left, 0.02))

    def __enter__(self) -> CanHub:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- the serving thread ------------------------------------------------

    def _wake(self) -> None:
        try:
            if self._wake_w is not None:
                self._wake_w.send(b"x")
        except OSError:
            pass  # full (already woken) or closed (already stopped)

    def _notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def _serve(self) -> None:
        assert self._sel is not None and self._listener is not None
        self._running.set()
        try:
            while not self._stopping:
                timeout = None
                if self._held:
                    timeout = max(0.0, min(c.hold_until for c in self._held) - time.monotonic())
                for key, mask in self._sel.select(timeout):
                    client = key.data
                    if client is None:
                        if key.fileobj is self._listener:
                            self._accept()
                        else:
                            self._drain_wake()
                        continue
                    if client.sock.fileno() < 0:
                        continue  # closed earlier in this batch
                    if mask & selectors.EVENT_READ:
                        self._on_readable(client)
                    if mask & selectors.EVENT_WRITE and client.sock.fileno() >= 0:
                        self._flush(client)
                if self._held:
                    self._release_due_holds()
        except Exception:  # pragma: no cover - a bug; keep it visible, shut down cleanly
            log.exception("can-hub serving loop failed")
        finally:
            for client in list(self._clients.values()):
                self._flush(client, final=True)
                self._close(client, "hub stopping")
            self._close_infrastructure()
            self._running.clear()
            self._notify()

    def _close_infrastructure(self) -> None:
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        if self._sel is not None:
            self._sel.close()
        self._listener = self._wake_r = self._wake_w = None
        self._sel = None

    def _drain_wake(self) -> None:
        try:
            while self._wake_r is not None and self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

    def _accept(self) -> None:
        assert self._listener is not None and self._sel is not None
        for _ in range(64):  # bounded per wake-up; the rest on the next one
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. EMFILE: keep serving the others
                log.warning("can-hub: accept failed: %s", exc)
                return
            if len(self._clients) >= self._max_clients:
                self._n_rejected += 1
                log.warning("can-hub: refusing %s:%s, %d clients open", peer[0], peer[1],
                            len(self._clients))
                sock.close()
                continue
            try:
                sock.setblocking(False)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                sock.close()
                continue
            self._n_total += 1
            client = _Client(sock, peer, self._n_total)
            self._clients[sock.fileno()] = client
            self._sel.register(sock, selectors.EVENT_READ, client)
            log.debug("can-hub: %s connected", client.name)
            self._queue(client, b"< hi >")
            self._flush(client)
            self._notify()

    def _on_readable(self, client: _Client) -> None:
        try:
            chunk = client.sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._close(client, f"receive failed: {exc}")
            return
        if not chunk:
            self._close(client, "disconnected")
            return
        if client.hold_until is not None:
            self._release_hold(client)  # it sent something: its handshake is over
        client.inbuf += chunk
        touched: dict[int, _Client] = {id(client): client}
        self._parse_commands(client, touched)
        for receiver in touched.values():
            if receiver.sock.fileno() >= 0:
                self._flush(receiver)

    def _parse_commands(self, client: _Client, touched: dict[int, _Client]) -> None:
        buf = client.inbuf
        pos = 0
        if client.skipping:  # the tail of a command already discarded and counted
            gt, lt = buf.find(b">"), buf.find(b"<")
            if gt < 0 and lt < 0:
                client.inbuf = bytearray()
                return
            client.skipping = False
            pos = lt if gt < 0 or 0 <= lt < gt else gt + 1
        while True:
            end = buf.find(b">", pos)
            if end < 0:
                break
            start = buf.rfind(b"<", pos, end)
            if start < 0:
                self._error(client, f"garbage {bytes(buf[pos:end + 1])[:40]!r}")
            else:
                if buf[pos:start].strip():
                    self._error(client, f"garbage {bytes(buf[pos:start])[:40]!r}")
                self._command(client, bytes(buf[start + 1:end]), touched)
                if client.sock.fileno() < 0:
                    return
            pos = end + 1
        rest = buf[pos:]
        start = rest.find(b"<")
        if start < 0:
            if rest.strip():
                self._error(client, f"garbage {bytes(rest)[:40]!r}")
            rest = bytearray()
        else:
            if rest[:start].strip():
                self._error(client, f"garbage {bytes(rest[:start])[:40]!r}")
            rest = rest[start:]
            if len(rest) > MAX_COMMAND:
                self._error(client, f"command longer than {MAX_COMMAND} bytes without '>'")
                rest = bytearray()
                client.skipping = True
        client.inbuf = rest

    def _command(self, client: _Client, body: bytes, touched: dict[int, _Client]) -> None:
        try:
            tokens = body.decode("ascii").split()
        except UnicodeDecodeError:
            self._error(client, f"non-ASCII command {body[:40]!r}")
            return
        if not tokens:
            self._error(client, "empty command '< >'")
            return
        verb = tokens[0]
        try:
            if verb == "send" and client.state != _NOBUS:
                if len(tokens) < 3:
                    raise _Malformed("send needs an id and a length")
                can_id, ext = _parse_id(tokens[1])
                data = _parse_data(tokens[3:], tokens[2], CLASSIC_LENGTHS)
                self._relay(client, f"< frame {_id_text(can_id, ext)} {{ts}} {data.hex().upper()} >",
                            touched)
            elif verb == "fdsend" and client.state != _NOBUS:
                if len(tokens) < 4:
                    raise _Malformed("fdsend needs an id, flags and a length")
                can_id, ext = _parse_id(tokens[1])
                if not 1 <= len(tokens[2]) <= 2 or not set(tokens[2]) <= _HEX:
                    raise _Malformed(f"bad FD flags {tokens[2]!r}")
                flags = int(tokens[2], 16)
                data = _parse_data(tokens[4:], tokens[3], FD_LENGTHS)
                self._relay(client, f"< fdframe {_id_text(can_id, ext)} {flags:02X} {{ts}} "
                            f"{data.hex().upper()} >", touched)
            elif verb == "echo" and len(tokens) == 1:
                self._queue(client, b"< echo >")
            elif verb == "open" and client.state == _NOBUS:
                if len(tokens) != 2 or len(tokens[1]) > MAX_CHANNEL_NAME:
                    raise _Malformed(f"open needs one channel name of at most {MAX_CHANNEL_NAME} "
                                     "characters")
                client.channel = tokens[1]
                client.state = _BCM
                self._queue(client, b"< ok >")
                log.debug("can-hub: %s opened %s", client.name, client.channel)
            elif verb == "rawmode" and len(tokens) == 1 and client.state != _NOBUS:
                if client.state != _RAW:
                    client.state = _RAW
                    self._channels.setdefault(client.channel, []).append(client)
                self._queue(client, b"< ok >")
                self._flush(client)  # the ok goes out now; frames after it may be held
                if self._grace > 0 and client.sock.fileno() >= 0:
                    client.hold_until = time.monotonic() + self._grace
                    self._held.append(client)
                self._notify()
            elif verb == "bcmmode" and len(tokens) == 1 and client.state != _NOBUS:
                self._leave_channel(client)
                client.state = _BCM
                self._queue(client, b"< ok >")
                self._notify()
            elif client.state == _NOBUS and verb in ("send", "fdsend", "rawmode", "bcmmode"):
                raise _Malformed(f"{verb} before open")
            else:
                raise _Malformed("unknown command")
        except _Malformed as exc:
            self._error(client, f"{exc}: '<{body.decode('ascii', 'replace')[:80]}>'")

    def _relay(self, sender: _Client, template: str, touched: dict[int, _Client]) -> None:
        self._n_received += 1
        receivers = self._channels.get(sender.channel)
        if not receivers:
            return
        line = template.replace("{ts}", _timestamp_text(time.time_ns()), 1).encode("ascii")
        for receiver in receivers:
            if receiver is sender:
                continue  # no echo of own frames (CAN_RAW_RECV_OWN_MSGS off)
            if self._queue(receiver, line):
                self._n_relayed += 1
                touched[id(receiver)] = receiver
            else:
                self._n_dropped += 1

    def _queue(self, client: _Client, data: bytes) -> bool:
        if len(client.out) + len(data) > self._out_limit:
            return False
        client.out += data
        return True

    def _flush(self, client: _Client, final: bool = False) -> None:
        if not client.out or (client.hold_until is not None and not final):
            self._want_write(client, False)
            return
        try:
            sent = client.sock.send(client.out)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            if not final:
                self._close(client, f"send failed: {exc}")
            return
        del client.out[:sent]
        if not final:
            self._want_write(client, bool(client.out))

    def _want_write(self, client: _Client, want: bool) -> None:
        if want == client.want_write or self._sel is None or client.sock.fileno() < 0:
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
        self._sel.modify(client.sock, events, client)
        client.want_write = want

    def _release_hold(self, client: _Client) -> None:
        client.hold_until = None
        if client in self._held:
            self._held.remove(client)

    def _release_due_holds(self) -> None:
        now = time.monotonic()
        for client in [c for c in self._held if c.hold_until is not None and c.hold_until <= now]:
            self._release_hold(client)
            if client.sock.fileno() >= 0:
                self._flush(client)

    def _leave_channel(self, client: _Client) -> None:
        receivers = self._channels.get(client.channel)
        if receivers and client in receivers:
            receivers.remove(client)
            if not receivers:
                del self._channels[client.channel]

    def _close(self, client: _Client, why: str) -> None:
        if client.sock.fileno() < 0:
            return
        log.debug("can-hub: %s closed: %s", client.name, why)
        self._leave_channel(client)
        self._release_hold(client)
        self._clients.pop(client.sock.fileno(), None)
        if self._sel is not None:
            try:
                self._sel.unregister(client.sock)
            except (KeyError, ValueError):
                pass
        try:
            client.sock.close()
        except OSError:
            pass
        self._notify()

    def _error(self, client: _Client, what: str) -> None:
        self._n_errors += 1
        client.errors += 1
        self._last_error = f"{client.name}: {what}"
        level = logging.WARNING if client.errors <= _LOGGED_ERRORS_PER_CLIENT else logging.DEBUG
        log.log(level, "can-hub: dropped from %s: %s", client.name, what)


# ---- command line ------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``can-hub`` options (``--host``, ``--port``) to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The parser (or subparser) to extend.
    """
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=_port, default=29536,
                        help="TCP port (default 29536, socketcand's; 0 picks a free port)")


def _port(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} out of range 0..65535")
    return value


def _format_address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def run(args: argparse.Namespace) -> int:
    """Serve a hub on ``args.host``/``args.port`` until SIGINT or SIGTERM.

    Prints ``can-hub listening on HOST:PORT`` (flushed) once listening, and a
    one-line summary on standard error when stopped.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options from :func:`add_arguments`.

    Returns
    -------
    int
        0 after a signal, 1 if the serving thread died on its own.

    Raises
    ------
    designer.errors.UserError
        The address cannot be listened on (port in use, unknown host, ...).
    """
    hub = CanHub(args.host, args.port)
    try:
        hub.start()
    except OSError as exc:
        # socket.create_server appends "(while attempting to bind on address ...)"
        reason = (exc.strerror or str(exc)).split(" (while attempting")[0]
        raise UserError(f"cannot listen on {_format_address(args.host, args.port)}: {reason}") \
            from None
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: the caller handles signals
            pass
    try:
        print(f"can-hub listening on {_format_address(hub.host, hub.port)}", flush=True)
        while not stop.wait(0.5) and hub.running:
            pass
    finally:
        hub.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    s = hub.stats()
    if not stop.is_set():  # the serving loop died (a bug; it was logged)
        print(f"can-hub: serving stopped unexpectedly; last error: {s.last_error}",
              file=sys.stderr, flush=True)
        return 1
    print(f"can-hub stopped: {s.clients_total} clients, {s.frames_received} frames received, "
          f"{s.frames_relayed} relayed, {s.frames_dropped} dropped, {s.errors} errors",
          file=sys.stderr, flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``pipebot can-hub [--host 127.0.0.1] [--port N]``: serve a virtual CAN bus.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after SIGINT/SIGTERM; 2 if the address cannot be listened on (one
        line on standard error).
    """
    parser = argparse.ArgumentParser(
        prog="can-hub", description="A virtual CAN bus speaking the socketcand protocol "
        "(rawmode): python-can's 'socketcand' interface and the host firmware connect to it.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UserError as exc:
        print(f"can-hub: {exc}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
