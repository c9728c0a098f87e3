"""What the hub's serving thread does: one :mod:`selectors` loop over non-blocking sockets.

It was chosen over asyncio because the hub must not own or share an event loop with its caller (the
harness and python-can are blocking code), and because a frame is forwarded in the same loop
iteration that read it, with no task or callback hop: read, parse, append to each receiver's buffer,
``send()`` at once. One thread (rather than a thread per client) also gives the single global frame
order without locks. What it does with each command, and where that differs from a real socketcand,
is in the package notes (hil/links/can_hub/__init__.py); what a client may cost it, and why it closes
a connection, in hil/links/can_hub/limits.py; who gets in, and who makes room, in
hil/links/can_hub/door.py. Starting and stopping the thread is
:class:`pipebot.hil.links.can_hub.server.CanHub`'s.
"""
from __future__ import annotations

import logging
import selectors
import socket
import threading
import time

from pipebot.hil.links.can_hub.admission import Admission
from pipebot.hil.links.can_hub.bus import Bus
from pipebot.hil.links.can_hub.client import NOBUS, RAW, Client
from pipebot.hil.links.can_hub.door import Door, close_told
from pipebot.hil.links.can_hub.element_reader import Overlong
from pipebot.hil.links.can_hub.limits import (BACKLOG, HANDSHAKE_TIMEOUT, INTERNAL_ERROR, LOGGED_ERRORS_PER_CLIENT,
                                              MAX_ERRORS_PER_S, OVERLONG, TOO_MANY_ERRORS, TURN_BYTES, WARNINGS_PER_S)
from pipebot.hil.links.can_hub.protocol import ECHO, OK, Bcmmode, Echo, FdSend, Malformed, Open, Rawmode, Send
from pipebot.hil.links.can_hub.stats import ClientInfo, HubStats

log = logging.getLogger("pipebot.hil.links.can_hub")


