"""Tests of the CAN hub's pure parts: the socketcand wire text (hil/links/can_hub/protocol.py),
the handshake state machine of one client (client.py) and delivery on a channel (bus.py).

No hub thread here (tests/test_can_hub.py drives the whole hub over sockets).
The reference for the wire text is python-can's own socketcand converter: what
it writes must parse, and what the hub writes it must read back unchanged.
Clients are given real connected sockets (``socket.socketpair``).
"""
from __future__ import annotations

import socket

import can
import pytest
from can.interfaces.socketcand import socketcand as pc_socketcand
from hypothesis import given, strategies as st

from pipebot.hil.links.can_hub.bus import Bus
from pipebot.hil.links.can_hub.client import BCM, NOBUS, RAW, Client
from pipebot.hil.links.can_hub.element_reader import MAX_COMMAND, OVERLONG, ElementReader, Overlong
from pipebot.hil.links.can_hub.protocol import (CLASSIC_LENGTHS, FD_LENGTHS, Bcmmode, Echo, FdSend, Malformed, Open,
                                                Rawmode, Send, command_tokens, frame_element, id_text,
                                                parse_command, parse_data, parse_id, timestamp_text)

NS = 1_712_345_678_123_456_789  # a Unix time in ns: 1712345678.123456 once truncated to us


# ---- ids, data, timestamps ---------------------------------------------------

@pytest.mark.parametrize("token, expected", [
    ("0", (0, False)), ("7FF", (0x7FF, False)), ("7ff", (0x7FF, False)),
    ("0000123", (0x123, False)),             # 7 digits: still standard (socketcand's rule)
    ("00000123", (0x123, True)),             # exactly 8 digits: extended
    ("1FFFFFFF", (0x1FFFFFFF, True)),
])
def test_parse_id_reads_standard_and_extended_ids_by_their_length(token, expected):
    assert parse_id(token) == expected


@pytest.mark.parametrize("token, why", [
    ("", "bad CAN id"), ("123456789", "bad CAN id"), ("12G", "bad CAN id"), ("-1", "bad CAN id"),
    ("800", "standard id 800 > 7FF"), ("20000000", "extended id 20000000 > 1FFFFFFF"),
])
def test_parse_id_refuses_what_is_no_can_id(token, why):
    with pytest.raises(Malformed, match=why):
        parse_id(token)


def test_parse_data_takes_exactly_the_length_in_one_or_two_digit_bytes():
    assert parse_data(["1", "f1", "FF"], "3", CLASSIC_LENGTHS) == b"\x01\xf1\xff"
    assert parse_data([], "0", CLASSIC_LENGTHS) == b""
    assert parse_data(["00"] * 12, "12", FD_LENGTHS) == bytes(12)


@pytest.mark.parametrize("tokens, length, allowed, why", [
    (["1"] * 9, "9", CLASSIC_LENGTHS, "length 9 not allowed"),
    (["1"] * 9, "9", FD_LENGTHS, "length 9 not allowed"),
    (["01"], "2", CLASSIC_LENGTHS, "length 2 but 1 data bytes"),
    (["01", "02"], "1", CLASSIC_LENGTHS, "length 1 but 2 data bytes"),
    (["100"], "1", CLASSIC_LENGTHS, "bad data byte '100'"),
    (["x"], "1", CLASSIC_LENGTHS, "bad data byte 'x'"),
    ([], "x", CLASSIC_LENGTHS, "bad length 'x'"),
    ([], "-0", CLASSIC_LENGTHS, "bad length"),
    ([], "064", FD_LENGTHS, "bad length '064'"),   # at most two digits
])
def test_parse_data_refuses_bad_lengths_and_bytes(tokens, length, allowed, why):
    with pytest.raises(Malformed, match=why):
        parse_data(tokens, length, allowed)


def test_ids_and_timestamps_are_written_as_socketcand_does():
    assert id_text(0x1, False) == "001" and id_text(0x1, True) == "00000001"
    assert timestamp_text(NS) == "1712345678.123456"
    assert timestamp_text(5_000_000_000) == "5.000000"        # microseconds: always 6 digits


# ---- commands ----------------------------------------------------------------

@pytest.mark.parametrize("body, command", [
    (b" send 123 2 1A FF ", Send(0x123, False, b"\x1a\xff")),
    (b" send 1ABCDEF0 3 01 02 03 ", Send(0x1ABCDEF0, True, b"\x01\x02\x03")),
    (b" send 7FF 0 ", Send(0x7FF, False, b"")),
    (b"send\t10  1\r\n5", Send(0x10, False, b"\x05")),             # any white space splits
    (b" fdsend 123 1 12 " + b"AA " * 12, FdSend(0x123, False, 1, b"\xaa" * 12)),
    (b" open vcan0 ", Open("vcan0")), (b" echo ", Echo()),
    (b" rawmode ", Rawmode()), (b" bcmmode ", Bcmmode()),
])
def test_parse_command_reads_every_command_the_hub_serves(body, command):
    assert parse_command(command_tokens(body)) == command


