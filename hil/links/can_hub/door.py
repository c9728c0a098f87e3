"""Who gets into the hub: accepting connections, making room, and evicting or refusing when it is full.

The door half of the serving loop (:class:`pipebot.hil.links.can_hub.serving_loop.ServingLoop`
inherits it; the loop's turn calls :meth:`Door._accept` once its ready clients are served, and
:meth:`Door._admit` when a client opens a channel). The pools and their order are
hil/links/can_hub/admission.py's; the numbers are hil/links/can_hub/limits.py's; what a client sees
is in docs/can-hub.md ("Full house and connection floods").

Under a connection flood the hub must keep letting good clients in. A good client answers
``< hi >`` with ``< open CHANNEL >`` within a round trip; a flood connection sends nothing. So: the
clients that are ready are served before more connections are accepted; the backlog is emptied
every turn (up to :data:`~pipebot.hil.links.can_hub.limits.ACCEPTS_PER_TURN`), a connection the
peer has closed already is closed without a word (cheaper than its ``< hi >``), and a node's socket
options wait for its ``open``; the pending pool is apart from the bus nodes, and large; and before a
pending connection is evicted to make room, what it sent is read: a good client's ``< open >``
makes it a node, however hard the flood. Per-address limits would not help: on loopback every peer
is 127.0.0.1 (and a local process may bind any 127/8 address). A short deadline for silent
connections would not either: under a flood the pool turns over long before any deadline.
"""
from __future__ import annotations

import errno
import logging
import selectors
import socket
import time

from pipebot.hil.links.can_hub.admission import Admission
from pipebot.hil.links.can_hub.client import Client
from pipebot.hil.links.can_hub.limits import ACCEPTS_PER_TURN, EVICTED, EVICTED_IDLE, INTERNAL_ERROR, LISTEN_PAUSE, SNDBUF
from pipebot.hil.links.can_hub.protocol import EVICTED_IDLE_ERROR, FULL_ERROR, HI

log = logging.getLogger("pipebot.hil.links.can_hub")