class ServingLoop(Door):
    """The listening socket, the clients, the bus and the counters, served by one thread (:meth:`serve`).

    Parameters
    ----------
    max_clients, out_limit, rawmode_grace, handshake_timeout, max_pending, idle_after
        As :class:`pipebot.hil.links.can_hub.server.CanHub` takes them (checked there).

    Every attribute but :attr:`stopping` is written by the serving thread only; :meth:`stats` and
    :meth:`clients` read them from any thread.
    """

    def __init__(self, max_clients: int, out_limit: int, rawmode_grace: float, handshake_timeout: float,
                 max_pending: int, idle_after: float) -> None:
        self._house = Admission(max_clients, max_pending, idle_after)
        self._out_limit = out_limit
        self._grace = rawmode_grace
        self._handshake_timeout = handshake_timeout
        self.address: tuple[str, int] | None = None
        self._listener: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self.running = threading.Event()
        self.stopping = False
        """Set by the thread that stops the hub; the loop ends at its next turn (:meth:`wake` it)."""
        self.cond = threading.Condition()
        """Notified on every client event (connect, open, rawmode, close): what ``CanHub.wait_until`` waits on."""
        self._clients: dict[int, Client] = {}  # by fileno
        self._bus = Bus()
        # By id(client), in insertion order (the pools before and after `open` are self._house's).
        self._held: dict[int, Client] = {}     # in its rawmode grace: hold_until is set
        self._listen_paused_until: float | None = None  # accept failed for want of descriptors
        self._n_total = 0
        self._n_errors = 0
        self._n_rejected = 0
        self._disconnected: dict[str, int] = {}
        self._last_error: str | None = None
        self._warn_window = 0.0
        self._warnings = 0

    # ---- set up, snapshots, wake-up (any thread) ----------------------------

    def open(self, host: str, port: int) -> None:
        """Bind and listen on ``host``:``port`` and make the selector; :attr:`address` is then the bound one.

        Raises
        ------
        OSError
            The address cannot be bound (for example the port is in use); nothing is left open.
        """
        listener = socket.create_server((host, port), backlog=BACKLOG)
        try:
            listener.setblocking(False)
            self.address = listener.getsockname()[:2]
            self._wake_r, self._wake_w = socket.socketpair()
            self._wake_r.setblocking(False)
            self._wake_w.setblocking(False)
            self._sel = selectors.DefaultSelector()
            self._sel.register(listener, selectors.EVENT_READ, None)
            self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        except BaseException:
            listener.close()
            self.close_infrastructure()
            raise
        self._listener = listener

    def stats(self) -> HubStats:
        """A snapshot of the counters (see :meth:`pipebot.hil.links.can_hub.server.CanHub.stats`)."""
        bus = self._bus
        clients = list(self._clients.values())
        return HubStats(clients=len(clients), clients_total=self._n_total,
                        listeners=bus.listeners(), frames_received=bus.frames_received,
                        frames_relayed=bus.frames_relayed, frames_dropped=bus.frames_dropped,
                        errors=self._n_errors, rejected=self._n_rejected,
                        last_error=self._last_error, disconnected=dict(self._disconnected),
                        queued=sum(len(c.out) for c in clients),
                        buffered=sum(c.reader.pending for c in clients), pending=self._house.pending)

    def clients(self) -> list[ClientInfo]:
        """What the loop knows about each open connection, oldest first."""
        now = time.monotonic()
        return [ClientInfo(c.name, tuple(c.peer[:2]), c.state, c.channel, len(c.out), c.errors,
                           c.dropped, c.reader.pending, now - c.last_active)
                for c in list(self._clients.values())]

    def wake(self) -> None:
        """Make the loop take a turn now (it then sees :attr:`stopping`)."""
        try:
            if self._wake_w is not None:
                self._wake_w.send(b"x")
        except OSError:
            pass  # full (already woken) or closed (already stopped)

    def close_infrastructure(self) -> None:
        """Close the listener, the wake-up pair and the selector (each once)."""
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        if self._sel is not None:
            self._sel.close()
        self._listener = self._wake_r = self._wake_w = None
        self._sel = None

    # ---- the serving thread ------------------------------------------------

    def serve(self) -> None:
        """The serving thread's body: turns of the loop until :attr:`stopping`, then every client closed."""
        assert self._sel is not None and self._listener is not None
        self.running.set()
        try:
            while not self.stopping:
                listening = False
                for key, mask in self._sel.select(self._next_timeout()):
                    client = key.data
                    if client is None:
                        if key.fileobj is self._listener:
                            listening = True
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
                if listening:  # after the clients: a good one's `< open >` is read before more come in
                    self._accept()
                self._run_timers()
        except Exception:  # pragma: no cover - a bug; keep it visible, shut down cleanly
            log.exception("can-hub serving loop failed")
        finally:
            for client in list(self._clients.values()):
                self._flush(client, final=True)
                self._close(client, "hub stopping")
            self.close_infrastructure()
            self.running.clear()
            self._notify()

    def _notify(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def _drain_wake(self) -> None:
        try:
            while self._wake_r is not None and self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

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
        now = time.monotonic()  # one reading for the chunk: a node's activity needs no finer time
        for item in client.reader.items(chunk):  # stops early once the client is closed
            if isinstance(item, Overlong):  # not a command, whatever follows: cut it off
                self._error(client, item)
                self._disconnect(client, OVERLONG)
            elif isinstance(item, str):
                self._error(client, item)
            else:
                self._command(client, item, touched, now)
            if client.closed:
                break  # the rest of its input goes with it; what it sent still goes out
        for receiver in touched.values():
            if not receiver.closed:
                self._flush(receiver)

    def _command(self, client: Client, body: bytes, touched: dict[int, Client], now: float) -> None:
        if client.hold_until is not None:
            self._release_hold(client)  # it sent something: its handshake is over
        was = client.state
        try:
            cmd = client.command(body)
        except Malformed as exc:
            self._error(client, str(exc))
            return
        if was == NOBUS and client.state != NOBUS and not self._admit(client, now):
            return
        self._house.active(client, now)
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
        """Seconds until the next hold ends, handshake deadline passes or pause ends; None if none."""
        deadlines = [c.hold_until for c in self._held.values() if c.hold_until is not None]
        oldest = self._house.oldest_pending()  # the oldest has the first deadline
        if oldest is not None:
            deadlines.append(oldest.connected_at + self._handshake_timeout)
        if self._listen_paused_until is not None:
            deadlines.append(self._listen_paused_until)
        return max(0.0, min(deadlines) - time.monotonic()) if deadlines else None

    def _run_timers(self) -> None:
        now = time.monotonic()
        for client in [c for c in self._held.values()
                       if c.hold_until is None or c.hold_until <= now]:
            self._release_hold(client)
            if not client.closed:
                self._flush(client)
        while (client := self._house.oldest_pending()) is not None:
            if client.connected_at + self._handshake_timeout > now:
                break
            self._disconnect(client, HANDSHAKE_TIMEOUT)
        self._resume_listening(now)

    def _close(self, client: Client, why: str) -> None:
        if client.closed:
            return
        log.debug("can-hub: %s closed: %s", client.name, why)
        self._bus.leave(client)
        self._release_hold(client)
        self._house.remove(client)
        self._clients.pop(client.sock.fileno(), None)
        if self._sel is not None:
            try:
                self._sel.unregister(client.sock)
            except (KeyError, ValueError):
                pass
        close_told(client.sock)
        self._notify()

    def _disconnect(self, client: Client, reason: str) -> None:
        """Close ``client`` for ``reason`` (one of hil/links/can_hub/limits.py's reasons), counted."""
        if client.closed:
            return
        self._disconnected[reason] = self._disconnected.get(reason, 0) + 1
        self._last_error = f"{client.name}: closed: {reason}"
        log.log(self._level(logging.WARNING), "can-hub: closed %s: %s", client.name, reason)
        self._close(client, reason)

    def _level(self, level: int) -> int:
        """``level``, or DEBUG once :data:`WARNINGS_PER_S` warnings were logged this second."""
        now = time.monotonic()
        if now - self._warn_window >= 1.0:
            self._warn_window, self._warnings = now, 0
        self._warnings += 1
        return level if self._warnings <= WARNINGS_PER_S else logging.DEBUG

    def _error(self, client: Client, what: str) -> None:
        self._n_errors += 1
        in_window = client.count_error(time.monotonic())
        self._last_error = f"{client.name}: {what}"
        level = logging.DEBUG
        if client.errors <= LOGGED_ERRORS_PER_CLIENT:
            level = self._level(logging.WARNING)
        log.log(level, "can-hub: dropped from %s: %s", client.name, what)
        if in_window > MAX_ERRORS_PER_S:
            self._disconnect(client, TOO_MANY_ERRORS)
