"""The CAN hub under hostile clients (issue 9): it keeps serving a well-behaved python-can client.

Real sockets on 127.0.0.1, the real hub (in this process, or ``python -m
hil.links.can_hub`` where its memory is measured), python-can's own
``socketcand`` interface as the well-behaved client. While each attack runs, a
python-can bus sends a frame every millisecond and another receives them: every
frame must arrive, each within a bound, and the hub's queues and buffers must
stay within theirs. Every wait is bounded.

The latency bounds are loose on purpose (the machine is shared, and the hub,
the attackers and the good client share one interpreter here); before the
fixes of issue 9, the cheapest junk delayed the good client's frames by a
median of 44-128 ms and up to 380 ms (benchmarks/bench_can_hub_hostile.py), the
rawmode-twice client killed the hub, and 64 idle connections locked every new
client out.
"""
from __future__ import annotations

import random
import re
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pipebot.hil.links.can_hub.element_reader import MAX_COMMAND
from pipebot.hil.links.can_hub.server import CanHub
from pipebot.hil.links.can_link import CanLink
from pipebot.hil.contract.run_errors import LinkError

HOST = "127.0.0.1"
FRAME_RE = re.compile(rb"< frame 321 \d+\.\d{6} ([0-9A-F]{8}) >")


# ---- the well-behaved client -------------------------------------------------

def good_traffic(hub_port: int, seconds: float, during: Callable[[], None] | None = None
                 ) -> tuple[int, list[float]]:
    """Send a frame a millisecond for ``seconds`` from one python-can bus to another.

    Returns
    -------
    (int, list of float)
        Frames sent, and the one-way latency in seconds of every frame received
        (within 2 s of the last send).
    """
    rx = can.Bus(interface="socketcand", host=HOST, port=hub_port, channel="vcan0", tcp_tune=True)
    tx = can.Bus(interface="socketcand", host=HOST, port=hub_port, channel="vcan0", tcp_tune=True)
    n = int(seconds * 1000)
    sent: list[float] = [0.0] * n
    got: dict[int, float] = {}
    done = threading.Event()

    def receive() -> None:
        deadline = time.monotonic() + seconds + 10.0
        while len(got) < n and time.monotonic() < deadline and not (done.is_set() and
                                                                     time.monotonic() > end + 2.0):
            msg = rx.recv(timeout=0.1)
            if msg is not None and msg.arbitration_id == 0x123:
                got.setdefault(struct.unpack(">I", bytes(msg.data))[0], time.perf_counter())

    try:
        end = float("inf")
        reader = threading.Thread(target=receive, daemon=True)
        reader.start()
        time.sleep(0.25)  # past the receiver's rawmode grace
        start = time.perf_counter()
        for i in range(n):
            while time.perf_counter() < start + i * 1e-3:
                time.sleep(2e-4)
            if during is not None and i == n // 2:
                during()
            sent[i] = time.perf_counter()
            tx.send(can.Message(arbitration_id=0x123, data=struct.pack(">I", i), is_extended_id=False))
        end = time.monotonic()
        done.set()
        reader.join(seconds + 15.0)
        assert not reader.is_alive()
    finally:
        tx.shutdown()
        rx.shutdown()
    return n, [got[i] - sent[i] for i in sorted(got)]


def assert_served(n: int, latencies: list[float], median_s: float = 0.010, max_s: float = 0.250) -> None:
    assert len(latencies) == n, f"{n - len(latencies)} of {n} frames lost"
    med, worst = statistics.median(latencies), max(latencies)
    print(f"\ngood client: {n} frames, latency median {med * 1e3:.2f} ms, "
          f"p99 {sorted(latencies)[int(0.99 * (n - 1))] * 1e3:.2f} ms, max {worst * 1e3:.1f} ms")
    assert med < median_s and worst < max_s, (med, worst)


# ---- attackers: threads that reconnect whenever the hub drops them ------------

