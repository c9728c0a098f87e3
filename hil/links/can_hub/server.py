"""The hub's public face: :class:`CanHub`, started and stopped with bounded waits.

:meth:`CanHub.start` binds and listens and starts the serving thread, whose loop
(hil/links/can_hub/serving_loop.py) does the work; :meth:`CanHub.stop` is a
self-pipe wake-up and a bounded join. What the serving thread does with each
command, and where that differs from a real socketcand, is in the package notes
(hil/links/can_hub/__init__.py).
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from pipebot.hil.links.can_hub.limits import IDLE_AFTER, MAX_PENDING
from pipebot.hil.links.can_hub.serving_loop import ServingLoop
from pipebot.hil.links.can_hub.stats import ClientInfo, HubStats

log = logging.getLogger("pipebot.hil.links.can_hub")


class CanHub:
    """A virtual CAN bus served over TCP with the socketcand protocol (rawmode).

    Parameters
    ----------
    host : str
        Address to listen on (default ``127.0.0.1``).
    port : int
        TCP port; ``0`` picks a free one (read it from :attr:`port`).
    max_clients : int
        Most bus nodes: connections that have opened a channel. When that many
        are open, a newcomer's ``< open >`` evicts the node silent the longest
        if it has been idle for ``idle_after`` s or more (told with an
        ``< error ... >``, counted as
        :data:`~pipebot.hil.links.can_hub.limits.EVICTED_IDLE`); if none is, the
        newcomer is told the hub is full and closed, at its connect or at its
        ``open`` (counted in :attr:`HubStats.rejected`).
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
        is closed (counted as :data:`~pipebot.hil.links.can_hub.limits.HANDSHAKE_TIMEOUT`).
    max_pending : int
        Most connections before ``open``, apart from the nodes. A new one
        beyond it evicts the oldest, once what that one sent has been read
        (counted as :data:`~pipebot.hil.links.can_hub.limits.EVICTED`).
        Lowered, when the hub is made, to a quarter of the process's file-descriptor
        limit (``RLIMIT_NOFILE``) if that is less.
    idle_after : float
        Seconds without a well-formed command after which a node may be
        evicted to make room (see ``max_clients``).

    Notes
    -----
    Memory is bounded by the limits: per node at most ``out_limit`` bytes
    queued (a pending connection receives no frames: ``< hi >`` at most), per
    connection :data:`~pipebot.hil.links.can_hub.element_reader.MAX_COMMAND` bytes of an
    unfinished element, and one turn's :data:`~pipebot.hil.links.can_hub.limits.TURN_BYTES`;
    for ``max_clients`` nodes and ``max_pending`` pending connections, 16 MiB
    of queues and 1 MiB of unfinished elements with the defaults; and in the
    kernel, a send buffer of :data:`~pipebot.hil.links.can_hub.limits.SNDBUF` (doubled) per node.

    Examples
    --------
    >>> with CanHub() as hub:                       # doctest: +SKIP
    ...     bus = can.Bus(interface="socketcand", host=hub.host,
    ...                   port=hub.port, channel="vcan0")
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, max_clients: int = 64,
                 out_limit: int = 1 << 18, rawmode_grace: float = 0.1,
                 handshake_timeout: float = 5.0, max_pending: int = MAX_PENDING,
                 idle_after: float = IDLE_AFTER) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range 0..65535")
        if max_clients < 1 or out_limit < 64 or rawmode_grace < 0 or not handshake_timeout > 0:
            raise ValueError("max_clients >= 1, out_limit >= 64, rawmode_grace >= 0 and "
                             "handshake_timeout > 0 required")
        if max_pending < 1 or not 0 <= idle_after < float("inf"):
            raise ValueError("max_pending >= 1 and a finite idle_after >= 0 required")
        self._host = host
        self._req_port = port
        self._loop = ServingLoop(max_clients, out_limit, rawmode_grace, handshake_timeout,
                                 _within_descriptors(max_pending), idle_after)
        self._thread: threading.Thread | None = None
        self._stopped = False

    # ---- public ------------------------------------------------------------

    @property
    def host(self) -> str:
        """The address the hub listens on (after :meth:`start`)."""
        address = self._loop.address
        return address[0] if address else self._host

    @property
    def port(self) -> int:
        """The bound TCP port (after :meth:`start`; the ephemeral one if 0 was asked)."""
        if self._loop.address is None:
            raise RuntimeError("CanHub not started")
        return self._loop.address[1]

    @property
    def running(self) -> bool:
        """Whether the serving thread is up."""
        return self._loop.running.is_set()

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
        self._loop.open(self._host, self._req_port)
        address = self._loop.address
        self._thread = threading.Thread(target=self._loop.serve, name=f"can-hub:{address[1]}", daemon=True)
        self._thread.start()
        if not self._loop.running.wait(timeout):
            self.stop(timeout)
            raise TimeoutError(f"can-hub did not start within {timeout} s")
        log.info("can-hub listening on %s:%d", *address)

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
        self._loop.stopping = True
        self._stopped = True
        thread = self._thread
        if thread is None:
            self._loop.close_infrastructure()
            return
        self._loop.wake()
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
        return self._loop.stats()

    def clients(self) -> list[ClientInfo]:
        """Return what the hub knows about each open connection, oldest first.

        Returns
        -------
        list of ClientInfo
            One entry per open connection.
        """
        return self._loop.clients()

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
        cond = self._loop.cond
        with cond:
            while True:
                if predicate(self.stats()):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                # Frame counters change without a notify; re-check at least every 20 ms.
                cond.wait(min(left, 0.02))

    def __enter__(self) -> CanHub:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _within_descriptors(max_pending: int) -> int:
    """``max_pending``, or a quarter of the process's soft descriptor limit if that is less (at least 1)."""
    try:
        import resource  # Unix only; elsewhere the pool keeps its size and EMFILE is handled as it comes
        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    except (ImportError, OSError, ValueError):
        return max_pending
    if soft == resource.RLIM_INFINITY or soft <= 0:
        return max_pending
    return max(1, min(max_pending, soft // 4))
