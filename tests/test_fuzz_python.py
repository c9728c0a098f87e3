"""Property-based fuzzing of the Python code that reads bytes from outside (issue 9, section 3).

Two readers take a stranger's bytes: the CAN hub's element scanner and command
parser (hil/links/can_hub/protocol.py, client.py) and the harness's serial
deframer (hil/links/framing.py). Hypothesis feeds them arbitrary streams cut
into arbitrary chunks and checks what must hold whatever the input: nothing
raised but the reader's own error type, the state within its bounds, the same
result however the stream is cut, and well-formed input after junk still read.
The firmware's C parsers are fuzzed with libFuzzer (firmware/fuzz/,
tests/test_fuzz_c.py). atheris would add coverage guidance here; it is not
used: these readers are a few dozen lines of byte searches with no checksum
to get past (the deframer's CRC is got past by building valid frames), and
the strategies below are shaped to reach their cases (brackets, runs of
MAX_COMMAND +- 3 bytes, delimiters), which a blind mutator would have to find.

Settings keep the whole module under ~20 s on a shared CI machine.
"""
from __future__ import annotations

import socket

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pipebot.hil.links import framing
from pipebot.hil.links.can_hub.client import BCM, NOBUS, RAW, Client
from pipebot.hil.links.can_hub.element_reader import MAX_COMMAND, ElementReader, Overlong
from pipebot.hil.links.can_hub.protocol import MAX_CHANNEL_NAME, Malformed, Open, command_tokens, parse_command