class Attacker:
    """Runs ``step(sock)`` over and over on a connection, reconnecting when the hub drops it."""

    def __init__(self, port: int, step: Callable[[socket.socket], None], hello: bytes = b"",
                 count: int = 1) -> None:
        self.port, self.step, self.hello = port, step, hello
        self.stop = threading.Event()
        self.connections = 0
        self.threads = [threading.Thread(target=self._run, daemon=True) for _ in range(count)]

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                with socket.create_connection((HOST, self.port), timeout=2.0) as s:
                    self.connections += 1
                    s.sendall(self.hello)
                    while not self.stop.is_set():
                        self.step(s)
            except OSError:  # dropped by the hub (reset, broken pipe, timeout): come back
                time.sleep(0.001)

    def __enter__(self) -> Attacker:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(10.0)
        assert not any(t.is_alive() for t in self.threads)


def _drain(s: socket.socket) -> None:
    """Read what the hub said without blocking (``< hi >``, ``< ok >``), so that it never stalls."""
    s.setblocking(False)
    try:
        while s.recv(65536):
            pass
    except BlockingIOError:
        pass
    finally:
        s.settimeout(2.0)


LINE = b"< send " + b"A" * (1 << 20) + b" >"      # a 1 MiB element
BRACKETS = b"< >><x>" * 8192                       # an error every 2.7 bytes: the dearest junk
BINARY = random.Random(9).randbytes(1 << 16)        # 64 KiB of random bytes


def _sender(junk: bytes) -> Callable[[socket.socket], None]:
    def step(s: socket.socket) -> None:
        _drain(s)
        s.sendall(junk)
    return step


@pytest.fixture
def hub():
    h = CanHub(HOST, 0)
    h.start(timeout=5.0)
    yield h
    h.stop(timeout=5.0)


# ---- 1. rawmode twice (it killed the serving thread) --------------------------

SEQUENCES = [
    [b"< open vcan0 >< rawmode >< rawmode >", b"x"],
    [b"< open vcan0 >< rawmode >< rawmode >", None],            # None: close
    [b"< open vcan0 >< rawmode >< rawmode >< rawmode >", b"< echo >", None],
    [b"< open vcan0 >< rawmode >", b"< rawmode >", b"< bcmmode >< rawmode >", b"x", None],
    [b"< open vcan0 >< rawmode >< bcmmode >< rawmode >< rawmode >", None],
]


@pytest.mark.parametrize("sequence", SEQUENCES)
@pytest.mark.alone
def test_rawmode_twice_within_the_grace_costs_nothing_and_the_hub_serves_on(hub, sequence):
    s = socket.create_connection((HOST, hub.port), timeout=2.0)
    for part in sequence:
        if part is None:
            s.close()
        else:
            s.sendall(part)
            time.sleep(0.01)  # well within the 0.1 s rawmode grace
    time.sleep(0.2)           # past every grace: the hold timers have run
    assert hub.running, hub.stats().last_error
    assert_served(*good_traffic(hub.port, 0.3))
    if s.fileno() >= 0:       # the client itself is still served and receives the frames
        s.settimeout(2.0)
        data = b""
        while data.count(b"< frame 123 ") < 300:
            chunk = s.recv(65536)
            assert chunk, data[-200:]
            data += chunk
        assert hub.wait_until(lambda st: st.listeners == {"vcan0": 1}), hub.stats()
        s.close()


ACTIONS = st.lists(st.sampled_from([
    b"< open vcan0 >", b"< rawmode >", b"< rawmode >", b"< bcmmode >", b"< echo >",
    b"< send 123 1 01 >", b"< send >", b"x", b"<", b">", "sleep", "sleep", "close"]), max_size=10)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(actions=ACTIONS)
