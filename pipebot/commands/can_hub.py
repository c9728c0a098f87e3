"""``pipebot can-hub``: a user-space virtual CAN bus speaking the socketcand protocol (hil/links/can_hub/).

Its options are the hub's own (:func:`pipebot.hil.links.can_hub.hub_options.add_arguments`, which ``python -m
pipebot.hil.links.can_hub`` uses too); that module imports only argparse, so building the parser for any
other command does not import the hub.
"""
from __future__ import annotations

import argparse

from pipebot.hil.links.can_hub.hub_options import add_arguments


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-hub", help="serve a virtual CAN bus (socketcand protocol) for python-can and the host firmware")
    add_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pipebot.hil.links.can_hub.serve import run as serve

    return serve(args)
