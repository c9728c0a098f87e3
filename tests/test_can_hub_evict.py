"""A full CAN hub (issue 17): a newcomer evicts the idle node silent the longest, told and counted.

Before issue 17, 64 connections that had sent ``< open vcan0 >`` locked every newcomer out for as
long as they stayed (docs/can-hub.md said so). Now a node is *idle* once it has sent no
well-formed command for ``idle_after`` seconds (10 s by default; frames and ``< echo >`` count,
junk does not); when ``max_clients`` nodes are open and a newcomer opens a channel, the node idle
the longest is told ``< error idle node evicted: the hub is full >`` and closed (counted as
``disconnected["evicted idle"]``); if none is idle the newcomer is told
``< error hub full: every node is active >`` and closed, as before (counted in ``rejected``).

Real sockets on 127.0.0.1: clients speaking the protocol by hand, and python-can's own
``socketcand`` interface. The waits for idleness are lower bounds (a sleep past ``idle_after``),
and an active node is one that sent a command well within ``idle_after``, so a slow machine
cannot turn one into the other. Every wait is bounded.
"""
from __future__ import annotations

import socket
import time

import can
import pytest

from pipebot.hil.links.can_hub.server import CanHub

HOST = "127.0.0.1"
EVICTED = b"< error idle node evicted: the hub is full >"
FULL = b"< error hub full: every node is active >"


class Node:
    """A client that speaks the protocol by hand, reading exactly what it expects."""

    def __init__(self, hub: CanHub, open_channel: bool = True) -> None:
        self.sock = socket.create_connection((HOST, hub.port), timeout=5.0)
        self.expect(b"< hi >")
        if open_channel:
            self.sock.sendall(b"< open vcan0 >")
            self.expect(b"< ok >")

    def expect(self, text: bytes) -> None:
        got = b""
        while len(got) < len(text):
            chunk = self.sock.recv(len(text) - len(got))
            assert chunk, f"closed after {got!r}, expected {text!r}"
            got += chunk
        assert got == text

    def echo(self) -> None:
        self.sock.sendall(b"< echo >")
        self.expect(b"< echo >")

    def rest(self) -> bytes:
        """Everything until the hub closes the connection (bounded by the socket's timeout)."""
        got = b""
        while chunk := self.sock.recv(4096):
            got += chunk
        return got

    def close(self) -> None:
        self.sock.close()


def test_a_newcomer_evicts_the_node_idle_the_longest_which_is_told_and_counted():
    with CanHub(HOST, 0, max_clients=3, idle_after=0.5) as hub:
        a, b, c = Node(hub), Node(hub), Node(hub)
        a.echo()                       # b is now the one silent the longest, then c, then a
        c.echo()
        a.echo()
        time.sleep(0.7)                # all three idle: past idle_after
        assert min(x.idle_s for x in hub.clients()) >= 0.5
        d = Node(hub)                  # its open needs room: b goes
        assert b.rest() == EVICTED
        for node in (a, c, d):         # the others are served as before
            node.echo()
        s = hub.stats()
        assert s.disconnected == {"evicted idle": 1} and s.rejected == 0
        assert s.clients == 3 and s.pending == 0
        assert "evicted idle" in (s.last_error or "")
        for node in (a, b, c, d):
            node.close()


def test_junk_is_not_a_sign_of_life():
    with CanHub(HOST, 0, max_clients=2, idle_after=0.5) as hub:
        a, b = Node(hub), Node(hub)
        b.echo()                       # a is the one silent the longest
        time.sleep(0.7)
        a.sock.sendall(b"junk")        # garbage, counted as an error: not a command
        assert hub.wait_until(lambda s: s.errors == 1)
        c = Node(hub)
        assert a.rest() == EVICTED
        b.echo()
        c.echo()
        assert hub.stats().disconnected == {"evicted idle": 1}
        for node in (a, b, c):
            node.close()


def test_a_full_house_of_active_nodes_refuses_the_newcomer_told_and_counted():
    with CanHub(HOST, 0, max_clients=2, idle_after=30.0) as hub:
        a, b = Node(hub), Node(hub)
        late = socket.create_connection((HOST, hub.port), timeout=5.0)
        told = b""
        while chunk := late.recv(4096):
            told += chunk
        assert told == FULL            # at its connect: no `< hi >`, the reason instead
        a.echo()
        b.echo()
        s = hub.stats()
        assert s.rejected == 1 and s.disconnected == {} and s.clients == 2
        for x in (a, b):
            x.close()
        late.close()


def test_an_open_is_refused_if_the_idle_nodes_came_back_to_life_in_the_meantime():
    with CanHub(HOST, 0, max_clients=2, idle_after=2.0) as hub:
        a, b = Node(hub), Node(hub)
        time.sleep(2.2)                # both idle: a newcomer is let in (it may evict one)...
        c = Node(hub, open_channel=False)
        a.echo()                       # ...but both speak again before it opens
        b.echo()
        c.sock.sendall(b"< open vcan0 >")
        assert c.rest() == FULL
        a.echo()
        b.echo()
        s = hub.stats()
        assert s.rejected == 1 and s.disconnected == {} and s.clients == 2
        for x in (a, b, c):
            x.close()


def test_pending_connections_do_not_take_the_nodes_places():
    """Before issue 17 the 64 places were shared: 64 connections that said nothing filled them."""
    with CanHub(HOST, 0, max_clients=2) as hub:
        silent = [Node(hub, open_channel=False) for _ in range(20)]
        a, b = Node(hub), Node(hub)    # two nodes, beside 20 connections before open
        a.sock.sendall(b"< rawmode >")
        a.expect(b"< ok >")
        assert hub.wait_until(lambda s: s.clients == 22 and s.pending == 20)
        assert hub.stats().disconnected == {} and hub.stats().rejected == 0
        for x in (*silent, a, b):
            x.close()


def test_sixty_four_idle_python_can_buses_no_longer_lock_a_newcomer_out():
    """The documented lock-out of issue 9: 64 python-can buses on vcan0 that say nothing."""
    with CanHub(HOST, 0, idle_after=1.0) as hub:
        buses = [can.Bus(interface="socketcand", host=HOST, port=hub.port, channel="vcan0")
                 for _ in range(64)]
        try:
            assert hub.wait_until(lambda s: s.clients == 64 and s.listeners.get("vcan0") == 64, 10.0)
            time.sleep(1.2)            # every one idle
            newcomer = can.Bus(interface="socketcand", host=HOST, port=hub.port, channel="vcan0")
            buses.append(newcomer)
            s = hub.stats()
            assert s.disconnected == {"evicted idle": 1} and s.rejected == 0 and s.clients == 64
            # The evicted bus (the first, silent the longest) hears why: python-can's recv raises
            # on the `< error ... >`, the one sign of the close it can give.
            with pytest.raises(can.CanError, match="idle"):
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline:
                    buses[0].recv(timeout=0.1)
            # The newcomer is a node like any other: a frame from it reaches the others.
            newcomer.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            msg = buses[1].recv(timeout=5.0)
            assert msg is not None and msg.arbitration_id == 0x123
        finally:
            for bus in buses:
                bus.shutdown()