def test_any_handshake_order_costs_at_most_that_client(hub, actions):
    """Commands in any order, pipelined or not, with pauses within the grace and a close anywhere."""
    s = socket.create_connection((HOST, hub.port), timeout=2.0)
    pending = b""
    for action in actions + ["close"]:
        if action == "sleep":
            if pending:
                s.sendall(pending)
                pending = b""
            time.sleep(0.03)
        elif action == "close":
            if pending:
                s.sendall(pending)
            s.close()
            break
        else:
            pending += action
    probe = socket.create_connection((HOST, hub.port), timeout=2.0)
    try:
        probe.sendall(b"< echo >")
        data = b""
        while b"< echo >" not in data:
            chunk = probe.recv(100)
            assert chunk, (actions, hub.stats().last_error)
            data += chunk
    finally:
        probe.close()
    assert hub.running


# ---- 2. junk: 1 MiB lines, random bytes, brackets ------------------------------

@pytest.mark.parametrize("kind, junk, hello, reason", [
    ("1 MiB lines", LINE, b"< open vcan0 >", "overlong element"),
    ("binary", BINARY, b"", None),
    ("brackets", BRACKETS, b"< open vcan0 >", "too many errors"),
])
@pytest.mark.alone
def test_junk_costs_its_sender_the_connection_and_delays_the_others_by_a_bound(hub, kind, junk,
                                                                               hello, reason):
    with Attacker(hub.port, _sender(junk), hello, count=2) as attacker:
        assert hub.wait_until(lambda s: sum(s.disconnected.values()) >= 2, timeout=10.0), hub.stats()
        peak = []
        n, lat = good_traffic(hub.port, 1.5, during=lambda: peak.append(hub.stats()))
    s = hub.stats()
    assert_served(n, lat)
    assert attacker.connections >= 2 and hub.running
    if reason is not None:
        assert s.disconnected.get(reason, 0) >= 2, s.disconnected
    else:  # random bytes: an overlong run or an error burst, whichever comes first
        assert set(s.disconnected) <= {"overlong element", "too many errors"} and s.disconnected
    assert peak[0].buffered <= peak[0].clients * MAX_COMMAND
    assert s.frames_received >= n and s.frames_dropped == 0


# ---- 3. idle connections -------------------------------------------------------

@pytest.mark.alone
def test_hundreds_of_idle_connections_lock_nobody_out_and_are_closed_within_the_timeout():
    """The pending pool (apart from the 64 nodes) evicts the oldest connection still before ``open``
    when full; idle ones time out."""
    with CanHub(HOST, 0, handshake_timeout=1.0) as hub:
        idle = [socket.create_connection((HOST, hub.port), timeout=5.0) for _ in range(300)]
        t0 = time.monotonic()
        assert_served(*good_traffic(hub.port, 0.5))
        for s in idle:  # every idle one is closed by the hub: evicted, or timed out after 1 s
            s.settimeout(max(0.1, t0 + 3.0 - time.monotonic()))
            data = b""
            while chunk := s.recv(100):
                data += chunk
            assert data in (b"", b"< hi >")
            s.close()
        assert time.monotonic() - t0 < 3.0
        s = hub.stats()
        assert s.disconnected.get("evicted", 0) + s.disconnected.get("handshake timeout", 0) == 300
        assert s.disconnected.get("handshake timeout", 0) >= 60 and s.rejected == 0
        assert s.clients == 0


def test_past_the_cap_the_newest_unopened_connection_evicts_the_oldest():
    with CanHub(HOST, 0, max_clients=3, max_pending=2) as hub:
        node = socket.create_connection((HOST, hub.port), timeout=5.0)
        node.sendall(b"< open vcan0 >")
        assert hub.wait_until(lambda s: any(c.mode == "bcm" for c in hub.clients()))
        a = socket.create_connection((HOST, hub.port), timeout=5.0)
        b = socket.create_connection((HOST, hub.port), timeout=5.0)
        assert hub.wait_until(lambda s: s.clients == 3)
        c = socket.create_connection((HOST, hub.port), timeout=5.0)
        assert hub.wait_until(lambda s: s.disconnected == {"evicted": 1} and s.clients == 3)
        assert a.recv(100) == b"< hi >" and a.recv(100) == b""          # the oldest went
        for s, expected in ((b, b"< hi >< echo >"), (c, b"< hi >< echo >"),
                            (node, b"< hi >< ok >< echo >")):         # the node stays
            s.sendall(b"< echo >")
            data = b""
            while data != expected:
                chunk = s.recv(100)
                assert chunk, data
                data += chunk
        for s in (node, a, b, c):
            s.close()


