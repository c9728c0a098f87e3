"""What one client may cost the hub, and the reasons the hub closes a connection (docs/can-hub.md).

The limits bound the harm a hostile or broken client can do to the others and to the hub's memory;
the reasons are the keys of :attr:`pipebot.hil.links.can_hub.stats.HubStats.disconnected`.
"""
from __future__ import annotations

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
LOGGED_ERRORS_PER_CLIENT = 5
"""Malformed elements of one client logged as warnings; the rest at DEBUG."""
WARNINGS_PER_S = 20
"""Warnings logged per second over all clients: clients that reconnect must not flood the log."""
BACKLOG = 256
"""The listen backlog asked for (the kernel caps it at ``net.core.somaxconn``).

Was 64. A burst of connects (a sweep's runs starting together) must not find it full: the kernel
drops a SYN that finds the accept queue full, and that client's connect waits a second (the SYN's
retransmission) or more. Under a flood faster than the hub can accept, the queue is full however
long it is, and a good client waits its length in accepts once it is in: so not longer (measured in
benchmarks/README.md, "The CAN hub under a connection flood": 128 gave a median good connect of
0.20 s, 1,024 one of 0.51 s, under the same flood).
"""
ACCEPTS_PER_TURN = 64
"""Most connections accepted in one turn of the loop (until the backlog is empty, up to this).

A turn first serves the clients that are ready (so a good client's ``< open >`` is read before
more of a flood is let in), then accepts; the bound keeps a flood from holding up the nodes'
frames for longer than 64 accepts (an accept, with its ``< hi >``, takes 0.1-0.5 ms of the
serving thread on a loaded machine: 2,000-4,000 a second were measured under a flood).
"""
MAX_PENDING = 1024
"""Most connections before ``open`` (the pending pool; hil/links/can_hub/admission.py).

A new one beyond it evicts the oldest, once what that one sent is read: at 1,024, a flood the
hub accepts 4,000 a second of leaves each connection a quarter of a second to answer ``< hi >``
with ``< open >``, and a good client needs one round trip. Lowered, when a hub is made, to a
quarter of the process's file-descriptor limit (``RLIMIT_NOFILE``), so that the pool alone
cannot use the process's descriptors up; if they run out all the same, ``accept``'s EMFILE
evicts the oldest pending connection, or pauses accepting for :data:`LISTEN_PAUSE` if there is
none.
"""
IDLE_AFTER = 10.0
"""Seconds without a well-formed command after which a node (past ``open``) may be evicted.

Only when ``max_clients`` nodes are open and a newcomer opens a channel: the node silent the
longest goes (told with an ``< error ... >`` first). A node that sends frames, or ``< echo >``
now and then, is never idle; one that only listens can be evicted from a full hub.
"""
LISTEN_PAUSE = 0.1
"""Seconds the hub stops accepting when ``accept`` fails for want of file descriptors and no
pending connection can be evicted to free one (the listener would otherwise wake it at once)."""

OVERLONG = "overlong element"
"""Why the hub closed a connection (the keys of :attr:`HubStats.disconnected`): an element
reached :data:`~pipebot.hil.links.can_hub.element_reader.MAX_COMMAND` bytes without its ``>``."""
TOO_MANY_ERRORS = "too many errors"
"""More than :data:`MAX_ERRORS_PER_S` malformed elements in one second."""
HANDSHAKE_TIMEOUT = "handshake timeout"
"""No ``< open CHANNEL >`` within ``handshake_timeout`` seconds of connecting."""
EVICTED = "evicted"
"""Still before ``open`` when a new connection came and the pending pool was full
(:data:`MAX_PENDING`): the oldest such connection makes room."""
EVICTED_IDLE = "evicted idle"
"""A node (past ``open``) idle for :data:`IDLE_AFTER` s or more when a newcomer opened a channel
and ``max_clients`` nodes were open: the one silent the longest makes room, told first."""
INTERNAL_ERROR = "internal error"
"""Serving this client raised an exception (a bug in the hub, logged with its traceback):
the client is closed, the hub goes on serving the others."""
