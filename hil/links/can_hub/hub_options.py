"""The options of ``pipebot can-hub`` and ``python -m pipebot.hil.links.can_hub``, declared once for both.

This module imports nothing but argparse: the CLI's parser reads it for every command, and must not
import the hub to do so.
"""
from __future__ import annotations

import argparse

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 29536
"""socketcand's own TCP port."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``can-hub`` options (``--host``, ``--port``) to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The parser (or subparser) to extend.
    """
    parser.add_argument("--host", default=DEFAULT_HOST,
                        help=f"address to listen on (default {DEFAULT_HOST})")
    parser.add_argument("--port", type=port_number, default=DEFAULT_PORT,
                        help=f"TCP port (default {DEFAULT_PORT}, socketcand's; 0 picks a free port)")


def port_number(text: str) -> int:
    """A TCP port from the command line: decimal, 0 to 65535 (0: the system picks a free one).

    Raises
    ------
    argparse.ArgumentTypeError
        Not a decimal number, or out of range (argparse prints it as a usage error).
    """
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port {value} out of range 0..65535")
    return value