# ---- 4. a client that never reads ------------------------------------------------

@pytest.mark.alone
def test_a_client_that_never_reads_loses_the_newest_frames_counted_and_memory_stays_bounded():
    out_limit = 1 << 16
    with CanHub(HOST, 0, out_limit=out_limit) as hub:
        stalled = []
        for _ in range(16):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
            s.settimeout(5.0)
            s.connect((HOST, hub.port))
            s.sendall(b"< open vcan0 >< rawmode >")
            stalled.append(s)
        assert hub.wait_for_listeners("vcan0", 16)
        flood = socket.create_connection((HOST, hub.port), timeout=5.0)
        flood.sendall(b"< open vcan0 >")
        total = 10000

        def send_flood() -> None:  # 5,000 frames/s, beside the good client's 1,000: a reader keeps up
            for k in range(0, total, 50):
                flood.sendall(b"".join(b"< send 321 4 %02X %02X %02X %02X >" % tuple(struct.pack(">I", i))
                                       for i in range(k, k + 50)))
                time.sleep(0.01)

        flooder = threading.Thread(target=send_flood, daemon=True)
        flooder.start()
        n, lat = good_traffic(hub.port, 1.0)
        flooder.join(30.0)
        assert not flooder.is_alive()
        assert hub.wait_until(lambda s: s.frames_received == total + n and s.clients == 17,
                              timeout=30.0), hub.stats()
        s = hub.stats()
        infos = [c for c in hub.clients() if c.mode == "raw"]
        assert len(infos) == 16 and all(c.queued <= out_limit for c in infos)
        assert s.queued <= 16 * out_limit and s.buffered <= s.clients * MAX_COMMAND
        # (each holds at most 64 KiB here and ~130 KiB in the kernel: ~5,000 of the 11,000 frames)
        assert all(c.dropped > 2000 for c in infos) and sum(c.dropped for c in infos) == s.frames_dropped
        assert s.disconnected == {}
        assert_served(n, lat)
        # Newest dropped: what a stalled client reads first is the start of the stream, in order.
        stalled[0].settimeout(2.0)
        data = b""
        while data.count(b">") < 200:
            data += stalled[0].recv(65536)
        first = [int(m, 16) for m in FRAME_RE.findall(data)][:100]
        assert first == list(range(100))
        for x in stalled + [flood]:
            x.close()


# ---- 5. the hub's memory as a process, under every attack at once ------------------

def _rss_kib(pid: int) -> tuple[int, int]:
    text = Path(f"/proc/{pid}/status").read_text()
    return tuple(int(re.search(rf"^{k}:\s+(\d+) kB", text, re.M)[1]) for k in ("VmRSS", "VmHWM"))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to read the hub's RSS")