class Door:
    """Accepting, making room, admitting a node, refusing: the serving loop's door (a mix-in).

    The attributes and methods below without a body here are the serving loop's.
    """

    _house: Admission
    _listener: socket.socket | None
    _sel: selectors.BaseSelector | None
    _clients: dict[int, Client]
    _out_limit: int
    _n_total: int
    _n_rejected: int
    _listen_paused_until: float | None

    def _on_readable(self, client: Client) -> None: ...
    def _flush(self, client: Client, final: bool = False) -> None: ...
    def _close(self, client: Client, why: str) -> None: ...
    def _disconnect(self, client: Client, reason: str) -> None: ...
    def _release_hold(self, client: Client) -> None: ...
    def _notify(self) -> None: ...
    def _level(self, level: int) -> int: ...

    def _accept(self) -> None:
        """Accept what the backlog holds, up to :data:`ACCEPTS_PER_TURN`; each new one gets ``< hi >``."""
        assert self._listener is not None and self._sel is not None
        house = self._house
        for _ in range(ACCEPTS_PER_TURN):
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno not in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    continue  # e.g. ECONNABORTED: that one is gone, the next may be fine
                oldest = house.oldest_pending()
                log.log(self._level(logging.WARNING), "can-hub: accept failed: %s; %s", exc,
                        "pausing" if oldest is None else f"evicting {oldest.name}")
                if oldest is None:  # nothing to free: stop accepting a moment, keep serving
                    self._pause_listening()
                    return
                self._evict_pending(oldest)  # frees a descriptor, or makes it a node (then the next)
                continue
            if house.nodes_full() and house.idle_node(time.monotonic()) is None:
                self._refuse(sock, peer)  # it could not open a channel: every node is active
                continue
            self._n_total += 1
            try:
                sock.setblocking(False)
                # A flood's connection is often closed before it is accepted: close it as cheaply as that
                # (sending it `< hi >` costs more, on loopback, than all the rest of an accept).
                if sock.recv(1, socket.MSG_PEEK) == b"":
                    sock.close()
                    continue
            except BlockingIOError:
                pass  # open, nothing sent yet: a client
            except OSError:
                sock.close()
                continue
            self._make_room()
            client = Client(sock, peer, self._n_total, self._out_limit, time.monotonic())
            self._clients[sock.fileno()] = client
            house.connected(client)
            self._sel.register(sock, selectors.EVENT_READ, client)
            log.debug("can-hub: %s connected", client.name)
            client.queue(HI)
            self._flush(client)
            self._notify()

    def _make_room(self) -> None:
        """Evict pending connections, oldest first, until the pool has room for one more.

        What each has sent is read first: a good client whose ``< open >`` has arrived becomes a
        node instead (or is refused, the hub being full); one that closed is closed, not evicted.
        """
        house = self._house
        while house.pending_full():
            oldest = house.oldest_pending()
            if oldest is None:
                return
            self._evict_pending(oldest)

    def _evict_pending(self, client: Client) -> None:
        """Read what ``client`` (before ``open``) sent; close it, counted, if it is still before ``open``."""
        try:
            self._on_readable(client)
        except Exception:  # a bug: it costs this client, never the bus
            log.exception("can-hub: internal error serving %s", client.name)
            self._disconnect(client, INTERNAL_ERROR)
        if self._house.is_pending(client):
            self._disconnect(client, EVICTED)

    def _refuse(self, sock: socket.socket, peer: tuple) -> None:
        """Tell a newcomer the hub is full and close it (counted in ``rejected``)."""
        self._n_rejected += 1
        log.log(self._level(logging.WARNING), "can-hub: refusing %s:%s, %d nodes open, none idle",
                peer[0], peer[1], self._house.nodes)
        try:
            sock.setblocking(False)
            sock.send(FULL_ERROR)
        except OSError:
            pass
        close_told(sock)

    def _pause_listening(self) -> None:
        if self._sel is not None and self._listener is not None and self._listen_paused_until is None:
            self._sel.unregister(self._listener)
            self._listen_paused_until = time.monotonic() + LISTEN_PAUSE

    def _admit(self, client: Client, now: float) -> bool:
        """Make ``client``, which has just opened a channel, a node: evicting an idle one if the hub is full.

        Returns
        -------
        bool
            False if every node is active: ``client`` was told and closed (counted in ``rejected``).
        """
        house = self._house
        if house.nodes_full():
            idle = house.idle_node(now)
            if idle is None:
                self._n_rejected += 1
                log.log(self._level(logging.WARNING), "can-hub: refusing %s's open: %d nodes open, none idle",
                        client.name, house.nodes)
                self._tell_and_close(client, FULL_ERROR, None)
                return False
            self._tell_and_close(idle, EVICTED_IDLE_ERROR, EVICTED_IDLE)
        try:  # a node's options; a pending connection gets `< hi >` only, and most never open
            client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SNDBUF)
        except OSError:
            pass  # broken: the next send or receive says so and closes it
        house.opened(client, now)
        return True

    def _tell_and_close(self, client: Client, text: bytes, reason: str | None) -> None:
        """Queue ``text`` last (past ``out_limit`` if need be: one element), give it one send, close."""
        self._release_hold(client)
        client.out += text
        self._flush(client, final=True)
        if reason is None:
            self._close(client, "refused: the hub is full")
        else:
            self._disconnect(client, reason)

    def _resume_listening(self, now: float) -> None:
        """Listen again once the pause after a failed ``accept`` is over."""
        if self._listen_paused_until is not None and self._listen_paused_until <= now:
            self._listen_paused_until = None
            if self._sel is not None and self._listener is not None:
                self._sel.register(self._listener, selectors.EVENT_READ, None)


def close_told(sock: socket.socket) -> None:
    """Close ``sock`` with a FIN after what was sent, not a RST that could discard it.

    A socket closed with unread input sends a RST, and the peer may lose what the hub wrote last
    (an ``< error ... >``): read what is waiting (once, bounded) first.
    """
    try:
        sock.setblocking(False)
        sock.recv(1 << 16)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass
