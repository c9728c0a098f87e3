"""``pipebot can-hub``: a user-space virtual CAN bus speaking the socketcand protocol (hil/links/can_hub.py)."""
from __future__ import annotations

import argparse

from hil.links import can_hub


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-hub", help="serve a virtual CAN bus (socketcand protocol) for python-can and the host firmware")
    can_hub.add_arguments(p)
    p.set_defaults(run=can_hub.run)
