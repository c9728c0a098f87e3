"""Tests of hil/links/can_hub/ (the package): the user-space socketcand-protocol virtual CAN bus.

Real sockets on 127.0.0.1, ephemeral ports, every wait bounded. The clients
are python-can's own ``socketcand`` interface (unchanged), a raw TCP client
that speaks the protocol by hand as the C firmware will, and python-can's
``can.logger`` tool as a subprocess.
"""
from __future__ import annotations

import os
import re
import selectors
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from pipebot.hil.links.can_hub import hub_options, serve
from pipebot.hil.links.can_hub.server import CanHub

HOST = "127.0.0.1"
FRAME_RE = re.compile(r"< frame ([0-9A-F]{3}|[0-9A-F]{8}) (\d+)\.(\d{6}) ((?:[0-9A-F]{2})*) >")


# ---- helpers -----------------------------------------------------------------

class RawClient:
    """A client that speaks the socketcand protocol by hand, as the C driver does."""

    def __init__(self, hub: CanHub, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(5.0)
        self.sock.connect((hub.host, hub.port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = bytearray()
        self.pos = 0  # start of the unread part of buf

    def send(self, text: str | bytes) -> None:
        self.sock.sendall(text.encode("ascii") if isinstance(text, str) else text)

    def element(self, timeout: float = 5.0) -> str | None:
        """The next ``< ... >`` element, or None if none arrives within ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            end = self.buf.find(b">", self.pos)
            if end >= 0:
                start = self.buf.find(b"<", self.pos, end)
                assert start >= 0 and not self.buf[self.pos:start].strip(), \
                    f"garbage from the hub: {bytes(self.buf[self.pos:end + 1])!r}"
                element = self.buf[start:end + 1].decode("ascii")
                self.pos = end + 1
                return element
            del self.buf[:self.pos]
            self.pos = 0
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                return None
            if not chunk:
                raise ConnectionError(f"hub closed the connection; buffered {bytes(self.buf)!r}")
            self.buf += chunk

    def expect(self, text: str, timeout: float = 5.0) -> None:
        got = self.element(timeout)
        assert got == text, f"expected {text!r}, got {got!r}"

    def handshake(self, channel: str = "vcan0") -> RawClient:
        self.expect("< hi >")
        self.send(f"< open {channel} >")
        self.expect("< ok >")
        self.send("< rawmode >")
        self.expect("< ok >")
        return self

    def close(self, reset: bool = False) -> None:
        if reset:  # abrupt: RST instead of FIN
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.sock.close()


@pytest.fixture
def hub():
    h = CanHub(HOST, 0)
    h.start(timeout=5.0)
    yield h
    t0 = time.monotonic()
    h.stop(timeout=5.0)
    assert time.monotonic() - t0 < 5.0


@pytest.fixture
def open_bus(hub):
    """Factory of python-can socketcand buses on the hub; all shut down at teardown."""
    buses: list[can.BusABC] = []

    def factory(channel: str = "vcan0", **kwargs) -> can.BusABC:
        bus = can.Bus(interface="socketcand", host=hub.host, port=hub.port, channel=channel,
                      **kwargs)
        buses.append(bus)
        return bus

    yield factory
    for bus in buses:
        bus.shutdown()


@pytest.fixture
def raw_client(hub):
    clients: list[RawClient] = []

    def factory(**kwargs) -> RawClient:
        c = RawClient(hub, **kwargs)
        clients.append(c)
        return c

    yield factory
    for c in clients:
        c.close()


def recv_all(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    """Receive ``n`` messages within ``timeout`` seconds (fewer if they do not come)."""
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        msg = bus.recv(timeout=left)
        if msg is not None:
            out.append(msg)
    return out


def same_frame(msg: can.Message, can_id: int, data: bytes, extended: bool) -> bool:
    return (msg.arbitration_id == can_id and bytes(msg.data) == data and msg.dlc == len(data)
            and msg.is_extended_id == extended and not msg.is_error_frame)


# ---- python-can to python-can ------------------------------------------------

def test_a_frame_reaches_the_other_client_and_is_not_echoed_to_its_sender(hub, open_bus):
    a, b = open_bus(), open_bus()
    assert hub.wait_for_listeners("vcan0", 2, timeout=5.0)
    frames = [(0x123, bytes([1, 2, 0xAB]), False), (0x1ABCDEF0, bytes(range(8)), True),
              (0x7FF, b"", False), (0x1, b"\x00", True)]
    t_sent = time.time()
    for can_id, data, ext in frames:
        a.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=ext))
    got = recv_all(b, len(frames), timeout=5.0)
    assert len(got) == len(frames)
    for msg, (can_id, data, ext) in zip(got, frames):
        assert same_frame(msg, can_id, data, ext), msg
        assert msg.is_rx and msg.channel == "vcan0"
        assert abs(msg.timestamp - t_sent) < 5.0  # the hub's wall clock, Unix seconds
    # socketcand semantics (CAN_RAW_RECV_OWN_MSGS off): the sender does not get its own frames.
    assert a.recv(timeout=0.3) is None
    # ... and it does get the others' frames.
    b.send(can.Message(arbitration_id=0x321, data=b"\x55", is_extended_id=False))
    (back,) = recv_all(a, 1, timeout=5.0)
    assert same_frame(back, 0x321, b"\x55", False)
    assert b.recv(timeout=0.3) is None
    s = hub.stats()
    assert (s.frames_received, s.frames_relayed, s.frames_dropped, s.errors) == (5, 5, 0, 0)


def test_a_frame_reaches_every_other_client(hub, open_bus):
    a, b, c = open_bus(), open_bus(), open_bus()
    assert hub.wait_for_listeners("vcan0", 3)
    a.send(can.Message(arbitration_id=0x42, data=b"\x01\x02", is_extended_id=False))
    for bus in (b, c):
        (msg,) = recv_all(bus, 1, timeout=5.0)
        assert same_frame(msg, 0x42, b"\x01\x02", False)
    assert a.recv(timeout=0.2) is None
    assert hub.stats().frames_relayed == 2


def test_a_burst_of_2000_frames_arrives_complete_and_in_order(hub, open_bus):
    a, b = open_bus(), open_bus()
    assert hub.wait_for_listeners("vcan0", 2)
    n = 2000
    for i in range(n):
        a.send(can.Message(arbitration_id=i & 0x7FF, data=struct.pack(">I", i) + b"\xA5",
                           is_extended_id=False))
    got = recv_all(b, n, timeout=30.0)
    assert len(got) == n
    assert [struct.unpack(">I", bytes(m.data[:4]))[0] for m in got] == list(range(n))
    assert all(m.arbitration_id == i & 0x7FF and m.dlc == 5 for i, m in enumerate(got))
    assert hub.stats().frames_dropped == 0


def test_channels_are_separate_buses(hub, open_bus):
    a0, b0 = open_bus("vcan0"), open_bus("vcan0")
    a1, b1 = open_bus("vcan1"), open_bus("vcan1")
    assert hub.wait_for_listeners("vcan0", 2) and hub.wait_for_listeners("vcan1", 2)
    a0.send(can.Message(arbitration_id=0x100, data=b"\x00", is_extended_id=False))
    a1.send(can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False))
    (m0,) = recv_all(b0, 1, timeout=5.0)
    (m1,) = recv_all(b1, 1, timeout=5.0)
    assert same_frame(m0, 0x100, b"\x00", False)
    assert same_frame(m1, 0x101, b"\x01", False)
    for bus in (a0, b0, a1, b1):
        assert bus.recv(timeout=0.2) is None
    assert hub.stats().listeners == {"vcan0": 2, "vcan1": 2}


# ---- the wire text a hand-written (C) client sees and writes -------------------

def test_raw_protocol_client_interoperates_with_python_can(hub, open_bus, raw_client):
    raw = raw_client()
    raw.expect("< hi >")                      # exactly this, first, on connect
    raw.send("< open vcan0 >")
    raw.expect("< ok >")
    raw.send("< rawmode >")
    raw.expect("< ok >")
    bus = open_bus()
    assert hub.wait_for_listeners("vcan0", 2)

    # python-can -> raw: the exact text of '< frame ... >'
    t0 = time.time()
    bus.send(can.Message(arbitration_id=0x123, data=b"\x01\xAB", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True))
    bus.send(can.Message(arbitration_id=0x5, data=bytes(range(0xF8, 0x100)), is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x5, data=b"\x0F", is_extended_id=True))
    texts = [raw.element(5.0) for _ in range(4)]
    ids_data = []
    for text in texts:
        m = FRAME_RE.fullmatch(text or "")
        assert m, f"not a socketcand frame line: {text!r}"
        assert abs(int(m[2]) + int(m[3]) / 1e6 - t0) < 5.0
        ids_data.append((m[1], m[4]))
    assert ids_data == [("123", "01AB"), ("1ABCDEF0", ""), ("005", "F8F9FAFBFCFDFEFF"),
                        ("00000005", "0F")]
    assert re.fullmatch(r"< frame 1ABCDEF0 \d+\.\d{6}  >", texts[1])  # DLC 0: two spaces

    # raw -> python-can, in the spellings a C driver may use
    raw.send("< send 7FF 3 0A 0b C >")                        # standard, mixed case, 1-digit
    raw.send("< send 1ABCDEF0 8 01 02 03 04 05 06 07 08 >")    # extended: 8 hex digits
    raw.send("< send 000 0 >")                                 # no data
    raw.send("< send 00000001 1 FF >")                          # extended id 1
    raw.send("< send 12 1 01 >< send 13 1 02 >")               # two in one write
    raw.send("< sen")                                          # one split across writes
    time.sleep(0.05)
    raw.send("d 14 1 03 >")
    expected = [(0x7FF, b"\x0A\x0B\x0C", False), (0x1ABCDEF0, bytes(range(1, 9)), True),
                (0x000, b"", False), (0x1, b"\xFF", True), (0x12, b"\x01", False),
                (0x13, b"\x02", False), (0x14, b"\x03", False)]
    got = recv_all(bus, len(expected), timeout=5.0)
    assert len(got) == len(expected)
    for msg, (can_id, data, ext) in zip(got, expected):
        assert same_frame(msg, can_id, data, ext), msg

    raw.send("< echo >")
    raw.expect("< echo >")
    assert raw.element(0.2) is None           # not its own frames back
    assert hub.stats().errors == 0


def test_handshake_may_be_pipelined_in_one_write(hub, raw_client):
    a, b = raw_client(), raw_client()
    for c in (a, b):
        c.expect("< hi >")
        c.send("< open vcan7 >< rawmode >")
        c.expect("< ok >")
        c.expect("< ok >")
    a.send("< send 1 0 >")
    assert FRAME_RE.fullmatch(b.element(5.0) or "")


def test_bcmmode_stops_reception_but_not_sending(hub, raw_client):
    a, b = raw_client().handshake(), raw_client().handshake()
    b.send("< bcmmode >")
    b.expect("< ok >")
    assert hub.wait_until(lambda s: s.listeners.get("vcan0") == 1)
    a.send("< send 100 0 >")
    b.send("< send 200 1 02 >")
    text = a.element(5.0)
    assert FRAME_RE.fullmatch(text) and " 200 " in text
    assert b.element(0.3) is None


def test_can_fd_frames_are_relayed_as_fdframe(hub, raw_client):
    a, b = raw_client().handshake(), raw_client().handshake()
    data = " ".join(f"{i:02X}" for i in range(64))
    a.send(f"< fdsend 1ABCDEF0 1 64 {data} >")
    text = b.element(5.0)
    assert re.fullmatch(r"< fdframe 1ABCDEF0 01 \d+\.\d{6} " + bytes(range(64)).hex().upper()
                        + " >", text), text


def test_python_can_handshake_survives_traffic_already_on_the_bus(hub, open_bus, raw_client):
    """python-can reads '< ok >' with one recv and needs it alone: the rawmode grace."""
    blaster = raw_client().handshake()
    stop = threading.Event()

    def blast() -> None:
        while not stop.is_set():
            blaster.send("< send 123 8 01 02 03 04 05 06 07 08 >" * 4)
            time.sleep(0.0005)

    t = threading.Thread(target=blast, daemon=True)
    t.start()
    try:
        for _ in range(10):
            bus = open_bus()       # raises CanError if a frame arrives with the '< ok >'
            msg = bus.recv(timeout=5.0)
            assert msg is not None and msg.arbitration_id == 0x123
    finally:
        stop.set()
        t.join(5.0)
    assert not t.is_alive()


# ---- robustness --------------------------------------------------------------

BAD_INPUT = [
    b"< send 123 9 1 2 3 4 5 6 7 8 9 >",    # DLC > 8
    b"< send 800 0 >",                      # standard id > 7FF
    b"< send 3FFFFFFF 0 >",                 # extended id > 1FFFFFFF
    b"< send 123 2 01 >",                   # fewer bytes than DLC
    b"< send 123 1 01 02 >",                # more bytes than DLC
    b"< send XYZ 1 00 >",                   # id not hex
    b"< send 123 1 100 >",                  # byte of three digits
    b"< send 123 x 00 >",                   # DLC not a number
    b"< send >",
    b"< fdsend 123 0 9 1 2 3 4 5 6 7 8 9 >",  # 9 is not an FD length
    b"< bogus >",
    b"< >",
    b"< open vcan1 >",                      # already open
    b"hello world\n",                       # no brackets at all
    b"< send 123 1 \xff >",                 # not ASCII
]
# An element that reaches MAX_COMMAND bytes costs its sender the connection:
# tests/test_can_hub_hostile.py.


def test_malformed_input_is_dropped_counted_and_disturbs_nobody(hub, open_bus, raw_client):
    a, b = open_bus(), open_bus()
    bad = raw_client().handshake()
    assert hub.wait_for_listeners("vcan0", 3)
    for i, junk in enumerate(BAD_INPUT):
        bad.send(junk)
        assert hub.wait_until(lambda s: s.errors == i + 1, timeout=5.0), (junk, hub.stats())
    bad.send("< send 321 1 77 >")             # a good command after all that
    (m,) = recv_all(b, 1, timeout=5.0)
    assert same_frame(m, 0x321, b"\x77", False)
    (m,) = recv_all(a, 1, timeout=5.0)
    assert same_frame(m, 0x321, b"\x77", False)
    a.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
    (m,) = recv_all(b, 1, timeout=5.0)
    assert same_frame(m, 0x10, b"\x01", False)
    # the offender is still served, and was sent nothing but frames (no '< error >',
    # which python-can would take for an error frame and fail to parse)
    assert re.fullmatch(r"< frame 010 \d+\.\d{6} 01 >", bad.element(5.0) or "")
    s = hub.stats()
    assert s.errors == len(BAD_INPUT) and s.disconnected == {}
    assert s.clients == 3 and s.frames_received == 2
    assert "vcan0" in s.listeners and s.last_error
    assert a.recv(timeout=0.2) is None and b.recv(timeout=0.2) is None


def test_commands_before_open_are_errors_not_crashes(hub, raw_client):
    c = raw_client()
    c.expect("< hi >")
    c.send("< send 123 0 >< rawmode >< frame 1 2 >")
    assert hub.wait_until(lambda s: s.errors == 3)
    c.send("< echo >")
    c.expect("< echo >")
    c.send("< open vcan0 >")
    c.expect("< ok >")


def test_clients_that_vanish_do_not_break_the_hub(hub, open_bus, raw_client):
    a, b = open_bus(), open_bus()
    # gone before reading '< hi >'
    RawClient(hub).close(reset=True)
    RawClient(hub).close()
    # gone in rawmode, with a reset
    raw_client().handshake().close(reset=True)
    # gone in the middle of a command
    half = raw_client().handshake()
    half.send("< send 123 2 0")
    half.close()
    # a listener that vanishes in the middle of a burst
    listener = raw_client().handshake()
    assert hub.wait_for_listeners("vcan0", 3)
    for i in range(200):
        a.send(can.Message(arbitration_id=0x200, data=struct.pack(">H", i), is_extended_id=False))
        if i == 100:
            listener.close(reset=True)
    got = recv_all(b, 200, timeout=10.0)
    assert [struct.unpack(">H", bytes(m.data))[0] for m in got] == list(range(200))
    assert hub.wait_until(lambda s: s.clients == 2 and s.listeners == {"vcan0": 2}, timeout=5.0), \
        hub.stats()
    b.send(can.Message(arbitration_id=0x7, data=b"", is_extended_id=False))
    (m,) = recv_all(a, 1, timeout=5.0)
    assert same_frame(m, 0x7, b"", False)
    assert hub.stats().clients_total == 7


@pytest.mark.alone
def test_a_client_that_does_not_read_loses_frames_and_slows_nobody():
    """A stalled receiver is dropped frames (counted), like a full socket receive queue."""
    with CanHub(HOST, 0, out_limit=8192) as hub:
        stalled = RawClient(hub, rcvbuf=2048).handshake()
        sender, reader = RawClient(hub).handshake(), RawClient(hub).handshake()
        sender.send("< echo >")
        sender.expect("< echo >")
        reader.send("< echo >")  # ends the rawmode grace of both
        reader.expect("< echo >")
        chunks, per_chunk = 300, 100
        seen = []
        t0 = time.monotonic()
        for k in range(chunks):
            sender.send("".join(f"< send 123 4 {i >> 24 & 255:02X} {i >> 16 & 255:02X} "
                                f"{i >> 8 & 255:02X} {i & 255:02X} >"
                                for i in range(k * per_chunk, (k + 1) * per_chunk)))
            for _ in range(per_chunk):
                text = reader.element(5.0)
                assert text is not None, f"reader starved after {len(seen)}: {hub.stats()}"
                seen.append(int(FRAME_RE.fullmatch(text)[4], 16))
        n = chunks * per_chunk
        assert seen == list(range(n))
        assert time.monotonic() - t0 < 60.0
        s = hub.stats()
        assert s.frames_received == n and s.frames_dropped > 0
        assert s.frames_relayed + s.frames_dropped == 2 * n
        assert [c.queued <= 8192 for c in hub.clients()] == [True] * 3
        for c in (stalled, sender, reader):
            c.close()


@pytest.mark.alone
def test_stop_closes_every_client_within_its_bound():
    hub = CanHub(HOST, 0)
    hub.start()
    clients = [RawClient(hub).handshake(f"vcan{i % 2}") for i in range(4)]
    t0 = time.monotonic()
    hub.stop(timeout=5.0)
    assert time.monotonic() - t0 < 2.0 and not hub.running
    for c in clients:
        c.sock.settimeout(5.0)
        assert c.sock.recv(100) == b""   # orderly close from the hub
        c.close()
    hub.stop()                           # idempotent
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection((HOST, hub.port), timeout=2.0)


def test_max_clients_is_a_bound_not_a_crash():
    """Past the cap with every client on a channel (none idle), a newcomer is told and refused
    (evictions: tests/test_can_hub_hostile.py, tests/test_can_hub_evict.py)."""
    with CanHub(HOST, 0, max_clients=2) as hub:
        a, b = RawClient(hub).handshake(), RawClient(hub).handshake()
        c = RawClient(hub)
        c.sock.settimeout(5.0)
        told = b""
        while chunk := c.sock.recv(100):
            told += chunk
        assert told == b"< error hub full: every node is active >"
        assert hub.wait_until(lambda s: s.rejected == 1 and s.clients == 2)
        for x in (a, b, c):
            x.close()


# ---- python-can's own logger -------------------------------------------------

def _tcp_queues(local: tuple[str, int], remote: tuple[str, int]) -> tuple[int, int] | None:
    """(tx_queue, rx_queue) of the IPv4 TCP socket local->remote, from /proc/net/tcp."""
    def hexaddr(addr: tuple[str, int]) -> str:
        return f"{socket.inet_aton(addr[0])[::-1].hex().upper()}:{addr[1]:04X}"

    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if f[1] == hexaddr(local) and f[2] == hexaddr(remote):
            tx, rx = f[4].split(":")
            return int(tx, 16), int(rx, 16)
    return None


@pytest.mark.alone
def test_python_can_logger_records_the_traffic_to_a_candump_log(hub, open_bus, tmp_path):
    log_file = tmp_path / "traffic.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0",
           "-f", str(log_file), "--bus-kwargs", f"host={hub.host}", f"port={hub.port}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        assert hub.wait_for_listeners("vcan0", 1, timeout=30.0), \
            f"logger did not connect: {proc.poll()} {hub.stats()}"
        (logger_peer,) = [c.peer for c in hub.clients() if c.mode == "raw"]
        sender = open_bus()
        frames = [(0x123, b"\x01\x02\x03", False), (0x1ABCDEF0, bytes(range(8)), True),
                  (0x7FF, b"", False)] + [(0x300 + i, bytes([i]), False) for i in range(50)]
        for can_id, data, ext in frames:
            sender.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=ext))
        assert hub.wait_until(lambda s: s.frames_relayed == len(frames), timeout=10.0)
        # Before SIGINT, let the logger read everything the hub sent it: the hub side
        # of its connection has nothing unacknowledged, the logger side nothing unread.
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            hub_side = _tcp_queues((hub.host, hub.port), logger_peer)
            logger_side = _tcp_queues(logger_peer, (hub.host, hub.port))
            if hub_side is None or logger_side is None:
                time.sleep(1.0)             # no /proc/net/tcp: just give it time
                break
            if hub_side[0] == 0 and logger_side[1] == 0:
                break
            time.sleep(0.02)
        time.sleep(0.3)                     # recv() returns buffered messages at once
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5.0)
    assert proc.returncode == 0, err.decode(errors="replace")
    assert b"Connected to SocketCanDaemonBus" in out
    with can.LogReader(str(log_file)) as reader:
        logged = list(reader)
    assert len(logged) == len(frames), log_file.read_text()[:2000]
    for msg, (can_id, data, ext) in zip(logged, frames):
        assert same_frame(msg, can_id, data, ext), msg
        assert msg.channel == "vcan0"
    assert re.search(r"^\(\d+\.\d{6}\) vcan0 1ABCDEF0#0001020304050607 R$", log_file.read_text(),
                     re.M)


# ---- the command line --------------------------------------------------------

def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    line = b""
    deadline = time.monotonic() + timeout
    while not line.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0 or not sel.select(left):
            break
        byte = os.read(proc.stdout.fileno(), 1)
        if not byte:
            break
        line += byte
    sel.close()
    return line.decode()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_prints_the_listening_line_serves_and_exits_0_on_signal(sig):
    proc = subprocess.Popen([sys.executable, "-m", "pipebot.hil.links.can_hub", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        line = _read_line(proc, timeout=20.0)
        m = re.fullmatch(r"can-hub listening on 127\.0\.0\.1:(\d+)\n", line)
        assert m, (line, proc.poll())
        port = int(m[1])
        a = can.Bus(interface="socketcand", host=HOST, port=port, channel="vcan0")
        b = can.Bus(interface="socketcand", host=HOST, port=port, channel="vcan0")
        try:
            a.send(can.Message(arbitration_id=0x55, data=b"\x01", is_extended_id=False))
            (msg,) = recv_all(b, 1, timeout=5.0)
            assert same_frame(msg, 0x55, b"\x01", False)
        finally:
            a.shutdown()
            b.shutdown()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5.0)
    assert proc.returncode == 0
    assert out == b""
    assert b"Traceback" not in err and b"1 frames received" in err


def test_cli_port_in_use_is_one_line_and_exit_2():
    with socket.create_server((HOST, 0)) as taken:
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "pipebot.hil.links.can_hub", "--port", str(port)],
                              capture_output=True, timeout=20.0)
    assert proc.returncode == 2
    assert proc.stdout == b""
    lines = proc.stderr.decode().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"can-hub: cannot listen on 127.0.0.1:{port}: ")
    assert lines[0].lower().endswith("address already in use")


def test_main_in_process_port_in_use(capsys):
    with socket.create_server((HOST, 0)) as taken:
        port = taken.getsockname()[1]
        assert serve.main(["--port", str(port)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "cannot listen" in err


def test_add_arguments_defines_host_and_port(capsys):
    import argparse

    parser = argparse.ArgumentParser()
    hub_options.add_arguments(parser)
    args = parser.parse_args(["--port", "0"])
    assert (args.host, args.port) == ("127.0.0.1", 0)
    with pytest.raises(SystemExit):
        parser.parse_args(["--port", "70000"])


# ---- latency (a sanity figure, not a benchmark) ---------------------------------

@pytest.mark.parametrize("tcp_tune", [False, True])
@pytest.mark.alone
def test_round_trip_latency_through_the_hub(hub, open_bus, tcp_tune):
    a, b = open_bus(tcp_tune=tcp_tune), open_bus(tcp_tune=tcp_tune)
    assert hub.wait_for_listeners("vcan0", 2)
    n = 500
    stop = threading.Event()
    failures: list[BaseException] = []

    def echo() -> None:
        try:
            while not stop.is_set():
                msg = b.recv(timeout=0.2)
                if msg is not None:
                    b.send(can.Message(arbitration_id=0x101, data=msg.data, is_extended_id=False))
        except BaseException as exc:  # reported by the main thread
            failures.append(exc)

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    rtts = []
    try:
        for i in range(n + 10):
            data = struct.pack(">I", i)
            t0 = time.perf_counter()
            a.send(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))
            reply = a.recv(timeout=2.0)
            rtts.append(time.perf_counter() - t0)
            assert reply is not None and bytes(reply.data) == data, (i, reply)
    finally:
        stop.set()
        t.join(5.0)
    assert not failures and not t.is_alive()
    rtts = rtts[10:]  # the first exchanges include the rawmode grace of the echoing client
    median = statistics.median(rtts)
    p99 = sorted(rtts)[int(0.99 * len(rtts))]
    print(f"\ncan-hub round trip (python-can <-> hub <-> python-can, tcp_tune={tcp_tune}, "
          f"{n} exchanges): median {median * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us")
    assert median < 0.020
