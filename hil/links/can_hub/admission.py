"""Who is in the hub: the connections still before ``open`` and the bus nodes, each in its own bounded pool.

Two pools, because the two kinds cost and prove different things (docs/can-hub.md, "Full house"):

- *pending*: connected, not yet ``< open CHANNEL >``. Cheap (no frame queue, at most one
  unfinished element), and anybody who can reach the port can make thousands a second. Kept in
  connection order, so the oldest, the first to reach its handshake deadline, is first; when the
  pool is full the serving loop evicts the oldest (after reading what it sent, if anything).
- *nodes*: past ``open``. Each may hold ``out_limit`` bytes queued, so their number,
  ``max_clients``, is what bounds the hub's memory. Kept in order of last activity (a well-formed
  command), so the first is the one silent the longest: when a newcomer opens a channel and the
  pool is full, that one is evicted if it has been idle at least ``idle_after`` seconds; if not,
  the newcomer is refused.

Bookkeeping only: no sockets, no clock (the caller passes ``now``). Used by the serving thread only;
the counts may be read from other threads.
"""
from __future__ import annotations

from pipebot.hil.links.can_hub.client import Client


class Admission:
    """The two pools of connections, bounded.

    Parameters
    ----------
    max_nodes : int
        Most connections past ``open`` (the hub's ``max_clients``).
    max_pending : int
        Most connections before ``open``.
    idle_after : float
        Seconds without a well-formed command after which a node may be evicted for a newcomer.
    """

    def __init__(self, max_nodes: int, max_pending: int, idle_after: float) -> None:
        self.max_nodes = max_nodes
        self.max_pending = max_pending
        self.idle_after = idle_after
        # Both by id(client), dicts keep order: pending in connection order, nodes by last activity.
        self._pending: dict[int, Client] = {}
        self._nodes: dict[int, Client] = {}
        self._latest: Client | None = None  # the last node in _nodes (no reordering while it talks on)

    @property
    def pending(self) -> int:
        """Connections before ``open`` now."""
        return len(self._pending)

    @property
    def nodes(self) -> int:
        """Connections past ``open`` now."""
        return len(self._nodes)

    def pending_full(self) -> bool:
        """Whether a new connection must first make room in the pending pool."""
        return len(self._pending) >= self.max_pending

    def nodes_full(self) -> bool:
        """Whether a newcomer that opens a channel needs an idle node to make room."""
        return len(self._nodes) >= self.max_nodes

    def connected(self, client: Client) -> None:
        """Take a new connection into the pending pool (the caller has made room)."""
        self._pending[id(client)] = client

    def is_pending(self, client: Client) -> bool:
        """Whether ``client`` is still before ``open``."""
        return id(client) in self._pending

    def oldest_pending(self) -> Client | None:
        """The pending connection that connected first (the first deadline), or None."""
        return next(iter(self._pending.values()), None)

    def opened(self, client: Client, now: float) -> None:
        """Move ``client`` from the pending pool to the nodes (the caller has made room)."""
        self._pending.pop(id(client), None)
        client.last_active = now
        self._nodes[id(client)] = client
        self._latest = client

    def active(self, client: Client, now: float) -> None:
        """``client`` sent a well-formed command at ``now``: if a node, it is now the most recently active."""
        client.last_active = now
        if client is not self._latest:
            # pop and re-insert: the dict's last entry is the most recently active
            key = id(client)
            if self._nodes.pop(key, None) is not None:
                self._nodes[key] = client
                self._latest = client

    def idle_node(self, now: float) -> Client | None:
        """The node silent the longest, if it has been for at least :attr:`idle_after` s; else None."""
        first = next(iter(self._nodes.values()), None)
        if first is not None and now - first.last_active >= self.idle_after:
            return first
        return None

    def remove(self, client: Client) -> None:
        """Forget ``client`` (closed), whichever pool it was in."""
        self._pending.pop(id(client), None)
        self._nodes.pop(id(client), None)
        if self._latest is client:
            self._latest = None
