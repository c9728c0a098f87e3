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