@pytest.mark.alone
def test_the_hub_process_stays_within_its_memory_bound_under_every_attack_at_once():
    hub = subprocess.Popen([sys.executable, "-m", "pipebot.hil.links.can_hub", "--port", "0"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stalled: list[socket.socket] = []
    try:
        port = int(re.search(r":(\d+)$", hub.stdout.readline().strip())[1])
        base_rss, _ = _rss_kib(hub.pid)
        idle = [socket.create_connection((HOST, port), timeout=5.0) for _ in range(200)]
        for _ in range(16):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
            s.connect((HOST, port))
            s.sendall(b"< open vcan0 >< rawmode >")
            stalled.append(s)
        flood = b"".join(b"< send 321 8 %02X 01 02 03 04 05 06 07 >" % (i & 255) for i in range(100))
        with Attacker(port, _sender(LINE), b"< open vcan0 >"), \
                Attacker(port, _sender(BINARY)), Attacker(port, _sender(BRACKETS)), \
                Attacker(port, lambda s: (s.sendall(flood), time.sleep(0.005)), b"< open vcan0 >"):
            n, lat = good_traffic(port, 2.0)
            rss, hwm = _rss_kib(hub.pid)
        print(f"\nhub RSS {base_rss / 1024:.1f} MiB idle, {rss / 1024:.1f} MiB under attack "
              f"(peak {hwm / 1024:.1f} MiB)")
        # 16 stalled clients x 256 KiB queues = 4 MiB, 1 KiB of element and 4 KiB read per client,
        # and the interpreter's own churn: 24 MiB over the idle hub is a generous bound.
        assert hwm - base_rss < 24 * 1024, (base_rss, hwm)
        assert_served(n, lat, median_s=0.020)
        for s in idle:
            s.close()
        assert hub.poll() is None
    finally:
        for s in stalled:
            s.close()
        hub.terminate()
        out, err = hub.communicate(timeout=10.0)
    assert hub.returncode == 0 and "Traceback" not in err, err[-2000:]
    assert re.search(r"can-hub stopped: .* closed by the hub: \d+", err), err[-500:]


# ---- 6. what the harness sees when the hub goes ----------------------------------

def test_a_broken_hub_connection_is_one_line_for_the_harness():
    """python-can pastes a traceback into its CanError; the link's error is one line."""
    with socket.create_server((HOST, 0)) as server:
        port = server.getsockname()[1]

        def serve() -> None:  # the socketcand handshake, then a reset while the link reads
            conn, _ = server.accept()
            with conn:
                conn.sendall(b"< hi >")
                assert conn.recv(100) == b"< open vcan0 >"
                conn.sendall(b"< ok >")
                assert conn.recv(100) == b"< rawmode >"
                conn.sendall(b"< ok >")
                time.sleep(0.2)
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))

        t = threading.Thread(target=serve, daemon=True)
        t.start()
        link = CanLink(can.Bus(interface="socketcand", host=HOST, port=port, channel="vcan0"))
        try:
            with pytest.raises(LinkError) as recv_error:
                link.recv(timeout=5.0)
            t.join(5.0)
            with pytest.raises(LinkError) as send_error:
                for _ in range(100):  # the first send after a reset may still be taken by the kernel
                    link.send(0x100, b"\x01")
                    time.sleep(0.01)
        finally:
            link.close()
    for e in (recv_error.value, send_error.value):
        text = str(e)
        assert "\n" not in text and "Traceback" not in text and "File " not in text, text
    assert str(recv_error.value).startswith("CAN receive failed: ")
    assert "reset" in str(recv_error.value).lower()
    assert str(send_error.value).startswith("CAN send failed: ")


@pytest.mark.alone
def test_an_internal_error_serving_one_client_costs_that_client_only(hub, monkeypatch):
    """A bug in serving one client (injected: a command that raises) closes it, not the bus."""
    from pipebot.hil.links.can_hub import client as client_module

    real = client_module.Client.command

    def command(self, body):  # the stand-in for an unknown bug, triggered by one client only
        if body == b" echo boom ":
            raise RuntimeError("injected")
        return real(self, body)

    monkeypatch.setattr(client_module.Client, "command", command)
    bad = socket.create_connection((HOST, hub.port), timeout=5.0)
    bad.sendall(b"< echo boom >")
    assert hub.wait_until(lambda s: s.disconnected == {"internal error": 1}, timeout=5.0)
    assert hub.running
    assert_served(*good_traffic(hub.port, 0.3))
    bad.close()
