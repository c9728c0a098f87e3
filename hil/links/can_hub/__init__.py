"""A user-space virtual CAN bus that speaks the socketcand protocol (rawmode).

Where the kernel has no SocketCAN (``socket(AF_CAN)`` fails with errno 97, no
``vcan``), :class:`CanHub` stands in for a ``socketcand`` daemon serving a
``vcan`` bus: python-can's built-in ``socketcand`` interface connects to it
unchanged, the host firmware's CAN driver connects as another client, and every
frame one client sends reaches every *other* client on the same channel, in
order, as on a bus. Each channel name is its own bus; a channel exists while
somebody has it open.

One idea per module (import each from its module; this package re-exports nothing,
so the CLI's parser can read :mod:`~pipebot.hil.links.can_hub.hub_options` without the hub):

- :mod:`~pipebot.hil.links.can_hub.element_reader` -- the byte stream cut into
  elements, with its bounds; one small stateful scanner.
- :mod:`~pipebot.hil.links.can_hub.protocol` -- the wire text (its docstring pins it):
  command parsing, frame formatting; pure.
- :mod:`~pipebot.hil.links.can_hub.client` -- one connection: the handshake state
  machine (nobus, bcm, raw) and its byte buffers.
- :mod:`~pipebot.hil.links.can_hub.bus` -- delivery of each frame to the other
  rawmode clients of its channel, and the frame counters.
- :mod:`~pipebot.hil.links.can_hub.limits` -- what one client may cost, and the
  reasons a connection is closed.
- :mod:`~pipebot.hil.links.can_hub.admission` -- the two pools of connections
  (before ``open``, and the bus nodes), bounded, in the order evictions take them.
- :mod:`~pipebot.hil.links.can_hub.door` -- who gets in: accepting under a flood,
  making room, evicting an idle node or refusing a newcomer when the hub is full.
- :mod:`~pipebot.hil.links.can_hub.serving_loop` -- what the serving thread does:
  read, relay, flush, the timers (and the door's accepting).
- :mod:`~pipebot.hil.links.can_hub.server` -- :class:`~pipebot.hil.links.can_hub.server.CanHub`:
  start and stop with bounded waits, the counters.
- :mod:`~pipebot.hil.links.can_hub.stats` -- :class:`~pipebot.hil.links.can_hub.stats.HubStats`,
  :class:`~pipebot.hil.links.can_hub.stats.ClientInfo`.
- :mod:`~pipebot.hil.links.can_hub.hub_options` -- the command line's options, declared
  once for ``pipebot can-hub`` and ``python -m pipebot.hil.links.can_hub``.
- :mod:`~pipebot.hil.links.can_hub.serve` -- serving until a signal (both commands).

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
- Hostile or broken clients cost themselves, never the hub or the bus
  (docs/can-hub.md has the figures):

  - a client is served at most :data:`~pipebot.hil.links.can_hub.limits.TURN_BYTES`
    (4 KiB) per turn of the loop, round robin, so a flood of bytes from one
    client delays the others' frames by a bounded time;
  - an element that reaches :data:`~pipebot.hil.links.can_hub.element_reader.MAX_COMMAND` bytes without its ``>``, or
    more than :data:`~pipebot.hil.links.can_hub.limits.MAX_ERRORS_PER_S` (64)
    malformed elements in one second, closes that client's connection;
  - a connection that has not sent ``< open CHANNEL >`` within
    ``handshake_timeout`` (5 s) is closed. Such connections have a pool of
    their own, apart from the bus nodes (``max_pending``, 1,024): a new one
    beyond it evicts the oldest, once what that one sent has been read, so
    a flood of connections cannot take a node's place nor evict a good
    client whose ``< open >`` has arrived;
  - at ``max_clients`` (64) nodes (connections past ``open``), a newcomer's
    ``open`` evicts the node idle the longest, if it has sent no well-formed
    command for ``idle_after`` (10 s), telling it
    ``< error idle node evicted: the hub is full >``; if none is idle the
    newcomer is told ``< error hub full: every node is active >`` and closed
    (counted in :attr:`HubStats.rejected`). A local process that keeps 64
    nodes active still locks newcomers out: the cap is what bounds the
    hub's memory;
  - a client that does not read loses the newest frames once ``out_limit``
    bytes (256 KiB) are queued for it, beside a kernel send buffer fixed at
    :data:`~pipebot.hil.links.can_hub.limits.SNDBUF` (counted in
    :attr:`HubStats.frames_dropped` and :attr:`ClientInfo.dropped`, like a
    SocketCAN receive-queue overflow); it stays connected, gets the frames
    that come once it reads again, and never slows the bus for the others;
  - an exception while serving one client (a bug) is logged with its
    traceback and closes that client only.

  Every connection the hub closes is counted by reason in
  :attr:`HubStats.disconnected`; ``pipebot can-hub`` prints them when it stops.
- Every accepted socket has ``TCP_NODELAY``. Clients should set it too
  (python-can: ``can.Bus(interface="socketcand", ..., tcp_tune=True)``; C:
  ``setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, ...)``).
"""
