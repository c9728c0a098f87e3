"""The socketcand protocol as the hub speaks it: the commands it reads, the frames it writes.

Pure functions; no sockets, no clock (the caller passes the timestamp). Cutting
the byte stream into elements is :mod:`pipebot.hil.links.can_hub.element_reader`. This is the wire text the C driver
(firmware/ports/posix/pb_socketcand_proto.c) must produce and parse.

Wire protocol
-------------
ASCII over one TCP connection. Every element is ``<`` ... ``>``: one space after
``<``, tokens separated by single spaces, one space before ``>``. There are no
newlines and no length prefixes: elements may arrive several in one ``recv``
or split across two, so the reader must scan for ``<`` and ``>``.

Handshake (hub -> client is marked ``S:``, client -> hub ``C:``)::

    S: < hi >                         on connect
    C: < open vcan0 >                 channel name: 1..64 printable characters
    S: < ok >
    C: < rawmode >
    S: < ok >                         from now on the client receives frames

A client may send ``< open vcan0 >< rawmode >`` in one write; it then gets
``< ok >< ok >``.

Sending a frame (client -> hub)::

    C: < send 123 2 1A FF >           standard id 0x123, DLC 2, data 1A FF
    C: < send 1ABCDEF0 3 01 02 03 >   extended id 0x1ABCDEF0 (29-bit)
    C: < send 7FF 0 >                 no data

- ``ID``: hexadecimal. Exactly 8 hex digits means an extended (29-bit) id,
  any other length a standard (11-bit) id -- socketcand's rule. Write standard
  ids as ``%03X`` and extended ids as ``%08X``.
- ``DLC``: decimal ``0`` .. ``8`` (socketcand reads it with ``%hhu``;
  python-can writes ``%X``, which is the same for 0..8).
- data: exactly DLC tokens of one or two hex digits each (``%02X`` is best;
  python-can writes ``%x``, e.g. ``1 f1``). Either case is accepted.

Receiving a frame (hub -> client), in rawmode only::

    S: < frame 123 1712345678.123456 1AFF >
    S: < frame 1ABCDEF0 1712345678.123789 010203 >
    S: < frame 7FF 1712345678.124000  >          (DLC 0: two spaces before >)

- ``ID``: ``%03X`` for a standard id, ``%08X`` for an extended id (python-can
  decides ``is_extended_id`` by "length is not 3").
- timestamp: ``SECONDS.USECONDS`` -- the hub's wall clock (Unix time) when the
  hub read the ``send``, microseconds always 6 digits.
- data: the bytes as contiguous upper-case hex pairs, no spaces (this is what
  socketcand's ``state_raw.c`` sends; its protocol.md example with spaces is
  not what the daemon does). DLC = number of hex digits / 2.

Other commands:

- ``< echo >`` is answered with ``< echo >`` (any state). python-can does not
  use it; a C driver may use it as a liveness check.
- ``< bcmmode >`` leaves rawmode (answered ``< ok >``; the client stops
  receiving frames but may still ``send``, as in socketcand's BCM mode).
- ``< error ... >`` (hub -> client) only just before the hub closes the
  connection because it is full: ``< error idle node evicted: the hub is full >``
  to an idle node evicted for a newcomer, ``< error hub full: every node is
  active >`` to a newcomer refused (docs/can-hub.md, "Full house and connection
  floods"). Malformed input is never answered (see the package notes).
- CAN FD, because it is trivial: ``< fdsend ID FLAGS LEN DATA... >`` (FLAGS hex,
  LEN decimal, one of 0..8, 12, 16, 20, 24, 32, 48, 64) is relayed as
  ``< fdframe ID FLAGS(%02X) SECONDS.USECONDS HEXDATA >``, as socketcand does.
  python-can 4.6 ignores ``fdframe`` lines (it logs a warning): it has no FD
  support over socketcand.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

MAX_CHANNEL_NAME = 64
"""Longest channel name accepted by ``< open NAME >``."""
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
"""The data lengths a CAN FD frame can have."""
CLASSIC_LENGTHS = frozenset(range(9))
"""The data lengths a classic CAN frame can have."""

HI = b"< hi >"
"""What the hub says on connect."""
OK = b"< ok >"
"""The answer to ``open``, ``rawmode`` and ``bcmmode``."""
ECHO = b"< echo >"
"""The answer to ``< echo >``."""
EVICTED_IDLE_ERROR = b"< error idle node evicted: the hub is full >"
"""What a node evicted to make room for a newcomer is told before the hub closes it.

