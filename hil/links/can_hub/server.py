"""The hub's server: the listening socket, the serving thread, start and stop.

One thread runs a :mod:`selectors` loop over non-blocking sockets. It was
chosen over asyncio because the hub must not own or share an event loop with
its caller (the harness and python-can are blocking code), and because a frame
is forwarded in the same loop iteration that read it, with no task or
callback hop: read, parse, append to each receiver's buffer, ``send()`` at
once. One thread (rather than a thread per client) also gives the single
global frame order without locks. Stopping is a self-pipe wake-up and a
bounded join.

What the serving thread does with each command, and where that differs from
a real socketcand, is in the package notes (hil/links/can_hub/__init__.py).
"""
from __future__ import annotations

import logging
import selectors
import socket
import threading
import time
from collections.abc import Callable

from pipebot.hil.links.can_hub.bus import Bus
from pipebot.hil.links.can_hub.client import Client
from pipebot.hil.links.can_hub.client import NOBUS, RAW
from pipebot.hil.links.can_hub.protocol import (ECHO, HI, OK, Bcmmode, Echo, FdSend, Malformed, Open,
                                        Overlong, Rawmode, Send)
from pipebot.hil.links.can_hub.stats import ClientInfo, HubStats

log = logging.getLogger("pipebot.hil.links.can_hub")

TURN_BYTES = 4096
"""Most bytes read and parsed from one client in one turn of the serving loop.

A client with more waiting gets its next turn after every other ready client
has had one (round robin), so one client's flood of bytes, valid or junk,
delays the others by at most the time it takes to parse this many bytes (about
100 frames) per turn. What it has not been read yet waits in its socket: TCP
slows the sender down, the hub's memory does not grow.
"""
SNDBUF = 1 << 16
"""The kernel send buffer asked for each client's socket (``SO_SNDBUF``; Linux doubles it).

Fixed rather than auto-tuned (up to ``tcp_wmem``'s 4 MiB a socket), so that what a
client that does not read holds, in the kernel and in the hub, is bounded by
about ``2 * SNDBUF + out_limit``; 128 KiB is about 3,000 frames, far more than a
client that reads ever has in flight on loopback.
"""
MAX_ERRORS_PER_S = 64
"""Malformed elements a client may send in one second; one more closes its connection."""
_LOGGED_ERRORS_PER_CLIENT = 5
_WARNINGS_PER_S = 20  # over all clients: clients that reconnect must not flood the log

OVERLONG = "overlong element"
"""Why the hub closed a connection (the keys of :attr:`HubStats.disconnected`): an element
reached :data:`~hil.links.can_hub.protocol.MAX_COMMAND` bytes without its ``>``."""
TOO_MANY_ERRORS = "too many errors"
"""More than :data:`MAX_ERRORS_PER_S` malformed elements in one second."""
HANDSHAKE_TIMEOUT = "handshake timeout"
"""No ``< open CHANNEL >`` within ``handshake_timeout`` seconds of connecting."""
EVICTED = "evicted"
"""Still before ``open`` when a new connection came and ``max_clients`` were open: the
oldest such connection makes room."""
INTERNAL_ERROR = "internal error"
"""Serving this client raised an exception (a bug in the hub, logged with its traceback):
the client is closed, the hub goes on serving the others."""


