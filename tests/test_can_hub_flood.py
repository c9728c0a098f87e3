"""The CAN hub under a connection flood (issue 17): good python-can clients still get in.

Before issue 17, one local process opening connections as fast as it could (thousands a second,
sending nothing) made most good python-can connects fail (benchmarks/can_hub_flood.py: 6-35 %
succeeded): the 64 places were shared by the nodes and the connections before ``open``, and each
new flood connection evicted the oldest of those, often a good client whose ``< open >`` had
arrived but not been read. Now the connections before ``open`` have a pool of their own, and
before one is evicted what it sent is read.

Real sockets on 127.0.0.1: the hub in this process, the flood in another (non-blocking connects paced at
FLOOD_RATE a second, each closed ~64 connects later or left open), python-can's own ``socketcand``
interface as the good client. A good connect must finish within 5 s (python-can itself waits
without a bound); the bound on the fraction is loose (95 %) because the machine is shared, and the
flood's own rate is measured and must be a real flood.
"""
from __future__ import annotations

import collections
import os
import re
import socket
import subprocess
import sys
import time

import can
import pytest

from pipebot.hil.links.can_hub.server import CanHub

HOST = "127.0.0.1"
CONNECT_BOUND_S = 5.0
FLOOD_RATE = 6000.0
"""Connects a second the flood is paced at: above the issue's 5,000. Unpaced, one process here makes ~29,000 a
second on an idle machine; the hub (one Python thread) then lets 65-70 % of good connects in within 5 s, the
rest wait out SYN retransmissions at a full accept queue (benchmarks/can_hub_flood.py measures both)."""

FLOOD = r"""
import collections, signal, socket, sys, time
port, keep, rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
held = collections.deque()
made, t0, ready = 0, time.monotonic(), False
while not stop and time.monotonic() - t0 < 300:
    s = socket.socket()
    s.setblocking(False)
    if s.connect_ex(("127.0.0.1", port)) not in (0, 115):
        s.close()
        continue
    made += 1
    ahead = made / rate - (time.monotonic() - t0)
    if ahead > 0.001:  # paced at `rate` connects a second (the issue's flood: >= 5,000 a second)
        time.sleep(ahead)
    held.append(s)
    while len(held) > keep:
        held.popleft().close()
    if not ready and time.monotonic() - t0 > 0.5:
        print("ready", flush=True)
        ready = True
print(f"made {made} in {time.monotonic() - t0:.3f}", flush=True)
"""


def _good_connects(port: int, n: int) -> tuple[int, collections.Counter]:
    ok, why = 0, collections.Counter()
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(CONNECT_BOUND_S)  # python-can's socket has no bound of its own
    try:
        for _ in range(n):
            t0 = time.monotonic()
            try:
                bus = can.Bus(interface="socketcand", host=HOST, port=port, channel="vcan0", tcp_tune=True)
            except Exception as exc:  # noqa: BLE001 - what the test counts: a failed good connect
                why[f"{type(exc).__name__}: {str(exc)[:60]}"] += 1
                continue
            bus.shutdown()
            if time.monotonic() - t0 <= CONNECT_BOUND_S:
                ok += 1
            else:
                why["slower than 5 s"] += 1
    finally:
        socket.setdefaulttimeout(previous)
    return ok, why


@pytest.mark.alone
@pytest.mark.parametrize("kind, keep", [("close", 64), ("leave", 2000)])
def test_good_python_can_connects_succeed_under_a_connection_flood(kind, keep):
    n = 40
    with CanHub(HOST, 0) as hub:
        flood = subprocess.Popen([sys.executable, "-c", FLOOD, str(hub.port), str(keep), str(FLOOD_RATE)],
                                 stdout=subprocess.PIPE, text=True)
        try:
            assert flood.stdout.readline().strip() == "ready"
            ok, why = _good_connects(hub.port, n)
            s = hub.stats()
        finally:
            flood.terminate()
            out = flood.communicate(timeout=30.0)[0]
        m = re.search(r"made (\d+) in ([\d.]+)", out)
        rate = int(m[1]) / float(m[2])
        print(f"\n{kind} flood: {rate:.0f} connects/s, hub accepted {s.clients_total}, "
              f"{s.disconnected}; {ok} of {n} good connects succeeded {dict(why)}")
        assert rate > 0.8 * FLOOD_RATE or rate > 2000, f"not a flood: {rate:.0f} connects/s"
        assert ok >= 0.95 * n, (ok, dict(why))
        assert s.pending <= 1024 and s.rejected == 0



def _read(s: socket.socket, n: int, timeout: float) -> bytes:
    """Up to ``n`` bytes, whatever arrives within ``timeout``."""
    deadline, got = time.monotonic() + timeout, b""
    while len(got) < n and (left := deadline - time.monotonic()) > 0:
        s.settimeout(left)
        try:
            chunk = s.recv(n - len(got))
        except TimeoutError:
            break
        if not chunk:
            break
        got += chunk
    return got


def _cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


HUB_WITH_FEW_DESCRIPTORS = r"""
import resource, sys
resource.setrlimit(resource.RLIMIT_NOFILE, (int(sys.argv[1]), resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
from pipebot.hil.links.can_hub.serve import main
sys.exit(main(["--port", "0"]))
"""


@pytest.mark.alone
@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="reads the hub's CPU time from /proc")
def test_out_of_descriptors_the_hub_pauses_accepting_serves_its_nodes_and_recovers():
    """``accept`` failing with EMFILE must neither kill the hub nor spin it (the listener stays ready)."""
    hub = subprocess.Popen([sys.executable, "-c", HUB_WITH_FEW_DESCRIPTORS, "40"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    nodes: list[socket.socket] = []
    try:
        port = int(re.search(r":(\d+)$", hub.stdout.readline().strip())[1])
        for _ in range(45):            # more than the hub has descriptors for; each opens a channel
            s = socket.create_connection((HOST, port), timeout=5.0)
            s.sendall(b"< open vcan0 >")
            nodes.append(s)
        time.sleep(1.0)                # those the hub took have said `< hi >< ok >`; the rest wait in the backlog
        said = [_read(s, 12, 0.2) for s in nodes]
        served = [x == b"< hi >< ok >" for x in said]
        assert 10 <= sum(served) and said.count(b"") >= 1, said
        assert said.count(b"< hi >") <= 2, said  # before open: evicted for a descriptor only if its open was not there
        cpu0, t0 = _cpu_s(hub.pid), time.monotonic()
        time.sleep(2.0)                # the backlog is not empty and accept fails: no busy loop
        used = _cpu_s(hub.pid) - cpu0
        assert used < 0.1 * (time.monotonic() - t0), f"the hub spun: {used:.2f} s of CPU"
        first = nodes[served.index(True)]
        first.settimeout(5.0)
        first.sendall(b"< echo >")
        assert first.recv(100) == b"< echo >"
        waiting = nodes[said.index(b"")]
        for s, ok in zip(nodes, served):
            if ok:
                s.close()              # descriptors free again: the waiting ones get in
        assert _read(waiting, 12, 5.0) == b"< hi >< ok >"
        assert hub.poll() is None
    finally:
        for s in nodes:
            s.close()
        hub.terminate()
        err = hub.communicate(timeout=10.0)[1]
    assert "Traceback" not in err and "accept failed" in err, err[-1000:]