python-can reads every ``< error X ... >`` as an error frame with id ``X`` in hex; "idle" is not
hex, so its ``recv()`` raises ``CanError`` quoting the text, the one sign of the close it gets."""
FULL_ERROR = b"< error hub full: every node is active >"
"""What a newcomer is told, instead of ``< hi >`` or of the ``< ok >`` to its ``open``, when the
hub's nodes are all open and none is idle; then it is closed. python-can's constructor raises
``CanError: Expected '< hi >' got: '< error hub full ... >'`` (or ``'< ok >'``)."""
NEEDS_OPEN = frozenset(("send", "fdsend", "rawmode", "bcmmode"))
"""Commands that are only valid once a channel is open."""

_HEX = frozenset("0123456789abcdefABCDEF")
_SFF_MASK = 0x7FF
_EFF_MASK = 0x1FFFFFFF


class Malformed(ValueError):
    """A command the hub cannot accept; the message says why."""


@dataclass(frozen=True)
class Send:
    """``< send ID DLC B0 .. >``: a classic CAN frame."""

    can_id: int
    extended: bool
    data: bytes


@dataclass(frozen=True)
class FdSend:
    """``< fdsend ID FLAGS LEN B0 .. >``: a CAN FD frame."""

    can_id: int
    extended: bool
    flags: int
    data: bytes


@dataclass(frozen=True)
class Open:
    """``< open CHANNEL >``."""

    channel: str


@dataclass(frozen=True)
class Echo:
    """``< echo >``."""


@dataclass(frozen=True)
class Rawmode:
    """``< rawmode >``."""


@dataclass(frozen=True)
class Bcmmode:
    """``< bcmmode >``."""


Command = Send | FdSend | Open | Echo | Rawmode | Bcmmode


def parse_id(token: str) -> tuple[int, bool]:
    """Read a CAN id token: exactly 8 hex digits is extended, any other length standard.

    Parameters
    ----------
    token : str
        1..8 hex digits, either case.

    Returns
    -------
    tuple of (int, bool)
        The id and whether it is extended (29-bit).

    Raises
    ------
    Malformed
        Not hex, too long, or above 7FF (standard) / 1FFFFFFF (extended).
    """
    if not 1 <= len(token) <= 8 or not set(token) <= _HEX:
        raise Malformed(f"bad CAN id {token!r}")
    can_id = int(token, 16)
    extended = len(token) == 8
    if extended and can_id > _EFF_MASK:
        raise Malformed(f"extended id {token} > 1FFFFFFF")
    if not extended and can_id > _SFF_MASK:
        raise Malformed(f"standard id {token} > 7FF (write extended ids with 8 digits)")
    return can_id, extended


def parse_data(tokens: Sequence[str], length_token: str, allowed: frozenset[int]) -> bytes:
    """Read a decimal length and exactly that many one- or two-digit hex byte tokens.

    Parameters
    ----------
    tokens : sequence of str
        The data byte tokens.
    length_token : str
        The decimal length (at most two digits).
    allowed : frozenset of int
        The lengths allowed (:data:`CLASSIC_LENGTHS` or :data:`FD_LENGTHS`).

    Returns
    -------
    bytes
        The data.

    Raises
    ------
    Malformed
        A bad or disallowed length, a count that differs from it, or a bad byte.
    """
    if not length_token.isdigit() or len(length_token) > 2:
        raise Malformed(f"bad length {length_token!r}")
    length = int(length_token)
    if length not in allowed:
        raise Malformed(f"length {length} not allowed")
    if len(tokens) != length:
        raise Malformed(f"length {length} but {len(tokens)} data bytes")
    for t in tokens:
        if not 1 <= len(t) <= 2 or not set(t) <= _HEX:
            raise Malformed(f"bad data byte {t!r}")
    return bytes(int(t, 16) for t in tokens)


def command_tokens(body: bytes) -> list[str]:
    """Split the bytes between ``<`` and ``>`` into tokens at white space.

    Raises
    ------
    Malformed
        The body is not ASCII, or holds no token.
    """
    try:
        tokens = body.decode("ascii").split()
    except UnicodeDecodeError:
        raise Malformed(f"non-ASCII command {body[:40]!r}") from None
    if not tokens:
        raise Malformed("empty command '< >'")
    return tokens


def parse_command(tokens: Sequence[str]) -> Command:
    """Read one client command from its tokens (see :func:`command_tokens`).

    Which commands a client may send in its current state is the client's
    business (hil.links.can_hub.client); this checks the syntax only.

    Parameters
    ----------
    tokens : sequence of str
        At least one token; the first is the verb.

    Returns
    -------
    Command
        The parsed command.

    Raises
    ------
    Malformed
        Unknown verb, wrong number of arguments, or a bad id, length or byte.
    """
    verb = tokens[0]
    if verb == "send":
        if len(tokens) < 3:
            raise Malformed("send needs an id and a length")
        can_id, ext = parse_id(tokens[1])
        return Send(can_id, ext, parse_data(tokens[3:], tokens[2], CLASSIC_LENGTHS))
    if verb == "fdsend":
        if len(tokens) < 4:
            raise Malformed("fdsend needs an id, flags and a length")
        can_id, ext = parse_id(tokens[1])
        if not 1 <= len(tokens[2]) <= 2 or not set(tokens[2]) <= _HEX:
            raise Malformed(f"bad FD flags {tokens[2]!r}")
        return FdSend(can_id, ext, int(tokens[2], 16), parse_data(tokens[4:], tokens[3], FD_LENGTHS))
    if verb == "open":  # the name goes into logs and stats: printable only (no NUL, no escapes)
        if len(tokens) != 2 or len(tokens[1]) > MAX_CHANNEL_NAME or not tokens[1].isprintable():
            raise Malformed(f"open needs one channel name of at most {MAX_CHANNEL_NAME} "
                            "printable characters")
        return Open(tokens[1])
    if len(tokens) == 1 and verb in _BARE:
        return _BARE[verb]
    raise Malformed("unknown command")


_BARE: dict[str, Command] = {"echo": Echo(), "rawmode": Rawmode(), "bcmmode": Bcmmode()}


def id_text(can_id: int, extended: bool) -> str:
    """A CAN id as the hub writes it: ``%08X`` if extended, else ``%03X``."""
    return f"{can_id:08X}" if extended else f"{can_id:03X}"


def timestamp_text(ns: int) -> str:
    """Unix time in nanoseconds as ``SECONDS.USECONDS`` (6 digits, truncated)."""
    return f"{ns // 1_000_000_000}.{(ns // 1000) % 1_000_000:06d}"


def frame_element(frame: Send | FdSend, ns: int) -> bytes:
    """The element a receiver gets for ``frame`` read at Unix time ``ns`` (nanoseconds).

    Returns
    -------
    bytes
        ``< frame ID SECS.USECS HEXDATA >`` or ``< fdframe ID FLAGS SECS.USECS HEXDATA >``.
    """
    ident, ts, data = id_text(frame.can_id, frame.extended), timestamp_text(ns), frame.data.hex().upper()
    if isinstance(frame, FdSend):
        return f"< fdframe {ident} {frame.flags:02X} {ts} {data} >".encode("ascii")
    return f"< frame {ident} {ts} {data} >".encode("ascii")
