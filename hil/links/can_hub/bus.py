"""Delivery: every frame a client sends reaches every *other* rawmode client on its channel.

Each channel name is its own bus; a channel exists while somebody listens on
it. Own frames are not echoed: real socketcand opens one ``CAN_RAW`` socket
per client, and SocketCAN's defaults (``CAN_RAW_LOOPBACK`` on,
``CAN_RAW_RECV_OWN_MSGS`` off) deliver a frame to every other socket on the
interface but not back to the one that sent it. All receivers see the frames
of a channel in one order, the order the hub read them, as nodes on a real
bus do (the hub's single serving thread gives that order without locks).
"""
from __future__ import annotations

import time

from pipebot.hil.links.can_hub.client import Client
from pipebot.hil.links.can_hub.protocol import FdSend, Send, frame_element


class Bus:
    """The channels and their rawmode receivers, and the frame counters.

    Used by the hub's serving thread only; :meth:`listeners` and the
    counters may be read from other threads (each read is one value).
    """

    def __init__(self) -> None:
        self._channels: dict[str, list[Client]] = {}
        self.frames_received = 0
        """Valid ``send``/``fdsend`` commands read from clients."""
        self.frames_relayed = 0
        """Frames queued to receivers (one frame sent to three others counts 3)."""
        self.frames_dropped = 0
        """Frames not queued because the receiver's buffer was full."""

    def join(self, client: Client) -> None:
        """Make ``client`` a receiver on its channel (again: no effect)."""
        receivers = self._channels.setdefault(client.channel, [])
        if client not in receivers:
            receivers.append(client)

    def leave(self, client: Client) -> None:
        """Stop delivering to ``client`` (if it was a receiver); an empty channel ends."""
        receivers = self._channels.get(client.channel)
        if receivers and client in receivers:
            receivers.remove(client)
            if not receivers:
                del self._channels[client.channel]

    def listeners(self) -> dict[str, int]:
        """Receivers per channel now."""
        return {ch: len(rx) for ch, rx in list(self._channels.items()) if rx}

    def deliver(self, sender: Client, frame: Send | FdSend) -> list[Client]:
        """Queue ``frame`` to every receiver on the sender's channel but the sender.

        Stamped with the wall clock now (the instant the hub read it). A
        receiver whose queue is full loses this frame, the newest (counted
        in :attr:`frames_dropped` and its ``dropped``), as a full SocketCAN
        receive queue drops it; it stays connected, and never slows the others.

        Returns
        -------
        list of Client
            The receivers it was queued to (they need a flush).
        """
        self.frames_received += 1
        receivers = self._channels.get(sender.channel)
        if not receivers:
            return []
        line = frame_element(frame, time.time_ns())
        got = []
        for receiver in receivers:
            if receiver is sender:
                continue  # no echo of own frames (CAN_RAW_RECV_OWN_MSGS off)
            if receiver.queue(line):
                self.frames_relayed += 1
                got.append(receiver)
            else:
                self.frames_dropped += 1
                receiver.dropped += 1
        return got