@pytest.mark.parametrize("body, why", [
    (b" ", "empty command"), (b"", "empty command"),
    (b" send 123 1 \xff ", "non-ASCII command"),
])
def test_command_tokens_refuses_empty_and_non_ascii_bodies(body, why):
    with pytest.raises(Malformed, match=why):
        command_tokens(body)


@pytest.mark.parametrize("body, why", [
    (b" bogus ", "unknown command"), (b" echo now ", "unknown command"),
    (b" rawmode x ", "unknown command"), (b" frame 123 1.0 00 ", "unknown command"),
    (b" send ", "send needs an id and a length"), (b" send 123 ", "send needs an id"),
    (b" fdsend 123 0 ", "fdsend needs an id, flags and a length"),
    (b" fdsend 123 100 0 ", "bad FD flags '100'"),
    (b" fdsend 123 0 9 1 2 3 4 5 6 7 8 9 ", "length 9 not allowed"),
    (b" send 123 9 1 2 3 4 5 6 7 8 9 ", "length 9 not allowed"),
    (b" open ", "open needs one channel name"), (b" open a b ", "open needs one channel name"),
    (b" open " + b"x" * 65 + b" ", "at most 64 printable characters"),
    (b" open vcan\x000 ", "printable"),                 # no NUL or escape into logs (a fuzz find)
])
def test_parse_command_refuses_malformed_commands(body, why):
    with pytest.raises(Malformed, match=why):
        parse_command(command_tokens(body))


def test_a_frame_is_written_as_contiguous_upper_case_hex():
    assert frame_element(Send(0x123, False, b"\x1a\xff"), NS) == b"< frame 123 1712345678.123456 1AFF >"
    assert frame_element(Send(0x7FF, False, b""), NS) == b"< frame 7FF 1712345678.123456  >"
    assert frame_element(FdSend(0x1ABCDEF0, True, 5, b"\x01"), NS) == \
        b"< fdframe 1ABCDEF0 05 1712345678.123456 01 >"


@given(can_id=st.integers(0, 0x1FFFFFFF), extended=st.booleans(), data=st.binary(max_size=8))
def test_what_python_can_sends_parses_and_what_the_hub_sends_python_can_reads(can_id, extended,
                                                                              data):
    if not extended:
        can_id &= 0x7FF
    msg = can.Message(arbitration_id=can_id, is_extended_id=extended, data=data)
    text = pc_socketcand.convert_can_message_to_ascii_message(msg)
    (body,) = ElementReader().feed(text.encode("ascii"))
    frame = parse_command(command_tokens(body))
    assert frame == Send(can_id, extended, data)
    back = pc_socketcand.convert_ascii_message_to_can_message(frame_element(frame, NS).decode())
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data)) == (can_id, extended, data)
    assert back.timestamp == pytest.approx(1712345678.123456, abs=1e-6)


# ---- the element scanner -----------------------------------------------------

def test_elements_are_found_whatever_the_read_boundaries():
    stream = b"< open vcan0 >< rawmode >  < send 123 1 01 >"
    whole = ElementReader().feed(stream)
    assert whole == [b" open vcan0 ", b" rawmode ", b" send 123 1 01 "]
    for cut in range(1, len(stream)):
        r = ElementReader()
        assert r.feed(stream[:cut]) + r.feed(stream[cut:]) == whole, cut
    r = ElementReader()
    assert [item for byte in stream for item in r.feed(bytes([byte]))] == whole


def test_bytes_outside_elements_are_reported_as_garbage_in_stream_order():
    r = ElementReader()
    got = r.feed(b"junk< echo >more>\n< a < b >tail")
    assert got == ["garbage b'junk'", b" echo ", "garbage b'more>'", "garbage b'\\n< a '", b" b ",
                   "garbage b'tail'"]                   # no '<' in the tail: reported at once
    assert r.feed(b"x< ec") == ["garbage b'x'"]          # what precedes a '<' likewise
    assert r.feed(b"ho >") == [b" echo "]
    assert r.feed(b" \r\n\t ") == []                     # white space between elements is fine


def test_an_overlong_element_is_reported_once_and_its_tail_skipped():
    r = ElementReader()
    assert r.feed(b"<" + b"x" * (MAX_COMMAND - 1)) == []  # MAX_COMMAND bytes kept: still waiting
    assert r.feed(b"x") == [OVERLONG] and isinstance(OVERLONG, Overlong)
    assert r.pending == 0
    assert r.feed(b"y" * 5000) == []                      # the tail: not reported again
    assert r.feed(b" the end > < echo >") == [b" echo "]


