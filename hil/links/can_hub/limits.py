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

OVERLONG = "overlong element"
"""Why the hub closed a connection (the keys of :attr:`HubStats.disconnected`): an element
reached :data:`~pipebot.hil.links.can_hub.element_reader.MAX_COMMAND` bytes without its ``>``."""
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
