"""``pipebot can-hub`` / ``python -m pipebot.hil.links.can_hub``: serve a hub until a signal (options: options.py)."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from pipebot.common.errors import UserError
from pipebot.hil.links.can_hub.hub_options import add_arguments
from pipebot.hil.links.can_hub.server import CanHub


def _format_address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def run(args: argparse.Namespace) -> int:
    """Serve a hub on ``args.host``/``args.port`` until SIGINT or SIGTERM.

    Prints ``can-hub listening on HOST:PORT`` (flushed) once listening, and a
    one-line summary on standard error when stopped.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options from :func:`pipebot.hil.links.can_hub.hub_options.add_arguments`.

    Returns
    -------
    int
        0 after a signal, 1 if the serving thread died on its own.

    Raises
    ------
    designer.errors.UserError
        The address cannot be listened on (port in use, unknown host, ...).
    """
    hub = CanHub(args.host, args.port)
    try:
        hub.start()
    except OSError as exc:
        # socket.create_server appends "(while attempting to bind on address ...)"
        reason = (exc.strerror or str(exc)).split(" (while attempting")[0]
        raise UserError(f"cannot listen on {_format_address(args.host, args.port)}: {reason}") \
            from None
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: the caller handles signals
            pass
    try:
        print(f"can-hub listening on {_format_address(hub.host, hub.port)}", flush=True)
        while not stop.wait(0.5) and hub.running:
            pass
    finally:
        hub.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    s = hub.stats()
    if not stop.is_set():  # the serving loop died (a bug; it was logged)
        print(f"can-hub: serving stopped unexpectedly; last error: {s.last_error}",
              file=sys.stderr, flush=True)
        return 1
    closed = "".join(f", {why} {n}" for why, n in sorted(s.disconnected.items()))
    print(f"can-hub stopped: {s.clients_total} clients, {s.frames_received} frames received, "
          f"{s.frames_relayed} relayed, {s.frames_dropped} dropped, {s.errors} errors; "
          f"closed by the hub: {sum(s.disconnected.values())}{closed}, refused {s.rejected}",
          file=sys.stderr, flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``pipebot can-hub [--host 127.0.0.1] [--port N]``: serve a virtual CAN bus.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 after SIGINT/SIGTERM; 2 if the address cannot be listened on (one
        line on standard error).
    """
    parser = argparse.ArgumentParser(
        prog="can-hub", description="A virtual CAN bus speaking the socketcand protocol "
        "(rawmode): python-can's 'socketcand' interface and the host firmware connect to it.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UserError as exc:
        print(f"can-hub: {exc}", file=sys.stderr, flush=True)
        return 2