def test_an_overlong_element_is_overlong_even_when_it_arrives_whole():
    """Whether an element is too long must not depend on how the reads cut it."""
    r = ElementReader()
    assert r.feed(b"<" + b"x" * (MAX_COMMAND - 1) + b">") == [b"x" * (MAX_COMMAND - 1)]
    assert r.feed(b"<" + b"x" * MAX_COMMAND + b">< echo >") == [OVERLONG, b" echo "]
    # cut short by a new '<': two overlong runs, as when they arrive one read each
    assert r.feed(b"<" + b"a" * MAX_COMMAND + b"<" + b"b" * MAX_COMMAND + b"< echo >") == \
        [OVERLONG, OVERLONG, b" echo "]


def test_after_an_overlong_element_a_new_one_may_begin_before_the_old_ones_end():
    r = ElementReader()
    r.feed(b"<" + b"x" * (MAX_COMMAND + 1))
    assert r.feed(b"zz < echo >") == [b" echo "]           # '<' before any '>': a new element


# ---- one client's handshake --------------------------------------------------

@pytest.fixture
def client():
    a, b = socket.socketpair()
    a.setblocking(False)
    yield Client(a, ("127.0.0.1", 4242), 7, out_limit=64)
    a.close()
    b.close()


def test_the_handshake_moves_nobus_bcm_raw_and_back(client):
    assert (client.state, client.name) == (NOBUS, "client 7 (127.0.0.1:4242)")
    assert client.command(b" echo ") == Echo() and client.state == NOBUS
    assert client.command(b" open vcan0 ") == Open("vcan0")
    assert (client.state, client.channel) == (BCM, "vcan0")
    assert client.command(b" send 1 0 ") == Send(1, False, b"") and client.state == BCM
    assert client.command(b" rawmode ") == Rawmode() and client.state == RAW
    assert client.command(b" rawmode ") == Rawmode() and client.state == RAW
    assert client.command(b" bcmmode ") == Bcmmode() and client.state == BCM


@pytest.mark.parametrize("body, why", [
    (b" send 123 0 ", "send before open: '< send 123 0 >'"),
    (b" send zz ", "send before open"),                # the state is checked before the syntax
    (b" fdsend 1 0 0 ", "fdsend before open"),
    (b" rawmode ", "rawmode before open"), (b" rawmode x ", "rawmode before open"),
    (b" bcmmode ", "bcmmode before open"),
])
def test_frames_and_modes_before_open_are_refused(client, body, why):
    with pytest.raises(Malformed, match=why):
        client.command(body)
    assert client.state == NOBUS


def test_a_second_open_is_an_unknown_command_and_changes_nothing(client):
    client.command(b" open vcan0 ")
    for body in (b" open vcan1 ", b" open a b "):
        with pytest.raises(Malformed, match=r"^unknown command: '< open"):
            client.command(body)
    assert (client.state, client.channel) == (BCM, "vcan0")


def test_a_client_queues_up_to_its_limit_and_writes_what_the_socket_takes(client):
    assert client.queue(b"x" * 60) and not client.queue(b"y" * 5) and client.queue(b"z" * 4)
    client.write_some()
    assert client.out == b""
    client.sock.close()
    assert client.closed


# ---- delivery on a channel ---------------------------------------------------

def test_a_frame_reaches_every_other_receiver_on_its_channel_only():
    pairs = [socket.socketpair() for _ in range(4)]
    try:
        a, b, c, other = (Client(p[0], ("h", i), i, out_limit=100) for i, p in enumerate(pairs))
        for x, ch in ((a, "vcan0"), (b, "vcan0"), (c, "vcan0"), (other, "vcan1")):
            x.command(f" open {ch} ".encode())
            x.command(b" rawmode ")
        bus = Bus()
        for x in (a, b, c, other, a):                      # a second join changes nothing
            bus.join(x)
        assert bus.listeners() == {"vcan0": 3, "vcan1": 1}
        bus.leave(c)
        assert bus.deliver(a, Send(0x10, False, b"\x01")) == [b]
        assert a.out == b"" and c.out == b"" and other.out == b""
        assert b.out.startswith(b"< frame 010 ") and b.out.endswith(b" 01 >")
        bus.leave(other)
        assert bus.listeners() == {"vcan0": 2}             # an empty channel ends
        assert bus.deliver(other, Send(1, False, b"")) == []  # nobody listens there
        for _ in range(5):                                  # b's queue fills up: dropped, counted
            bus.deliver(a, Send(0x10, False, b"\x01"))
        assert (bus.frames_received, bus.frames_relayed, bus.frames_dropped) == (7, 2, 4)  # 34-byte frames: two fit in 100
        assert len(b.out) <= 100
    finally:
        for p in pairs:
            p[0].close()
            p[1].close()
