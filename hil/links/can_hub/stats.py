"""What the hub reports about itself: counters and open connections, as snapshots."""
from __future__ import annotations

from dataclasses import dataclass, field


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
        Newcomers refused because ``max_clients`` nodes (connections past
        ``open``) were open and none was idle, so none could be evicted; each
        was told ``< error hub full ... >`` at its connect or at its ``open``.
    last_error : str or None
        What the latest malformed input (or connection closed by the hub)
        was, for diagnosis.
    disconnected : dict[str, int]
        Connections the hub closed, by reason (the reasons are the
        constants of :mod:`pipebot.hil.links.can_hub.limits`: ``"overlong element"``,
        ``"too many errors"``, ``"handshake timeout"``, ``"evicted"`` (before
        ``open``, the pending pool full), ``"evicted idle"`` (an idle node,
        for a newcomer), ``"internal error"``). Clients that left on their own
        and newcomers refused (:attr:`rejected`) are not in it.
    queued : int
        Bytes queued to all clients now (each at most ``out_limit``).
    buffered : int
        Bytes of unfinished elements held for all clients now (each at most
        :data:`~pipebot.hil.links.can_hub.element_reader.MAX_COMMAND`).
    pending : int
        Connections open now that have not opened a channel yet (the rest of
        :attr:`clients` are bus nodes).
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
    disconnected: dict[str, int] = field(default_factory=dict)
    queued: int = 0
    buffered: int = 0
    pending: int = 0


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
    dropped : int
        Frames not queued to this client because its queue was full.
    buffered : int
        Bytes of an unfinished element held for it.
    idle_s : float
        Seconds since its latest well-formed command (since it connected, if
        none): a node idle for ``idle_after`` s may be evicted from a full hub.
    """

    name: str
    peer: tuple[str, int]
    mode: str
    channel: str | None
    queued: int
    errors: int
    dropped: int = 0
    buffered: int = 0
    idle_s: float = 0.0