class CanHub:
    """A virtual CAN bus served over TCP with the socketcand protocol (rawmode).

    Parameters
    ----------
    host : str
        Address to listen on (default ``127.0.0.1``).
    port : int
        TCP port; ``0`` picks a free one (read it from :attr:`port`).
    max_clients : int
        Most connections open at once. A new one beyond it closes the oldest
        connection that has not opened a channel yet (counted as
        :data:`EVICTED`); if every one has, the new one is closed at once
        (counted in :attr:`HubStats.rejected`).
    out_limit : int
        Most bytes queued for one client. A frame that does not fit is not
        queued to that client (the newest is dropped, as a full SocketCAN
        receive queue drops it), counted in :attr:`HubStats.frames_dropped`
        and :attr:`ClientInfo.dropped`; the client stays connected and gets
        the frames that come once its queue has room. The default, 256 KiB,
        is about 6,500 frames, a second and more of the harness's traffic.
    rawmode_grace : float
        Seconds frames are held for a client that just entered rawmode (see
        the package notes); ``0`` disables the hold.
    handshake_timeout : float
        Seconds a connection may stay without ``< open CHANNEL >``; then it
        is closed (counted as :data:`HANDSHAKE_TIMEOUT`).

    Notes
    -----
    Memory is bounded by the limits: per connection at most ``out_limit``
    bytes queued, :data:`~hil.links.can_hub.protocol.MAX_COMMAND` bytes of an
    unfinished element and one turn's :data:`TURN_BYTES`, for at most
    ``max_clients`` connections (16 MiB of queues with the defaults), and
    in the kernel, a send buffer of :data:`SNDBUF` (doubled) per connection.

    Examples
    --------
    >>> with CanHub() as hub:                       # doctest: +SKIP
    ...     bus = can.Bus(interface="socketcand", host=hub.host,
    ...                   port=hub.port, channel="vcan0")
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, max_clients: int = 64,
                 out_limit: int = 1 << 18, rawmode_grace: float = 0.1,
                 handshake_timeout: float = 5.0) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range 0..65535")
        if max_clients < 1 or out_limit < 64 or rawmode_grace < 0 or not handshake_timeout > 0:
            raise ValueError("max_clients >= 1, out_limit >= 64, rawmode_grace >= 0 and "
                             "handshake_timeout > 0 required")
        self._host = host
        self._req_port = port
        self._max_clients = max_clients
        self._out_limit = out_limit
        self._grace = rawmode_grace
        self._handshake_timeout = handshake_timeout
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
        self._clients: dict[int, Client] = {}  # by fileno
        self._bus = Bus()
        # Both by id(client), in insertion order; a client is in each at most once.
        self._held: dict[int, Client] = {}     # in its rawmode grace: hold_until is set
        self._pending: dict[int, Client] = {}  # not opened yet: oldest (first deadline) first
        # counters: written by the loop thread only
        self._n_total = 0
        self._n_errors = 0
        self._n_rejected = 0
        self._disconnected: dict[str, int] = {}
        self._last_error: str | None = None
        self._warn_window = 0.0
        self._warnings = 0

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
        bus = self._bus
        clients = list(self._clients.values())
        return HubStats(clients=len(clients), clients_total=self._n_total,
                        listeners=bus.listeners(), frames_received=bus.frames_received,
                        frames_relayed=bus.frames_relayed, frames_dropped=bus.frames_dropped,
                        errors=self._n_errors, rejected=self._n_rejected,
                        last_error=self._last_error, disconnected=dict(self._disconnected),
                        queued=sum(len(c.out) for c in clients),
                        buffered=sum(c.reader.pending for c in clients))

    def clients(self) -> list[ClientInfo]:
        """Return what the hub knows about each open connection, oldest first.

        Returns
        -------
        list of ClientInfo
            One entry per open connection.
        """
        return [ClientInfo(c.name, tuple(c.peer[:2]), c.state, c.channel, len(c.out), c.errors,
                           c.dropped, c.reader.pending)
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
                for key, mask in self._sel.select(self._next_timeout()):
                    client = key.data
                    if client is None:
                        if key.fileobj is self._listener:
                            self._accept()
                        else:
                            self._drain_wake()
                        continue
                    if client.closed:
                        continue  # closed earlier in this batch
                    try:
                        if mask & selectors.EVENT_READ:
                            self._on_readable(client)
                        if mask & selectors.EVENT_WRITE and not client.closed:
                            self._flush(client)
                    except Exception:  # a bug: it costs this client, never the bus
                        log.exception("can-hub: internal error serving %s", client.name)
                        self._disconnect(client, INTERNAL_ERROR)
                self._run_timers()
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
            if len(self._clients) >= self._max_clients and self._pending:
                self._disconnect(next(iter(self._pending.values())), EVICTED)
            if len(self._clients) >= self._max_clients:
                self._n_rejected += 1
                log.log(self._level(logging.WARNING), "can-hub: refusing %s:%s, %d clients open",
                        peer[0], peer[1], len(self._clients))
                sock.close()
                continue
            try:
                sock.setblocking(False)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SNDBUF)
            except OSError:
                sock.close()
                continue
            self._n_total += 1
            client = Client(sock, peer, self._n_total, self._out_limit, time.monotonic())
            self._clients[sock.fileno()] = client
            self._pending[id(client)] = client
            self._sel.register(sock, selectors.EVENT_READ, client)
            log.debug("can-hub: %s connected", client.name)
            client.queue(HI)
            self._flush(client)
            self._notify()

    def _on_readable(self, client: Client) -> None:
        try:
            chunk = client.sock.recv(TURN_BYTES)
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
        touched: dict[int, Client] = {id(client): client}
        for item in client.reader.items(chunk):  # stops early once the client is closed
            if isinstance(item, Overlong):  # not a command, whatever follows: cut it off
                self._error(client, item)
                self._disconnect(client, OVERLONG)
            elif isinstance(item, str):
                self._error(client, item)
            else:
                self._command(client, item, touched)
            if client.closed:
                break  # the rest of its input goes with it; what it sent still goes out
        for receiver in touched.values():
            if not receiver.closed:
                self._flush(receiver)

    def _command(self, client: Client, body: bytes, touched: dict[int, Client]) -> None:
        if client.hold_until is not None:
            self._release_hold(client)  # it sent something: its handshake is over
        was = client.state
        try:
            cmd = client.command(body)
        except Malformed as exc:
            self._error(client, str(exc))
            return
        if was == NOBUS and client.state != NOBUS:
            self._pending.pop(id(client), None)
        if isinstance(cmd, (Send, FdSend)):
            for receiver in self._bus.deliver(client, cmd):
                touched[id(receiver)] = receiver
        elif isinstance(cmd, Echo):
            client.queue(ECHO)
        elif isinstance(cmd, Open):
            client.queue(OK)
            log.debug("can-hub: %s opened %s", client.name, client.channel)
        elif isinstance(cmd, Rawmode):
            client.queue(OK)
            if was == RAW:  # already receiving: answered, nothing else changes
                return
            self._bus.join(client)
            self._flush(client)  # the ok goes out now; frames after it may be held
            if self._grace > 0 and not client.closed:
                client.hold_until = time.monotonic() + self._grace
                self._held[id(client)] = client
            self._notify()
        elif isinstance(cmd, Bcmmode):
            self._bus.leave(client)
            client.queue(OK)
            self._notify()

    def _flush(self, client: Client, final: bool = False) -> None:
        if not client.out or (client.hold_until is not None and not final):
            self._want_write(client, False)
            return
        try:
            client.write_some()
        except OSError as exc:
            if not final:
                self._close(client, f"send failed: {exc}")
            return
        if not final:
            self._want_write(client, bool(client.out))

    def _want_write(self, client: Client, want: bool) -> None:
        if want == client.want_write or self._sel is None or client.closed:
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
        self._sel.modify(client.sock, events, client)
        client.want_write = want

    def _release_hold(self, client: Client) -> None:
        client.hold_until = None
        self._held.pop(id(client), None)

    def _next_timeout(self) -> float | None:
        """Seconds until the next hold ends or handshake deadline passes; None if there is none."""
        deadlines = [c.hold_until for c in self._held.values() if c.hold_until is not None]
        for client in self._pending.values():  # the oldest has the first deadline
            deadlines.append(client.connected_at + self._handshake_timeout)
            break
        return max(0.0, min(deadlines) - time.monotonic()) if deadlines else None

    def _run_timers(self) -> None:
        now = time.monotonic()
        for client in [c for c in self._held.values()
                       if c.hold_until is None or c.hold_until <= now]:
            self._release_hold(client)
            if not client.closed:
                self._flush(client)
        while self._pending:
            client = next(iter(self._pending.values()))
            if client.connected_at + self._handshake_timeout > now:
                break
            self._disconnect(client, HANDSHAKE_TIMEOUT)

    def _close(self, client: Client, why: str) -> None:
        if client.closed:
            return
        log.debug("can-hub: %s closed: %s", client.name, why)
        self._bus.leave(client)
        self._release_hold(client)
        self._pending.pop(id(client), None)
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

    def _disconnect(self, client: Client, reason: str) -> None:
        """Close ``client`` for ``reason`` (one of the module's reasons), counted."""
        if client.closed:
            return
        self._disconnected[reason] = self._disconnected.get(reason, 0) + 1
        self._last_error = f"{client.name}: closed: {reason}"
        log.log(self._level(logging.WARNING), "can-hub: closed %s: %s", client.name, reason)
        self._close(client, reason)

    def _level(self, level: int) -> int:
        """``level``, or DEBUG once :data:`_WARNINGS_PER_S` warnings were logged this second."""
        now = time.monotonic()
        if now - self._warn_window >= 1.0:
            self._warn_window, self._warnings = now, 0
        self._warnings += 1
        return level if self._warnings <= _WARNINGS_PER_S else logging.DEBUG

    def _error(self, client: Client, what: str) -> None:
        self._n_errors += 1
        in_window = client.count_error(time.monotonic())
        self._last_error = f"{client.name}: {what}"
        level = logging.DEBUG
        if client.errors <= _LOGGED_ERRORS_PER_CLIENT:
            level = self._level(logging.WARNING)
        log.log(level, "can-hub: dropped from %s: %s", client.name, what)
        if in_window > MAX_ERRORS_PER_S:
            self._disconnect(client, TOO_MANY_ERRORS)