FUZZ = settings(max_examples=300, deadline=None)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` cut at the positions ``cuts`` (taken modulo its length, sorted)."""
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


# Streams rich in what the scanner looks for: brackets, spaces, long runs, any byte.
HUB_BYTES = st.lists(st.one_of(
    st.sampled_from([b"<", b">", b" ", b"< ", b" >", b"\n", b"\x00", b"\xff"]),
    st.binary(max_size=40),
    st.builds(lambda n, c: c * n, st.integers(MAX_COMMAND - 3, MAX_COMMAND + 3),
              st.sampled_from([b"x", b" "])),
), max_size=30).map(b"".join)
CUTS = st.lists(st.integers(0, 1 << 16), max_size=12)


def _scan(chunks: list[bytes]) -> tuple[list[bytes | str], ElementReader]:
    reader = ElementReader()
    out: list[bytes | str] = []
    for chunk in chunks:
        out += reader.feed(chunk)
        assert reader.pending <= MAX_COMMAND
    return out, reader


# ---- the hub's element scanner ---------------------------------------------------

@FUZZ
@given(HUB_BYTES, CUTS)
def test_the_scanner_takes_any_stream_in_any_chunks_the_same_way(stream, cuts):
    """Never raises; holds at most MAX_COMMAND bytes; bodies and overlong reports do not
    depend on where the reads cut the stream."""
    whole, _ = _scan([stream])
    parts, _ = _scan(chunked(stream, cuts))
    for out in (whole, parts):
        assert all(isinstance(item, (bytes, str)) for item in out)
        for item in out:
            if isinstance(item, bytes):
                assert b"<" not in item and b">" not in item and len(item) < MAX_COMMAND
    def kept(out):
        return [item for item in out if isinstance(item, (bytes, Overlong))]
    assert kept(parts) == kept(whole)
    bytewise, _ = _scan([stream[i:i + 1] for i in range(len(stream))])
    assert kept(bytewise) == kept(whole)


ELEMENT = st.builds(lambda verb, args: b"< " + b" ".join([verb] + args) + b" >",
                    st.sampled_from([b"send", b"echo", b"open", b"rawmode", b"fdsend", b"x"]),
                    st.lists(st.text("0123456789ABCDEFabcdefxyz", min_size=1, max_size=8)
                             .map(str.encode), max_size=9))


@FUZZ
@given(HUB_BYTES, st.lists(ELEMENT, min_size=1, max_size=5), CUTS)
def test_well_formed_elements_after_any_junk_are_still_read(junk, elements, cuts):
    """Whatever came before (an overlong element, a lone '<', binary), the next elements
    are read: a '<' always starts a new element."""
    out, reader = _scan(chunked(junk + b"".join(elements), cuts))
    bodies = [item for item in out if isinstance(item, bytes)]
    assert bodies[len(bodies) - len(elements):] == [e[1:-1] for e in elements]
    assert reader.pending == 0


@FUZZ
@given(st.one_of(st.binary(max_size=200),
                 st.builds(lambda verb, rest: verb + rest,
                           st.sampled_from([b"open ", b" send ", b"fdsend "]), st.binary(max_size=80))))
def test_the_command_parser_raises_nothing_but_malformed(body):
    try:
        command = parse_command(command_tokens(body))
    except Malformed:
        return
    assert type(command).__name__ in {"Send", "FdSend", "Open", "Echo", "Rawmode", "Bcmmode"}
    if isinstance(command, Open):  # a name goes into logs and stats: printable, bounded
        assert command.channel.isprintable() and 1 <= len(command.channel) <= MAX_CHANNEL_NAME


COMMANDS = st.lists(st.one_of(
    st.sampled_from([b" open vcan0 ", b" open vcan1 ", b" rawmode ", b" bcmmode ", b" echo ",
                     b" send 123 1 01 ", b" fdsend 1 0 1 01 ", b" send ", b"", b" open ",
                     b" open a b "]),
    st.binary(max_size=30)), max_size=20)


@pytest.fixture(scope="module")
def sock():
    a, b = socket.socketpair()
    yield a
    a.close()
    b.close()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(COMMANDS)
def test_a_clients_handshake_state_stays_consistent_under_any_commands(sock, bodies):
    """Only Malformed is raised; the state is one of three, a channel is open in bcm and raw
    only, and once opened the channel never changes."""
    client = Client(sock, ("127.0.0.1", 1), 1, out_limit=64)
    channel = None
    for body in bodies:
        before = (client.state, client.channel)
        try:
            client.command(body)
        except Malformed:
            assert (client.state, client.channel) == before  # a refused command changes nothing
        assert client.state in (NOBUS, BCM, RAW)
        assert (client.channel is None) == (client.state == NOBUS)
        if channel is not None:
            assert client.channel == channel
        channel = client.channel


# ---- the harness's serial deframer ---------------------------------------------------

MESSAGES = st.lists(st.tuples(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=8)),
                    max_size=20)


def _deframe(chunks: list[bytes]) -> tuple[list[framing.Frame], framing.FrameParser]:
    parser = framing.FrameParser()
    frames: list[framing.Frame] = []
    for chunk in chunks:
        frames += parser.feed(chunk)
        assert parser.pending <= framing.MAX_ENCODED
    return frames, parser


@FUZZ
@given(st.binary(max_size=400), CUTS)
def test_the_deframer_takes_any_stream_in_any_chunks_the_same_way(stream, cuts):
    """Never raises; holds at most 13 bytes; frames and counters do not depend on the cuts."""
    whole, p1 = _deframe([stream])
    parts, p2 = _deframe(chunked(stream, cuts))
    assert parts == whole and p2.counters == p1.counters
    assert p1.counters.frames_ok == len(whole)
    assert all(len(f.data) <= framing.MAX_DATA for f in whole)


@FUZZ
@given(st.binary(max_size=200), MESSAGES, CUTS)
def test_valid_frames_after_garbage_and_a_delimiter_are_recovered(garbage, msgs, cuts):
    """After any garbage, one 0x00 resynchronises: every frame after it is read, in order."""
    stream = garbage + b"\x00" + b"".join(framing.encode_frame(*m) for m in msgs)
    frames, _ = _deframe(chunked(stream, cuts))
    expected = [framing.Frame(*m) for m in msgs]
    assert frames[len(frames) - len(expected):] == expected


@FUZZ
@given(st.binary(min_size=1, max_size=200).filter(lambda g: b"\x00" not in g), MESSAGES.filter(len))
def test_without_a_delimiter_garbage_costs_at_most_the_first_frame(garbage, msgs):
    """Garbage glued to a frame spoils that frame only: its delimiter resynchronises."""
    frames, parser = _deframe([garbage + b"".join(framing.encode_frame(*m) for m in msgs)])
    expected = [framing.Frame(*m) for m in msgs]
    # the first run (garbage + frame 1) is dropped, or by a 1-in-65,536 chance passes the CRC
    assert frames == expected[1:] or (len(frames) == len(expected) and frames[1:] == expected[1:])
    assert parser.counters.dropped + parser.counters.frames_ok == len(expected)


@FUZZ
@given(st.lists(st.one_of(MESSAGES.map(lambda ms: ("frames", ms)),
                          st.binary(max_size=30).map(lambda g: ("junk", g))), max_size=10), CUTS)
def test_frames_built_around_random_payloads_round_trip_between_delimited_junk(pieces, cuts):
    stream, expected = b"", []
    for kind, value in pieces:
        if kind == "junk":
            stream += value + b"\x00"           # junk, then a delimiter: costs no good frame
        else:
            stream += b"".join(framing.encode_frame(*m) for m in value)
            expected += [framing.Frame(*m) for m in value]
    frames, parser = _deframe(chunked(stream, cuts))
    # Junk can itself be a valid frame (a 6-byte run that happens to pass COBS and CRC):
    # every frame built must be there, in order, and nothing else but such accidents.
    it = iter(frames)
    assert all(any(f == e for f in it) for e in expected)
    assert parser.counters.frames_ok == len(frames)
