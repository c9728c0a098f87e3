"""``pipebot can-hub``: a user-space virtual CAN bus speaking the socketcand protocol (hil/links/can_hub.py).

The options mirror :func:`hil.links.can_hub.add_arguments` (the hub's own
``python -m hil.links.can_hub``) but are declared here, so that building the
parser for any other command does not import the hub (tests/test_import_budget.py
checks that both declare the same options).
"""
from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-hub", help="serve a virtual CAN bus (socketcand protocol) for python-can and the host firmware")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=_port, default=29536,
                   help="TCP port (default 29536, socketcand's; 0 picks a free port)")
    p.set_defaults(run=run)


def _port(text: str) -> int:
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} out of range 0..65535")
    return value


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.links import can_hub

    return can_hub.run(args)
